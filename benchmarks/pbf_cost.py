"""Cost of a water tick, side by side: this tree against git revisions, interleaved in one run.

`python -m benchmarks.pbf_cost [--rev REV ...] [--radius R] [--rounds K] [--model M]`
exports each REV (`git archive`) to a temporary directory, then alternates subprocesses of
this tree and of every REV (round-robin, K rounds), each running the tilt scene with its
water still and then sloshing, and the dam break after its release, at 60 Hz. Each prints
the CPU time (process_time, all threads: insensitive to other processes taking the cores,
which wall time is not) and the wall time of a tick, and the stage split; the table gives
the ratios to the first REV, from the best round of each. Threads: --threads (default 2).
--model picks the fluid model's tilt and dam break scenes (by their components, so that
revisions before and after flip became the unsuffixed water model both run).

`--kernels REV` compares the pair passes instead, in one process: REV's fluids/pbf.py and
fluids/base.py are loaded beside this tree's (as water_tank_sim.fluids._ref_pbf / _ref_base),
and pbf_lambda, pbf_delta and viscous_velocities of both run alternately on the same data (the
18.5k tilt, still and sloshing; best of 5 calls, --rounds rounds), then whole ticks of two
identical simulations, one with REV's three kernels swapped in, alternately (tilt still,
sloshing, and the 18.6k dam break). Prints old / new per pass and per tick.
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
STATES = ('still', 'sloshing', 'dam_break')
DAM_N = 20_000  # particles asked of benchmarks.perf._scaled_sim for the dam break


def _scene(base: str, model: str) -> str:
    # not benchmarks.perf.model_scene: measure() runs against a revision's package, whose
    # scene names may predate it (pbf's scenes had no suffix, flip's ended in _flip)
    from water_tank_sim.scenes import SCENES

    for name in (base, f'{base}_{model}'):
        if name in SCENES and model in SCENES[name].components:
            return name
    msg = f'no {base} scene with {model} in this revision'
    raise SystemExit(msg)


def measure(radius: float, ticks: int, threads: int, model: str = 'pbf') -> dict:
    """Ticks of the tilt scene at ``radius`` [m] (still, then sloshing) and of the dam break
    (DAM_N): per-tick CPU and wall seconds (medians) and the stage split [s per tick] of the
    measured ticks."""
    import numpy as np

    from water_tank_sim.config import make_config
    from water_tank_sim.simulator import Simulator

    sim = Simulator(make_config({'scene': _scene('tilt', model), 'radius': radius,
                                 'max_particles': 400_000, 'tilt_time': 0.3}))
    sim.threads = threads
    out: dict = {'n': int(sim.state.n)}
    # the dam break scaled as benchmarks.perf's water rows (20,000 asked: ~18.6k), after its
    # release (benchmarks.peers.T0)
    from benchmarks.perf import _scaled_sim

    dam = _scaled_sim(_scene('dam_break', model), DAM_N)
    dam.threads = threads
    for state, until in (('still', 0.1), ('sloshing', 0.9), ('dam_break', 0.05)):
        if state == 'dam_break':
            sim = dam
            out['n_dam'] = int(sim.state.n)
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
    """The tree of git revision ``rev`` in ``into``/<commit>, exported once and kept: Numba's
    cache keys on the source's path, so a kept tree loads its kernels instead of compiling
    them again (minutes for some models)."""
    sha = subprocess.run(['git', '-C', str(ROOT), 'rev-parse', rev], check=True,
                         capture_output=True, text=True).stdout.strip()
    dest = into / sha
    if dest.exists():
        return dest
    dest.mkdir(parents=True)
    arc = subprocess.run(['git', '-C', str(ROOT), 'archive', rev], check=True,
                         capture_output=True).stdout
    subprocess.run(['tar', '-x', '-C', str(dest)], input=arc, check=True)
    return dest


def _run(tree: Path, radius: float, ticks: int, threads: int, model: str) -> dict:
    # this file, run with the tree's package first on the path (a revision may predate it)
    env = {**os.environ, 'PYTHONPATH': str(tree)}
    res = subprocess.run([sys.executable, __file__, '--measure', str(radius), str(ticks),
                          str(threads), model], cwd=str(tree), env=env, check=True,
                         capture_output=True, text=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def _ref_modules(rev: str, into: Path):
    """REV's fluids/pbf.py and fluids/base.py as modules of this tree's package (their own
    kernels, this tree's helpers)."""
    import importlib.util

    mods = []
    for name in ('pbf', 'base'):
        src = subprocess.run(['git', '-C', str(ROOT), 'show', f'{rev}:water_tank_sim/fluids/'
                              f'{name}.py'], check=True, capture_output=True, text=True).stdout
        path = into / f'_ref_{name}.py'
        path.write_text(src)
        spec = importlib.util.spec_from_file_location(f'water_tank_sim.fluids._ref_{name}', path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = mod
        spec.loader.exec_module(mod)
        mods.append(mod)
    return mods


def _best(fn, calls: int = 5) -> float:
    best = float('inf')
    for _ in range(calls):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _pass_times(sim, ref_pbf, ref_base, rounds: int) -> dict:
    """Best seconds of each pair pass, (old, new), alternating, on the sim's current state."""
    import numpy as np

    from water_tank_sim.fluids import base, pbf

    f = sim.fluid
    n = sim.state.n
    _, start, nbr = f._cell_ordered()
    w = f.work
    walls, par = f.wall_terms(), f.params(0.001 * f.lambda_ref)
    lo = f._lambda_out(w.rho, nbr.shape[0])
    lo_old = ref_pbf.LambdaOut(lo.rho.copy(), lo.lam.copy(), lo.wall_grad.copy(),
                               lo.pair_grad.copy())
    dx, vout = np.zeros_like(f.dx), np.zeros_like(f.vtmp)
    visc = base.Viscosity(sim.cfg.viscosity / 120.0, base.xsph_coefficient(sim.cfg.pbf_xsph,
                                                                          1 / 120.0), f.inv_k)
    rows = base.Rows(start, nbr)
    calls = {
        'lambda': (lambda: ref_pbf.pbf_lambda(w.pos, n, w.mass, w.inv_mass, start, nbr, walls,
                                              par, lo_old),
                   lambda: pbf.pbf_lambda(w.pos, n, w.mass, w.inv_mass, start, nbr, walls, par,
                                          lo)),
        'delta': (lambda: ref_pbf.pbf_delta(w.pos, n, w.mass, w.inv_mass, start, nbr, par,
                                            lo_old, dx),
                  lambda: pbf.pbf_delta(w.pos, n, w.mass, w.inv_mass, start, nbr, par, lo, dx)),
        'viscous': (lambda: ref_base.viscous_velocities(w.pos, w.vel, n, w.mass, w.rho, rows,
                                                        f.h, visc, vout),
                    lambda: base.viscous_velocities(w.pos, w.vel, n, w.mass, w.rho, rows, f.h,
                                                    visc, vout)),
    }
    out = {k: [float('inf'), float('inf')] for k in calls}
    for fns in calls.values():
        for fn in fns:
            fn()  # compiled or loaded before timing
    for _ in range(rounds):
        for k, fns in calls.items():
            for side, fn in enumerate(fns):
                out[k][side] = min(out[k][side], _best(fn))
    return out


def _tick_times(make, ref_pbf, ref_base, ticks: int) -> tuple[float, float, int, float]:
    """Median tick seconds (old kernels, new kernels) of two identical simulations stepped
    alternately, the particle count and the median substeps."""
    import numpy as np

    from water_tank_sim.fluids import base, pbf

    sims = [make(), make()]
    swap = {(pbf, 'pbf_lambda'): ref_pbf.pbf_lambda, (pbf, 'pbf_delta'): ref_pbf.pbf_delta,
            (base, 'viscous_velocities'): ref_base.viscous_velocities}
    mine = {key: getattr(*key) for key in swap}
    walls: list[list[float]] = [[], []]
    subs = []
    try:
        for k in range(ticks + 1):
            for side, sim in enumerate(sims):
                for (mod, name), fn in (swap if side == 0 else mine).items():
                    setattr(mod, name, fn)
                t0 = time.perf_counter()
                sim.step()
                if k:  # the first tick loads the kernels
                    walls[side].append(time.perf_counter() - t0)
            subs.append(sims[1].last_substeps)
    finally:
        for (mod, name), fn in mine.items():
            setattr(mod, name, fn)
    return (float(np.median(walls[0])), float(np.median(walls[1])), sims[1].state.n,
            float(np.median(subs)))


def kernels_side_by_side(rev: str, rounds: int, ticks: int, threads: int) -> None:
    """Print old / new of the pair passes and of whole ticks (see the module docstring)."""
    import numba

    from benchmarks import peers
    from benchmarks.perf import _scaled_sim

    numba.set_num_threads(threads)
    with tempfile.TemporaryDirectory() as tmp:
        ref_pbf, ref_base = _ref_modules(rev, Path(tmp))
        print(f'pair passes, {rev} / this tree, {threads} threads, best of {5 * rounds}:')
        sim = _scaled_sim('tilt', 20_000, {'tilt_time': 0.3})
        sim.threads = threads
        for state, until in (('still', 0.1), ('sloshing', 0.65)):
            sim.run(max(0.0, until - sim.time))
            for k, (old, new) in _pass_times(sim, ref_pbf, ref_base, rounds).items():
                print(f'  {state:9s} {k:8s} n {sim.state.n} old {old * 1e3:6.2f} ms  new '
                      f'{new * 1e3:6.2f} ms  {old / new:.2f}x')
        print(f'ticks, median of {ticks}, alternating:')
        # as benchmarks.perf.bench_water: n 20,000 gives ~18.5k (tilt) and ~18.6k (dam break)
        cases = (('tilt still', 'tilt', 20_000, {'tilt_time': 5.0}, 0.1),
                 ('tilt sloshing', 'tilt', 20_000, {'tilt_time': 0.3}, 0.65),
                 ('dam_break', 'dam_break', 20_000, {}, peers.T0))
        for label, scene, n, extra, until in cases:
            def make(scene=scene, n=n, extra=extra, until=until):
                s = _scaled_sim(scene, n, extra)
                s.threads = threads
                s.run(until)
                return s
            old, new, count, subs = _tick_times(make, ref_pbf, ref_base, ticks)
            print(f'  {label:14s} n {count} substeps {subs:g} old {old * 1e3:6.1f} ms  new '
                  f'{new * 1e3:6.1f} ms  {old / new:.2f}x')


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ['--measure']:
        print(json.dumps(measure(float(argv[1]), int(argv[2]), int(argv[3]), argv[4])))
        return 0
    p = argparse.ArgumentParser(prog='pbf_cost', description=__doc__)
    p.add_argument('--rev', action='append', default=[], help='git revision to compare')
    p.add_argument('--radius', type=float, default=0.0116, help='[m] (0.0116: ~18.5k)')
    p.add_argument('--ticks', type=int, default=6)
    p.add_argument('--rounds', type=int, default=2)
    p.add_argument('--threads', type=int, default=2)
    p.add_argument('--model', default='pbf', choices=('pbf', 'flip'))
    p.add_argument('--kernels', metavar='REV', help='pair passes of REV against this tree, '
                   'in one process')
    a = p.parse_args(argv)
    if a.kernels:
        kernels_side_by_side(a.kernels, a.rounds, a.ticks, a.threads)
        return 0
    keep = Path(tempfile.gettempdir()) / 'water_tank_sim_revs'
    trees = [(rev, _export(rev, keep)) for rev in a.rev] + [('this tree', ROOT)]
    best: dict[str, dict] = {}
    for _ in range(a.rounds):
        for name, tree in trees:
            r = _run(tree, a.radius, a.ticks, a.threads, a.model)
            for state in STATES:
                key = f'{name}|{state}'
                if key not in best or r[state]['cpu_s'] < best[key]['cpu_s']:
                    best[key] = {**r[state], 'n': r['n_dam' if state == 'dam_break'
                                                      else 'n']}
    ref = trees[0][0]
    print('| tree | state | n | substeps | cpu_ms | wall_ms | cpu vs first | wall vs first | '
          'stages ms (per tick) |')
    print('|---|---|---|---|---|---|---|---|---|')
    for name, _ in trees:
        for state in STATES:
            b = best[f'{name}|{state}']
            r0 = best[f'{ref}|{state}']
            st = ', '.join(f'{k} {v * 1e3:.1f}' for k, v in b['stages'].items())
            print(f"| {name} | {state} | {b['n']} | {b['substeps']:g} | {b['cpu_s'] * 1e3:.1f} "
                  f"| {b['wall_s'] * 1e3:.1f} | {r0['cpu_s'] / b['cpu_s']:.2f}x "
                  f"| {r0['wall_s'] / b['wall_s']:.2f}x | {st} |")
    return 0


if __name__ == '__main__':
    sys.exit(main())
