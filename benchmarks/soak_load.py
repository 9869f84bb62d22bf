"""The node soak's input load: the fuzz suite's generated messages at a steady rate and service
calls in bursts, each counted by kind with the outcome the node must report for it."""

# Messages come from test/fuzzgen.py's strategies (hypothesis, derandomized: the same pools every
# run), valid and hostile mixed, cycled round robin over the five input topics. What the node must
# do with each (refuse it, clamp it) is predicted here with the same checks the node runs
# (msg_adapters, Simulator.clamp_speeds), so the soak compares the node's counters with both the
# counts sent and the counts expected. Service bursts run as small scripts, advanced between
# sends, so the steady rate never waits for a reply.

from __future__ import annotations

import collections
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

import msg_adapters as ma
from water_tank_sim.commands import spawn_cloud_arrays
from water_tank_sim.errors import InputError
from water_tank_sim.simulator import SPAWN_MAX_SPEED, clamp_speeds

TOPIC_KINDS = ('orientation', 'cmd_vel', 'pose_cmd', 'spawn', 'spawn_cloud')
SERVICE_KINDS = ('reset', 'pause', 'step', 'spawn_block')
TOPICS = {'orientation': 'tank/orientation', 'cmd_vel': 'tank/cmd_vel',
          'pose_cmd': 'tank/pose_cmd', 'spawn': 'spawn', 'spawn_cloud': 'spawn_cloud'}
REFUSED = (ma.InputError, ma.CloudError)


class Limits:
    """The node's limits the predictions need (its configuration at the soak's parameters).

    Args:
        max_angular_speed: [rad/s] cmd_vel.angular above it is clamped (and counted).
        max_linear_speed: [m/s] cmd_vel.linear above it is clamped (and counted).
        max_travel: [m] a pose target farther from the tank home (the world origin) is refused.
        frame_id: the world frame a pose command must be given in.
    """

    def __init__(self, max_angular_speed: float = 2.0, max_linear_speed: float = 2.0,
                 max_travel: float = 0.5, frame_id: str = 'world') -> None:
        self.max_angular_speed = max_angular_speed
        self.max_linear_speed = max_linear_speed
        self.max_travel = max_travel
        self.frame_id = frame_id


def predict(kind: str, msg: Any, lim: Limits) -> dict[str, int]:
    """What the node must count for one message of `kind`: {'rejected': 0 or 1} plus, for an
    accepted one, the clamps it causes ('cmd_vel_clamped': 0-2 per Twist, 'spawn_speed_clamped':
    per cloud point faster than SPAWN_MAX_SPEED)."""
    try:
        if kind == 'orientation':
            ma.quaternion_from_msg(msg)
        elif kind == 'cmd_vel':
            lin, ang = ma.twist_from_msg(msg)
            return {'rejected': 0,
                    'cmd_vel_clamped': int(ma.safe_norm(ang) > lim.max_angular_speed)
                    + int(ma.safe_norm(lin) > lim.max_linear_speed)}
        elif kind == 'pose_cmd':
            if msg.header.frame_id != lim.frame_id:
                return {'rejected': 1}
            pos, _, _ = ma.pose_from_msg(msg.pose)
            if not ma.safe_norm(pos) <= lim.max_travel:
                return {'rejected': 1}
        elif kind == 'spawn':
            ma.point_from_msg(msg)
        else:
            return _predict_cloud(msg)
    except REFUSED:
        return {'rejected': 1}
    return {'rejected': 0}


def _predict_cloud(msg: Any) -> dict[str, int]:
    try:
        _, vel = spawn_cloud_arrays(msg)
    except InputError:
        return {'rejected': 1}
    clamped = 0 if vel is None else clamp_speeds(vel.astype(np.float64), SPAWN_MAX_SPEED)[1]
    return {'rejected': 0, 'spawn_speed_clamped': clamped}


def fuzz_pools(n: int) -> dict[str, list[Any]]:
    """`n` generated messages per input kind (test/fuzzgen.py, derandomized)."""
    from fuzzgen import clouds, points, pose_cmds, quaternions, twists
    from hypothesis import HealthCheck, Phase, given, settings

    strategies = {'orientation': quaternions(), 'cmd_vel': twists(), 'pose_cmd': pose_cmds(),
                  'spawn': points(), 'spawn_cloud': clouds()}
    pools: dict[str, list[Any]] = {}
    for kind, strategy in strategies.items():
        pool = pools[kind] = []

        @settings(max_examples=n, derandomize=True, database=None, deadline=None,
                  phases=[Phase.generate], suppress_health_check=list(HealthCheck))
        @given(strategy)
        def collect(msg: Any) -> None:
            pool.append(msg)  # noqa: B023 - run at once, inside this iteration

        collect()
    return pools


class InputLoad:
    """Sends the load from an rclpy node and counts it.

    Args:
        node: the client's rclpy node (its executor is spun by the caller).
        pools: messages per input kind (fuzz_pools).
        rate: input messages per second over all five topics [1/s].
        burst_every: seconds between two service bursts [s].
        limits: the node's limits (for the predictions).
        ns: the node's namespace ('' or '/name').

    Attributes:
        sent: messages and requests sent, by kind.
        expected: what the node must count: rejected_<kind>, cmd_vel_clamped,
            spawn_speed_clamped, from predict() and from the service replies.
        replies: service replies by kind and outcome ('step ok', 'step refused', ...).
    """

    def __init__(self, node: Any, pools: dict[str, list[Any]], rate: float = 25.0,
                 burst_every: float = 5.0, limits: Limits | None = None, ns: str = '') -> None:
        from geometry_msgs.msg import Point, PoseStamped, Quaternion, Twist
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import PointCloud2
        from std_srvs.srv import Empty, SetBool, Trigger

        self.node = node
        self.rate = float(rate)
        self.burst_every = float(burst_every)
        lim = limits or Limits()
        # Deep queues on the client side: a burst or a slow node must not overwrite a message
        # the node has not taken yet.
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        types = {'orientation': Quaternion, 'cmd_vel': Twist, 'pose_cmd': PoseStamped,
                 'spawn': Point, 'spawn_cloud': PointCloud2}
        self.pubs = {k: node.create_publisher(types[k], f'{ns}/{TOPICS[k]}', deep)
                     for k in TOPIC_KINDS}
        srv_types = {'reset': Empty, 'pause': SetBool, 'step': Trigger, 'spawn_block': Trigger}
        self.clients = {k: node.create_client(t, f'{ns}/{k}', qos_profile=deep)
                        for k, t in srv_types.items()}
        self._req = {'reset': Empty.Request, 'step': Trigger.Request,
                     'spawn_block': Trigger.Request}
        self._setbool = SetBool.Request
        self.pools = {k: [(m, predict(k, m, lim)) for m in pools[k]] for k in TOPIC_KINDS}
        self.sent: collections.Counter[str] = collections.Counter()
        self.expected: collections.Counter[str] = collections.Counter()
        self.replies: collections.Counter[str] = collections.Counter()
        self._pending: list[tuple[str, Any]] = []
        self._next_msg = 0.0
        self._next_burst = 0.0
        self._index = 0
        self._burst: Iterator[Callable[[], bool]] | None = None
        self._waiting: Callable[[], bool] | None = None
        self._bursts = 0

    def strangers(self) -> dict[str, int]:
        """Publishers and service clients on the node's inputs other than this load's (another
        process on the domain would change the node's counters), by topic or service."""
        node = self.node
        out = {p.topic_name: node.count_publishers(p.topic_name) - 1 for p in self.pubs.values()}
        out.update({c.srv_name: node.count_clients(c.srv_name) - 1
                    for c in self.clients.values()})
        return {k: v for k, v in out.items() if v}

    def ready(self) -> bool:
        """Every topic has the node subscribed and every service is available."""
        return (all(p.get_subscription_count() > 0 for p in self.pubs.values())
                and all(c.service_is_ready() for c in self.clients.values()))

    def start(self, now: float) -> None:
        """The steady rate and the bursts start at `now` [s, time.monotonic]."""
        self._next_msg = now
        self._next_burst = now + 0.5 * self.burst_every

    def pump(self, now: float) -> float:
        """Send what is due at `now`; returns when something is due next [s, monotonic]."""
        due = 0
        while self._next_msg <= now and due < 20:  # catch up after a stall, 20 at most
            self._send_next()
            self._next_msg += 1.0 / self.rate
            due += 1
        if due == 20:
            self._next_msg = now + 1.0 / self.rate
        self._collect()
        if self._burst is None and now >= self._next_burst:
            self._burst = self._script(self._bursts % 5)
            self._bursts += 1
            self._next_burst = now + self.burst_every
        self._advance_burst()
        return min(self._next_msg, self._next_burst)

    def _advance_burst(self) -> None:
        while self._burst is not None and (self._waiting is None or self._waiting()):
            try:
                self._waiting = next(self._burst)
            except StopIteration:
                self._burst, self._waiting = None, None

    def _send_next(self) -> None:
        kind = TOPIC_KINDS[self._index % len(TOPIC_KINDS)]
        pool = self.pools[kind]
        msg, outcome = pool[(self._index // len(TOPIC_KINDS)) % len(pool)]
        self._index += 1
        self.pubs[kind].publish(msg)
        self.sent[kind] += 1
        self.expected[f'rejected_{kind}'] += outcome['rejected']
        for key in ('cmd_vel_clamped', 'spawn_speed_clamped'):
            self.expected[key] += outcome.get(key, 0)

    # ------------------------------------------------------------------ services
    def _call(self, kind: str, data: bool | None = None) -> Any:
        req = self._setbool(data=data) if kind == 'pause' else self._req[kind]()
        fut = self.clients[kind].call_async(req)
        self.sent[kind] += 1
        self._pending.append((kind, fut))
        return fut

    def _collect(self) -> None:
        """Count the replies that arrived (step and spawn_block say whether they took it)."""
        keep = []
        for kind, fut in self._pending:
            if not fut.done():
                keep.append((kind, fut))
                continue
            res = fut.result()
            ok = getattr(res, 'success', True)
            self.replies[f'{kind} {"ok" if ok else "refused"}'] += 1
            if not ok and kind == 'step':
                self.expected['rejected_step_not_paused'] += 1
            elif not ok and kind == 'spawn_block':
                self.expected['rejected_spawn_block'] += 1
        self._pending = keep

    def _script(self, which: int) -> Iterator[Callable[[], bool]]:
        """One burst; yields conditions to wait for (a reply, a pause) before going on."""
        def replied(futs: list[Any]) -> Callable[[], bool]:
            return lambda: all(f.done() for f in futs)

        def after(seconds: float) -> Callable[[], bool]:
            end = time.monotonic() + seconds
            return lambda: time.monotonic() >= end

        if which == 0:  # blocks while the tank fills (refused once there is no room)
            yield replied([self._call('spawn_block') for _ in range(5)])
        elif which == 1:  # pause, 10 steps (a few run, one a tick), unpause: the rest cancelled
            yield replied([self._call('pause', True)])
            yield replied([self._call('step') for _ in range(10)])
            yield after(0.1)
            yield replied([self._call('pause', False)])
        elif which == 2:  # pause toggled 20 times at once, ending unpaused
            yield replied([self._call('pause', k % 2 == 0) for k in range(20)])
        elif which == 3:  # resets at once (the scene restarts), then blocks into the room
            yield replied([self._call('reset') for _ in range(3)])
            yield replied([self._call('spawn_block') for _ in range(3)])
        else:  # steps while running (refused) mixed with blocks
            yield replied([self._call(k) for k in ('step', 'spawn_block') * 5])

    def finish(self, spin: Callable[[float], None], timeout: float = 60.0) -> None:
        """Finish the current burst, leave the node unpaused, and wait for every reply."""
        end = time.monotonic() + timeout
        while self._burst is not None and time.monotonic() < end:
            self._collect()
            self._advance_burst()
            spin(0.02)
        fut = self._call('pause', False)
        while (self._pending or not fut.done()) and time.monotonic() < end:
            spin(0.02)
            self._collect()
        if self._pending:
            msg = f'{len(self._pending)} service calls unanswered after {timeout:g} s'
            raise TimeoutError(msg)


__all__ = ['SERVICE_KINDS', 'TOPIC_KINDS', 'InputLoad', 'Limits', 'fuzz_pools', 'predict']
