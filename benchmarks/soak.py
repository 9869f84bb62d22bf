"""Soak: cube_drop for an hour simulated with periodic spawns and tilts; memory and containment."""

# Every `spawn_every` s a block is dropped (what fits), every `tilt_every` s the tank tilts to
# the next of a few attitudes; after every tick every particle must be inside every wall and
# finite. Resident memory (RSS, from /proc/self/statm) is sampled at the start (after the
# first minute, when Numba and the first allocations are done) and at the end.

from __future__ import annotations

import argparse
import os
import sys
import time

from water_tank_sim.config import make_config
from water_tank_sim.quaternion import quat_from_axis_angle
from water_tank_sim.simulator import Simulator

ATTITUDES = [quat_from_axis_angle([1.0, 0.0, 0.0], 0.0),
             quat_from_axis_angle([1.0, 0.0, 0.0], 0.6),
             quat_from_axis_angle([0.0, 1.0, 0.0], -0.6),
             quat_from_axis_angle([1.0, 1.0, 0.0], 0.9)]


def rss_mb() -> float:
    """Resident set size of this process [MB]."""
    with open('/proc/self/statm') as f:
        pages = int(f.read().split()[1])
    return pages * os.sysconf('SC_PAGE_SIZE') / 2**20


def soak(duration: float = 3600.0, spawn_every: float = 60.0, tilt_every: float = 20.0,
         max_particles: int = 20000, echo=print) -> dict:
    """Run the soak; returns its measures (and prints progress every simulated 5 minutes)."""
    sim = Simulator(make_config({'scene': 'cube_drop', 'max_particles': max_particles}))
    ticks = int(round(duration * sim.cfg.rate_hz))
    spawn_ticks = int(round(spawn_every * sim.cfg.rate_hz))
    tilt_ticks = int(round(tilt_every * sim.cfg.rate_hz))
    out = {'duration_s': duration, 'escaped_ticks': 0, 'nonfinite_ticks': 0, 'spawned': 0}
    rss0 = None
    t0 = time.perf_counter()
    for k in range(1, ticks + 1):
        if k % spawn_ticks == 0:
            out['spawned'] += sim.spawn_block().added
        if k % tilt_ticks == 0:
            sim.driver.set_target_orientation(ATTITUDES[(k // tilt_ticks) % len(ATTITUDES)])
        sim.step()
        m = sim.metrics(overlap=False)
        out['escaped_ticks'] += not m['contained']
        out['nonfinite_ticks'] += not m['finite']
        if k == min(int(60 * sim.cfg.rate_hz), ticks // 4):
            rss0 = rss_mb()
        if k % int(300 * sim.cfg.rate_hz) == 0:
            echo(f'soak: t={sim.time:.0f} s particles={sim.state.n} rss={rss_mb():.1f} MB '
                 f'wall={time.perf_counter() - t0:.0f} s')
    out.update({'particles': sim.state.n, 'rss_start_mb': rss0 if rss0 else rss_mb(),
                'rss_end_mb': rss_mb(), 'wall_s': time.perf_counter() - t0,
                'max_overlap_fraction': sim.metrics()['max_overlap'] / (2 * sim.cfg.radius)})
    return out


def main(argv: list[str] | None = None) -> int:
    """`water-tank bench soak [--duration S]`: exit 1 if anything escaped or memory grew.
    `--node` runs the node soak instead (benchmarks/node_soak.py; `--node --help`)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if '--node' in argv:
        from benchmarks import node_soak
        argv.remove('--node')
        return node_soak.main(argv)
    p = argparse.ArgumentParser(prog='water-tank bench soak', description=__doc__,
                                epilog='--node: the node as a process under combined load '
                                '(see --node --help)')
    p.add_argument('--duration', type=float, default=3600.0, help='simulated seconds')
    p.add_argument('--max-particles', type=int, default=20000,
                   help='capacity: spawns beyond it are dropped (and counted)')
    args = p.parse_args(argv)
    r = soak(args.duration, max_particles=args.max_particles)
    grew = r['rss_end_mb'] - r['rss_start_mb']
    print(f"soak: {r['duration_s']:.0f} s simulated in {r['wall_s']:.0f} s, {r['particles']} "
          f"particles ({r['spawned']} spawned), escaped ticks {r['escaped_ticks']}, non-finite "
          f"ticks {r['nonfinite_ticks']}, capacity {args.max_particles}, "
          f"RSS {r['rss_start_mb']:.1f} -> {r['rss_end_mb']:.1f} MB "
          f"({grew:+.1f}), final overlap {100 * r['max_overlap_fraction']:.2f} % of a diameter")
    ok = r['escaped_ticks'] == 0 and r['nonfinite_ticks'] == 0 and grew < 0.1 * r['rss_start_mb']
    return 0 if ok else 1


__all__ = ['soak', 'main', 'rss_mb']
