"""The Foxglove WebSocket server: a real server in the node (and `water-tank view`), a real
client over a real socket."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time

import numpy as np
import pytest

os.environ.setdefault('ROS_PYTHON_CHECK_FIELDS', '1')

import msg_adapters as ma  # noqa: E402
from foxclient import FoxClient, free_port, stalled_client  # noqa: E402
from rosfixtures import ros_env  # noqa: E402

from water_tank_sim.live.schemas import msg_schema, srv_msgtype, srv_typestore  # noqa: E402

STORE = srv_typestore()
QUAT = 'geometry_msgs/msg/Quaternion'


def cdr(msg, msgtype: str) -> bytes:
    return bytes(STORE.serialize_cdr(msg, msgtype))


def decode(payload: bytes, msgtype: str):
    return STORE.deserialize_cdr(payload, msgtype)


def tilt_x(deg: float) -> bytes:
    """CDR of a Quaternion `deg` about world x."""
    h = np.radians(deg) / 2
    q = STORE.types[QUAT](x=float(np.sin(h)), y=0.0, z=0.0, w=float(np.cos(h)))
    return cdr(q, QUAT)


def setbool(value: bool) -> bytes:
    t = srv_msgtype('std_srvs/srv/SetBool', 'Request')
    return cdr(STORE.types[t](data=value), t)


def response(payload: bytes, srvtype: str):
    return decode(payload, srv_msgtype(srvtype, 'Response'))


def _diag_value(msg, key: str) -> str:
    return dict((kv.key, kv.value) for kv in msg.status[0].values)[key]


def test_node_serves_cloud_takes_input_and_services(start_node, ros):
    """A namespaced node: /tank1/particles over the WebSocket holds what DDS got; a client
    Quaternion tilts the tank (seen on DDS and WebSocket); services and parameters answer;
    diagnostics are built for a WebSocket subscriber alone."""
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import PointCloud2

    port = free_port()
    start_node(scene='cube_drop', foxglove_port=port, status_period=0.5, namespace='/tank1')
    fox = FoxClient(port)
    fox.wait(lambda: fox.info and '/tank1/particles' in fox.channels
             and '/tank1/pause' in fox.services, what='serverInfo, advertise and services')
    assert {'clientPublish', 'services', 'parameters'} <= set(fox.info['capabilities'])
    ch = fox.channels['/tank1/particles']
    assert (ch['encoding'], ch['schemaEncoding']) == ('cdr', 'ros2msg')
    assert ch['schemaName'] == 'sensor_msgs/msg/PointCloud2'
    assert ch['schema'] == msg_schema('sensor_msgs/msg/PointCloud2').decode()
    assert 'MSG: sensor_msgs/PointField' in ch['schema']
    assert {f'/tank1/{t}' for t in ('tank/markers', 'particles/markers', 'tank/pose',
                                     'diagnostics')} <= set(fox.channels)
    assert '/clock' not in fox.channels  # publish_clock is off

    dds = ros.subscribe('/tank1/particles', PointCloud2, 10)
    ws = fox.subscribe('/tank1/particles')
    diag = fox.subscribe('/tank1/diagnostics')  # no DDS subscriber: built for Foxglove only

    def matched():
        fox.pump(0.05)
        ros.spin(0.05)
        stamps = {(m.header.stamp.sec, m.header.stamp.nanosec): m for m in dds}
        for _, payload in ws:
            s = decode(payload, 'sensor_msgs/msg/PointCloud2').header.stamp
            if (s.sec, s.nanosec) in stamps:
                return stamps[(s.sec, s.nanosec)], payload
        return None
    end = time.monotonic() + 60
    while (pair := matched()) is None:
        assert time.monotonic() < end, 'no WebSocket cloud with the stamp of a DDS cloud'
    dds_msg, payload = pair
    ws_cloud = decode(payload, 'sensor_msgs/msg/PointCloud2')
    # The same message (CDR padding bytes aside): every field, and the point data bytewise.
    again = decode(serialize_message(dds_msg), 'sensor_msgs/msg/PointCloud2')
    assert bytes(again.data) == bytes(ws_cloud.data)
    assert [(f.name, f.offset, f.datatype) for f in again.fields] == [
        (f.name, f.offset, f.datatype) for f in ws_cloud.fields]
    assert (again.header, again.point_step, again.row_step, again.is_dense) == (
        ws_cloud.header, ws_cloud.point_step, ws_cloud.row_step, ws_cloud.is_dense)
    a, b = ma.cloud_to_arrays(ws_cloud), ma.cloud_to_arrays(dds_msg)
    assert ws_cloud.width == dds_msg.width == 1000
    for k in ('x', 'y', 'z', 'rgb', 'speed'):
        np.testing.assert_array_equal(a[k], b[k])

    fox.wait(lambda: diag, 20, 'diagnostics on the WebSocket')
    assert _diag_value(decode(diag[-1][1], 'diagnostic_msgs/msg/DiagnosticArray'),
                       'particles') == '1000'

    # Tilt from the client: the tank's pose follows on DDS and on the WebSocket.
    fox.unsubscribe('/tank1/particles')
    dds_pose = ros.subscribe('/tank1/tank/pose', PoseStamped, 10)
    ws_pose = fox.subscribe('/tank1/tank/pose')
    cid = fox.advertise('/tank1/tank/orientation', QUAT)
    fox.pump(0.2)
    fox.publish(cid, tilt_x(20.0))

    def tilted():
        fox.pump(0.05)
        ros.spin(0.05)
        w = ws_pose and decode(ws_pose[-1][1], 'geometry_msgs/msg/PoseStamped').pose.orientation
        d = dds_pose and dds_pose[-1].pose.orientation
        return bool(w and d) and w.x > 0.1 and d.x > 0.1
    end = time.monotonic() + 30
    while not tilted():
        assert time.monotonic() < end, 'the tank did not tilt after a client Quaternion'

    # Services through the services capability.
    r = response(fox.call('/tank1/pause', setbool(True)), 'std_srvs/srv/SetBool')
    assert (r.success, r.message) == (True, 'paused')
    empty = srv_msgtype('std_srvs/srv/Trigger', 'Request')
    step_req = cdr(STORE.types[empty](structure_needs_at_least_one_member=0), empty)
    fox.pump(0.5)  # the pause took effect at the next tick
    r = response(fox.call('/tank1/step', step_req), 'std_srvs/srv/Trigger')
    assert r.success, r.message

    # Parameters: visible; a live one settable, a reset one refused.
    params = fox.get_parameters([])
    assert params['scene'] == 'cube_drop' and params['foxglove_port'] == port
    assert fox.set_parameters({'color_max': 3.5}) == {'color_max': 3.5}
    assert fox.set_parameters({'radius': 0.05})['radius'] != 0.05
    fox.close()


def test_hostile_clients_leave_the_node_up_and_at_rate(start_node, ros):
    """Malformed messages, unknown channels, a huge payload, a client that never reads and many
    clients at once: the node keeps its rate, counts the bad inputs and serves a new client."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import PointCloud2

    port = free_port()
    node = start_node(scene='cube_drop', foxglove_port=port, status_period=0.5)
    first = FoxClient(port)
    first.wait(lambda: '/particles' in first.channels, what='advertise')
    dds = ros.subscribe('particles', PointCloud2, 10)
    diags = ros.subscribe('diagnostics', DiagnosticArray, 10)
    ros.wait_for(lambda: len(dds) > 5, 60, "DDS clouds")

    def dds_rate(seconds: float = 2.0) -> float:
        n0 = len(dds)
        ros.spin(seconds)
        return (len(dds) - n0) / seconds
    before = dds_rate()

    # A client that subscribes to the cloud and never reads (its socket fills up).
    stalled = stalled_client(port, {'op': 'subscribe', 'subscriptions': [
        {'id': 1, 'channelId': first.channels['/particles']['id']}]})
    many = [FoxClient(port) for _ in range(8)]
    for c in many:
        c.subscribe('/particles')
    # Malformed text, an unknown op, a truncated binary frame, an unknown client channel.
    first.ws.send('{not json')
    first.ws.send('{"op": "bogus"}')
    first.ws.send(b'\x01\xff')
    first.publish(99, b'\x00' * 16)
    foo = first.advertise('/foo', QUAT)
    first.publish(foo, tilt_x(5.0))
    orient = first.advertise('/tank/orientation', QUAT)
    first.publish(orient, b'\x00\x01')  # malformed CDR
    first.publish(orient, b'\x00\x01\x00\x00' + b'\x00' * (8 * 2**20))  # 8 MiB
    t0 = time.monotonic()
    while time.monotonic() - t0 < 2.0:
        for c in (first, *many):
            c.pump(0.02)
        ros.spin(0.02)
    after = dds_rate()
    for c in many:
        c.pump(0.2)
        assert c.messages[1], 'a well-behaved client got no cloud'
    assert node.alive()
    assert after >= 0.5 * before, (before, after)

    ros.wait_for(lambda: diags and int(_diag_value(diags[-1], 'rejected_orientation')) >= 2,
                 20, 'the malformed and the huge orientation counted as rejected')
    # the advertisement of /foo and the publish on it (the SDK drops a message on a channel id
    # no client advertised, channel 99, before the server sees it); the 8 MiB message
    assert int(_diag_value(diags[-1], 'foxglove_unknown_topic')) >= 2
    assert int(_diag_value(diags[-1], 'foxglove_oversize')) >= 1
    late = FoxClient(port)
    late.subscribe('/tank/markers')  # latched: a late subscriber still gets the tank
    late.wait(lambda: late.messages[1], 20, 'the latched tank markers')
    assert decode(late.messages[1][-1][1], 'visualization_msgs/msg/MarkerArray').markers
    for c in (first, late, *many):
        c.close()
    assert node.alive()
    t0 = time.monotonic()
    assert node.stop() == 0  # Ctrl-C with the stalled client still connected
    assert time.monotonic() - t0 < 8.0
    stalled.close()


def test_view_serves_without_dds(tmp_path):
    """`water-tank view`: no rclpy imported; the cloud, a JSON client Quaternion, a service."""
    port = free_port()
    env = ros_env(150)
    env['RMW_IMPLEMENTATION'] = 'none-so-dds-would-fail'
    log = open(tmp_path / 'view.log', 'w')
    proc = subprocess.Popen([sys.executable, '-c', (
        'import sys; from water_tank_sim.cli import main; rc = main(sys.argv[1:]); '
        'assert "rclpy" not in sys.modules, "view imported rclpy"; sys.exit(rc)'),
        'view', '--scene', 'cube_drop', '--port', str(port), '--duration', '60'],
        env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        fox = FoxClient(port)
        cloud = fox.subscribe('/particles')
        pose = fox.subscribe('/tank/pose')
        fox.wait(lambda: cloud, 60, 'a cloud')
        assert decode(cloud[-1][1], 'sensor_msgs/msg/PointCloud2').width == 1000
        cid = fox.advertise('/tank/orientation', QUAT, encoding='json')
        fox.pump(0.2)
        fox.publish(cid, b'{"x": 0.17364817766693033, "y": 0, "z": 0, "w": 0.984807753012208}')
        fox.wait(lambda: pose and decode(pose[-1][1], 'geometry_msgs/msg/PoseStamped')
                 .pose.orientation.x > 0.1, 30, 'the tank tilting')
        r = response(fox.call('/pause', setbool(True)), 'std_srvs/srv/SetBool')
        assert (r.success, r.message) == (True, 'paused')
        fox.close()
    finally:
        proc.terminate()
        proc.wait(10)
        log.close()
    assert proc.returncode in (0, -15), (tmp_path / 'view.log').read_text()


class _Handlers:
    def __init__(self):
        self.inputs = []

    def on_input(self, key, encoding, data):
        self.inputs.append((key, encoding, data))

    def reject(self, key, text):
        self.inputs.append((key, 'rejected', text))

    def warn(self, text):
        pass

    def get_parameters(self, names):
        return []

    def set_parameters(self, values):
        return []


def test_lazy_rule_follows_subscribe_and_unsubscribe():
    """Nothing is wanted until a client subscribes, and nothing after it unsubscribes."""
    from water_tank_sim.live.server import LiveServer, LiveTopic

    handlers = _Handlers()
    server = LiveServer('127.0.0.1', 0, [
        LiveTopic('tank/pose', '/tank/pose', 'geometry_msgs/msg/PoseStamped'),
        LiveTopic('/clock', '/clock', 'rosgraph_msgs/msg/Clock', on_demand=True)],
        [LiveTopic('spawn', '/spawn', 'geometry_msgs/msg/Point')], [], handlers,
        serialize=lambda m: bytes(STORE.serialize_cdr(m, m.__msgtype__)))
    try:
        fox = FoxClient(server.port)
        fox.wait(lambda: '/tank/pose' in fox.channels, what='advertise')
        assert '/clock' not in fox.channels  # on demand: not offered yet
        assert not server.wants('tank/pose')
        assert server.take('tank/pose', 'unsent') == 'unsent'  # not serialised
        fox.subscribe('/tank/pose')
        end = time.monotonic() + 10
        while not server.wants('tank/pose'):
            assert time.monotonic() < end
            fox.pump(0.02)
        fox.unsubscribe('/tank/pose')
        while server.wants('tank/pose'):
            assert time.monotonic() < end
            fox.pump(0.02)
        server.wants('/clock')
        fox.wait(lambda: '/clock' in fox.channels, 10, 'the /clock advertise')
        cid = fox.advertise('spawn', 'geometry_msgs/msg/Point')  # relative name accepted
        fox.pump(0.1)
        fox.publish(cid, b'\x00\x01\x00\x00' + b'\x00' * 24)
        fox.publish(cid, b'\x00' * (2**20))
        end = time.monotonic() + 10
        while len(handlers.inputs) < 2:
            assert time.monotonic() < end, handlers.inputs
            server.drain()
            time.sleep(0.02)
        assert handlers.inputs[0] == ('spawn', 'cdr', b'\x00\x01\x00\x00' + b'\x00' * 24)
        assert handlers.inputs[1][:2] == ('spawn', 'rejected')
        fox.close()
    finally:
        server.close()


@pytest.mark.parametrize('payload, ok', [(b'{"x": 1, "y": 2, "z": 3}', True),
                                         (b'{"x": "a"}', False), (b'[1]', False),
                                         (b'\xff', False)])
def test_json_inputs_are_validated(payload, ok):
    """A JSON client message becomes a message of the topic's type, or a clear refusal."""
    from water_tank_sim.live.inputs import DecodeError, from_json

    types = ma.rosbags_types()
    if ok:
        p = from_json(types, 'geometry_msgs/msg/Point', payload, 'spawn')
        assert (p.x, p.y, p.z) == (1.0, 2.0, 3.0)
    else:
        with pytest.raises(DecodeError, match='spawn'):
            from_json(types, 'geometry_msgs/msg/Point', payload, 'spawn')


def test_layout_publish_and_service_panels_name_inputs_and_services():
    """The Foxglove layout's Publish and Call Service panels use the node's inputs and
    services (same names for foxglove_bridge and the built-in server); what each Publish panel
    sends decodes, and its pose command is one the default tank may take."""
    import json
    from pathlib import Path

    from water_tank_sim.commands import pose_target
    from water_tank_sim.live.inputs import INPUT_TOPICS, SERVICES, from_json
    from water_tank_sim.simulator import Simulator

    layout = json.loads((Path(__file__).parents[1] / 'config' / 'water_tank.foxglove.json')
                        .read_text('utf8'))
    panels = layout['configById']
    pubs = [p for k, p in panels.items() if k.startswith('Publish!')]
    calls = [p for k, p in panels.items() if k.startswith('CallService!')]
    assert pubs and calls
    sim = Simulator(scene='cube_drop')
    for p in pubs:
        key = p['topicName'].lstrip('/')
        assert p['datatype'] == INPUT_TOPICS[key][0]
        msg = from_json(ma.rosbags_types(), p['datatype'], p['value'].encode(), key)
        if key == 'tank/pose_cmd':
            pose_target(msg, 'world', sim.driver, sim.cfg.max_travel)
    assert {p['topicName'] for p in pubs} >= {'/tank/orientation', '/tank/pose_cmd'}
    for c in calls:
        assert c['serviceName'].lstrip('/') in SERVICES
        json.loads(c['requestPayload'])
    assert set(re.findall(r'"([A-Za-z]+![\w-]+)"', json.dumps(layout['layout']))) >= {
        *(k for k in panels if k.startswith(('Publish!', 'CallService!')))}
