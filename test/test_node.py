"""The real node over real DDS: clouds, markers, spawns, tank commands, services, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Point, PoseStamped, Quaternion, Twist
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from conftest import diag_values
from rosfixtures import latched_qos
from rosgraph_msgs.msg import Clock
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2, PointField
from std_srvs.srv import Empty, SetBool, Trigger
from visualization_msgs.msg import Marker, MarkerArray

import msg_adapters as ma
from water_tank_sim.quaternion import quat_from_axis_angle, quat_to_matrix

TYPES = ma.rclpy_types()


def _xyz(cloud) -> np.ndarray:
    a = ma.cloud_to_arrays(cloud)
    return np.stack([a['x'], a['y'], a['z']], axis=1)


def _width(box) -> int:
    return box[-1].width if box else -1


def _cloud(columns: dict[str, np.ndarray]) -> PointCloud2:
    return ma.cloud_from_arrays(TYPES, TYPES.Header(frame_id='tank'), columns)


def test_cloud_fields_markers_and_spawns(ros, start_node):
    """Width 1000 in cube_drop, documented fields, late latched markers, spawns add points."""
    # A 2 m tall tank: each new block lands where the last one has fallen away from
    # (spawn_block skips sites that are occupied).
    node = start_node(scene='cube_drop', tank_size=[1.0, 1.0, 2.0], publish_clock=True)
    clouds = ros.subscribe('particles', PointCloud2)
    clock = ros.subscribe('/clock', Clock, qos_profile_sensor_data)
    ros.wait_for(lambda: len(clouds) >= 3, 40, 'particle clouds')
    c = clouds[-1]
    assert (c.height, c.width) == (1, 1000)
    assert [(f.name, f.offset, f.datatype, f.count) for f in c.fields] == [
        ('x', 0, PointField.FLOAT32, 1), ('y', 4, PointField.FLOAT32, 1),
        ('z', 8, PointField.FLOAT32, 1), ('rgb', 12, PointField.FLOAT32, 1),
        ('speed', 16, PointField.FLOAT32, 1)]
    assert (c.point_step, c.row_step, c.is_bigendian, c.is_dense) == (20, 20000, False, True)
    assert c.header.frame_id == 'world'
    xyz = _xyz(c)
    assert np.all(np.abs(xyz[:, :2]) <= 0.5 - 0.025 + 1e-6)  # inside the tank, radius 2.5 cm
    assert np.all(np.abs(xyz[:, 2]) <= 1.0 - 0.025 + 1e-6)

    # A viewer that subscribes late still gets the tank (transient local).
    markers = ros.subscribe('tank/markers', MarkerArray, latched_qos())
    ros.wait_for(lambda: markers, 10, 'latched tank markers')
    wire, walls = markers[-1].markers
    assert (wire.type, walls.type) == (wire.LINE_LIST, walls.TRIANGLE_LIST)
    assert len(wire.points) == 24 and len(walls.points) == 36  # 12 edges; 6 faces x 2 triangles
    assert walls.color.a < 1.0  # translucent

    def sim_time() -> float:
        return clock[-1].clock.sec + 1e-9 * clock[-1].clock.nanosec if clock else 0.0

    ros.wait_for(lambda: sim_time() > 1.0, 20, 'the first block to fall')
    ros.call(Trigger, 'spawn_block')
    ros.wait_for(lambda: _width(clouds) == 2000, 20, 'width 2000 after spawn_block')
    t_spawn = sim_time()
    ros.wait_for(lambda: sim_time() > t_spawn + 1.0, 20, 'the second block to fall')
    pub = ros.publisher('spawn', Point)
    ros.publish_until(pub, Point(x=0.1, y=0.0, z=0.3), lambda: _width(clouds) >= 3000, 20,
                      'width 3000 after spawn')
    pts = np.array([[0.0, 0.0, 0.4], [0.1, 0.1, 0.4], [-0.1, 0.1, 0.4], [0.2, -0.2, 0.4],
                    [0.0, 0.3, 0.4], [0.3, 0.3, 0.4], [-0.3, -0.3, 0.4]], dtype=np.float32)
    cloud_pub = ros.publisher('spawn_cloud', PointCloud2)
    before = _width(clouds)
    ros.publish_until(cloud_pub, _cloud({'x': pts[:, 0], 'y': pts[:, 1], 'z': pts[:, 2],
                                          'vx': np.zeros(7, np.float32),
                                          'vy': np.zeros(7, np.float32),
                                          'vz': np.full(7, -1.0, np.float32)}),
                      lambda: _width(clouds) > before, 20, 'spawn_cloud effect', period=5.0)
    ros.spin(0.5)
    assert _width(clouds) == before + 7
    assert node.alive()


def test_bad_input_is_refused_and_counted(ros, start_node):
    """NaN, zero quaternions, malformed clouds: warned, counted, node keeps publishing."""
    node = start_node(scene='cube_drop', status_period=0.3)
    clouds = ros.subscribe('particles', PointCloud2, qos_profile_sensor_data)
    diags = ros.subscribe('diagnostics', DiagnosticArray)
    ros.wait_for(lambda: clouds and diags, 40, 'clouds and diagnostics')
    q_pub = ros.publisher('tank/orientation', Quaternion)
    t_pub = ros.publisher('tank/cmd_vel', Twist)
    p_pub = ros.publisher('spawn', Point)
    c_pub = ros.publisher('spawn_cloud', PointCloud2)
    ros.wait_for(lambda: all(p.get_subscription_count() > 0 for p in (q_pub, t_pub, p_pub, c_pub)),
                 10, 'node subscriptions')
    nan = float('nan')
    q_pub.publish(Quaternion(x=nan, y=0.0, z=0.0, w=1.0))
    q_pub.publish(Quaternion(x=0.0, y=0.0, z=0.0, w=0.0))
    t_pub.publish(Twist())
    bad_twist = Twist()
    bad_twist.angular.z = float('inf')
    t_pub.publish(bad_twist)
    p_pub.publish(Point(x=nan, y=0.0, z=0.0))
    f32 = np.zeros(3, np.float32)
    no_x = _cloud({'a': f32, 'y': f32, 'z': f32})
    bad_type = _cloud({'x': f32, 'y': f32, 'z': f32})
    bad_type.fields[0].datatype = 42
    big_endian = _cloud({'x': f32, 'y': f32, 'z': f32})
    big_endian.is_bigendian = True
    short = _cloud({'x': f32, 'y': f32, 'z': f32})
    short.data = short.data[:-4]
    nan_cloud = _cloud({'x': np.array([nan, 0, 0], np.float32), 'y': f32, 'z': f32})
    for c in (no_x, bad_type, big_endian, short, nan_cloud):
        c_pub.publish(c)
    ros.spin(1.5)
    expected = 2 + 1 + 1 + 5  # quaternions, twist, point, clouds
    try:
        ros.wait_for(lambda: int(diag_values(diags)['rejected_total']) >= expected, 10,
                     f'{expected} rejections counted')
    finally:
        d = diag_values(diags)
        print({k: v for k, v in d.items() if k.startswith('rejected')})
    assert int(d['rejected_orientation']) == 2
    assert int(d['rejected_cmd_vel']) == 1
    assert int(d['rejected_spawn']) == 1
    assert int(d['rejected_spawn_cloud']) == 5
    n = len(clouds)
    ros.wait_for(lambda: len(clouds) > n + 5, 10, 'clouds still flowing')
    assert _width(clouds) == 1000 and node.alive()
    log = node.log()
    # One warning per kind and second (throttled); the first of each kind is printed.
    for text in ('tank/orientation: x is NaN', 'tank/cmd_vel', 'spawn: x is NaN',
                 'spawn_cloud: PointCloud2 is missing required field'):
        assert text in log, text


def _tank_frame_com(cloud, pose) -> np.ndarray:
    p = pose.pose.position
    o = pose.pose.orientation
    rot = quat_to_matrix(np.array([o.x, o.y, o.z, o.w]))
    return ((_xyz(cloud) - np.array([p.x, p.y, p.z])) @ rot).mean(axis=0)


def test_tilt_moves_water_to_the_new_floor_and_twist_times_out(ros, start_node):
    """A 90 deg Quaternion about x piles particles on the tank's -y wall; a Twist stops."""
    start_node(scene='cube_drop', max_angular_speed=3.0, cmd_timeout=0.5)
    clouds = ros.subscribe('particles', PointCloud2)
    poses = ros.subscribe('tank/pose', PoseStamped)
    ros.wait_for(lambda: clouds and poses, 40, 'clouds and poses')
    ros.spin(1.0)
    q = quat_from_axis_angle([1.0, 0.0, 0.0], math.pi / 2)
    pub = ros.publisher('tank/orientation', Quaternion)
    target = Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])
    ros.publish_until(pub, target, lambda: abs(poses[-1].pose.orientation.x - q[0]) < 1e-6,
                      20, 'tank at the target attitude')
    ros.wait_for(lambda: _tank_frame_com(clouds[-1], poses[-1])[1] < -0.25, 20,
                 'centre of mass on the new floor (tank -y wall)')

    twist = Twist()
    twist.angular.z = 1.0
    tpub = ros.publisher('tank/cmd_vel', Twist)
    yaw0 = poses[-1].pose.orientation
    ros.publish_until(tpub, twist, lambda: poses[-1].pose.orientation != yaw0, 10,
                      'tank turning')
    ros.spin(2.0)  # cmd_timeout 0.5 s: the tank must have stopped
    o1 = poses[-1].pose.orientation
    ros.spin(1.0)
    o2 = poses[-1].pose.orientation
    assert (o1.x, o1.y, o1.z, o1.w) == (o2.x, o2.y, o2.z, o2.w)
    assert (o1.x, o1.y, o1.z, o1.w) != (yaw0.x, yaw0.y, yaw0.z, yaw0.w)


def test_pause_step_reset_and_clock(ros, start_node):
    """Pause freezes /clock and clouds, step advances one tick, reset restores 1000 particles."""
    start_node(scene='cube_drop', publish_clock=True, tank_size=[1.0, 1.0, 2.0])
    clock = ros.subscribe('/clock', Clock, qos_profile_sensor_data)
    clouds = ros.subscribe('particles', PointCloud2)
    ros.wait_for(lambda: clock and clock[-1].clock.sec >= 1 and clouds, 40,
                 '/clock past 1 s (the first block has fallen) and clouds')
    assert ros.call(SetBool, 'pause', SetBool.Request(data=True)).success
    ros.spin(0.5)
    t_paused = clock[-1].clock
    n_clock = len(clock)
    ros.spin(1.0)
    assert len(clock) == n_clock, '/clock must not advance while paused'
    n_clouds = len(clouds)
    ros.spin(0.5)
    assert len(clouds) == n_clouds, 'nothing new to publish while paused'
    assert ros.call(Trigger, 'step').success
    ros.wait_for(lambda: len(clock) == n_clock + 1, 10, 'one /clock tick after step')
    dt_ns = ((clock[-1].clock.sec - t_paused.sec) * 10**9
             + clock[-1].clock.nanosec - t_paused.nanosec)
    assert abs(dt_ns - 1e9 / 60) <= 1
    ros.wait_for(lambda: clouds[-1].header.stamp == clock[-1].clock, 5,
                 'cloud stamped with the sim time of its step')
    ros.call(Trigger, 'spawn_block')
    assert ros.call(Trigger, 'step').success
    ros.wait_for(lambda: _width(clouds) == 2000, 10, 'spawn while paused, after a step')
    ros.call(Empty, 'reset')
    assert ros.call(Trigger, 'step').success
    ros.wait_for(lambda: _width(clouds) == 1000, 10, 'reset back to 1000')
    assert ros.call(SetBool, 'pause', SetBool.Request(data=False)).success
    ros.wait_for(lambda: len(clock) > n_clock + 10, 10, '/clock running again')


def _set_param(ros, name: str, value: ParameterValue):
    req = SetParameters.Request(parameters=[ParameterMsg(name=name, value=value)])
    return ros.call(SetParameters, 'water_tank_sim/set_parameters', req).results[0]


def test_parameters_validated_live_and_rebuild(ros, start_node):
    """A bad value is refused with its reason; a live one applies; a rebuild one resets."""
    node = start_node(scene='cube_drop', cloud_fields='rgb,speed,id,radius')
    clouds = ros.subscribe('particles', PointCloud2)
    ros.wait_for(lambda: clouds, 40, 'clouds')
    assert [f.name for f in clouds[-1].fields] == ['x', 'y', 'z', 'rgb', 'speed', 'id', 'radius']
    ids = ma.cloud_to_arrays(clouds[-1])['id']
    np.testing.assert_array_equal(ids, np.arange(1000))
    bad = _set_param(ros, 'restitution', ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                        double_value=3.0))
    assert not bad.successful
    bad = _set_param(ros, 'tank_size', ParameterValue(
        type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=[0.04, 1.0, 1.0]))
    assert not bad.successful and 'radius' in bad.reason
    ok = _set_param(ros, 'restitution', ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                       double_value=0.2))
    assert ok.successful
    ok = _set_param(ros, 'radius', ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                  double_value=0.03))
    assert ok.successful
    ros.wait_for(lambda: np.allclose(ma.cloud_to_arrays(clouds[-1])['radius'], 0.03), 10,
                 'rebuilt with radius 0.03')
    assert node.alive() and 'reset' in node.log()


def test_two_namespaced_nodes_do_not_interfere(ros, start_node):
    """/tank_a and /tank_b run side by side; a spawn into one leaves the other alone."""
    start_node(namespace='/tank_a', scene='cube_drop', tank_size=[1.0, 1.0, 2.0])
    start_node(namespace='/tank_b', scene='large_emitter')
    a = ros.subscribe('/tank_a/particles', PointCloud2)
    b = ros.subscribe('/tank_b/particles', PointCloud2)
    ros.wait_for(lambda: a and b, 40, 'both clouds')
    ros.wait_for(lambda: _xyz(a[-1])[:, 2].max() < -0.3, 20, 'the first block to fall')
    ros.call(Trigger, '/tank_a/spawn_block')
    ros.wait_for(lambda: _width(a) == 2000, 20, 'tank_a spawn')
    assert _width(b) < 100  # the emitter scene, untouched by tank_a's spawn
    assert a[-1].header.frame_id == b[-1].header.frame_id == 'world'


@pytest.mark.parametrize('sig', ['SIGINT', 'SIGTERM'])
def test_node_stops_cleanly(ros, start_node, sig):
    """Ctrl-C and SIGTERM end the node with exit code 0."""
    import signal

    node = start_node(scene='rain')
    clouds = ros.subscribe('particles', PointCloud2)
    ros.wait_for(lambda: clouds, 40, 'clouds')
    assert node.stop(getattr(signal, sig)) == 0


def test_fluid_scene_publishes_like_ball_scenes(ros, start_node):
    """A water scene through the node: the same cloud layout, latched tank, sphere markers."""
    start_node(scene='tilt')
    clouds = ros.subscribe('particles', PointCloud2)
    spheres = ros.subscribe('particles/markers', Marker)
    markers = ros.subscribe('tank/markers', MarkerArray, latched_qos())
    ros.wait_for(lambda: len(clouds) >= 2 and spheres and markers, 60, 'water outputs')
    c = clouds[-1]
    assert [f.name for f in c.fields] == ['x', 'y', 'z', 'rgb', 'speed']
    assert c.width > 500 and c.point_step == 20 and c.is_dense
    rgb = ma.unpack_rgb(ma.cloud_to_arrays(c)['rgb'])
    assert len(np.unique(rgb, axis=0)) > 1  # coloured by depth, not one flat colour
    s = spheres[-1]
    assert s.type == s.SPHERE_LIST and len(s.points) == c.width  # one radius: one marker
    assert s.scale.x == pytest.approx(2 * 0.0125)  # true diameter (tilt: radius 1.25 cm)


def test_recording_shows_in_diagnostics(ros, start_node, tmp_path):
    """With record:=PATH the diagnostics carry the recorder's counters."""
    start_node(scene='rain', status_period=0.3, record=str(tmp_path / 'bag'))
    diags = ros.subscribe('diagnostics', DiagnosticArray)
    ros.wait_for(lambda: diags and int(diag_values(diags).get('record_messages', '0')) > 10, 30,
                 'recorded messages counted in diagnostics')
    assert diag_values(diags)['record_dropped'] == '0'
