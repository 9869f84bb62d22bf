"""How evenly the PBF pair passes split over two threads: per-thread CPU time of each pass.

`python -m benchmarks.thread_balance [--radius R] [--state still|sloshing]` runs the tilt_pbf scene
to a still or sloshing state, then times pbf_lambda, pbf_delta, viscous_velocities and whole
ticks at 2 threads, reading every thread's CPU time from /proc/self/task/*/schedstat. Run it
with OMP_WAIT_POLICY=passive, so that a thread waiting at the end of a pass sleeps instead of
spinning: a thread's CPU time is then its work, and the busiest thread over the mean (the
imbalance) is what the pass loses to the split, whatever else runs on the machine. Linux only.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time


def _task_ns() -> dict[str, int]:
    """CPU time [ns] of every thread of this process."""
    out = {}
    for t in os.listdir('/proc/self/task'):
        try:
            with open(f'/proc/self/task/{t}/schedstat') as f:
                out[t] = int(f.read().split()[0])
        except OSError:
            pass
    return out


def measure(radius: float, state: str, reps: int = 30) -> dict:
    """Per pass: CPU ms per call, the two busiest threads' ms, their imbalance (max / mean)."""
    import numba

    from water_tank_sim.config import make_config
    from water_tank_sim.fluids import base, pbf
    from water_tank_sim.simulator import Simulator

    sloshing = state == 'sloshing'
    sim = Simulator(make_config({'scene': 'tilt_pbf', 'radius': radius, 'max_particles': 400_000,
                                 'tilt_time': 0.1 if sloshing else 100.0}))
    sim.threads = 2
    sim.run(0.5 if sloshing else 0.07)
    numba.set_num_threads(2)
    f = sim.fluid
    n = sim.state.n
    _, start, nbr = f._cell_ordered()
    w = f.work
    walls, par = f.wall_terms(), f.params(1e-3 * f.lambda_ref)
    lo = f._lambda_out(w.rho, nbr.shape[0])
    visc = base.Viscosity(sim.cfg.viscosity / 120.0, 0.02, f.inv_k)
    passes = {
        'lambda': lambda: pbf.pbf_lambda(w.pos, n, w.mass, w.inv_mass, start, nbr, walls, par,
                                         lo),
        'delta': lambda: pbf.pbf_delta(w.pos, n, w.mass, w.inv_mass, start, nbr, par, lo, f.dx),
        'viscous': lambda: base.viscous_velocities(w.pos, w.vel, n, w.mass, w.rho,
                                                   base.Rows(start, nbr), f.h, visc, f.vtmp),
        'tick': sim.step,
    }
    for fn in passes.values():
        fn()
    res: dict = {'n': n, 'state': state}
    for name, fn in passes.items():
        k = 3 if name == 'tick' else reps
        a, c = _task_ns(), time.process_time()
        for _ in range(k):
            fn()
        b, cpu = _task_ns(), time.process_time() - c
        top = sorted(((b[t] - a.get(t, 0)) / k / 1e6 for t in b), reverse=True)[:2]
        res[name] = {'cpu_ms': round(cpu / k * 1e3, 2), 'threads_ms': [round(x, 2) for x in top],
                     'imbalance': round(top[0] / (sum(top) / 2), 3)}
    return res


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog='thread_balance', description=__doc__)
    p.add_argument('--radius', type=float, default=0.0116, help='[m] (0.0116: ~18.5k)')
    p.add_argument('--state', choices=('still', 'sloshing'), default='still')
    a = p.parse_args(sys.argv[1:] if argv is None else argv)
    print(json.dumps(measure(a.radius, a.state)))
    return 0


if __name__ == '__main__':
    sys.exit(main())
