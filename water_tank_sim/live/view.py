"""`water-tank view`: a scene served to Foxglove in real time, with no ROS graph (no DDS)."""

# The same LiveServer as the node's, fed with rosbags messages: the loop drains client requests,
# applies them in arrival order, steps by the fixed 1/rate_hz, then builds only what a client
# subscribes to. A tick that overruns is not caught up (the status line's rtf says so).

from __future__ import annotations

import collections
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import msg_adapters as ma

from ..bags.layout import OUTPUTS, TOPIC_BY_KEY, qualify
from ..commands import pose_target
from ..config import SPEC_BY_NAME, SPECS, Config, coerce
from ..errors import ConfigError, InputError
from ..node_params import NODE_SPECS
from ..publish import Status, TickPublisher
from ..simulator import Simulator
from .inputs import INPUT_TOPICS, SERVICES, DecodeError, decode
from .schemas import srv_msgtype, srv_typestore
from .server import LiveServer, LiveService, LiveTopic

NODE_DEFAULTS = {s.name: s.default for s in NODE_SPECS}


class View:
    """A headless simulation with a Foxglove server (LiveHandlers of its LiveServer).

    Args:
        cfg: the configuration.
        host: the address to bind.
        port: the TCP port (0: any free port).
        log: where status lines and warnings go (default stderr).
    """

    def __init__(self, cfg: Config, host: str = '127.0.0.1', port: int = 8765,
                 log: Callable[[str], None] | None = None) -> None:
        self.sim = Simulator(cfg)
        self.store = srv_typestore()
        self.types = ma.rosbags_types(self.store)
        self.opts = dict(NODE_DEFAULTS)
        self.fields = tuple(s.strip() for s in self.opts['cloud_fields'].split(','))
        self.log = log or (lambda text: print(f'water-tank view: {text}', file=sys.stderr))
        self.rejected = {kind: 0 for _, kind in INPUT_TOPICS.values()}
        self.paused = False
        self._step_requests = 0
        self._queue: collections.deque[Callable[[], None]] = collections.deque()
        self.publisher = TickPublisher(self.types, 'water-tank view')
        self._warned: dict[str, float] = {}
        outs = [LiveTopic(t.key, qualify(t.key), t.msgtype, latched=t.key == 'tank/markers')
                for t in OUTPUTS if t.key != '/clock']
        ins = [LiveTopic(k, qualify(k), TOPIC_BY_KEY[k].msgtype) for k in INPUT_TOPICS]
        services = [LiveService(qualify(name), srvtype,
                                lambda payload, name=name, srvtype=srvtype:
                                self._call_service(name, srvtype, payload))
                    for name, srvtype in SERVICES.items()]
        self.server = LiveServer(host, port, outs, ins, services, self, self._serialize,
                                 name='water-tank view')

    def _serialize(self, msg: Any) -> bytes:
        return bytes(self.store.serialize_cdr(msg, msg.__msgtype__))

    # ------------------------------------------------------------------ LiveHandlers
    def warn(self, text: str) -> None:
        """Log a warning, at most one a second per kind of text."""
        kind = text.split(':', 1)[0]
        now = time.monotonic()
        if now - self._warned.get(kind, -1e9) >= 1.0:
            self._warned[kind] = now
            self.log(text)

    def reject(self, key: str, text: str) -> None:
        self.rejected[INPUT_TOPICS[key][1]] += 1
        self.warn(text)

    def on_input(self, key: str, encoding: str, data: bytes) -> None:
        sim = self.sim
        try:
            msg = decode(self.types, self.store.deserialize_cdr, key, encoding, data)
            if key == 'tank/orientation':
                q, _ = ma.quaternion_from_msg(msg, key)
                self._queue.append(lambda: sim.driver.set_target_orientation(q))
            elif key == 'tank/cmd_vel':
                lin, ang = ma.twist_from_msg(msg, key)
                self._queue.append(lambda: sim.driver.set_cmd_vel(lin, ang, sim.time))
            elif key == 'tank/pose_cmd':
                pos, q, _ = pose_target(msg, self.opts['frame_id'], sim.driver,
                                        sim.cfg.max_travel)
                self._queue.append(lambda: self._set_pose(key, pos, q))
            else:
                centre = ma.point_from_msg(msg, key)
                self._queue.append(lambda: self._spawned(sim.spawn_block(centre)))
        except (DecodeError, ma.InputError) as exc:
            self.reject(key, str(exc))

    def _set_pose(self, key: str, pos: Any, q: Any) -> None:
        try:  # max_travel may have changed since the check
            self.sim.driver.set_target_pose(pos, q, self.sim.cfg.max_travel)
        except InputError as exc:
            self.reject(key, f'{key}: {exc}')

    def _spawned(self, result: Any) -> None:
        text = result.message()
        if text:
            self.warn(text)

    def _call_service(self, name: str, srvtype: str, payload: bytes) -> bytes:
        req = self.store.deserialize_cdr(payload, srv_msgtype(srvtype, 'Request'))
        ok, text = True, ''
        if name == 'reset':
            self._queue.append(self.sim.reset)
        elif name == 'pause':
            want = bool(req.data)
            self._queue.append(lambda: setattr(self, 'paused', want))
            text = 'paused' if want else 'running'
        elif name == 'step':
            ok = self.paused
            if ok:
                self._step_requests += 1
            text = 'one tick queued' if ok else 'step: the simulation is running; pause it first'
        else:
            self._queue.append(lambda: self._spawned(self.sim.spawn_block()))
            text = 'spawn block queued'
        rtype = srv_msgtype(srvtype, 'Response')
        cls = self.store.types[rtype]
        resp = (cls(structure_needs_at_least_one_member=0) if srvtype.endswith('/Empty')
                else cls(success=ok, message=text))
        return bytes(self.store.serialize_cdr(resp, rtype))

    def get_parameters(self, names: Sequence[str]) -> list[tuple[str, Any]]:
        cfg = self.sim.cfg
        names = list(names) or [s.name for s in SPECS]
        return [(n, getattr(cfg, n)) for n in names if n in SPEC_BY_NAME]

    def set_parameters(self, values: Sequence[tuple[str, Any]]) -> list[tuple[str, Any]]:
        changes = {}
        for name, value in values:
            spec = SPEC_BY_NAME.get(name)
            if spec is None or not spec.live:
                self.warn(f'parameter: {name!r} is not live here; restart with --set {name}=...')
                continue
            try:
                changes[name] = coerce(spec, value)
            except ConfigError as exc:
                self.warn(f'parameter: {exc}')
        if changes:
            from ..config import make_config
            try:
                self.sim.set_live(make_config({**self.sim.cfg.as_dict(), **changes},
                                              apply_scene=False))
            except ConfigError as exc:
                self.warn(f'parameter: {exc}')
        return self.get_parameters([n for n, _ in values])

    # ------------------------------------------------------------------ the tick
    def tick(self) -> bool:
        """Apply client requests, step (unless paused), send what clients subscribe to.

        Returns:
            True if the simulation stepped.
        """
        self.server.drain()
        applied = bool(self._queue)
        while self._queue:
            self._queue.popleft()()
        stepped = not self.paused or self._step_requests > 0
        if stepped:
            if self.paused:
                self._step_requests -= 1
            self.sim.measure_wrench = self.wants('tank/wrench')
            self.sim.step()
        if stepped or applied:
            self.publish(stepped)
        return stepped

    def wants(self, key: str) -> bool:
        """publish.Sink: does a client subscribe to output `key`? (The tank markers are
        latched: taken whenever the tank moved, so a later client gets them.)"""
        return key == 'tank/markers' or self.server.wants(key)

    def send(self, key: str, msg: Any) -> None:
        """publish.Sink: offer one message to the clients."""
        self.server.take(key, msg)

    def _header(self) -> Any:
        return self.publisher.header(self.opts['frame_id'],
                                     ma.time_from_sec(self.types, self.sim.time))

    def publish(self, stepped: bool = True) -> None:
        """Build and send the outputs that a client subscribes to (tank markers when moved)."""
        self.publisher.tick(self.sim, self, self.opts, self.fields, self._header(), stepped)

    def diagnostics(self, step_ms: float, rtf: float) -> None:
        """Send the diagnostics (if a client subscribes)."""
        if not self.wants('diagnostics'):
            return
        extra = {'step_ms': step_ms, 'real_time_factor': rtf, 'paused': self.paused,
                 **{f'rejected_{k}': v for k, v in self.rejected.items()},
                 **{f'foxglove_{k}': v for k, v in self.server.stats().items()}}
        status = Status('ok', 'paused' if self.paused else 'running (view)')
        self.publisher.diagnostics(self.sim, self, self._header, extra, lambda values: status)

    def run(self, duration: float = 0.0) -> None:
        """Tick in real time for `duration` sim seconds (0: until Ctrl-C)."""
        dt = self.sim.dt
        next_t = time.monotonic()
        last_status = next_t
        wall0, sim0 = next_t, self.sim.time
        step_ms = 0.0
        while duration <= 0 or self.sim.time < duration:
            t0 = time.perf_counter()
            if self.tick():
                step_ms = (time.perf_counter() - t0) * 1e3
            now = time.monotonic()
            if now - last_status >= 1.0:
                rtf = (self.sim.time - sim0) / (now - wall0) if now > wall0 else 0.0
                wall0, sim0, last_status = now, self.sim.time, now
                self.diagnostics(step_ms, rtf)
                self.log(f't={self.sim.time:.2f} s particles={self.sim.state.n} '
                         f'step={step_ms:.2f} ms rtf={rtf:.2f}'
                         f'{" (paused)" if self.paused else ""}')
            next_t += dt
            if next_t < now:
                next_t = now  # overran: no catching up
            time.sleep(max(0.0, next_t - time.monotonic()))

    def close(self) -> None:
        """Stop serving."""
        if not self.server.close():
            self.log('a client that does not read kept the server from stopping cleanly')


__all__ = ['View']
