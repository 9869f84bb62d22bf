"""The robot loop in a bag: a node recording pose commands, the wrench and the gauges; resim
reproduces the run (clouds, wrench and gauges bit for bit); bag info lists and replay plays
the new topics."""

from __future__ import annotations

import math
import os
import signal

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosbags.rosbag2 import Reader
from rosfixtures import NodeProcess, RosClient, run_replay
from std_msgs.msg import Float64MultiArray

from water_tank_sim import cli
from water_tank_sim.bags.info import bag_info, deserialize, format_info
from water_tank_sim.bags.resim import resim

os.environ.setdefault('ROS_PYTHON_CHECK_FIELDS', '1')

# Still water (no scripted tilt) of 200 particles, two wall gauges.
PARAMS = dict(scene='slosh', radius=0.05, tilt_time=3600.0, gauges=[-0.5, 0.0, 0.5, 0.0],
              max_linear_speed=0.5, status_period=0.25)
NEW = {'/tank/wrench': 'geometry_msgs/msg/WrenchStamped',
       '/tank/gauges': 'std_msgs/msg/Float64MultiArray',
       '/tank/pose_cmd': 'geometry_msgs/msg/PoseStamped'}


def pose_msg(xyz, frame: str = 'world') -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in xyz)
    msg.pose.orientation.w = 1.0
    return msg


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    """A node run recorded from its start: two pose commands (the second while the tank still
    moves towards the first) and two refused ones (not recorded: refused before they queue)."""
    from conftest import next_domain

    tmp = tmp_path_factory.mktemp('robotbag')
    path = tmp / 'bag'
    domain = next_domain()
    proc = NodeProcess(domain, {'record': str(path), **PARAMS}, log_path=tmp / 'node.log')
    ros = RosClient(domain)
    try:
        poses = ros.subscribe('tank/pose', PoseStamped)
        ros.wait_for(lambda: len(poses) > 10, 300, 'poses')  # a cold kernel cache compiles
        pub = ros.publisher('tank/pose_cmd', PoseStamped)
        ros.wait_for(lambda: pub.get_subscription_count() > 0, 20, 'the pose_cmd subscription')
        pub.publish(pose_msg([math.nan, 0.0, 0.0]))
        pub.publish(pose_msg([0.1, 0.0, 0.0], frame='tank'))
        pub.publish(pose_msg([0.2, 0.0, 0.0]))
        ros.wait_for(lambda: poses[-1].pose.position.x > 0.1, 20, 'the tank moving')
        pub.publish(pose_msg([-0.1, 0.1, 0.0]))
        ros.wait_for(lambda: abs(poses[-1].pose.position.x + 0.1) < 1e-9, 20, 'the tank there')
        ros.spin(0.5)  # still water settling under the stopped tank
        assert proc.stop(signal.SIGINT) == 0, proc.log()
    finally:
        ros.close()
        if proc.alive():
            proc.stop()
    return path


def _messages(path, topic: str) -> list[tuple[int, object]]:
    with Reader(path) as r:
        conns = [c for c in r.connections if c.topic == topic]
        return [(t, deserialize(d, conns[0].msgtype))
                for _, t, d in r.messages(connections=conns)]


def test_the_bag_holds_the_pose_commands_wrench_and_gauges(bag):
    """Both accepted pose commands, and a wrench (tank frame) and gauges with every cloud."""
    info = bag_info(bag)
    topics = {t['name']: t for t in info['topics']}
    for name, msgtype in NEW.items():
        assert topics[name]['type'] == msgtype, name
    assert info['events']['pose_cmd'] == 2 and topics['/tank/pose_cmd']['count'] == 2
    times = {t: [s for s, _ in _messages(bag, t)] for t in ('/particles', '/tank/wrench',
                                                           '/tank/gauges')}
    clouds, wrenches, gauges = (set(times[t]) for t in times)
    assert len(clouds) > 60 and gauges <= wrenches <= clouds
    # Every tick but the last, which Ctrl-C may cut between its messages.
    assert clouds - gauges <= {max(clouds)}, sorted(clouds - gauges)
    cmds = [m.pose.position for _, m in _messages(bag, '/tank/pose_cmd')]
    assert [(p.x, p.y) for p in cmds] == [(0.2, 0.0), (-0.1, 0.1)]
    _, w = _messages(bag, '/tank/wrench')[0]
    assert w.header.frame_id == 'tank' and w.wrench.force.z < 0.0
    _, g = _messages(bag, '/tank/gauges')[-1]
    assert g.layout.dim[0].label == 'x=-0.5,y=0;x=0.5,y=0' and len(g.data) == 2
    text = format_info(info)
    for name in NEW:
        assert name in text


def test_resim_reproduces_the_run_with_its_wrench_and_gauges(bag, tmp_path):
    """resim: every cloud bit-identical; the re-simulation's own recording (--out) has the
    recorded wrench and gauges, value for value at the same bag times."""
    report = resim(bag)
    assert report.ok and report.complete and report.max_abs_diff == 0.0, report.summary()
    assert report.compared > 60 and report.events >= 2
    assert cli.main(['resim', str(bag)]) == 0

    again = tmp_path / 'again'
    assert resim(bag, out=again).ok
    for topic, values in (('/tank/wrench', lambda m: (
            m.wrench.force.x, m.wrench.force.y, m.wrench.force.z, m.wrench.torque.x,
            m.wrench.torque.y, m.wrench.torque.z)), ('/tank/gauges', lambda m: tuple(m.data))):
        recorded = {t: values(m) for t, m in _messages(bag, topic)}
        resimmed = {t: values(m) for t, m in _messages(again, topic)}
        assert len(recorded) > 60 and recorded.keys() <= resimmed.keys(), topic
        diff = [t for t in recorded if recorded[t] != resimmed[t]]
        assert not diff, f'{topic}: {len(diff)} of {len(recorded)} differ, first at {diff[0]}'


def test_replay_publishes_the_new_topics(bag, ros, domain):
    """`water-tank replay --topics` of the wrench, gauges and pose commands: every message
    arrives on its type, in order, with its recorded values."""
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    got = {'/tank/wrench': ros.subscribe('/tank/wrench', WrenchStamped, qos),
           '/tank/gauges': ros.subscribe('/tank/gauges', Float64MultiArray, qos),
           '/tank/pose_cmd': ros.subscribe('/tank/pose_cmd', PoseStamped, qos)}
    out = run_replay(ros, domain, bag, '--rate', '4', '--topics', *NEW,
                     '--wait-for-subscribers', '20')
    recorded = {topic: [m for _, m in _messages(bag, topic)] for topic in NEW}
    assert f'replay: {sum(map(len, recorded.values()))} messages published' in out
    w_rec = [(m.wrench.force.z, m.wrench.torque.y) for m in recorded['/tank/wrench']]
    assert [(m.wrench.force.z, m.wrench.torque.y) for m in got['/tank/wrench']] == w_rec
    g_rec = [list(m.data) for m in recorded['/tank/gauges']]
    assert [list(m.data) for m in got['/tank/gauges']] == g_rec
    assert got['/tank/gauges'][0].layout.dim[0].label == 'x=-0.5,y=0;x=0.5,y=0'
    assert [m.pose.position.x for m in got['/tank/pose_cmd']] == [0.2, -0.1]
    assert np.isfinite([m.wrench.force.z for m in got['/tank/wrench']]).all()


def test_options_of_a_bag_from_before_tank_frame_keep_the_default(tmp_path):
    """A bag recorded before `tank_frame` existed logs options without it: resim --out's
    recorder, handed those options, still stamps the wrench in the default frame."""
    from water_tank_sim.bags.record import HeadlessRecorder
    from water_tank_sim.simulator import Simulator

    sim = Simulator(scene='cube_drop', block=(2.0, 2.0, 2.0))
    rec = HeadlessRecorder(sim, tmp_path / 'bag')
    old = {k: v for k, v in rec.opts.items() if k != 'tank_frame'}
    rec.set_options({**old, 'color_max': 3.0})
    sim.step()
    rec.after_tick()
    rec.close()
    (_, w), = _messages(tmp_path / 'bag', '/tank/wrench')
    assert w.header.frame_id == 'tank' and rec.opts['color_max'] == 3.0
