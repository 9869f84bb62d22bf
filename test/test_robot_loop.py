"""The robot loop over real DDS: tank/pose_cmd in, tank/wrench and tank/gauges out."""

from __future__ import annotations

import math
import os

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from std_msgs.msg import Float64MultiArray

from conftest import diag_values
from water_tank_sim.quaternion import quat_from_axis_angle

os.environ.setdefault('ROS_PYTHON_CHECK_FIELDS', '1')

WALLS = [-0.5, 0.0, 0.5, 0.0, 0.0, 0.0]


def pose_msg(xyz, q, frame: str = 'world') -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in xyz)
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in q)
    return msg


def test_still_water_wrench_and_gauges(ros, start_node):
    """Still flip water: the wrench (frame `tank`) weighs M g within 0.5 %, the gauges read the
    still depth within 1 cm and their layout names the points."""
    start_node(scene='slosh', tilt_time=3600.0, gauges=WALLS)
    wrenches = ros.subscribe('tank/wrench', WrenchStamped)
    gauges = ros.subscribe('tank/gauges', Float64MultiArray)
    ros.wait_for(lambda: len(wrenches) > 10 and len(gauges) > 10, 60, 'wrench and gauges')
    mg = 16000 * (0.025 ** 3) * 1000.0 * 9.81  # 40 x 40 x 10 particles of (2 r)^3 water
    w = wrenches[-1]
    assert w.header.frame_id == 'tank'
    assert abs(w.wrench.force.z / -mg - 1.0) < 0.005
    assert math.hypot(w.wrench.force.x, w.wrench.force.y) < 0.005 * mg
    g = gauges[-1]
    assert g.layout.dim[0].label == 'x=-0.5,y=0;x=0.5,y=0;x=0,y=0'
    assert g.layout.dim[0].size == 3
    assert np.all(np.abs(np.array(g.data) - 0.25) < 0.01)


def test_pose_cmd_moves_the_tank_and_bad_ones_are_counted(ros, start_node):
    """A pose target is reached (position and a 20 deg tilt) within bounded speed; a NaN, a
    zero quaternion, a pose beyond max_travel and a wrong frame are refused and counted."""
    start_node(scene='cube_drop', block=[3.0, 3.0, 3.0], max_linear_speed=0.5,
               max_linear_accel=2.0, status_period=0.2)
    poses = ros.subscribe('tank/pose', PoseStamped)
    diags = ros.subscribe('diagnostics', DiagnosticArray)
    ros.wait_for(lambda: poses and diags, 40, 'poses and diagnostics')
    pub = ros.publisher('tank/pose_cmd', PoseStamped)
    q = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), math.radians(20.0))
    bad = [pose_msg([math.nan, 0, 0], [0, 0, 0, 1]), pose_msg([0, 0, 0], [0, 0, 0, 0]),
           pose_msg([2.0, 0, 0], [0, 0, 0, 1]), pose_msg([0.1, 0, 0], [0, 0, 0, 1], 'map')]
    for msg in bad:
        pub.publish(msg)
    ros.wait_for(lambda: diag_values(diags).get('rejected_pose_cmd') == '4', 20,
                 'four refused pose commands counted')
    start = len(poses)
    target = pose_msg([0.2, -0.1, 0.05], q)
    ros.publish_until(pub, target, lambda: abs(poses[-1].pose.position.x - 0.2) < 1e-9,
                      30, 'tank at the target position', period=1.0)
    p = poses[-1].pose
    assert abs(p.position.y + 0.1) < 1e-9 and abs(p.position.z - 0.05) < 1e-9
    assert abs(p.orientation.y - q[1]) < 1e-9 and abs(p.orientation.w - q[3]) < 1e-9
    xs = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z]
                   for m in poses[start:]])
    steps = np.linalg.norm(np.diff(xs, axis=0), axis=1)
    assert steps.max() <= 0.5 / 60.0 * 1.5 + 1e-9  # a published pose a tick: <= v_max dt


def test_gauges_parameter_refused_in_a_ball_scene(ros, start_node):
    start_node(scene='cube_drop', block=[2.0, 2.0, 2.0])
    diags = ros.subscribe('diagnostics', DiagnosticArray)
    ros.wait_for(lambda: diags, 40, 'diagnostics')
    cli = ros.node.create_client(SetParameters, 'water_tank_sim/set_parameters')
    ros.wait_for(cli.service_is_ready, 20, 'set_parameters')
    value = ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=[0.0,
                                                                                        0.0])
    fut = cli.call_async(SetParameters.Request(parameters=[Parameter(name='gauges',
                                                                     value=value)]))
    ros.wait_for(fut.done, 20, 'set_parameters reply')
    res = fut.result().results[0]
    assert not res.successful
    assert 'balls, not water' in res.reason
