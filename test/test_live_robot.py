"""The robot loop through Foxglove: a client commands tank/pose_cmd and reads tank/wrench and
tank/gauges, from the node and from `water-tank view` (a real server, a real socket)."""

from __future__ import annotations

import json
import math
import os
import time

import numpy as np
import pytest

os.environ.setdefault('ROS_PYTHON_CHECK_FIELDS', '1')

import msg_adapters as ma  # noqa: E402
from foxclient import FoxClient, free_port  # noqa: E402

from water_tank_sim.bags.layout import OUTPUTS, qualify  # noqa: E402
from water_tank_sim.live.inputs import DecodeError, from_json  # noqa: E402
from water_tank_sim.live.schemas import msg_schema, srv_typestore  # noqa: E402
from water_tank_sim.quaternion import quat_from_axis_angle  # noqa: E402

STORE = srv_typestore()
T = STORE.types
POSE = 'geometry_msgs/msg/PoseStamped'
GAUGES = [-0.5, 0.0, 0.5, 0.0]  # on the walls x = -0.5 and x = 0.5 [m, tank frame]
# The default slosh scene: 40 x 40 x 10 particles of (2 r)^3 = (0.025 m)^3 water.
MG = 16000 * 0.025 ** 3 * 1000.0 * 9.81  # [N]
SLOSH = dict(scene='slosh', tilt_time=3600.0, gauges=GAUGES)  # still water: no scripted tilt


def decode(payload: bytes, msgtype: str):
    return STORE.deserialize_cdr(payload, msgtype)


def pose_cdr(xyz, q, frame: str = 'world') -> bytes:
    """CDR of a PoseStamped (rosbags) at xyz [m] with quaternion q (x, y, z, w)."""
    msg = T[POSE](header=T['std_msgs/msg/Header'](
        stamp=T['builtin_interfaces/msg/Time'](sec=0, nanosec=0), frame_id=frame),
        pose=T['geometry_msgs/msg/Pose'](
            position=T['geometry_msgs/msg/Point'](x=float(xyz[0]), y=float(xyz[1]),
                                                  z=float(xyz[2])),
            orientation=T['geometry_msgs/msg/Quaternion'](x=float(q[0]), y=float(q[1]),
                                                          z=float(q[2]), w=float(q[3]))))
    return bytes(STORE.serialize_cdr(msg, POSE))


def pose_json(xyz, q=(0.0, 0.0, 0.0, 1.0), frame: str = 'world') -> bytes:
    """The JSON a Foxglove Publish panel sends for a PoseStamped."""
    return json.dumps({'header': {'frame_id': frame, 'stamp': {'sec': 0, 'nanosec': 0}},
                       'pose': {'position': dict(zip('xyz', xyz)),
                                'orientation': dict(zip('xyzw', q))}}).encode()


def diag(box) -> dict[str, str]:
    """key -> value of the last DiagnosticArray collected ({} before any)."""
    if not box:
        return {}
    msg = decode(box[-1][1], 'diagnostic_msgs/msg/DiagnosticArray')
    return {kv.key: kv.value for kv in msg.status[0].values}


def last(box, msgtype: str):
    return decode(box[-1][1], msgtype) if box else None


def check_channels(fox: FoxClient) -> None:
    """Every layout output but /clock (publish_clock is off) is advertised as CDR with the
    ros2msg schema a bag carries; the wrench and gauges among them."""
    names = {qualify(t.key) for t in OUTPUTS if t.key != '/clock'}
    fox.wait(lambda: names <= set(fox.channels), 120, f'advertise of {sorted(names)}')
    for t in OUTPUTS:
        if t.key == '/clock':
            continue
        ch = fox.channels[qualify(t.key)]
        assert (ch['encoding'], ch['schemaEncoding'], ch['schemaName']) == (
            'cdr', 'ros2msg', t.msgtype), ch
        assert ch['schema'] == msg_schema(t.msgtype).decode()
    assert {'/tank/wrench', '/tank/gauges'} <= set(fox.channels)


def check_still_water(wrench, gauges) -> None:
    """The contents weigh M g (force on the tank along -z, tank frame) within 1 %; both wall
    gauges read the still depth 0.25 m within 1 cm."""
    w = last(wrench, 'geometry_msgs/msg/WrenchStamped')
    assert w.header.frame_id == 'tank'
    f = w.wrench.force
    assert abs(f.z / -MG - 1.0) < 0.01, (f.z, -MG)
    assert math.hypot(f.x, f.y) < 0.01 * MG
    g = last(gauges, 'std_msgs/msg/Float64MultiArray')
    assert g.layout.dim[0].label == 'x=-0.5,y=0;x=0.5,y=0' and g.layout.dim[0].size == 2
    assert np.all(np.abs(np.asarray(g.data) - 0.25) < 0.01), g.data


def test_node_robot_loop_over_foxglove(start_node):
    """A node with only a Foxglove client: subscribing to tank/wrench makes it measure the
    wrench (-M g); refused pose commands (NaN in CDR and in JSON, a zero quaternion, another
    frame) are counted and the client stays connected; a CDR pose command is reached."""
    port = free_port()
    start_node(foxglove_port=port, status_period=0.25, **SLOSH)
    fox = FoxClient(port, timeout=120)
    check_channels(fox)
    wrench = fox.subscribe('/tank/wrench')  # no DDS subscriber, no recording: Foxglove alone
    gauges = fox.subscribe('/tank/gauges')
    diags = fox.subscribe('/diagnostics')
    poses = fox.subscribe('/tank/pose')
    fox.wait(lambda: len(wrench) > 5 and len(gauges) > 5 and diags and poses, 300,
             'wrench, gauges, diagnostics and poses')  # a cold kernel cache compiles first
    check_still_water(wrench, gauges)

    cdr = fox.advertise('/tank/pose_cmd', POSE)
    js = fox.advertise('/tank/pose_cmd', POSE, encoding='json')
    fox.pump(0.3)
    upright = (0.0, 0.0, 0.0, 1.0)
    fox.publish(cdr, pose_cdr([math.nan, 0.0, 0.0], upright))
    fox.publish(cdr, pose_cdr([0.1, 0.0, 0.0], (0.0, 0.0, 0.0, 0.0)))
    fox.publish(cdr, pose_cdr([0.1, 0.0, 0.0], upright, frame='map'))
    fox.publish(js, b'{"header": {"frame_id": "world"}, "pose": {"position": {"x": NaN}}}')
    fox.wait(lambda: diag(diags).get('rejected_pose_cmd') == '4', 30,
             'four refused pose commands counted')
    assert last(poses, POSE).pose.position.x == 0.0  # none was applied

    q = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), math.radians(10.0))
    n = len(poses)
    fox.publish(cdr, pose_cdr([0.2, -0.1, 0.05], q))
    fox.wait(lambda: len(poses) > n and abs(last(poses, POSE).pose.position.x - 0.2) < 1e-9,
             60, 'the tank at the commanded position')
    p = last(poses, POSE).pose
    assert abs(p.position.y + 0.1) < 1e-9 and abs(p.position.z - 0.05) < 1e-9
    assert abs(p.orientation.y - q[1]) < 1e-9 and abs(p.orientation.w - q[3]) < 1e-9
    assert diag(diags)['rejected_pose_cmd'] == '4'
    fox.close()


def test_view_robot_loop(tmp_path):
    """`water-tank view`: the wrench is measured only while a client subscribes to it; JSON
    pose commands are validated as the node does (refusals counted in diagnostics) and a good
    one is reached."""
    from water_tank_sim.config import make_config
    from water_tank_sim.live.view import View

    view = View(make_config(SLOSH), port=0, log=lambda text: None)
    try:
        fox = FoxClient(view.server.port)
        check_channels(fox)

        def tick(k: int = 1) -> None:
            for _ in range(k):
                view.tick()
                view.diagnostics(0.0, 1.0)
            fox.pump(0.02)

        tick()
        assert not view.sim.measure_wrench and view.sim.wrench is None  # nobody asked
        wrench = fox.subscribe('/tank/wrench')
        gauges = fox.subscribe('/tank/gauges')
        diags = fox.subscribe('/diagnostics')
        poses = fox.subscribe('/tank/pose')
        end = time.monotonic() + 300  # the wrench meter's kernels may compile now
        while not (len(wrench) > 2 and gauges and diags and poses):
            assert time.monotonic() < end, 'no wrench, gauges, diagnostics or poses'
            tick()
        assert view.sim.measure_wrench
        check_still_water(wrench, gauges)

        js = fox.advertise('/tank/pose_cmd', POSE, encoding='json')
        cdr = fox.advertise('/tank/pose_cmd', POSE)
        fox.pump(0.3)
        for bad in (pose_json([math.nan, 0.0, 0.0]), pose_json([0.1, 0.0, 0.0], frame=''),
                    pose_json([0.1, 0.0, 0.0], (0.0, 0.0, 0.0, 0.0)),
                    pose_json([3.0, 0.0, 0.0]), b'{"pose": []}'):
            fox.publish(js, bad)
        fox.publish(cdr, pose_cdr([math.inf, 0.0, 0.0], (0.0, 0.0, 0.0, 1.0)))
        end = time.monotonic() + 30
        while diag(diags).get('rejected_pose_cmd') != '6':
            assert time.monotonic() < end, diag(diags)
            tick()
        assert view.rejected['pose_cmd'] == 6
        assert np.all(view.sim.tank.position == 0.0)

        fox.publish(js, pose_json([-0.15, 0.1, 0.0]))
        end = time.monotonic() + 30
        while not (poses and abs(last(poses, POSE).pose.position.x + 0.15) < 1e-9):
            assert time.monotonic() < end, 'the tank did not reach the commanded position'
            tick()
        assert abs(last(poses, POSE).pose.position.y - 0.1) < 1e-9

        fox.unsubscribe('/tank/wrench')
        end = time.monotonic() + 10
        while view.sim.measure_wrench:
            assert time.monotonic() < end, 'still measuring the wrench for nobody'
            tick()
        fox.close()
    finally:
        view.close()


def test_json_pose_commands_are_validated():
    """A JSON PoseStamped becomes a message (ROS 1's `nsec` spelling too, an absent frame is
    '', which the frame check refuses); a stamp out of range, a frame that is not a string,
    a pose that is not an object or a non-finite number is a clear refusal."""
    types = ma.rosbags_types()
    msg = from_json(types, POSE, b'{"header": {"frame_id": "world", "stamp": {"sec": 3, '
                    b'"nsec": 5}}, "pose": {"position": {"x": 0.1}}}', 'tank/pose_cmd')
    assert (msg.header.frame_id, msg.header.stamp.sec, msg.header.stamp.nanosec) == (
        'world', 3, 5)
    p, o = msg.pose.position, msg.pose.orientation
    assert (p.x, p.y, p.z, o.x, o.y, o.z, o.w) == (0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    assert from_json(types, POSE, b'{}', 'tank/pose_cmd').header.frame_id == ''
    for bad, why in ((b'{"header": {"stamp": {"sec": 1e30}}}', "'sec' must be an integer"),
                     (b'{"header": {"stamp": {"nanosec": -1}}}', "'nanosec' must be"),
                     (b'{"header": {"frame_id": 7}}', "'frame_id' must be a string"),
                     (b'{"pose": [1, 2]}', "'pose' must be an object"),
                     (b'{"pose": {"orientation": {"w": Infinity}}}', "'w' must be a finite")):
        with pytest.raises(DecodeError, match=why):
            from_json(types, POSE, bad, 'tank/pose_cmd')
