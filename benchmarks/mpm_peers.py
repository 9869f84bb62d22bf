"""Particle-grid and robotics peers on our dam break: Taichi's MLS-MPM, Genesis's SPH and MPM,
Mantaflow; each peer in a subprocess, its particles measured as ours are."""

# Issue 32 (part 3). The case is our scene dam_break at a radius r (tank 1.2 x 0.3 x 0.6 m,
# a column a = 0.2 m wide and 2a high against the -x wall over the full width, the lattice of
# spacing d = 2 r): every peer starts from the same centres (Taichi from our jittered ones,
# Genesis from its regular sampler on our column box: the same lattice without the jitter),
# gravity 9.81 m/s^2 along -z, rest density 1000 kg/m^3. Grid cells: our flip's, two
# spacings (cfg.flip_cell_ratio; the z cell of its grid, which divides this box on every axis:
# 48 x 12 x 24 cells at r 6.25 mm, 96 x 24 x 48 at 3.107 mm where flip's x cell is 1 % shorter,
# 97 cells). Sim time: ticks of 1/60 s; [0, T0_TICKS) untimed (Numba / LLVM compile and the
# release), the window [T0_TICKS, END_TICKS) timed in wall seconds of stepping only (positions
# are copied out between ticks, outside the timing). After every tick the particles' front
# and column height are measured by measures.dam_break_extents (medians over strips, as our
# resolution study) and compared with Martin & Moyce (1952) by dambreak.compare; the row also
# gives the front at FRONT_TICK (0.3 s, T = t sqrt(2 g / a) = 2.97) against theirs there.
# Each peer runs in its own subprocess and interpreter (--peer-python: Genesis pulls torch and
# wants its own venv), threads pinned (Taichi cpu_max_num_threads, Genesis QD_NUM_THREADS,
# OMP_NUM_THREADS for both), so a crash or a missing package is a row with the reason.

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

T0_TICKS = 3      # 0.05 s at 60 Hz: peers.T0, the column released and falling
END_TICKS = 21    # 0.35 s: T = 3.47, past Martin & Moyce's last front point (3.33)
FRONT_TICK = 18   # 0.3 s: the fixed time of the front column
# [m] particle radius per count of the scene's lattice (1536: its default, for the tests)
RADII = {1536: 0.0125, 12_288: 0.00625, 98_304: 0.003107}
SIZES = (12_288, 98_304)  # the benchmark's counts
TIMEOUT_S = 1200.0
TARGET = 5.0      # ours / the fastest peer in sim s per wall s, at least (issue 32)


class Peer(NamedTuple):
    """One peer: who and what method, the worker module, the package its import needs and how
    to install it."""

    who: str
    method: str
    module: str
    package: str
    install: str


PEERS = {
    'taichi_mpm': Peer('Taichi', 'MLS-MPM (mpm3d)', 'benchmarks.taichi_mpm', 'taichi',
                       "pip install taichi (or -e '.[peers]')"),
    'genesis_sph': Peer('Genesis', 'SPH (WCSPH)', 'benchmarks.genesis_dam', 'genesis',
                        'pip install genesis-world torch (own venv; --peer-python '
                        'genesis=PATH)'),
    'genesis_mpm': Peer('Genesis', 'MPM liquid', 'benchmarks.genesis_dam', 'genesis',
                        'pip install genesis-world torch (own venv; --peer-python '
                        'genesis=PATH)'),
}
# Not run: the Mantaflow of the bpy wheel cannot bake a liquid domain here (its row says why).
MANTAFLOW = {'who': 'Mantaflow', 'method': 'FLIP (Blender liquid domain)', 'version': 'bpy 5.0.1',
             'note': ("not run: bpy 5.0.1's bpy.ops.fluid.bake_all() of a liquid domain fails in "
                      "its Mantaflow scripts (\"'LevelsetGrid' object has no attribute "
                      "'setConst'\", \"'BasicParticleSystem' object has no attribute 'create'\") "
                      "and aborts (Manta::Error: can't clean grid cache); no frame is baked")}
DIFFERENCES = (
    'Same for all: our dam break lattice (12,288 or 98,304 particles), tank 1.2 x 0.3 x 0.6 m, '
    'g 9.81, rest density 1000, window 0.05-0.35 s, the same front / height measure. Ours: '
    'flip (APIC, MAC grid of 2 spacings, pressure projection, grid CFL 2 cells a substep), '
    'float64. Taichi: mpm3d\'s weakly compressible MLS-MPM (c 20 m/s, dt 0.256 dx / c: 53 / 105 '
    'substeps a tick), cubic cells of our cell size, our walls on its nodes, float32. Genesis '
    '1.4: its tutorials\' SPH (WCSPH, c ~19 m/s, dt 0.04 s/m x d) with centre-clamp walls 0.99 '
    'r inside ours, and MPM liquid (c ~17 m/s, dt 0.0256 s/m x dx) on our cells, float32, '
    'its regular sampler on our lattice.')


def dam_case(sim: Any, directory: str) -> dict[str, Any]:
    """The peers' description of the dam break ``sim`` was built with, at t = 0 (plain JSON;
    its initial positions [m, from the tank's low corner, tank axes] saved to directory)."""
    from water_tank_sim.scenes.water import tank_box

    from benchmarks import peers

    cfg = sim.cfg
    lo, hi = tank_box(sim)
    base = peers.dam_case(sim, 0.0, 0.0, directory)
    pos = sim.tank.to_tank(sim.state.pos[:sim.state.n]) - lo
    Path(directory).mkdir(parents=True, exist_ok=True)
    path = str(Path(directory) / 'positions.npy')
    np.save(path, pos)
    grid = getattr(sim.fluid, 'grid', None)
    h = ([float(x) for x in grid.h] if grid is not None
         else [cfg.flip_cell_ratio * 2.0 * cfg.radius] * 3)
    dims = [int(x) for x in grid.dims] if grid is not None else []
    return {'radius': cfg.radius, 'spacing': 2.0 * cfg.radius, 'a': cfg.dam_width,
            'tank': [float(x) for x in hi - lo], 'counts': base['counts'], 'n': int(sim.state.n),
            'gravity': cfg.gravity, 'rate_hz': cfg.rate_hz, 't0_ticks': T0_TICKS,
            'end_ticks': END_TICKS, 'positions': path, 'cell_m': h[2], 'ours_h': h,
            'ours_dims': dims, 'dir': directory}


def measure(case: dict[str, Any], snaps: np.ndarray) -> dict[str, Any]:
    """Front and column height after every tick of ``snaps`` (ticks + 1, n, 3) [m, from the
    tank's low corner] against Martin & Moyce (dambreak.compare; nan unless the run reached
    END_TICKS), the front at FRONT_TICK (nan if the run stopped before) and the fraction of
    particles inside the tank at the end."""
    from water_tank_sim.fluids import dambreak, measures

    lo = np.zeros(3)
    hi = np.asarray(case['tank'])
    a, g = case['a'], case['gravity']
    ext = [measures.dam_break_extents(p.astype(np.float64), lo, hi, case['spacing'])
           for p in snaps[1:]]
    t = np.arange(1, len(snaps)) / case['rate_hz']
    front = np.array([e['front_position_m'] for e in ext])
    height = np.array([e['column_height_m'] for e in ext])
    out = dambreak.compare(t, front, height, a, g)
    if len(front) < case['end_ticks']:  # a capped run covers the first points only: no verdict
        out['front_exp_err'] = out['height_exp_err'] = math.nan
    t_f = FRONT_TICK / case['rate_hz']
    exp_t, exp_z = dambreak.experiment()['front']
    z_mm = float(np.interp(t_f * math.sqrt(2 * g / a), exp_t, exp_z))
    z = float(front[FRONT_TICK - 1] / a) if len(front) >= FRONT_TICK else math.nan
    last = snaps[-1]
    inside = np.all((last >= lo) & (last <= hi), axis=1) & np.all(np.isfinite(last), axis=1)
    return {'front_m': z * a, 'front_Z': z, 'mm_Z': z_mm, 'front_err': z / z_mm - 1.0,
            'front_exp_err': out['front_exp_err'], 'height_exp_err': out['height_exp_err'],
            'contained': float(inside.mean())}


def peer_python(name: str, pythons: dict[str, str]) -> str:
    """The interpreter of peer ``name``: pythons[name], else pythons of its package's stem
    ('taichi', 'genesis'), else this one."""
    stem = name.split('_')[0]
    return pythons.get(name) or pythons.get(stem) or sys.executable


def unavailable(name: str, python: str) -> str | None:
    """Why peer ``name`` cannot run with ``python`` (what to install), or None if it can."""
    peer = PEERS[name]
    probe = ('import importlib.util, sys; '
             f'sys.exit(importlib.util.find_spec({peer.package!r}) is None)')
    try:
        ok = subprocess.run([python, '-c', probe], capture_output=True, timeout=60).returncode
    except (OSError, subprocess.SubprocessError) as exc:
        return f'{python}: {exc}'
    return None if ok == 0 else f'{peer.package} not importable by {python}: {peer.install}'


def reason(stderr: str) -> str:
    """The line of a child's stderr that says what failed: the last 'SomeError: ...' line,
    else the last non-empty one (terminal colour codes removed, at most 300 characters)."""
    lines = [re.sub(r'\x1b\[[0-9;]*m', '', x).strip() for x in stderr.splitlines()]
    lines = [x for x in lines if x]
    said = [x for x in lines if re.match(r'^[\w.]*(Error|Exception)\b', x)]
    return (said or lines or ['(no output)'])[-1][:300]


def run_peer(name: str, case: dict[str, Any], threads: int, python: str,
             cap_s: float = math.inf, timeout: float = TIMEOUT_S) -> dict[str, Any]:
    """Run peer ``name`` on ``case`` with ``threads`` threads in a subprocess of ``python``,
    its timed window stopped after the tick that takes it past ``cap_s`` wall seconds.

    Returns:
        version, ticks (timed), tick_wall_s, steps, dt_mean_s, sim_s, wall_s, setup_s (build,
        compile, [0, t0]), sim_per_wall and measure()'s keys; or {'error': reason}.
    """
    why = unavailable(name, python)
    if why is not None:
        return {'error': why}
    peer = PEERS[name]
    root = str(Path(__file__).resolve().parents[1])
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), QD_NUM_THREADS=str(threads),
               PYTHONPATH=os.pathsep.join(filter(None, [root, os.environ.get('PYTHONPATH')])))
    with tempfile.TemporaryDirectory(dir=case['dir']) as tmp:
        job = Path(tmp) / 'job.json'
        result = Path(tmp) / 'result.json'
        snaps = Path(tmp) / 'snaps.npy'
        job.write_text(json.dumps({'case': case, 'threads': threads, 'result': str(result),
                                   'snapshots': str(snaps), 'cap_s': cap_s,
                                   'method': peer.method.split()[0]}))
        try:
            proc = subprocess.run([python, '-m', peer.module, str(job)], env=env, cwd=tmp,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                  text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            return {'error': f'{peer.who} {peer.method} timed out after {timeout:.0f} s'}
        if proc.returncode != 0 or not result.exists():
            return {'error': f'{peer.who} {peer.method} exited {proc.returncode}: '
                             + reason(proc.stderr)}
        out = json.loads(result.read_text())
        out.update(measure(case, np.load(snaps)))
    out['sim_per_wall'] = out['sim_s'] / out['wall_s'] if out['wall_s'] > 0 else math.nan
    return out


def run_ours(sim0: Any, case: dict[str, Any], threads: int) -> dict[str, Any]:
    """Our run of the case from a copy of ``sim0`` (at t = 0) with ``threads`` Numba threads:
    the same tick loop (peer_loop.run_ticks, no cap), timing and measures as a peer's."""
    import copy

    from water_tank_sim.scenes.water import tank_box

    from benchmarks import peer_loop

    w0 = time.perf_counter()
    sim = copy.deepcopy(sim0)
    sim.threads = threads
    lo, _ = tank_box(sim)
    subs: list[int] = []

    def tick() -> None:
        sim.step()
        subs.append(sim.last_substeps)

    def positions() -> np.ndarray:
        return sim.tank.to_tank(sim.state.pos[:sim.state.n]) - lo

    run = peer_loop.run_ticks(tick, positions, case, math.inf, w0)
    steps = sum(subs[case['t0_ticks']:])
    out = {'steps': steps, 'dt_mean_s': run['sim_s'] / steps, 'sim_per_wall':
           run['sim_s'] / run['wall_s'], **measure(case, run.pop('snaps')), **run}
    return out


def matched(ours: dict[str, Any], ticks: int, rate_hz: float) -> float:
    """Our sim s per wall s over the first ``ticks`` timed ticks (those a capped peer ran)."""
    return ticks / rate_hz / sum(ours['tick_wall_s'][:ticks])


def _cells(case: dict[str, Any], name: str) -> str:
    """The grid's cells inside our walls (x, y, z) of 'ours' or peer ``name`` ('' for SPH)."""
    if name == 'ours':
        return 'x'.join(str(d) for d in case['ours_dims'])
    if 'SPH' in PEERS[name].method:
        return ''
    return 'x'.join(str(int(round(t / case['cell_m']))) for t in case['tank'])


def bench(counts: list[int], threads: tuple[int, ...] = (1, 2),
          names: tuple[str, ...] = tuple(PEERS), pythons: dict[str, str] | None = None,
          cap_s: float = math.inf, workdir: str | None = None) -> list[dict[str, Any]]:
    """The dam break at each particle count of ``counts`` (keys of RADII): per thread count
    ours, a peer, ours, the next peer, ... (interleaved), then the Mantaflow row. Each peer's
    timed window stops after the tick that takes it past ``cap_s`` wall seconds.

    Returns:
        rows: who, method, version, threads, n, cells, sim_per_wall, ours_over (peer rows: the
        ours run just before, over the ticks the peer ran, over this peer), over_fastest and
        target (ours rows: over the fastest peer at the same n and threads), the timing and
        measure() keys, note.
    """
    import numba

    from water_tank_sim.config import make_config
    from water_tank_sim.simulator import Simulator

    pythons = pythons or {}
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        for n in counts:
            sim0 = Simulator(make_config({'scene': 'dam_break', 'radius': RADII[n],
                                          'max_particles': 2 * n, 'max_substeps': 1024}))
            case = dam_case(sim0, str(Path(tmp) / f'n{n}'))
            for th in threads:
                group: list[dict[str, Any]] = []
                for name in names:
                    ours = {'who': 'ours', 'method': sim0.fluid.name, 'version':
                            f'numba {numba.__version__}', 'threads': th, 'n': case['n'],
                            'cells': _cells(case, 'ours'), **run_ours(sim0, case, th)}
                    peer = PEERS[name]
                    res = run_peer(name, case, th, peer_python(name, pythons), cap_s)
                    row = {'who': peer.who, 'method': peer.method, 'threads': th,
                           'n': case['n'], 'cells': _cells(case, name)}
                    if 'error' in res:
                        row['note'] = res['error']
                    else:
                        row.update(res)
                        row['ours_over'] = (matched(ours, res['ticks'], case['rate_hz'])
                                            / res['sim_per_wall'])
                    group += [ours, row]
                done = [r for r in group if r['who'] != 'ours' and 'sim_per_wall' in r]
                fastest = max(done, key=lambda r: r['sim_per_wall'], default=None)
                for r in group:
                    if r['who'] == 'ours' and fastest is not None:
                        ratio = (matched(r, fastest['ticks'], case['rate_hz'])
                                 / fastest['sim_per_wall'])
                        r['over_fastest'] = ratio
                        r['target'] = f'>= {TARGET:g}x: ' + (
                            'met' if ratio >= TARGET else f'{ratio / TARGET:.2f} of it')
                for r in group:
                    r.pop('tick_wall_s', None)
                rows += group
            rows.append({**MANTAFLOW, 'n': case['n']})
    return rows


COLS = ['who', 'method', 'version', 'threads', 'n', 'cells', 'sim_per_wall', 'ours_over',
        'over_fastest', 'target', 'ticks', 'steps', 'dt_mean_s', 'wall_s', 'setup_s', 'front_m',
        'front_Z', 'mm_Z', 'front_err', 'front_exp_err', 'height_exp_err', 'contained', 'note']
