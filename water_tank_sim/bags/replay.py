"""`water-tank replay`: publish a bag on the ROS graph with its recorded timing and QoS."""

# A plain rclpy node. Publishers are created from the recorded type names and offered QoS
# profiles; the recorded CDR bytes are published as they are (rclpy's Publisher.publish takes
# bytes and hands them to rmw_publish_serialized_message), so nothing is deserialised. Message
# i goes out at wall time w0 + (t_i - t_start) / rate. With --clock, /clock is published from
# bag time at 100 Hz wall (best effort, depth 1, as ros2 bag play does) and a recorded /clock
# is not replayed.

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import msg_adapters as ma

from .errors import BagError
from .info import open_bag
from .layout import QOS_CLOCK


def message_class(msgtype: str) -> Any:
    """The rclpy class of a ROS 2 type name ('sensor_msgs/msg/PointCloud2').

    Raises:
        BagError: the message package is not installed.
    """
    try:
        return ma.rclpy_types().message_class(msgtype)
    except (ImportError, AttributeError):
        msg = f'message type {msgtype} is not installed here; cannot replay it'
        raise BagError(msg) from None


REPLAY_MIN_DEPTH = 100
ACK_TIMEOUT_S = 2.0  # at the end, how long to wait for subscribers to acknowledge


def rclpy_qos(profiles: Sequence[Any]) -> Any:
    """An rclpy QoSProfile from a recorded offered profile (rosbags Qos); default depth 10.

    Reliability and durability are the recorded ones; volatile topics get a history of at
    least REPLAY_MIN_DEPTH.
    """
    from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)
    if not profiles:
        return QoSProfile(depth=10)
    q = profiles[0]
    rel = {'RELIABLE': ReliabilityPolicy.RELIABLE, 'BEST_EFFORT': ReliabilityPolicy.BEST_EFFORT}
    dur = {'VOLATILE': DurabilityPolicy.VOLATILE,
           'TRANSIENT_LOCAL': DurabilityPolicy.TRANSIENT_LOCAL}
    keep_all = q.history.name == 'KEEP_ALL'
    durability = dur.get(q.durability.name, DurabilityPolicy.VOLATILE)
    depth = max(1, int(q.depth))
    if durability == DurabilityPolicy.VOLATILE:
        # The node publishes at depth 2 because a live simulator only needs the latest; a
        # replay must not lose messages to a subscriber that lags for a moment (a reliable
        # writer overwrites unacknowledged samples beyond its depth), so it keeps more.
        depth = max(depth, REPLAY_MIN_DEPTH)
    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL if keep_all else HistoryPolicy.KEEP_LAST,
        depth=depth if not keep_all else 1,
        reliability=rel.get(q.reliability.name, ReliabilityPolicy.RELIABLE),
        durability=durability)


def _qos_from_spec(spec: Any) -> Any:
    return rclpy_qos([spec.to_rosbags()])


def _selected(connections: list[Any], topics: Sequence[str] | None, clock: bool) -> list[Any]:
    chosen = list(connections)
    if topics:
        want = {t if t.startswith('/') else '/' + t for t in topics}
        have = {c.topic for c in connections}
        missing = sorted(want - have)
        if missing:
            msg = (f'topic(s) {", ".join(missing)} not in the bag; it has '
                   f'{", ".join(sorted(have))}')
            raise BagError(msg)
        chosen = [c for c in connections if c.topic in want]
    if clock:
        chosen = [c for c in chosen if c.topic != '/clock']
    return chosen


def replay(path: str | Path, *, rate: float = 1.0, loop: bool = False,
           topics: Sequence[str] | None = None, clock: bool = False, clock_hz: float = 100.0,
           wait_for_subscribers: float = 0.0, args: list[str] | None = None,
           log: Callable[[str], None] = print) -> int:
    """Publish a bag's messages on their topics with their recorded relative timing.

    Args:
        path: the bag.
        rate: playback speed (2: twice as fast).
        loop: start over at the end (until Ctrl-C).
        topics: only these topics (fully qualified, or relative to '/').
        clock: publish /clock from bag time.
        clock_hz: /clock rate [Hz wall].
        wait_for_subscribers: wait up to this long [s] until every topic has a subscriber.
        args: ROS arguments for rclpy.init.
        log: where progress lines go.

    Returns:
        Messages published.

    Raises:
        BagError: unreadable bag, unknown topics or message types, rate <= 0.
    """
    if not rate > 0:
        msg = f'--rate {rate}: must be > 0'
        raise BagError(msg)
    import rclpy
    from rclpy.duration import Duration
    from rclpy.executors import ExternalShutdownException

    with open_bag(path) as reader:
        conns = _selected(reader.connections, topics, clock)
        classes = {c.topic: message_class(c.msgtype) for c in conns}
        start = reader.start_time if reader.message_count else 0
        rclpy.init(args=args)
        node = rclpy.create_node('water_tank_replay')
        published = 0
        try:
            pubs = {c.topic: node.create_publisher(classes[c.topic], c.topic,
                                                   rclpy_qos(c.ext.offered_qos_profiles))
                    for c in conns}
            clock_pub = None
            if clock:
                from rosgraph_msgs.msg import Clock
                clock_pub = node.create_publisher(Clock, '/clock', _qos_from_spec(QOS_CLOCK))
            _wait_for_subscribers(node, pubs, wait_for_subscribers)
            log(f'replay: {len(pubs)} topics from {path} at rate {rate:g}'
                f'{" with /clock" if clock else ""}{" (looping)" if loop else ""}')
            while True:
                published += _play_once(reader, conns, pubs, start, rate, clock_pub,
                                        1.0 / clock_hz)
                if not loop:
                    break
            # Destroying a reliable writer drops what subscribers have not acknowledged yet (a
            # clean CI run lost the last pose); give them a moment to take the tail.
            for pub in pubs.values():
                pub.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT_S))
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except Exception:
            if rclpy.ok():  # a publish failing under Ctrl-C / SIGTERM is a normal stop
                raise
        finally:
            node.destroy_node()
            rclpy.try_shutdown()
    log(f'replay: {published} messages published')
    return published


def _wait_for_subscribers(node: Any, pubs: dict[str, Any], timeout: float) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if all(p.get_subscription_count() > 0 for p in pubs.values()):
            return
        time.sleep(0.02)


def _play_once(reader: Any, conns: list[Any], pubs: dict[str, Any], start: int, rate: float,
               clock_pub: Any, clock_period: float) -> int:
    """One pass over the bag; returns messages published."""
    from rosgraph_msgs.msg import Clock

    w0 = time.monotonic()
    next_clock = w0
    count = 0

    def publish_clock(now: float) -> None:
        ns = start + int((now - w0) * rate * 1e9)
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(ns, 1_000_000_000)
        clock_pub.publish(msg)

    for conn, t, data in reader.messages(connections=conns):
        target = w0 + (t - start) / 1e9 / rate
        while True:
            now = time.monotonic()
            if clock_pub is not None and now >= next_clock:
                publish_clock(now)
                next_clock += clock_period
                continue
            if now >= target:
                break
            wake = min(target, next_clock) if clock_pub is not None else target
            time.sleep(max(0.0, wake - now))
        pubs[conn.topic].publish(bytes(data))
        count += 1
    return count


__all__ = ['message_class', 'rclpy_qos', 'replay']
