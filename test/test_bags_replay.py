"""bags.replay: every recorded message of the chosen topics, in order, with the recorded timing."""

from __future__ import annotations

import statistics
import subprocess
import sys
import time

import pytest
from geometry_msgs.msg import PoseStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rosbags.rosbag2 import Reader
from rosfixtures import ros_env, run_replay
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import PointCloud2

import msg_adapters as ma
from water_tank_sim.bags.layout import QOS_LATCHED
from water_tank_sim.bags.record import HeadlessRecorder
from water_tank_sim.bags.replay import message_class, rclpy_qos
from water_tank_sim.simulator import Simulator

# Error of a message's arrival time against its recorded bag time offset / rate (both relative
# to the median offset) (sleep granularity, DDS delivery, a loaded 2-core machine).
TIMING_TOLERANCE = 0.060  # s (seen: ~2 ms on a quiet machine, 30 ms with both cores busy)
STALL_TOLERANCE = 0.5  # s: one message held up by a stalled process (seen: 250 ms under load)


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    """2 s of `rain` (120 clouds and poses), two files."""
    path = tmp_path_factory.mktemp('replay') / 'rain'
    sim = Simulator(scene='rain')
    rec = HeadlessRecorder(sim, path, split_duration=1.0)
    for _ in range(120):
        sim.step()
        rec.after_tick()
    rec.close()
    return path


def _recorded(path, topic: str) -> list[int]:
    with Reader(path) as r:
        conns = [c for c in r.connections if c.topic == topic]
        return [t for _, t, _ in r.messages(connections=conns)]


def _stamp(msg) -> int:
    return ma.ns_from_time(msg.header.stamp)


def _pacing(bag, got, rate) -> list[str]:
    """What is off in one replay's timing (empty: on time); asserts that every pose and cloud
    arrived, in order."""
    late = []
    for topic in ('/tank/pose', '/particles'):
        recorded = _recorded(bag, topic)
        arrivals = got[topic]
        assert [_stamp(m) for _, m in arrivals] == recorded, topic  # all, in order
        # Arrival minus bag time / rate, relative to the median of that (not to the first
        # message, whose own delay would shift every other one).
        raw = [a - (t - recorded[0]) / 1e9 / rate for (a, _), t in zip(arrivals, recorded)]
        offsets = [o - statistics.median(raw) for o in raw]
        errors = sorted(abs(o) for o in offsets)
        p90, worst = errors[int(0.9 * (len(errors) - 1))], errors[-1]
        print(f'{topic} rate {rate}: median error {statistics.median(offsets) * 1e3:.1f} ms, '
              f'90th percentile {p90 * 1e3:.1f} ms, worst {worst * 1e3:.1f} ms')
        # Pacing: 9 in 10 messages within the tolerance of their time, none beyond the stall
        # tolerance; a pacing error (rate ignored, drift) moves most of them by far more.
        if p90 > TIMING_TOLERANCE:
            late.append(f'{topic}: {p90 * 1e3:.1f} ms late or early (p90)')
        if worst > STALL_TOLERANCE:
            late.append(f'{topic}: {worst * 1e3:.1f} ms late or early')
    return late


@pytest.mark.parametrize('rate', [1.0, 4.0])
def test_replay_delivers_everything_in_order_on_time(ros, domain, bag, rate):
    """Poses and clouds all arrive, in order, 90 % within TIMING_TOLERANCE of t / rate, in one
    of up to three replays (a replay that stalls is played again)."""
    got: dict[str, list[tuple[float, object]]] = {'/tank/pose': [], '/particles': [],
                                                  '/clock': []}
    qos = QoSProfile(depth=500, reliability=ReliabilityPolicy.RELIABLE)
    for topic, cls in (('/tank/pose', PoseStamped), ('/particles', PointCloud2)):
        ros.node.create_subscription(cls, topic, lambda m, box=got[topic]: box.append(
            (time.monotonic(), m)), qos)
    ros.node.create_subscription(Clock, '/clock', lambda m: got['/clock'].append(
        (time.monotonic(), m)), qos_profile_sensor_data)
    # On this shared host a replay stalls now and then for ~250 ms a few messages after its
    # start (seen: poses 2-14 of 120 all late, by up to 254 ms, in 1 of ~6 runs; the
    # middleware's reception times show it too, so it is not this client's executor). Such a
    # stall is the host's, not the pacing's: a replay that shows one is played again. A
    # pacing error repeats every time.
    tries = []
    for _ in range(3):
        for box in got.values():
            box.clear()
        out = run_replay(ros, domain, bag, '--rate', str(rate), '--topics', '/tank/pose',
                         'particles', '--clock', '--wait-for-subscribers', '20')
        assert 'replay: 240 messages published' in out
        late = _pacing(bag, got, rate)
        if not late:
            break
        tries.append('; '.join(late))
    else:
        raise AssertionError('late in every replay: ' + ' | '.join(tries))
    # /clock from bag time: monotonic, spanning the bag, at about 100 Hz of wall time.
    clocks = [ma.ns_from_time(m.clock) for _, m in got['/clock']]
    assert clocks == sorted(clocks) and clocks[-1] >= 1.9e9
    assert len(clocks) >= 0.6 * 100 * 2.0 / rate


def test_replay_loops_until_ctrl_c(ros, domain, bag):
    """--loop starts over at the end; Ctrl-C stops it with exit code 0."""
    import signal
    poses = ros.subscribe('/tank/pose', PoseStamped, QoSProfile(depth=500))
    proc = subprocess.Popen(
        [sys.executable, '-m', 'water_tank_sim.cli', 'replay', str(bag), '--rate', '8',
         '--loop', '--topics', '/tank/pose', '--wait-for-subscribers', '20'],
        env=ros_env(domain), stdout=subprocess.DEVNULL)
    try:
        ros.wait_for(lambda: len(poses) > 250, 30, 'more than two passes')
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    stamps = [_stamp(m) for m in poses]
    assert stamps[120:240] == stamps[:120]  # the second pass repeats the first


def test_replay_refuses_unknown_topics(bag, capsys):
    """A topic not in the bag is named, with the ones it has (exit 2)."""
    from water_tank_sim import cli
    assert cli.main(['replay', str(bag), '--topics', '/nope']) == 2
    err = capsys.readouterr().err
    assert 'topic(s) /nope not in the bag' in err and '/particles' in err


def test_types_and_qos_come_from_the_recording():
    """Publisher classes from type names; offered QoS profiles turned back into rclpy QoS."""
    from rclpy.qos import DurabilityPolicy
    assert message_class('sensor_msgs/msg/PointCloud2') is PointCloud2
    q = rclpy_qos([QOS_LATCHED.to_rosbags()])
    assert (q.depth, q.durability, q.reliability) == (1, DurabilityPolicy.TRANSIENT_LOCAL,
                                                      ReliabilityPolicy.RELIABLE)
