"""Under overload and in bursts, over real DDS: every input applied on time, every call
answered, no false alarm, and the counters of what was refused or clamped."""

from __future__ import annotations

import math
import os
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, Twist
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Empty, SetBool, Trigger

import msg_adapters as ma
from conftest import diag_values

os.environ.setdefault('ROS_PYTHON_CHECK_FIELDS', '1')

# 1,000 balls kept awake with 200 substeps of 40 sweeps: a tick takes 30-300 ms, so a 60 Hz
# node is always behind.
SLOW = {'scene': 'cube_drop', 'sleep_speed': 0.0, 'substeps': 200, 'max_substeps': 200,
        'iterations': 40}


def yaw_of(pose: PoseStamped) -> float:
    o = pose.pose.orientation
    return 2.0 * math.atan2(o.z, o.w)


def test_a_stop_is_obeyed_at_the_next_tick_under_overload(ros, start_node):
    """100 turning Twists then a zero one, sent to a node whose tick takes longer than its
    period: the tank stops at once (the tick takes every queued command, in order), it does
    not replay one stale command a tick."""
    start_node(**SLOW)
    poses = ros.subscribe('tank/pose', PoseStamped)
    ros.wait_for(lambda: len(poses) > 3, 60, 'poses')
    pub = ros.publisher('tank/cmd_vel', Twist, 100)
    ros.wait_for(lambda: pub.get_subscription_count() > 0, 20, 'the node subscribing')
    turn = Twist()
    turn.angular.z = 2.0
    for _ in range(100):
        pub.publish(turn)
    pub.publish(Twist())
    ros.spin(1.5)
    yaw0, n0 = yaw_of(poses[-1]), len(poses)
    ros.spin(1.5)
    assert len(poses) > n0, 'the node kept ticking'
    assert yaw_of(poses[-1]) == yaw0, 'the tank still turns after the stop command'
    # it turned for at most a few ticks of 2 rad/s
    assert abs(yaw0) < 2.0 * 5 / 60.0


def _burst(ros, srv_type, name: str, requests: list, timeout: float = 60.0) -> list:
    # A client's own request and reply queues must hold its burst (rclpy's default keeps 10).
    qos = QoSProfile(depth=2 * len(requests), reliability=ReliabilityPolicy.RELIABLE)
    cli = ros.node.create_client(srv_type, name, qos_profile=qos)
    ros.wait_for(cli.service_is_ready, 20, f'service {name}')
    futures = [cli.call_async(r) for r in requests]
    ros.wait_for(lambda: all(f.done() for f in futures), timeout,
                 f'all {len(futures)} replies of {name} '
                 f'(have {sum(f.done() for f in futures)})')
    return [f.result() for f in futures]


def test_bursts_of_service_calls_are_all_answered(ros, start_node):
    """Bursts of 1,000 calls of each service: every one is answered."""
    start_node(scene='cube_drop', block=[3.0, 3.0, 3.0], status_period=0.2)
    diags = ros.subscribe('diagnostics', DiagnosticArray)
    ros.wait_for(lambda: diags, 40, 'diagnostics')
    replies = _burst(ros, SetBool, 'pause', [SetBool.Request(data=bool(k % 2 == 0))
                                             for k in range(1000)])
    assert all(r.success for r in replies)
    _burst(ros, Empty, 'reset', [Empty.Request() for _ in range(1000)])
    assert ros.call(SetBool, 'pause', SetBool.Request(data=True)).success
    steps = _burst(ros, Trigger, 'step', [Trigger.Request() for _ in range(1000)])
    assert all(r.success for r in steps)
    blocks = _burst(ros, Trigger, 'spawn_block', [Trigger.Request() for _ in range(1000)])
    assert len(blocks) == 1000


def test_step_right_after_a_pause_reply_is_accepted(ros, start_node):
    """`pause` replies 'paused'; a `step` sent right after that reply is accepted, 20 of 20."""
    start_node(scene='cube_drop', block=[3.0, 3.0, 3.0])
    for _ in range(20):
        assert ros.call(SetBool, 'pause', SetBool.Request(data=True)).success
        res = ros.call(Trigger, 'step')
        assert res.success, res.message
        assert ros.call(SetBool, 'pause', SetBool.Request(data=False)).success
    res = ros.call(Trigger, 'step')
    time.sleep(0.0)
    assert not res.success and 'pause it first' in res.message


def test_no_false_slow_alarm_after_reset(ros, start_node):
    """The real-time factor is unknown (nan, level OK) until two ticks have been timed: 12
    resets never give a 'slower than real time (rtf 0.00)' warning."""
    start_node(scene='cube_drop', block=[3.0, 3.0, 3.0], status_period=0.05)
    diags = ros.subscribe('diagnostics', DiagnosticArray)
    ros.wait_for(lambda: diags, 40, 'diagnostics')
    for _ in range(12):
        ros.call(Empty, 'reset')
        ros.spin(0.15)
    for d in diags:
        st = d.status[0]
        values = {kv.key: kv.value for kv in st.values}
        rtf = float(values['real_time_factor'])
        assert math.isnan(rtf) or rtf > 0.0
        if st.level == DiagnosticStatus.WARN:
            assert 'rtf' not in st.message or not math.isnan(rtf), st.message
            assert 'rtf 0.00' not in st.message, st.message


def _set(ros, name: str, value: ParameterValue):
    cli = ros.node.create_client(SetParameters, 'water_tank_sim/set_parameters')
    ros.wait_for(cli.service_is_ready, 20, 'set_parameters')
    fut = cli.call_async(SetParameters.Request(parameters=[Parameter(name=name, value=value)]))
    ros.wait_for(fut.done, 20, 'set_parameters reply')
    return fut.result().results[0]


def test_counters_and_small_refusals(ros, start_node):
    """Clamped spawn speeds are counted; an empty frame_id is refused; parameters rclpy itself
    refuses (undeclared, use_sim_time='yes') are counted in rejected_parameter."""
    start_node(scene='cube_drop', block=[2.0, 2.0, 2.0], status_period=0.1)
    diags = ros.subscribe('diagnostics', DiagnosticArray)
    ros.wait_for(lambda: diags, 40, 'diagnostics')
    types = ma.rclpy_types()
    header = types.Header(frame_id='world', stamp=ma.time_from_sec(types, 0.0))
    cloud = ma.cloud_from_arrays(types, header, {
        'x': np.zeros(2, np.float32), 'y': np.array([0.0, 0.2], np.float32),
        'z': np.zeros(2, np.float32), 'vx': np.full(2, 1e6, np.float32),
        'vy': np.zeros(2, np.float32), 'vz': np.zeros(2, np.float32)})
    pub = ros.publisher('spawn_cloud', PointCloud2)
    ros.wait_for(lambda: pub.get_subscription_count() > 0, 20, 'the node subscribing')
    pub.publish(cloud)
    ros.wait_for(lambda: diag_values(diags).get('rejected_spawn_speed_clamped') == '2', 20,
                 'two clamped spawn speeds counted')
    res = _set(ros, 'frame_id', ParameterValue(type=ParameterType.PARAMETER_STRING,
                                               string_value=''))
    assert not res.successful and 'frame id' in res.reason
    before = int(diag_values(diags)['rejected_parameter'])
    _set(ros, 'no_such_parameter', ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                  double_value=1.0))
    res = _set(ros, 'use_sim_time', ParameterValue(type=ParameterType.PARAMETER_STRING,
                                                   string_value='yes'))
    assert not res.successful
    ros.wait_for(lambda: int(diag_values(diags)['rejected_parameter']) == before + 3, 20,
                 'the empty frame, the undeclared name and use_sim_time counted')


def test_refused_blocks_and_cancelled_steps_have_their_own_counters(ros, start_node):
    """A spawn_block refused for lack of room counts in rejected_spawn_block (not in the spawn
    topic's rejected_spawn), and steps accepted while paused but unpaused before their tick in
    rejected_step_cancelled: each call is applied_<kind> or rejected_<kind>."""
    start_node(scene='cube_drop', block=[3.0, 3.0, 3.0], max_particles=27, status_period=0.1)
    diags = ros.subscribe('diagnostics', DiagnosticArray)
    ros.wait_for(lambda: diags, 40, 'diagnostics')
    blocks = _burst(ros, Trigger, 'spawn_block', [Trigger.Request() for _ in range(4)])
    assert not any(r.success for r in blocks)  # the first block fills max_particles
    assert ros.call(SetBool, 'pause', SetBool.Request(data=True)).success
    steps = _burst(ros, Trigger, 'step', [Trigger.Request() for _ in range(30)])
    assert all(r.success for r in steps)
    assert ros.call(SetBool, 'pause', SetBool.Request(data=False)).success

    def counted() -> bool:
        d = diag_values(diags)
        return int(d['applied_step']) + int(d['rejected_step_cancelled']) == 30
    ros.wait_for(counted, 20, '30 steps applied or cancelled')
    d = diag_values(diags)
    assert int(d['rejected_spawn_block']) == 4 and int(d['rejected_spawn']) == 0, d
    assert int(d['rejected_step_cancelled']) > 0, d  # one step a tick: most still waited
    assert int(d['ticks']) > 0 and int(d['skipped_ticks']) >= 0
