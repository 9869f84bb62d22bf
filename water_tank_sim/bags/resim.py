"""`water-tank resim`: rebuild a recorded run from its bag and check the output is reproduced."""

# The simulator is deterministic: the same configuration and the same inputs applied before
# the same step give bit-identical state. The bag has the configuration, the events log (which
# input took effect before which step, in order) and the raw input messages, so re-simulation
# replays the events against a fresh Simulator exactly as the node applied them, steps as
# many times as the run did, and compares each recorded `particles` cloud, byte for byte, with
# the cloud built from the re-simulated state. An output the recorder had to drop (full queue)
# is skipped; a recorded cloud that matches no state at its bag time is a mismatch.

from __future__ import annotations

import collections
import contextlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import msg_adapters as ma

from .. import outputs
from ..commands import spawn_cloud_arrays
from ..config import make_config
from ..errors import ConfigError, InputError
from ..node_params import parse_cloud_fields
from ..scenes.water import BAG1_NAMES
from ..simulator import Simulator
from .errors import ResimError
from .info import deserialize, open_bag, read_events, read_payload
from .layout import EVENT_KINDS, FORMAT_1, FORMAT_2, FORMAT_3, KIND_TOPIC
from .record import HeadlessRecorder, RunClock
from .writer import METADATA, load_metadata


@dataclass
class ResimReport:
    """The outcome of a re-simulation.

    Attributes:
        steps: steps simulated.
        events: events applied.
        compared: recorded clouds compared.
        matched: of which bit-identical (or within tolerance).
        mismatches: (bag time [ns], step, what differed), the first few.
        mismatch_count: every difference.
        skipped: output moments without a recorded cloud (dropped while recording).
        max_abs_diff: largest position difference seen [m] (float32 values).
        complete: the recording had its end mark (it was closed, not killed).
        tolerance: 0 for a byte comparison, else the position tolerance [m].
    """

    steps: int = 0
    events: int = 0
    compared: int = 0
    matched: int = 0
    mismatches: list[tuple[int, int, str]] = field(default_factory=list)
    mismatch_count: int = 0
    skipped: int = 0
    max_abs_diff: float = 0.0
    complete: bool = False
    tolerance: float = 0.0

    @property
    def ok(self) -> bool:
        """Everything compared matched, and something was compared."""
        return self.compared > 0 and self.mismatch_count == 0

    def summary(self) -> str:
        """One paragraph for the terminal."""
        how = 'bit-identical' if self.tolerance == 0 else f'within {self.tolerance:g} m'
        head = (f'resim: {self.steps} steps, {self.events} events applied, {self.compared} '
                f'recorded clouds compared, {self.matched} {how}')
        if self.skipped:
            head += f', {self.skipped} output moments without a recorded cloud (dropped)'
        if not self.complete:
            head += '; the recording has no end mark (interrupted), compared what is there'
        lines = [head]
        if self.mismatch_count:
            lines.append(f'MISMATCH: {self.mismatch_count} clouds differ (max position '
                         f'difference {self.max_abs_diff:.3g} m); first:')
            lines.extend(f'  t={t / 1e9:.6f} s step {s}: {why}' for t, s, why in self.mismatches)
        elif self.compared:
            lines.append('OK: the re-simulation reproduces the recording')
        else:
            lines.append('nothing to compare: the bag has no particles clouds')
        return '\n'.join(lines)


def apply_input(sim: Simulator, kind: str, msg: Any) -> None:
    """Apply one recorded input exactly as the node does when it takes effect (node.py)."""
    if kind == 'orientation':
        q, _ = ma.quaternion_from_msg(msg, 'tank/orientation')
        sim.driver.set_target_orientation(q)
    elif kind == 'cmd_vel':
        lin, ang = ma.twist_from_msg(msg, 'tank/cmd_vel')
        sim.driver.set_cmd_vel(lin, ang, sim.time)
    elif kind == 'pose_cmd':
        pos, q, _ = ma.pose_from_msg(msg.pose, 'tank/pose_cmd')
        with contextlib.suppress(InputError):  # refused when it took effect, as by the node
            sim.driver.set_target_pose(pos, q, sim.cfg.max_travel)
    elif kind == 'spawn':
        sim.spawn_block(ma.point_from_msg(msg, 'spawn'))
    elif kind == 'spawn_cloud':
        sim.spawn(*spawn_cloud_arrays(msg))
    elif kind == 'spawn_block':
        sim.spawn_block()
    elif kind == 'reset':
        sim.reset()


class _Clouds:
    """The recorded clouds in bag order, one ahead."""

    def __init__(self, it: Iterator[tuple[int, bytes]]) -> None:
        self._it = it
        self.head: tuple[int, bytes] | None = next(it, None)

    def pop(self) -> tuple[int, bytes]:
        head = self.head
        self.head = next(self._it, None)
        return head


def _compare(expected: Any, recorded: Any, tol: float) -> tuple[bool, str, float]:
    if recorded.width != expected.width:
        return False, f'{recorded.width} particles recorded, {expected.width} re-simulated', 0.0
    fields_r = [(f.name, f.offset, f.datatype) for f in recorded.fields]
    fields_e = [(f.name, f.offset, f.datatype) for f in expected.fields]
    if fields_r != fields_e:
        return False, f'fields {fields_r} recorded, {fields_e} re-simulated', 0.0
    a = ma.cloud_to_arrays(recorded)
    b = ma.cloud_to_arrays(expected)
    pos_a = np.stack([a['x'], a['y'], a['z']], axis=1).astype(np.float64)
    pos_b = np.stack([b['x'], b['y'], b['z']], axis=1).astype(np.float64)
    diff = float(np.abs(pos_a - pos_b).max()) if len(pos_a) else 0.0
    if tol == 0.0:
        same = bytes(recorded.data) == bytes(expected.data)
        return same, '' if same else f'data differ (max position difference {diff:.3g} m)', diff
    same = diff <= tol
    return same, '' if same else f'max position difference {diff:.3g} m > {tol:g} m', diff


def _today(values: dict[str, Any], fmt: str | None) -> dict[str, Any]:
    """A recorded configuration with a format-1 bag's scene name mapped to today's."""
    scene = values.get('scene')
    if fmt == FORMAT_1 and scene in BAG1_NAMES:
        return {**values, 'scene': BAG1_NAMES[scene]}
    return values


class _Run:
    """One re-simulation: the simulator, the events still to apply, the recorded clouds."""

    def __init__(self, path: Path, payload: dict[str, Any], events: list[dict[str, Any]],
                 inputs: dict[str, list[Any]], clouds: _Clouds, report: ResimReport,
                 out: str | Path | None, max_report: int) -> None:
        self.path = path
        self.types = ma.rosbags_types()
        self.format = payload.get('format')
        try:
            cfg = make_config(_today(payload['config'], self.format), apply_scene=False)
        except ConfigError as exc:
            msg = f'{path}: the recorded configuration is not valid here: {exc}'
            raise ResimError(msg) from None
        self.sim = Simulator(cfg)
        if self.format in (FORMAT_1, FORMAT_2) and self.sim.fluid is None:
            msg = (f'{path}: recorded as {self.format}, when balls had no spin; today\'s balls '
                   f'roll and come to rest, so scene {cfg.scene!r} cannot be re-simulated bit '
                   f'for bit from it. Record the run again (`water-tank replay` still plays '
                   f'this bag)')
            raise ResimError(msg)
        fluid = self.sim.fluid
        if self.format in (FORMAT_1, FORMAT_2, FORMAT_3) and fluid is not None \
                and fluid.name == 'flip':
            msg = (f'{path}: recorded as {self.format}, before flip\'s particle-to-grid '
                   f'transfer ran in parallel; it sums in another order now, so flip\'s water '
                   f'cannot be re-simulated bit for bit from it. Record the run again '
                   f'(`water-tank replay` still plays this bag)')
            raise ResimError(msg)
        self.clock = RunClock(cfg.rate_hz)
        self.set_options(dict(payload.get('node_options') or {}))
        self.inputs = inputs
        self.clouds = clouds
        self.report = report
        self.max_report = max_report
        end = next((e for e in events if e['kind'] == 'end'), None)
        self.end_step = end['step'] if end is not None else None
        # the recording stopped between its last step and that step's cloud (Ctrl-C mid-tick)
        self.end_cut = bool(end is not None and end.get('cut'))
        report.complete = self.end_step is not None
        self.queue = collections.deque(e for e in events if e['kind'] != 'end')
        self.rec = None
        if out is not None:
            storage = _storage(path)
            self.rec = HeadlessRecorder(self.sim, out, storage=storage, node_options=self.opts)

    def set_options(self, opts: dict[str, Any]) -> None:
        """Node options (cloud fields, colours) from now on."""
        self.opts = opts
        self.fields = parse_cloud_fields(opts.get('cloud_fields', 'rgb,speed'))

    def run(self) -> None:
        """Apply the events before each step, step, compare; as many steps as recorded."""
        while True:
            while self.queue and self.queue[0]['step'] <= self.clock.steps:
                self.apply(self.queue.popleft())
            if self.end_step is not None:
                if self.clock.steps >= self.end_step:
                    break
            elif not self.queue and self.clouds.head is None:
                break  # an interrupted recording: as far as it goes
            self.sim.step()
            self.clock.step()
            self.report.steps += 1
            if self.end_cut and self.clock.steps == self.end_step:
                continue  # no output moment: the stop came before its cloud
            self.moment()
            if self.rec is not None:
                self.rec.after_tick()
        while self.clouds.head is not None:
            t, _ = self.clouds.pop()
            self.mismatch(t, 'recorded cloud after the end of the run', counted=False)
        if self.rec is not None:
            self.rec.close()

    def apply(self, ev: dict[str, Any]) -> None:
        """One event, as the node applied it."""
        kind, rec, sim = ev['kind'], self.rec, self.sim
        self.report.events += 1
        if kind == 'publish':
            self.moment()
            if rec is not None:
                rec.after_tick(stepped=False)
        elif kind == 'config':
            cfg = make_config(_today(ev['config'], self.format), apply_scene=False)
            if rec is not None:
                rec.record_config(cfg, ev['live'])
            if ev['live']:
                sim.set_live(cfg)
            else:
                sim.reset(cfg)
            self.clock.set_rate(cfg.rate_hz)
        elif kind == 'options':
            self.set_options(dict(ev['node']))
            if rec is not None:
                rec.set_options(self.opts)
        elif kind == 'pause':
            if rec is not None:
                rec.record_input('pause', ev['paused'])
        elif kind == 'step':
            if rec is not None:
                rec.record_input('step', None)
        else:
            msg = None
            if kind in KIND_TOPIC:
                box = self.inputs[kind]
                if ev['index'] >= len(box):
                    text = (f'{self.path}: event {ev["seq"]} needs {kind} message '
                            f'{ev["index"]}, the bag has {len(box)}')
                    raise ResimError(text)
                msg = box[ev['index']]
            apply_input(sim, kind, msg)
            if rec is not None:
                rec.record_input(KIND_TOPIC.get(kind, kind), msg)

    def moment(self) -> None:
        """An output moment: compare the next recorded cloud if it has this bag time.

        Several moments can share a bag time (a step, then publishes while paused). A cloud
        that matches this moment's state is consumed; one that does not is left for a later
        moment of the same time if there is one (this moment's cloud was then dropped).
        """
        now, clouds, report = self.clock.now_ns(), self.clouds, self.report
        while clouds.head is not None and clouds.head[0] < now:
            t, _ = clouds.pop()
            self.mismatch(t, 'recorded cloud at no output moment', counted=True)
        if clouds.head is None or clouds.head[0] != now:
            report.skipped += 1
            return
        types, opts = self.types, self.opts
        header = types.Header(frame_id=opts.get('frame_id', 'world'),
                              stamp=ma.time_from_sec(types, self.sim.time))
        expected = outputs.particle_cloud(types, header, self.sim, self.fields,
                                          opts.get('color_mode', 'speed'),
                                          float(opts.get('color_max', 2.0)))
        recorded = deserialize(clouds.head[1], 'sensor_msgs/msg/PointCloud2')
        same, why, diff = _compare(expected, recorded, report.tolerance)
        more = any(e['kind'] == 'publish' and e['step'] == self.clock.steps
                   for e in self.queue)
        if not same and more:
            report.skipped += 1
            return
        clouds.pop()
        report.compared += 1
        report.max_abs_diff = max(report.max_abs_diff, diff)
        if same:
            report.matched += 1
        else:
            self.mismatch(now, why, counted=False)

    def mismatch(self, t: int, why: str, counted: bool) -> None:
        """Note a difference (counted: also count the cloud as compared)."""
        report = self.report
        report.mismatch_count += 1
        report.compared += counted
        if len(report.mismatches) < self.max_report:
            report.mismatches.append((t, self.clock.steps, why))


def resim(path: str | Path, out: str | Path | None = None, tolerance: float = 0.0,
          max_report: int = 5) -> ResimReport:
    """Re-run a recorded simulation and compare it with the recording.

    Args:
        path: the bag.
        out: also record the re-simulation to this new bag (same layout).
        tolerance: 0 compares the cloud bytes (bit-identical); otherwise the largest position
            difference allowed [m].
        max_report: mismatches kept in the report.

    Returns:
        The report (`ok` says whether it matched).

    Raises:
        ResimError: the bag has no recorded configuration or events log.
        BagError: the bag cannot be read.
    """
    path = Path(path)
    report = ResimReport(tolerance=tolerance)
    with open_bag(path) as reader:
        payload = read_payload(path, reader)
        if payload is None or 'config' not in payload:
            msg = f'{path}: no recorded configuration; not a water_tank_sim bag'
            raise ResimError(msg)
        events = read_events(reader, payload)
        unknown = sorted({e['kind'] for e in events} - set(EVENT_KINDS))
        if unknown:
            msg = f'{path}: unknown event kinds {unknown}; recorded by a newer version?'
            raise ResimError(msg)
        names = payload['topics']
        by_topic = {c.topic: c for c in reader.connections}
        inputs: dict[str, list[Any]] = {}
        for kind, key in KIND_TOPIC.items():
            conn = by_topic.get(names.get(key, ''))
            inputs[kind] = [deserialize(d, conn.msgtype)
                            for _, _, d in reader.messages(connections=[conn])] if conn else []
        cloud_conn = by_topic.get(names.get('particles', ''))
        stream = ((t, d) for _, t, d in reader.messages(connections=[cloud_conn])) if (
            cloud_conn) else iter(())
        _Run(path, payload, events, inputs, _Clouds(stream), report, out, max_report).run()
    return report


def _storage(path: Path) -> str:
    """The storage plugin of a bag directory or file ('mcap' or 'sqlite3')."""
    if path.is_dir():
        return load_metadata(path / METADATA).get('storage_identifier', 'mcap')
    return 'sqlite3' if path.suffix == '.db3' else 'mcap'


__all__ = ['ResimReport', 'apply_input', 'resim']
