"""SPlisHSPlasH (pysplishsplash 2.19) on our sloshing case: the reference damping of a peer."""

# Why: issue 17 asks for a first-mode damping ratio <= 0.05 at ~2k particles; this measures
# what SPlisHSPlasH's DFSPH (and its PBF) reach on the same case with the same fit, so that the
# target can be read against a good solver at that resolution. Optional peer: not in make test
# (it needs `pip install -e '.[peers]'` and the system libGLdispatch.so.0, see peers.py).
#
# The case, as fluids/sloshing.py's: a 1 m cube (here grown by SLOSH_GAP_R = r per side, as
# in the runs docs/decisions.md records; peers.py's dam break uses 2 r), still water of our
# lattice (spacing d = 2 r, centres r + k d from our walls; 20 x 20 x 5 = 2,000 particles at
# r = 0.025 m), no jitter. The excitation: its walls cannot be turned from Python, so the
# tilt is a pulse of
# gravity turned about tank y (R^T g of a tank tilted by the angle) at our slew rate (2 rad/s)
# from tilt_time to tilt_angle and back SLOSH_HOLD later. Our tank turns about its centre,
# 0.375 m above the water's centre of mass, and that swing (the Euler term of the tank frame,
# a 0.04 m shove of the walls under the water at each end of the slew) largely cancels the
# gravity pulse in our runs: our first-mode COM amplitude at the fit start is ~0.01 m (a wave
# of ~5 % of the depth, linear), while the gravity pulse alone at 6 deg gives 0.04-0.08 m (a
# 30 % wave, nonlinear: it damps differently). Adding the Euler term as a uniform body force
# did not reproduce our response (the peer's fluid took the kicks without the walls' push).
# So the peer's pulse angle is set to give our amplitude (tilt_angle, 1 deg by default: ~0.01
# m), and both amplitudes are printed; the damping is compared at equal amplitude.
# The fit: the COM x(t) sampled every 1/60 s from the level instant + SETTLE_AFTER_LEVEL,
# fitted by sloshing.fit_damped_cosine; the theory's L and h are its own box and depth
# (L = 1 + 2 SLOSH_GAP_R r, h = n d^3 / L^2).
# Its settings: DFSPH at its dam break's tolerances (density 0.05 %, divergence 0.1 %), PBF at
# pbf_iterations per step; CFL dt = 0.4 d / v_max capped at max_dt (5 ms by default, 1/120 s
# is our two substeps a tick); walls a volume map; viscosity 'Standard' (an SPH Laplacian,
# kinematic) at nu (1e-6 m^2/s, water) or none.
#
# Usage: .venv/bin/python -m benchmarks.peer_sloshing [--method DFSPH] [--radius 0.025]
#            [--nu 1e-6] [--duration 3] [--max-dt 0.005] [--tilt-angle 1]
#            [--tilt-times 0.2 0.25 0.3] [--boundary volume]

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from benchmarks import peers

TILT_TIME = 0.2     # [s] as test_sloshing's and resolution.py's runs
TILT_ANGLE = 1.0    # [deg] the gravity pulse (see above: our amplitude, not our angle)
SLEW = 2.0          # [rad/s] config max_angular_speed
SAMPLE_DT = 1.0 / 60.0  # [s] the COM sampling (our rate_hz)
# Volume-map cells per support radius: peers.py's 2 h lost most of the 16k water through the
# floor (736 of 16,000 left at 3.5 s); one h keeps it.
MAP_CELL_H = 1.0
SLOSH_GAP_R = 1.0  # [r] its box grown by this on every side beyond ours


def tilt_angle_at(t: float, tilt_time: float, hold: float, angle: float) -> float:
    """Tilt [rad] of gravity about tank y at time t: slewed at SLEW to ``angle`` [deg] at
    tilt_time, back to 0 at tilt_time + hold (the slosh scene's orientation commands)."""
    a = math.radians(angle)
    if t < tilt_time:
        return 0.0
    up = min(a, SLEW * (t - tilt_time))
    t_down = tilt_time + hold
    if t < t_down:
        return up
    return max(0.0, up - SLEW * (t - t_down))


def case_of(radius: float, depth: float = 0.25, length: float = 1.0) -> dict[str, Any]:
    """The lattice of our still water: counts per axis and the first centre [m]."""
    d = 2.0 * radius
    counts = [int(round(length / d)), int(round(length / d)), int(round(depth / d))]
    return {'radius': radius, 'tank': [length, length, length],
            'centre': [length / 2, length / 2, length / 2], 'first': [radius] * 3,
            'counts': counts, 'n': counts[0] * counts[1] * counts[2]}


def scene_json(case: dict[str, Any], method: str, nu: float, max_dt: float,
               mesh: str) -> dict[str, Any]:
    """SPlisHSPlasH's scene file of the still water (peers.scene_json's box and block; the
    boundary case['boundary'], 'volume' or 'particles')."""
    job = dict(case, pbf_iterations=case.get('pbf_iterations', 3))
    scene = peers.scene_json(job, method, case.get('boundary', 'volume'), mesh, SLOSH_GAP_R)
    conf = scene['Configuration']
    h = 4.0 * case['radius']
    scene['RigidBodies'][0]['mapResolution'] = [
        max(4, int(math.ceil(g / (MAP_CELL_H * h)))) for g in scene['RigidBodies'][0]['scale']]
    conf.update(timeStepSize=max_dt, cflMaxTimeStepSize=max_dt, cflFactor=1.0)
    if method == 'DFSPH':
        conf['DFSPH'].update(maxError=0.05, maxErrorV=0.1)
    scene['Materials'][0].update(viscosityMethod=1 if nu > 0 else 0, viscosity=nu)
    return scene


def _worker(job_path: str) -> int:
    """Subprocess side: run, tilt gravity, sample the COM every 1/60 s, write t and x."""
    import numpy as np
    import pysplishsplash as sph

    job = json.loads(Path(job_path).read_text())
    case, folder = job['case'], Path(job['dir'])
    mesh = folder / 'box.obj'
    if not mesh.exists():
        mesh.write_text(''.join(f'v {x:g} {y:g} {z:g}\n' for x, y, z in peers._BOX_V)
                        + ''.join(f'f {a} {b} {c}\n' for a, b, c in peers._BOX_F))
    scene = folder / f"slosh_{job['method']}.json"
    scene.write_text(json.dumps(scene_json(case, job['method'], job['nu'], job['max_dt'],
                                           str(mesh)), indent=1))
    base = sph.Exec.SimulatorBase()
    base.init(sceneFile=str(scene), useGui=False, outputDir=str(folder / 'out'),
              initialPause=False, useCache=True, stopAt=job['t_end'])
    base.initSimulation()
    sim = sph.Simulation.getCurrent()
    tm = sph.TimeManager.getCurrent()
    fm = sim.getFluidModel(0)
    samples: list[tuple[float, float, float]] = []
    wall = [time.perf_counter(), 0]
    n0 = fm.numActiveParticles()

    def on_step() -> None:
        # gravity of the next step [t, t + dt] in the frame of a tank tilted by a about +y:
        # R^T (0, 0, -g)
        t, dt = tm.getTime(), tm.getTimeStepSize()
        a = tilt_angle_at(t + 0.5 * dt, job['tilt_time'], job['hold'], job['tilt_angle'])
        sim.setVec3ValueReal(sph.Simulation.GRAVITATION,
                             [9.81 * math.sin(a), 0.0, -9.81 * math.cos(a)])
        wall[1] += 1
        if t + 1e-9 >= len(samples) * SAMPLE_DT:
            n = fm.numActiveParticles()
            pos = np.array([fm.getPosition(i) for i in range(n)], dtype=np.float64)
            samples.append((t, float(pos[:, 0].mean()), float(pos[:, 2].mean())))

    base.setTimeStepCB(on_step)
    base.runSimulation()
    base.cleanup()
    out = {'n0': int(n0), 'n': int(fm.numActiveParticles()), 'steps': wall[1],
           'wall_s': time.perf_counter() - wall[0],
           't': [s[0] for s in samples], 'x': [s[1] for s in samples]}
    Path(job['result']).write_text(json.dumps(out))
    return 0


def run(method: str = 'DFSPH', radius: float = 0.025, nu: float = 1e-6, duration: float = 3.0,
        max_dt: float = 0.005, tilt_time: float = TILT_TIME, boundary: str = 'volume',
        tilt_angle: float = TILT_ANGLE) -> dict[str, Any]:
    """Run SPlisHSPlasH's ``method`` (one OpenMP thread: deterministic) on the sloshing case
    and fit its first mode. Its fluid block has no jitter; what stands in for our seeds is
    tilt_time (its block, 2 r off its walls, is still settling when the tilt starts, so a
    later tilt meets another state).

    Returns:
        method, n, steps, wall_s, dt_mean_s, period_s, period_theory_s (its L and h),
        period_error, damping_ratio, amplitude_m, fit_quality; or {'error': reason}.
    """
    from water_tank_sim.fluids import sloshing
    from water_tank_sim.scenes.water import SLOSH_HOLD

    why = peers.unavailable()
    if why is not None:
        return {'error': why}
    case = dict(case_of(radius), boundary=boundary)
    start = tilt_time + SLOSH_HOLD + sloshing.SETTLE_AFTER_LEVEL
    env = dict(os.environ, LD_PRELOAD=peers.gldispatch() or '', OMP_NUM_THREADS='1',
               OMP_PROC_BIND='false')
    root = str(Path(__file__).resolve().parents[1])
    env['PYTHONPATH'] = os.pathsep.join(filter(None, [root, env.get('PYTHONPATH')]))
    with tempfile.TemporaryDirectory() as tmp:
        job = {'case': case, 'method': method, 'nu': nu, 'max_dt': max_dt,
               'hold': SLOSH_HOLD, 'tilt_time': tilt_time, 'tilt_angle': tilt_angle,
               't_end': start + duration, 'dir': tmp,
               'result': str(Path(tmp) / 'result.json')}
        job_path = Path(tmp) / 'job.json'
        job_path.write_text(json.dumps(job))
        cmd = [sys.executable, '-m', 'benchmarks.peer_sloshing', '--worker', str(job_path)]
        proc = subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              text=True, timeout=3600)
        if proc.returncode != 0 or not Path(job['result']).exists():
            tail = ' '.join(proc.stderr.strip().splitlines()[-2:])
            return {'error': f'SPlisHSPlasH {method} exited {proc.returncode}: {tail}'}
        res = json.loads(Path(job['result']).read_text())
    import numpy as np

    t, x = np.asarray(res['t']), np.asarray(res['x'])
    length = 1.0 + 2.0 * SLOSH_GAP_R * radius
    depth = case['n'] * (2.0 * radius) ** 3 / length ** 2
    omega = sloshing.first_mode_omega(length, depth, 9.81)
    keep = t >= start - 1e-9
    fit = sloshing.fit_damped_cosine(t[keep], x[keep], omega)
    theory = 2 * math.pi / omega
    return {'method': method, 'boundary': boundary, 'n': res['n'], 'n_built': res['n0'],
            'nu': nu, 'max_dt': max_dt, 'tilt_time': tilt_time, 'tilt_angle': tilt_angle,
            'steps': res['steps'], 'wall_s': res['wall_s'],
            'dt_mean_s': float(t[-1]) / max(res['steps'], 1),
            'period_s': fit['period_s'], 'period_theory_s': theory,
            'period_error': fit['period_s'] / theory - 1.0,
            'damping_ratio': fit['damping_ratio'], 'amplitude_m': fit['amplitude'],
            'fit_quality': fit['fit_quality']}


def main(argv: list[str] | None = None) -> int:
    """Command line: one run, its measures printed as JSON."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--worker', help=argparse.SUPPRESS)
    ap.add_argument('--method', default='DFSPH', choices=sorted(peers.METHODS))
    ap.add_argument('--radius', type=float, default=0.025)
    ap.add_argument('--nu', type=float, default=1e-6, help='kinematic viscosity [m^2/s]')
    ap.add_argument('--duration', type=float, default=3.0, help='[s] of fitted ring-down')
    ap.add_argument('--max-dt', type=float, default=0.005, help='[s] its CFL cap')
    ap.add_argument('--tilt-angle', type=float, default=TILT_ANGLE, help='[deg] the pulse')
    ap.add_argument('--boundary', default='volume', choices=sorted(peers.BOUNDARIES))
    ap.add_argument('--tilt-times', type=float, nargs='+', default=[TILT_TIME],
                    help='[s] one run each (the stand-in for seeds); mean and scatter printed')
    args = ap.parse_args(argv)
    if args.worker:
        return _worker(args.worker)
    runs = [run(args.method, args.radius, args.nu, args.duration, args.max_dt, t, args.boundary,
                args.tilt_angle) for t in args.tilt_times]
    for r in runs:
        print(json.dumps(r))
    ok = [r for r in runs if 'error' not in r]
    if len(ok) > 1:
        import numpy as np

        z = np.array([r['damping_ratio'] for r in ok])
        p = np.array([r['period_error'] for r in ok])
        amp = np.array([r['amplitude_m'] for r in ok])
        print(json.dumps({'method': args.method, 'n': ok[0]['n'], 'runs': len(ok),
                          'amplitude_m': float(amp.mean()),
                          'damping_ratio': float(z.mean()),
                          'damping_ratio_std': float(z.std(ddof=1)),
                          'period_error': float(p.mean()),
                          'period_error_std': float(p.std(ddof=1))}))
    return 0 if len(ok) == len(runs) else 1


if __name__ == '__main__':
    sys.exit(main())
