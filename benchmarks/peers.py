"""SPlisHSPlasH (pysplishsplash, its PBF and DFSPH) on our dam break, run in a subprocess."""

# The peer of issue 18: the same dam break as ours (tank, column a x 2a, particle radius and
# the very lattice of particle centres, so the same particle count), headless, each method in
# its own subprocess so that
#   - LD_PRELOAD can be set: the pysplishsplash 2.19 wheel segfaults on import unless the
#     system libGLdispatch.so.0 (Debian/Ubuntu package libglvnd0) is loaded first;
#   - OMP_NUM_THREADS pins its OpenMP threads to the count our Numba run uses;
#   - a crash of the peer cannot take the benchmark down (the row says what happened).
# What is the same: gravity 9.81 m/s^2 along -z, rest density 1000 kg/m^3, particle radius r,
# support radius 4 r (our h = 2 d = 4 r), the lattice of centres (spacing 2 r, first centres r
# from our walls), the warm-up to t0 and the measured window [t0, t0 + window] of sim time.
# What differs (printed with the rows, see DIFFERENCES):
#   - walls: its boundary is a volume map (Bender et al. 2019) of a box mesh, or with
#     boundary='particles' Akinci et al. 2012 boundary particles; ours are analytic planes.
#     Its box is ours grown by WALL_GAP_R r on every side, so our lattice stands 3 r off its
#     walls (ours: r). Nearer, its first step pushes the layers at the walls by a distance
#     about fixed in metres (whatever the step), its CFL rule does not see that velocity, and
#     the next step explodes once the particles are small: at r 3 mm (98k) from a gap of r or
#     2 r, not at 7 mm (9k); from 3 r neither (docs/decisions.md). The column thus drops r onto
#     its floor and its tank is 4 r longer per axis than ours.
#   - time step: its CFL rule, dt = 0.4 d / v_max, capped at 5 ms (its DamBreakModel.json);
#     ours: cfg.substeps per 1/60 s tick, more when the CFL rule (cfl radii per substep) asks.
#   - precision: the wheel is built with float32 (Real = float); ours float64.
#   - its viscosity: 'Standard' 0.01 (its dam break's); ours XSPH (cfg.viscosity). Its PBF
#     runs exactly our cfg.pbf_iterations per step (equal work per step); its DFSPH its own
#     dam break tolerances (density 0.05 %, divergence 0.1 %, at least 2 iterations).
#   - its neighbour search is CompactNSearch with z-order sorting; no spawn jitter.

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

PACKAGE = 'pysplishsplash'
VERSION = '2.19'
INSTALL = ("pip install -e '.[peers]' (pysplishsplash 2.19; or .venv/bin/pip install "
           "'pysplishsplash==2.19.*'); its import needs the system libGLdispatch.so.0 "
           '(Debian/Ubuntu: apt-get install libglvnd0)')
METHODS = {'PBF': 2, 'DFSPH': 4}            # its simulationMethod enum
BOUNDARIES = {'volume': 2, 'particles': 0}  # Bender2019 volume maps, Akinci2012 particles
DIFFERENCES = (
    'SPlisHSPlasH: walls a volume map of a box mesh (Bender 2019), the box ours grown by 2r per '
    'side (its fluid stands 3r off its walls, ours r; same centres); CFL dt = 0.4 d / v_max '
    'capped at 5 ms; float32; Standard viscosity 0.01; PBF at our pbf_iterations per step, '
    'DFSPH at its dam-break tolerances; OpenMP threads pinned like ours.')
# Volume-map cells per support radius: a finer map costs seconds to minutes to build (once per
# size: cached in the run's scene directory) and does not change the step's cost.
MAP_CELL_H = 2.0
WALL_GAP_R = 2.0  # [r] its box grown by this on every side beyond ours (see the top)
T0 = 0.05  # [s] the warm-up: the column released and falling, as bench_steps' fluid ticks

# The OBJ box of the library's own UnitBox.obj: unit cube at the origin, outward faces.
_BOX_V = ((-.5, -.5, .5), (.5, -.5, .5), (-.5, .5, .5), (.5, .5, .5), (-.5, .5, -.5),
          (.5, .5, -.5), (-.5, -.5, -.5), (.5, -.5, -.5))
_BOX_F = ((1, 2, 3), (3, 2, 4), (3, 4, 5), (5, 4, 6), (5, 6, 7), (7, 6, 8), (7, 8, 1),
          (1, 8, 2), (2, 8, 4), (4, 8, 6), (7, 1, 5), (5, 1, 3))


def gldispatch() -> str | None:
    """Path of the system libGLdispatch.so.0 (for LD_PRELOAD), or None if there is none."""
    try:
        out = subprocess.run(['ldconfig', '-p'], capture_output=True, text=True,
                             timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        out = ''
    for line in out.splitlines():
        if 'libGLdispatch.so.0' in line and 'x86-64' in line and '=>' in line:
            return line.split('=>')[1].strip()
    for p in ('/lib/x86_64-linux-gnu/libGLdispatch.so.0',
              '/usr/lib/x86_64-linux-gnu/libGLdispatch.so.0', '/usr/lib64/libGLdispatch.so.0'):
        if os.path.exists(p):
            return p
    return None


def unavailable() -> str | None:
    """Why the peer cannot run here (a sentence saying how to fix it), or None if it can."""
    import importlib.util

    if importlib.util.find_spec(PACKAGE) is None:
        return f'{PACKAGE} not installed: {INSTALL}'
    if gldispatch() is None:
        return f'libGLdispatch.so.0 not found: {INSTALL}'
    return None


def dam_case(sim: Any, t0: float, window: float, directory: str) -> dict[str, Any]:
    """The peer's description of the dam break ``sim`` was populated with (plain JSON).

    Args:
        sim: our Simulator of the dam_break scene (any model), before or after stepping.
        t0: sim time [s] the measured window starts at.
        window: sim time [s] measured.
        directory: where the scene, its box mesh and its boundary cache are written (share one
            per size between methods and thread counts: the volume map is built once).

    Returns:
        radius [m], tank (3,) inner size [m], first (3,) lattice centre [m, tank frame], counts
        (3,) lattice points per axis, n their product, pbf_iterations, t0, window, dir.
    """
    from water_tank_sim.scenes.water import tank_box

    cfg = sim.cfg
    r = cfg.radius
    d = 2.0 * r
    lo, hi = tank_box(sim)
    top = hi.copy()
    top[0] = min(hi[0], lo[0] + cfg.dam_width)
    top[2] = min(hi[2], lo[2] + 2.0 * cfg.dam_width)
    counts = [int(math.floor((top[a] - lo[a]) / d + 1e-9)) for a in range(3)]
    return {'radius': r, 'tank': [float(x) for x in hi - lo],
            'centre': [float(x) for x in (hi + lo) / 2], 'first': [float(x) + r for x in lo],
            'counts': counts, 'n': counts[0] * counts[1] * counts[2],
            'pbf_iterations': int(cfg.pbf_iterations), 't0': t0, 'window': window,
            'dir': directory}


def scene_json(case: dict[str, Any], method: str, boundary: str, mesh: str,
               gap_r: float = WALL_GAP_R) -> dict[str, Any]:
    """The SPlisHSPlasH scene file of ``case`` (z up, SI units); its box is ours grown by
    ``gap_r`` radii on every side."""
    r = case['radius']
    d = 2.0 * r
    h = 4.0 * r
    grown = [t + 2.0 * gap_r * r for t in case['tank']]
    # Its regular fluid block puts count = L / d - 1 centres from start + d, every d: start one
    # spacing before our first centre and end one after our last gives our lattice exactly.
    start = [f - d for f in case['first']]
    end = [f + k * d for f, k in zip(case['first'], case['counts'])]
    config: dict[str, Any] = {
        'particleRadius': r, 'simulationMethod': METHODS[method],
        'gravitation': [0.0, 0.0, -9.81], 'timeStepSize': 0.005, 'cflMethod': 1,
        'cflFactor': 1.0, 'cflMaxTimeStepSize': 0.005,
        'boundaryHandlingMethod': BOUNDARIES[boundary], 'enableZSort': True}
    if method == 'PBF':
        config['PBF'] = {'minIterations': case['pbf_iterations'],
                         'maxIterations': case['pbf_iterations'], 'maxError': 0.01}
    else:
        config['DFSPH'] = {'minIterations': 2, 'maxIterations': 100, 'maxError': 0.05,
                           'maxIterationsV': 100, 'maxErrorV': 0.1,
                           'enableDivergenceSolver': True}
    res = [max(4, int(math.ceil(g / (MAP_CELL_H * h)))) for g in grown]
    return {
        'Configuration': config,
        'Materials': [{'id': 'Fluid', 'density0': 1000.0, 'viscosityMethod': 1,
                       'viscosity': 0.01}],
        'RigidBodies': [{'geometryFile': mesh, 'translation': case['centre'],
                         'rotationAxis': [1, 0, 0], 'rotationAngle': 0, 'scale': grown,
                         'isDynamic': False, 'isWall': True, 'mapInvert': True,
                         'mapThickness': 0.0, 'mapResolution': res,
                         'color': [0.1, 0.4, 0.6, 1.0]}],
        'FluidBlocks': [{'denseMode': 0, 'start': start, 'end': end,
                         'translation': [0, 0, 0], 'scale': [1, 1, 1]}],
    }


def _worker(case_path: str) -> int:
    """Subprocess side: build, warm up to t0, time [t0, t0 + window], write the result."""
    import numpy as np
    import pysplishsplash as sph

    job = json.loads(Path(case_path).read_text())
    case, method, boundary = job['case'], job['method'], job['boundary']
    folder = Path(case['dir'])
    mesh = folder / 'box.obj'
    if not mesh.exists():
        mesh.write_text(''.join(f'v {x:g} {y:g} {z:g}\n' for x, y, z in _BOX_V)
                        + ''.join(f'f {a} {b} {c}\n' for a, b, c in _BOX_F))
    scene = folder / f'{method}_{boundary}.json'
    desc = scene_json(case, method, boundary, str(mesh))
    scene.write_text(json.dumps(desc, indent=1))
    t_end = case['t0'] + case['window']
    w0 = time.perf_counter()
    base = sph.Exec.SimulatorBase()
    base.init(sceneFile=str(scene), useGui=False, outputDir=str(folder / 'out'),
              initialPause=False, useCache=True, stopAt=t_end)
    base.initSimulation()
    tm = sph.TimeManager.getCurrent()
    marks: list[tuple[float, float]] = []
    base.setTimeStepCB(lambda: marks.append((time.perf_counter(), tm.getTime())))
    base.runSimulation()
    fm = sph.Simulation.getCurrent().getFluidModel(0)
    n = fm.numActiveParticles()
    pos = np.array([fm.getPosition(i) for i in range(n)], dtype=np.float64)
    base.cleanup()
    win = [m for m in marks if m[1] >= case['t0'] - 1e-9]
    box = desc['RigidBodies'][0]  # its walls: the box the scene file gave it
    lo = np.asarray(box['translation']) - np.asarray(box['scale']) / 2
    hi = lo + np.asarray(box['scale'])
    inside = np.all((pos >= lo) & (pos <= hi), axis=1) & np.all(np.isfinite(pos), axis=1)
    out = {'n': int(n), 'steps': len(win) - 1, 'sim_s': win[-1][1] - win[0][1],
           'wall_s': win[-1][0] - win[0][0], 'setup_s': win[0][0] - w0,
           'contained': float(inside.mean()),
           # the surge front as dam_measures states it: largest x + d/2 from our -x wall
           'front_m': float(np.percentile(pos[:, 0], 99.5) + case['radius']
                            - (case['centre'][0] - case['tank'][0] / 2))}
    out['dt_mean_s'] = out['sim_s'] / max(out['steps'], 1)
    Path(job['result']).write_text(json.dumps(out))
    return 0


def run(case: dict[str, Any], method: str, threads: int, boundary: str = 'volume',
        timeout: float = 1800.0) -> dict[str, Any]:
    """Run SPlisHSPlasH's ``method`` ('PBF' or 'DFSPH') on ``case`` with ``threads`` OpenMP
    threads in a subprocess (LD_PRELOAD the system libGLdispatch.so.0).

    Returns:
        n, steps, sim_s and wall_s of the window (sim_per_wall = their ratio), setup_s (build,
        boundary map, warm-up), dt_mean_s, contained (fraction inside its box), front_m (the
        surge front at the end [m from our -x wall]); or {'error': reason} if it could not run.
    """
    why = unavailable()
    if why is not None:
        return {'error': why}
    env = dict(os.environ, LD_PRELOAD=gldispatch() or '', OMP_NUM_THREADS=str(threads),
               OMP_PROC_BIND='false')
    Path(case['dir']).mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        job = Path(tmp) / 'job.json'
        result = Path(tmp) / 'result.json'
        job.write_text(json.dumps({'case': case, 'method': method, 'boundary': boundary,
                                   'result': str(result)}))
        try:
            # benchmarks/ is not installed: the child finds it where this module is.
            root = str(Path(__file__).resolve().parents[1])
            env['PYTHONPATH'] = os.pathsep.join(filter(None, [root, env.get('PYTHONPATH')]))
            proc = subprocess.run([sys.executable, '-m', __name__, str(job)], env=env,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                  text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            return {'error': f'SPlisHSPlasH {method} timed out after {timeout:.0f} s'}
        if proc.returncode != 0 or not result.exists():
            tail = ' '.join(proc.stderr.strip().splitlines()[-2:])
            return {'error': f'SPlisHSPlasH {method} exited {proc.returncode}: {tail}'}
        out = json.loads(result.read_text())
    out['sim_per_wall'] = out['sim_s'] / out['wall_s'] if out['wall_s'] > 0 else math.nan
    return out


if __name__ == '__main__':
    sys.exit(_worker(sys.argv[1]))
