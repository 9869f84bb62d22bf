"""Cost of a PBF tick, side by side: this tree against git revisions, interleaved in one run.

`python -m water_tank_sim.benchmarks.pbf_cost [--rev REV ...] [--radius R] [--rounds K]`
exports each REV (`git archive`) to a temporary directory, then alternates subprocesses of
this tree and of every REV (round-robin, K rounds), each running the tilt scene with its
water still and then sloshing, at 60 Hz. Each prints the CPU time (process_time, all threads:
insensitive to other processes taking the cores, which wall time is not) and the wall time
of a tick, and the stage split; the table gives the ratios to the first REV, from the best
round of each. Threads: --threads (default 2).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def measure(radius: float, ticks: int, threads: int) -> dict:
    """Ticks of the tilt scene at ``radius`` [m] (still, then sloshing): per-tick CPU and wall
    seconds (medians) and the stage split [s per tick] of the measured ticks."""
    import numpy as np

    from water_tank_sim.config import make_config
    from water_tank_sim.simulator import Simulator

    sim = Simulator(make_config({'scene': 'tilt', 'radius': radius, 'max_particles': 400_000,
                                 'tilt_time': 0.3}))
    sim.threads = threads
    out: dict = {'n': int(sim.state.n)}
    for state, until in (('still', 0.1), ('sloshing', 0.9)):
        sim.run(max(0.0, until - sim.time))
        sim.step()  # warm-up (kernels from the cache)
        sim.stage_time.clear()
        cpu, wall, subs = [], [], []
        for _ in range(ticks):
            c0, w0 = time.process_time(), time.perf_counter()
            sim.step()
            cpu.append(time.process_time() - c0)
            wall.append(time.perf_counter() - w0)
            subs.append(sim.last_substeps)
        out[state] = {'cpu_s': float(np.median(cpu)), 'wall_s': float(np.median(wall)),
                      'substeps': float(np.median(subs)),
                      'stages': {k: v / ticks for k, v in sorted(sim.stage_time.items())}}
    return out


def _export(rev: str, into: Path) -> Path:
    """The tree of git revision ``rev`` in a fresh directory under ``into``."""
    dest = into / rev.replace('/', '_')
    dest.mkdir()
    arc = subprocess.run(['git', '-C', str(ROOT), 'archive', rev], check=True,
                         capture_output=True).stdout
    subprocess.run(['tar', '-x', '-C', str(dest)], input=arc, check=True)
    return dest


def _run(tree: Path, radius: float, ticks: int, threads: int) -> dict:
    # this file, run with the tree's package first on the path (a revision may predate it)
    env = {**os.environ, 'PYTHONPATH': str(tree)}
    res = subprocess.run([sys.executable, __file__, '--measure', str(radius), str(ticks),
                          str(threads)], cwd=str(tree), env=env, check=True,
                         capture_output=True, text=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ['--measure']:
        print(json.dumps(measure(float(argv[1]), int(argv[2]), int(argv[3]))))
        return 0
    p = argparse.ArgumentParser(prog='pbf_cost', description=__doc__)
    p.add_argument('--rev', action='append', default=[], help='git revision to compare')
    p.add_argument('--radius', type=float, default=0.0116, help='[m] (0.0116: ~18.5k)')
    p.add_argument('--ticks', type=int, default=6)
    p.add_argument('--rounds', type=int, default=2)
    p.add_argument('--threads', type=int, default=2)
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        trees = [(rev, _export(rev, Path(tmp))) for rev in a.rev] + [('this tree', ROOT)]
        best: dict[str, dict] = {}
        for _ in range(a.rounds):
            for name, tree in trees:
                r = _run(tree, a.radius, a.ticks, a.threads)
                for state in ('still', 'sloshing'):
                    key = f'{name}|{state}'
                    if key not in best or r[state]['cpu_s'] < best[key]['cpu_s']:
                        best[key] = {**r[state], 'n': r['n']}
    ref = trees[0][0]
    print('| tree | state | n | substeps | cpu_ms | wall_ms | cpu vs first | stages ms '
          '(per tick) |')
    print('|---|---|---|---|---|---|---|---|')
    for name, _ in trees:
        for state in ('still', 'sloshing'):
            b = best[f'{name}|{state}']
            r0 = best[f'{ref}|{state}']['cpu_s']
            st = ', '.join(f'{k} {v * 1e3:.1f}' for k, v in b['stages'].items())
            print(f"| {name} | {state} | {b['n']} | {b['substeps']:g} | {b['cpu_s'] * 1e3:.1f} "
                  f"| {b['wall_s'] * 1e3:.1f} | {r0 / b['cpu_s']:.2f}x | {st} |")
    return 0


if __name__ == '__main__':
    sys.exit(main())
