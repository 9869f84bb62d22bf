"""The slosh_damper example: its law, its guards, and the closed loop over real DDS."""

from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest
from geometry_msgs.msg import Twist
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from rosfixtures import NodeProcess
from water_tank_sim.fluids import sloshing
from water_tank_sim.slosh_damper import ModeDamper, axis_in_world, gauge_points

os.environ.setdefault('ROS_PYTHON_CHECK_FIELDS', '1')

LENGTH, DEPTH, G, RATE = 1.0, 0.25, 9.81, 60.0  # the slosh scene
GAUGES = list(sloshing.first_mode_gauges(LENGTH))  # walls first: the damper's gauges 0 and 1
PULSE_SPEED = 0.07  # [m/s] (benchmarks/slosh_damper.py: a first-mode amplitude of ~2.6 cm)
FIT_TICKS = int(4.0 * RATE)


@pytest.fixture
def start_damper(domain, tmp_path):
    """Start slosh_damper processes on this test's domain; stopped at teardown."""
    procs: list[NodeProcess] = []

    def start(**params) -> NodeProcess:
        proc = NodeProcess(domain, params, log_path=tmp_path / f'damper{len(procs)}.log',
                           module='water_tank_sim.slosh_damper')
        procs.append(proc)
        return proc

    yield start
    for p in procs:
        p.stop()


def test_law_clamps_and_washes_out_a_steady_difference():
    """v = K q on the first call; a steady q fades with the washout; |v| <= max_speed."""
    law = ModeDamper(gain=2.0, max_speed=0.25, washout=1.0)
    assert law.command(0.05, 0.0) == pytest.approx(0.1)
    for _ in range(600):  # 10 s of a steady 5 cm at 60 Hz
        v = law.command(0.05, 1.0 / 60.0)
    assert abs(v) < 1e-4
    assert ModeDamper(10.0, 0.25, 0.0).command(-0.2, 0.0) == -0.25


def test_gauge_label_and_tank_axes():
    assert gauge_points('x=-0.5,y=0;x=0.5,y=0.25') == [(-0.5, 0.0), (0.5, 0.25)]
    assert gauge_points('') is None and gauge_points('x=1;y=2') is None
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)
    yaw90 = (0.0, 0.0, s, c)  # tank turned 90 deg about world z: tank x is world y
    assert np.allclose(axis_in_world(yaw90, 'x'), (0.0, 1.0, 0.0))
    assert np.allclose(axis_in_world(yaw90, 'y'), (-1.0, 0.0, 0.0))


def test_first_mode_amplitude_rejects_the_third_and_fifth_modes():
    x = np.array(GAUGES[0::2])
    for n, want in ((1, 1.0), (3, 0.0), (5, 0.0), (7, -1.0)):
        assert sloshing.first_mode_amplitude(np.sin(n * math.pi * x / LENGTH)) == \
            pytest.approx(want, abs=1e-12)


def gauges_msg(heights, label: str) -> Float64MultiArray:
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=label, size=len(heights), stride=len(heights))]
    msg.data = [float(h) for h in heights]
    return msg


def set_param(ros, name: str, value: float):
    """Set one double parameter of the damper; the SetParametersResult."""
    req = SetParameters.Request(parameters=[Parameter(name=name, value=ParameterValue(
        type=ParameterType.PARAMETER_DOUBLE, double_value=value))])
    return ros.call(SetParameters, 'slosh_damper/set_parameters', req).results[0]


def test_damper_guards_its_inputs_and_parameters(ros, start_damper):
    """Without the simulator: a message too short is ignored with a warning, a good one gets
    v_x = gain * q, a gain out of range is refused and a good one applies at once, and gauges
    whose points are in the wrong order get no command at all."""
    damper = start_damper(gain=2.0, washout=0.0)
    cmds = ros.subscribe('tank/cmd_vel', Twist)
    pub = ros.publisher('tank/gauges', Float64MultiArray)
    ros.wait_for(lambda: pub.get_subscription_count() > 0, 30, 'the damper subscribed')
    ros.wait_for(lambda: ros.node.count_publishers('tank/cmd_vel') > 0, 30, 'its publisher')
    ros.spin(0.5)  # our subscription matched too
    walls = 'x=-0.5,y=0;x=0.5,y=0'
    pub.publish(gauges_msg([0.25], 'x=-0.5,y=0'))
    ros.wait_for(lambda: 'ignored' in damper.log(), 20, 'a warning on the short message')
    pub.publish(gauges_msg([0.2, 0.3], walls))
    ros.wait_for(lambda: cmds, 20, 'a command')
    assert len(cmds) == 1  # nothing for the short message
    assert cmds[-1].linear.x == pytest.approx(2.0 * 0.1)
    assert cmds[-1].linear.y == 0.0 and cmds[-1].angular.z == 0.0
    refused = set_param(ros, 'gain', -1.0)
    assert not refused.successful and 'gain must be a number in [0, 20]' in refused.reason
    assert set_param(ros, 'gain', 3.0).successful
    pub.publish(gauges_msg([0.2, 0.25], walls))
    ros.wait_for(lambda: len(cmds) == 2, 20, 'a second command')
    assert cmds[-1].linear.x == pytest.approx(3.0 * 0.05)
    pub.publish(gauges_msg([0.2, 0.3], 'x=0.5,y=0;x=-0.5,y=0'))
    ros.wait_for(lambda: 'swap the two parameters' in damper.log(), 20, 'the refusal')
    ros.spin(0.3)
    assert len(cmds) == 2
    assert 'q = eta(x=0.5,y=0) - eta(x=-0.5,y=0)' in damper.log()


class GaugeRecorder:
    """tank/gauges in arrival order, with the latest /clock [s] when each arrived."""

    def __init__(self, ros) -> None:
        self.heights: list[np.ndarray] = []
        self.clock: list[float] = []
        self._now = math.nan
        ros.node.create_subscription(Clock, '/clock', self._on_clock, QoSProfile(
            depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
        ros.node.create_subscription(Float64MultiArray, 'tank/gauges', self._on_gauges,
                                     QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))

    def _on_clock(self, msg: Clock) -> None:
        self._now = msg.clock.sec + msg.clock.nanosec * 1e-9

    def _on_gauges(self, msg: Float64MultiArray) -> None:
        self.heights.append(np.array(msg.data))
        self.clock.append(self._now)

    def __len__(self) -> int:
        return len(self.heights)


def ring_first_mode(ros, rec: GaugeRecorder) -> None:
    """Move the tank along x at PULSE_SPEED for half a first-mode period (sloshing.pulse_ticks,
    counted in gauges messages: one a tick), then stop it."""
    pub = ros.publisher('tank/cmd_vel', Twist)
    ros.wait_for(lambda: len(rec) > 5 and pub.get_subscription_count() > 0, 60,
                 'gauges from the simulator and its cmd_vel subscription')
    cmd = Twist()
    cmd.linear.x = PULSE_SPEED
    pub.publish(cmd)
    stop = len(rec) + sloshing.pulse_ticks(LENGTH, DEPTH, G, RATE)
    ros.wait_for(lambda: len(rec) >= stop, 30, 'the pulse')
    pub.publish(Twist())


def first_mode_fit(rec: GaugeRecorder, start: int) -> dict[str, float]:
    """Fit the first mode's amplitude over FIT_TICKS messages from ``start``, in sim time
    counted in ticks (checked against /clock: no message lost).

    The check is one-sided: a lost gauges message makes /clock advance more than the messages
    count, while a backlog of gauges messages in this client (a busy host) only makes it
    advance less, since /clock (best effort, depth 1) is read at its newest."""
    h = np.array(rec.heights[start:start + FIT_TICKS])
    t = np.arange(len(h)) / RATE
    span = (rec.clock[start + FIT_TICKS - 1] - rec.clock[start]) * RATE
    assert span <= FIT_TICKS - 1 + 3, f'{FIT_TICKS} gauges messages span {span:.1f} ticks'
    return sloshing.fit_damped_cosine(t, sloshing.first_mode_amplitude(h),
                                      sloshing.first_mode_omega(LENGTH, DEPTH, G))


def sim_params() -> dict:
    return {'scene': 'slosh', 'tilt_time': 3600.0, 'gauges': GAUGES, 'publish_clock': True}


def test_damper_damps_the_first_mode(ros, start_node, start_damper):
    """The simulator rings its first mode; the damper started then brings its damping ratio
    from ~0.001 to >= 0.1 (~0.23 headless at its default gain)."""
    start_node(**sim_params())
    rec = GaugeRecorder(ros)
    cmds = ros.subscribe('tank/cmd_vel', Twist)
    ring_first_mode(ros, rec)
    ros.wait_for(lambda: len(cmds) >= 2, 10, 'our own pulse commands back')
    ours = len(cmds)
    wall = time.monotonic()
    damper = start_damper()
    ros.wait_for(lambda: len(cmds) > ours, 60, "the damper's commands")
    wall = time.monotonic() - wall
    start = len(rec) + 2
    ros.wait_for(lambda: len(rec) >= start + FIT_TICKS, 60, 'the ring-down')
    fit = first_mode_fit(rec, start)
    print(f"damped: zeta {fit['damping_ratio']:.4f}, period {fit['period_s']:.3f} s, "
          f"amplitude {fit['amplitude'] * 1e3:.1f} mm, R2 {fit['fit_quality']:.3f}; the "
          f"damper's commands seen {wall:.1f} s after its start")
    assert fit['damping_ratio'] >= 0.1, (fit, damper.log())
    assert 'q = eta(x=0.5,y=0) - eta(x=-0.5,y=0)' in damper.log()


def test_first_mode_rings_without_the_damper(ros, start_node):
    """The baseline: the same ring-down, nobody damping it, keeps zeta <= 0.02."""
    start_node(**sim_params())
    rec = GaugeRecorder(ros)
    ring_first_mode(ros, rec)
    start = len(rec) + 2
    ros.wait_for(lambda: len(rec) >= start + FIT_TICKS, 60, 'the ring-down')
    fit = first_mode_fit(rec, start)
    print(f"free: zeta {fit['damping_ratio']:.4f}, period {fit['period_s']:.3f} s, "
          f"amplitude {fit['amplitude'] * 1e3:.1f} mm, R2 {fit['fit_quality']:.3f}")
    assert fit['damping_ratio'] <= 0.02, fit
    assert fit['fit_quality'] > 0.95, fit
