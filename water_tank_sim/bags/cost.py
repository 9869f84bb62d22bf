"""`water-tank bag cost`: what recording adds to a tick, with and without the writer thread."""

# The node's path: the particle cloud and pose are built as rclpy messages (the node builds them
# anyway when someone subscribes), then handed to the recorder. "In tick" is the time the
# recorder call takes on the simulation thread: serialise + write when synchronous, a queue
# append with the background thread. Each mode runs a fresh simulator so every mode sees the
# same states.

from __future__ import annotations

import shutil
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import msg_adapters as ma

from .. import outputs
from ..simulator import Simulator
from .record import Recording, WriteQueue, default_node_options

SIZES = {
    '10k': {'scene': 'cube_drop', 'block': (22, 22, 21)},
    '100k': {'scene': 'cube_drop', 'block': (47, 47, 46), 'tank_size': (3.0, 3.0, 3.0)},
}


def _messages(types: Any, sim: Simulator) -> list[tuple[str, Any]]:
    header = types.Header(frame_id='world')
    header.stamp = ma.time_from_sec(types, sim.time)
    return [('particles', outputs.particle_cloud(types, header, sim, ('rgb', 'speed'), 'speed',
                                                 2.0)),
            ('tank/pose', outputs.tank_pose(types, header, sim))]


def measure(size: str, ticks: int, mode: str, workdir: Path) -> dict[str, float]:
    """Median per-tick times [ms] of one mode: 'none', 'sync' or 'thread'."""
    types = ma.rclpy_types()
    sim = Simulator(**SIZES[size])
    sim.step()
    rec = None
    if mode != 'none':
        path = workdir / f'{size}_{mode}'
        shutil.rmtree(path, ignore_errors=True)
        rec = Recording(path, cfg=sim.cfg, node_options=default_node_options(), source='node',
                        queue=WriteQueue(threaded=mode == 'thread'))
    step, build, record = [], [], []
    for _ in range(ticks):
        t0 = time.perf_counter()
        sim.step()
        t1 = time.perf_counter()
        msgs = _messages(types, sim)
        t2 = time.perf_counter()
        if rec is not None:
            rec.after_step()
            for key, msg in msgs:
                rec.output(key, msg)
        t3 = time.perf_counter()
        step.append(t1 - t0)
        build.append(t2 - t1)
        record.append(t3 - t2)
    if rec is not None:
        rec.close()
    return {'particles': sim.state.n, 'step_ms': statistics.median(step) * 1e3,
            'build_ms': statistics.median(build) * 1e3,
            'record_ms': statistics.median(record) * 1e3, 'record_max_ms': max(record) * 1e3}


def report(sizes: list[str], ticks: int) -> str:
    """A table of every mode at every size."""
    lines = ['size  mode    particles  step ms  build ms  record-in-tick ms (median / max)']
    with tempfile.TemporaryDirectory() as tmp:
        for size in sizes:
            for mode in ('none', 'sync', 'thread'):
                r = measure(size, ticks, mode, Path(tmp))
                lines.append(f'{size:5s} {mode:6s} {r["particles"]:>10d} {r["step_ms"]:8.1f} '
                             f'{r["build_ms"]:9.2f}  {r["record_ms"]:6.2f} / '
                             f'{r["record_max_ms"]:.2f}')
    return '\n'.join(lines)


__all__ = ['SIZES', 'measure', 'report']
