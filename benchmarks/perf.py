"""Performance benchmark: neighbour search vs cKDTree, full steps by stage, the memory floor."""

# Everything is measured side by side in one run and reported as ratios, because this machine
# is shared and noisy: a ratio of two timings taken a second apart survives load that makes
# either timing alone meaningless. Each timing is the best of `repeat` runs after a warm-up
# (Numba compile and cache load excluded): 7 for the search, 3 for the ticks.
#   search   N uniform points in a unit cube, r such that each has ~10 neighbours within 2r;
#            octree.pairs as the simulator calls it (equal radii: the uniform cell grid) and the
#            general multi-level tree vs scipy cKDTree(points).query_pairs(2r) (build + query,
#            ndarray output) and, at 10k, a chunked numpy brute force; the pair sets must be
#            identical.
#   step     one tick of a ball scene (cube_drop lattice, landing on the floor and resting as a
#            pile) and of each fluid model (dam break) at N particles, split by stage, with 1
#            and 2 Numba threads; a step is one substep (tick / substeps); ratios to cKDTree's
#            search time at the same N from the same run. At 1M only the balls.
#   floor    a Numba stream triad gives this machine's memory bandwidth; the floor of a tick is
#            the bytes it must touch (positions and velocities read and written, radius and
#            mass read, once per substep: 112 B per particle per substep) over that bandwidth.
#   node     building + serialising the PointCloud2 (what the node adds per tick when someone
#            listens) as a fraction of the tick, and the tick time at 20k balls vs 1/60 s.
#   start-up time from launching the node to its first cloud, with an empty and a warm Numba
#            cache (separate processes; DDS confined to this machine).
#   peers    simulated seconds per wall second of the dam break (our fluid models and
#            SPlisHSPlasH's PBF and DFSPH, peers.py) over the same window of sim time after the
#            same warm-up, interleaved model by model at 1 and 2 threads; ratios ours / theirs.
#            Our runs start from one copy of the warmed-up state per thread count.
#   water    the real-time factor at 60 Hz of the water scenes as they are configured at run
#            time (their model and defaults; only the radius scaled to the particle count):
#            tilt still and sloshing, dam break; (1/60 s) / (median tick + cloud).
#   mpm_peers    the dam break at 12,288 (and 98,304) particles in sim seconds per wall second
#            and its front against Martin & Moyce: ours (flip) and Taichi's MLS-MPM, Genesis's
#            SPH and MPM liquids (mpm_peers.py; each in a subprocess of its own interpreter,
#            --peer-python), interleaved (ours, a peer, ours, the next) at 1 and 2 threads.
#   balls_peers  simulated seconds per wall second of our cube_drop ball scene (k^3 balls,
#            default 10^3) and of MuJoCo and PyBullet on the same centres (ball_peers.py), by
#            phase (falling, level, tilting 30 deg, tilted), interleaved phase by phase (ours,
#            then each peer, each peer a live subprocess), 1 thread each, each capped in wall
#            time; then the rest speeds (90th percentile, max) over the last 0.5 s and the
#            centre of mass drift over the last 1 s.

from __future__ import annotations

import argparse
import copy
import csv
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numba as nb
import numpy as np

from water_tank_sim import heap, octree, scenes
from water_tank_sim.config import make_config
from water_tank_sim.fluids.names import MODEL_SUFFIX, scene_name
from water_tank_sim.quaternion import quat_from_axis_angle
from water_tank_sim.simulator import Simulator
from benchmarks import ball_peers, mpm_peers, peers

BYTES_PER_PARTICLE_SUBSTEP = 112


def _best(fn, repeat: int) -> tuple[float, object]:
    out = fn()  # warm-up
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def _points(n: int, seed: int = 0) -> tuple[np.ndarray, float]:
    rng = np.random.default_rng(seed)
    r = 0.5 * (10.0 / (n * 4.0 / 3.0 * math.pi)) ** (1.0 / 3.0)
    return rng.random((n, 3)), r


def _sorted_pairs(pi: np.ndarray, pj: np.ndarray) -> np.ndarray:
    a = np.stack([np.minimum(pi, pj), np.maximum(pi, pj)], axis=1).astype(np.int64)
    return a[np.lexsort((a[:, 1], a[:, 0]))]


def _brute(pos: np.ndarray, r: float) -> np.ndarray:
    out = []
    n = len(pos)
    for a in range(0, n, 1024):
        d2 = ((pos[a:a + 1024, None, :] - pos[None, :, :]) ** 2).sum(-1)
        ii, jj = np.nonzero(d2 < (2 * r) ** 2)
        keep = jj > ii + a
        out.append(np.stack([ii[keep] + a, jj[keep]], axis=1))
    return np.concatenate(out)


def bench_search(sizes: list[int], repeat: int) -> list[dict]:
    """The project's search vs cKDTree (and brute force at <= 10k) on the standard uniform set.

    ``octree_s`` is octree.pairs as the simulator calls it (equal radii dispatch to the uniform
    cell grid, unsorted output like cKDTree's ndarray); ``tree_s`` forces the general
    multi-level tree on the same points.
    """
    from scipy.spatial import cKDTree

    rows = []
    for n in sizes:
        pos, r = _points(n)
        rad = np.full(n, r)
        t_oct, (pi, pj) = _best(lambda: octree.pairs(pos, rad, n, sort=False), repeat)
        octree.GRID = False
        try:
            t_tree, (ti, tj) = _best(lambda: octree.pairs(pos, rad, n), repeat)
        finally:
            octree.GRID = True
        t_kd, kd = _best(lambda: cKDTree(pos).query_pairs(2 * r, output_type='ndarray'),
                         repeat)
        ours = _sorted_pairs(pi, pj)
        ref = _sorted_pairs(kd[:, 0], kd[:, 1])
        same = (ours.shape == ref.shape and bool(np.array_equal(ours, ref))
                and bool(np.array_equal(_sorted_pairs(ti, tj), ref)))
        row = {'n': n, 'pairs': len(ours), 'octree_s': t_oct, 'tree_s': t_tree,
               'ckdtree_s': t_kd, 'speedup': t_kd / t_oct, 'identical': same}
        if n <= 10000:
            t_bf, bf = _best(lambda: _brute(pos, r), 1)
            row['brute_s'] = t_bf
            row['identical'] = same and bool(np.array_equal(ours, _sorted_pairs(bf[:, 0],
                                                                                bf[:, 1])))
        rows.append(row)
    return rows


BALL_STATES = ('landing', 'resting')


def _ball_sim(n: int, state: str = 'landing') -> Simulator:
    """A cube_drop lattice of ~n balls (r = 1 cm) in a tank 1.3 x 1.3 x 1.5 its size.

    'landing': dropped from 4 % of its height, 0.02 s after its bottom reached the floor
    (every pair changing, impacts running up the block, Verlet lists rebuilt often).
    'resting': a standing pile, 0.1 s after it was placed on the floor with its layers
    touching and no jitter (the spawn lattice's 4 % gaps would add up to a fall of 4 radii for
    the top of a 100-layer block, still running at 0.1 s: that was not a resting pile).
    """
    side = max(2, round(n ** (1 / 3)))
    r = 0.01
    spacing = 2 * r * 1.02
    span = spacing * side
    height = span * 1.5
    floor = -height / 2
    z_rest = floor + r + spacing * (side - 1) / 2  # bottom layer on the floor
    drop = 0.04 * span if state == 'landing' else 0.0
    values = {'scene': 'cube_drop', 'radius': r, 'block': (side, side, side),
              'tank_size': (span * 1.3, span * 1.3, height),
              'block_center': (0.0, 0.0, z_rest + drop), 'max_particles': side ** 3}
    if state == 'resting':
        values['spawn_jitter'] = 0.0
    sim = Simulator(make_config(values))
    if state == 'resting':
        z = sim.state.pos[:sim.state.n, 2]
        layer = np.rint((z - z.min()) / spacing)
        z[:] = floor + r + layer * 2 * r * (1 + 1e-9)
        sim.run(0.1)
    else:
        sim.run(math.sqrt(2 * drop / sim.cfg.gravity) + 0.02)
    return sim


# The rest-and-tilt cost targets: (balls, radius [m], real-time factor tilted and resting).
BALL_REST_SIZES = ((1000, 0.025, 20.0), (8000, 0.0125, 2.0), (20_000, 0.009, 1.0),
                   (100_000, 0.005, 0.3))
BALL_PHASE_COLS = ['n', 'radius', 'phase', 'sim_s', 'wall_s', 'rtf_60hz', 'speed_p90',
                   'speed_max', 'asleep', 'target']


def _timed(sim: Simulator, until: float, stop_when_asleep: bool = False) -> tuple[float, float]:
    """Step to sim time ``until`` (or until the balls sleep): (sim s, wall s)."""
    t0, s0 = time.perf_counter(), sim.time
    while sim.time < until - 1e-9 and not (stop_when_asleep and sim.asleep):
        sim.step()
    return sim.time - s0, time.perf_counter() - t0


def bench_ball_phases(sizes: tuple[tuple[int, float, float], ...], settle: float = 8.0,
                      hold: float = 2.0) -> list[dict]:
    """cube_drop at ~n balls (a k^3 block of radius r in the 1 m tank), timed by phase at the
    node's threads: falling (the first 0.25 s), settling (until the balls sleep, at most
    ``settle`` s), level resting (``hold`` s), tilting (the 30 deg slew about x), settling
    tilted, tilted resting. The target is the issue's real-time factor tilted and resting;
    beside it the ratio of tilted to level resting cost (target <= 1.3)."""
    rows = []
    for n, r, target in sizes:
        k = round(n ** (1 / 3))
        sim = Simulator(make_config({'scene': 'cube_drop', 'radius': r, 'block': (k, k, k),
                                     'max_particles': k ** 3}))
        sim.step()  # the kernels load from Numba's cache
        rest_s = {}

        def row(phase: str, span: tuple[float, float]) -> dict:
            speed = np.linalg.norm(sim.state.vel[:sim.state.n], axis=1)
            out = {'n': sim.state.n, 'radius': r, 'phase': phase, 'sim_s': span[0],
                   'wall_s': span[1], 'rtf_60hz': span[0] / max(span[1], 1e-12),
                   'speed_p90': float(np.percentile(speed, 90)),
                   'speed_max': float(speed.max()), 'asleep': sim.asleep}
            if phase.endswith('resting'):
                rest_s[phase] = span[1] / max(span[0], 1e-12)
            return out

        rows.append(row('falling', _timed(sim, 0.25)))
        rows.append(row('settling', _timed(sim, sim.time + settle, stop_when_asleep=True)))
        rows.append(row('level resting', _timed(sim, sim.time + hold)))
        slew = math.radians(30.0) / sim.cfg.max_angular_speed
        sim.driver.set_target_orientation(quat_from_axis_angle(np.array([1.0, 0.0, 0.0]),
                                                               math.radians(30.0)))
        rows.append(row('tilting', _timed(sim, sim.time + slew + 1 / 60)))
        rows.append(row('settling tilted', _timed(sim, sim.time + settle,
                                                  stop_when_asleep=True)))
        last = row('tilted resting', _timed(sim, sim.time + hold))
        ratio = rest_s['tilted resting'] / max(rest_s['level resting'], 1e-12)
        last['target'] = (f'>= {target:g}x: {"met" if last["rtf_60hz"] >= target else "not met"}'
                          f'; tilted/level {ratio:.2f} (<= 1.3: '
                          f'{"met" if ratio <= 1.3 else "not met"})')
        rows.append(last)
    return rows


def model_scene(base: str, model: str) -> str:
    """The scene ``base`` with ``model``'s water (flip: ``base``; others ``base_<model>``)."""
    return scene_name(base, model) if model in MODEL_SUFFIX else f'{base}_{model}'


def _dam_scene(model: str) -> str:
    return model_scene('dam_break', model)


def water_models() -> list[str]:
    """Our fluid models that have a dam break scene registered (pbf, clavet, and any later)."""
    return [m for m in ('pbf', 'clavet', 'flip', 'dfsph') if _dam_scene(m) in scenes.SCENES]


def _fluid_sim(model: str, n: int) -> Simulator:
    """The dam break of ``model`` at ~n particles, 0.05 s (peers.T0) after the release."""
    base = 1536  # dam_break at its defaults
    r = 0.0125 * (base / n) ** (1 / 3)
    sim = Simulator(make_config({'scene': _dam_scene(model), 'radius': r,
                                 'max_particles': 4 * n, 'max_substeps': 1024}))
    sim.run(peers.T0)
    return sim


def bench_steps(sizes: list[int], repeat: int, kd_time: dict[int, float],
                ball_only: tuple[int, ...] = ()) -> list[dict]:
    """One tick per model at N, by stage, with 1 and 2 threads (balls: landing and resting).

    ``step_s`` is one substep (one integration step of dt / substeps, with its share of the
    neighbour rebuilds): the unit of the issue's step targets, as a ratio to cKDTree's search
    at the same N. Sizes in ``ball_only`` run the balls only.
    """
    rows = []
    for n in sizes:
        cases = [('balls', 'landing'), ('balls', 'resting')]
        if n not in ball_only:
            cases += [(m, 'dam_break') for m in water_models()]
        for model, state in cases:
            sim = _ball_sim(n, state) if model == 'balls' else _fluid_sim(model, n)
            for threads in (1, 2):
                sim.threads = threads
                sim.step()  # warm-up at this thread count
                best, stages, subs = math.inf, {}, sim.last_substeps
                for _ in range(repeat):
                    sim.stage_time.clear()
                    t0 = time.perf_counter()
                    sim.step()
                    dt = time.perf_counter() - t0
                    if dt < best:
                        best, stages, subs = dt, dict(sim.stage_time), sim.last_substeps
                floor = BYTES_PER_PARTICLE_SUBSTEP * sim.state.n * subs
                row = {'model': model, 'state': state, 'n': sim.state.n, 'threads': threads,
                       'substeps': subs, 'tick_s': best, 'step_s': best / subs,
                       'us_per_particle_substep': best / sim.state.n / subs * 1e6,
                       'floor_bytes': floor}
                row.update({f'stage_{k}_s': v for k, v in sorted(stages.items())})
                if n in kd_time:
                    row['tick_over_ckdtree'] = best / kd_time[n]
                    row['step_over_ckdtree'] = best / subs / kd_time[n]
                rows.append(row)
    return rows


@nb.njit(parallel=True, cache=True)
def _triad(a, b, c, s):
    for i in nb.prange(a.shape[0]):
        a[i] = b[i] + s * c[i]


def bench_bandwidth(n: int = 20_000_000, repeat: int = 5) -> float:
    """Stream triad bandwidth [bytes/s] (3 arrays of float64; write-allocate not counted)."""
    a = np.zeros(n)
    b = np.ones(n)
    c = np.ones(n)
    t, _ = _best(lambda: _triad(a, b, c, 3.0), repeat)
    return 3 * 8 * n / t


def bench_node_overhead(sizes: list[int], repeat: int, run_ticks: int = 30) -> list[dict]:
    """Cloud build + CDR serialisation vs the tick, and the real-time factor at 60 Hz (balls
    landing and resting; threads as the node picks them): from the best tick, and from the
    median of ``run_ticks`` ticks in a row (the landing block settling meanwhile), which is
    what a node holding 60 Hz has to meet."""
    import msg_adapters as ma
    from rclpy.serialization import serialize_message

    from water_tank_sim import outputs

    types = ma.rclpy_types()
    rows = []
    for n in sizes:
        for state in BALL_STATES:
            sim = _ball_sim(n, state)
            sim.threads = None
            t_tick, _ = _best(sim.step, repeat)

            def pack():
                h = types.Header(frame_id='world')
                msg = outputs.particle_cloud(types, h, sim, ('rgb', 'speed'), 'auto', 2.0)
                return serialize_message(msg)
            t_pack, data = _best(pack, repeat)
            ticks = []
            for _ in range(run_ticks):
                t0 = time.perf_counter()
                sim.step()
                ticks.append(time.perf_counter() - t0)
            t_med = float(np.median(ticks))
            rows.append({'n': sim.state.n, 'state': state, 'tick_s': t_tick, 'cloud_s': t_pack,
                         'cloud_bytes': len(data),
                         'cloud_fraction': t_pack / (t_tick + t_pack),
                         'rtf_60hz': (1 / 60) / (t_tick + t_pack),
                         'tick_median_s': t_med,
                         'rtf_60hz_median': (1 / 60) / (t_med + t_pack)})
    return rows


def bench_startup(timeout: float = 300.0) -> dict:
    """Seconds from launching the node to its first cloud: cold (empty cache), then warm."""
    import rclpy
    import rclpy.executors
    from sensor_msgs.msg import PointCloud2

    domain = 90 + os.getpid() % 10
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(domain))
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env['NUMBA_CACHE_DIR'] = cache
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=domain)
        node = rclpy.create_node('perf_probe', context=ctx)
        executor = rclpy.executors.SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        got: list = []
        node.create_subscription(PointCloud2, 'particles', got.append, 2)
        try:
            for label in ('cold', 'warm'):
                got.clear()
                t0 = time.perf_counter()
                proc = subprocess.Popen([sys.executable, '-m', 'water_tank_sim.node'], env=env,
                                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                try:
                    while not got and time.perf_counter() - t0 < timeout:
                        executor.spin_once(timeout_sec=0.05)
                    out[f'{label}_s'] = time.perf_counter() - t0 if got else math.nan
                finally:
                    proc.terminate()
                    proc.wait(20)
        finally:
            executor.shutdown()
            node.destroy_node()
            rclpy.try_shutdown(context=ctx)
    return out


# Issue 18's targets, printed beside the numbers: (row key, comparison, bound).
# issue 32 for flip (16,000 is the tilt default, 128,000 at radius 0.00625; 100,000 gives
# the dam break's 98,304); pbf's rows carry issue 18's, where it set one
WATER_TARGETS = {('flip', 'tilt', 'still', 16_000): 3.0, ('flip', 'tilt', 'sloshing', 16_000): 3.0,
                 ('flip', 'tilt', 'still', 128_000): 1.0,
                 ('flip', 'tilt', 'sloshing', 128_000): 1.0,
                 ('flip', 'dam_break', 'released', 20_000): 0.5,
                 ('flip', 'dam_break', 'released', 100_000): 1.0,
                 ('pbf', 'tilt', 'still', 16_000): 1.0, ('pbf', 'tilt', 'sloshing', 16_000): 1.0,
                 ('pbf', 'dam_break', 'released', 20_000): 0.5,
                 ('pbf', 'dam_break', 'released', 100_000): 0.1}
PEER_TARGETS = {'PBF': 3.0, 'DFSPH': 2.0}  # ours / SPlisHSPlasH in sim s per wall s, at least


def _window(sim: Simulator, threads: int | None, ticks: int) -> dict:
    """Sim seconds per wall second over ``ticks`` ticks of a copy of ``sim`` (sim unchanged)."""
    run = copy.deepcopy(sim)
    run.threads = threads
    subs = 0
    t0 = time.perf_counter()
    for _ in range(ticks):
        run.step()
        subs += run.last_substeps
    wall = time.perf_counter() - t0
    front = _front(run)
    return {'n': run.state.n, 'sim_s': ticks / run.cfg.rate_hz, 'wall_s': wall,
            'sim_per_wall': ticks / run.cfg.rate_hz / wall, 'steps': subs,
            'dt_mean_s': ticks / run.cfg.rate_hz / subs, 'front_m': front}


def _front(sim: Simulator) -> float:
    """The dam break's surge front [m from the -x wall], as the scene's measures state it."""
    return float(sim.metrics(overlap=False).get('front_position_m', math.nan))


def bench_peers(sizes: list[int], ticks: dict[int, int], threads: tuple[int, ...] = (1, 2),
                boundary: str = 'volume', workdir: str | None = None) -> list[dict]:
    """The dam break in sim seconds per wall second: our water models and SPlisHSPlasH's PBF
    and DFSPH at ~n particles, same lattice, same window [peers.T0, peers.T0 + ticks / 60 s],
    interleaved (per thread count: ours, its PBF, ours, its DFSPH, ...). Where pysplishsplash
    cannot run, its rows carry the reason in ``note``."""
    rows: list[dict] = []
    why = peers.unavailable()
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        for n in sizes:
            ours: dict[str, Simulator] = {}
            for m in water_models():
                sim = _fluid_sim(m, n)  # keyed by the model the scene really runs
                ours.setdefault(sim.fluid.name if sim.fluid else m, sim)
            first = next(iter(ours.values()))
            window = ticks[n] / first.cfg.rate_hz
            case = peers.dam_case(first, peers.T0, window, str(Path(tmp) / f'n{n}'))
            for th in threads:
                order = list(ours)
                theirs = list(peers.METHODS)
                group: list[dict] = []
                for k in range(max(len(order), len(theirs))):
                    if k < len(order):
                        row = {'who': 'ours', 'method': order[k], 'threads': th,
                               **_window(ours[order[k]], th, ticks[n])}
                        group.append(row)
                    if k < len(theirs):
                        meth = theirs[k]
                        res = (peers.run(case, meth, th, boundary) if why is None
                               else {'error': why})
                        row = {'who': 'SPlisHSPlasH', 'method': meth, 'threads': th,
                               'n': case['n']}
                        if 'error' in res:
                            row['note'] = res['error']
                        else:
                            row.update(res)
                        group.append(row)
                ref = {r['method']: r.get('sim_per_wall') for r in group
                       if r['who'] == 'SPlisHSPlasH'}
                for r in group:
                    if r['who'] != 'ours':
                        continue
                    for meth, target in PEER_TARGETS.items():
                        if ref.get(meth):
                            ratio = r['sim_per_wall'] / ref[meth]
                            r[f'over_{meth}'] = ratio
                            r[f'target_{meth}'] = f'>= {target:g}x: ' + (
                                'met' if ratio >= target else f'{ratio / target:.2f} of it')
                        else:
                            r[f'over_{meth}'] = 'n/a'
                rows += group
    return rows


def bench_balls_peers(block: int, end: float, cap: float,
                      names: tuple[str, ...] = ball_peers.DEFAULT_PEERS, quick: bool = False,
                      workdir: str | None = None) -> list[dict]:
    """Our cube_drop scene (a block x block x block lattice of r = 2.5 cm balls in the 1 m box)
    and the ball peers ``names`` on the same centres, phase by phase (ball_peers.schedule up to
    ``end`` s of sim time), interleaved: each phase ours, then each peer. One thread each; each
    contender may step for ``cap`` s of wall time in all, and its row says how far it got.

    Returns:
        One row per contender: who, version, n, dt_s (mean step [s]), setup_s (build [s],
        not timed in the phases), the sim s per wall s of each phase (columns named after
        ball_peers.PHASES) and in total, reached_s, the rest measures (speed_p90, speed_max
        [m/s], com_drift_m [m], escaped) and a note saying why a row is short.
    """
    threads = nb.get_num_threads()
    nb.set_num_threads(1)
    rows: dict[str, dict] = {}
    procs: dict[str, ball_peers.PeerProcess] = {}
    try:
        ball_peers.warm_up()
        w0 = time.perf_counter()
        sim = Simulator(scene='cube_drop', block=(block, block, block))
        sim.threads = 1
        setup = time.perf_counter() - w0
        phases = ball_peers.schedule(end, quick, sim.cfg.rate_hz)
        t_end = phases[-1][2]
        case = ball_peers.ball_case(sim, phases, cap)
        rows['ours'] = {'who': 'ours', 'version': 'water_tank_sim', 'n': case['n'],
                        'setup_s': setup}
        with tempfile.TemporaryDirectory(dir=workdir) as tmp:
            path = Path(tmp) / 'case.json'
            path.write_text(json.dumps(case))
            for name in names:
                row = rows[name] = {'who': name, 'version': ball_peers.peer_version(name),
                                    'n': case['n']}
                why = ball_peers.unavailable(name)
                if why is None:
                    proc = ball_peers.PeerProcess(name, str(path), cap)
                    res = proc.ready()
                    why = res.get('error')
                    if why is None:
                        procs[name] = proc
                        row.update(setup_s=res['setup_s'], dt_s=res['dt_s'])
                if why is not None:
                    row['note'] = why
            ours = ball_peers.OursScene(sim, case)
            rec = ball_peers.Record()
            used = 0.0
            walls: dict[str, list[tuple[float, float]]] = {k: [] for k in rows}
            for i, (phase, _, _) in enumerate(phases):
                res = ball_peers.run_phase(ours, case, i, time.perf_counter() + cap - used, rec)
                used += res['wall_s']
                res['steps'] = ours.steps
                results = {'ours': res}
                for name, proc in list(procs.items()):
                    results[name] = proc.phase(i)
                for who, res in results.items():
                    row = rows[who]
                    if 'error' in res:
                        row['note'] = res['error']
                        procs.pop(who).close()
                        continue
                    if res['sim_s'] > 0:
                        row[phase] = res['sim_per_wall']
                        walls[who].append((res['sim_s'], res['wall_s']))
                    row['reached_s'] = res['reached_s']
                    if res.get('steps') and row['reached_s'] > 0:
                        row['dt_s'] = row['reached_s'] / res['steps']
                    if res.get('warnings'):
                        row['note'] = f'its warnings: {res["warnings"]}'
            ends = {'ours': ball_peers.rest_measures(case, rec)}
            for name, proc in procs.items():
                ends[name] = proc.end()
            for who, res in ends.items():
                row = rows[who]
                if 'error' in res:
                    row['note'] = res['error']
                    continue
                row.update({k: v for k, v in res.items() if k != 'steps'})
                if row.get('reached_s', 0.0) < t_end - 1e-9:
                    why = (f'did not reach {t_end:g} s in {cap:g} s of wall time (reached '
                           f'{row.get("reached_s", 0.0):.3g} s)')
                    row['note'] = '; '.join(filter(None, [why, row.get('note')]))
            for who, w in walls.items():
                if w:
                    rows[who]['total'] = sum(a for a, _ in w) / sum(b for _, b in w)
    finally:
        for proc in procs.values():
            proc.close()
        nb.set_num_threads(threads)
    return [{k: r[k] for k in BALL_PEER_COLS if k in r} for r in rows.values()]


def _cloud_s(sim: Simulator, repeat: int) -> float:
    """Seconds to build and serialise the node's PointCloud2 of ``sim`` (best of repeat)."""
    import msg_adapters as ma
    from rclpy.serialization import serialize_message

    from water_tank_sim import outputs

    types = ma.rclpy_types()

    def pack():
        h = types.Header(frame_id='world')
        msg = outputs.particle_cloud(types, h, sim, ('rgb', 'speed'), 'auto', 2.0)
        return serialize_message(msg)
    return _best(pack, repeat)[0]


def _scaled_sim(scene: str, n: int, extra: dict | None = None) -> Simulator:
    """``scene`` at its run-time defaults with the radius scaled to ~n particles."""
    base = Simulator(make_config({'scene': scene, **(extra or {})}))
    n0 = max(base.state.n, 1)
    values = {'scene': scene, 'radius': base.cfg.radius * (n0 / n) ** (1 / 3),
              'max_particles': max(2 * n, base.cfg.max_particles), **(extra or {})}
    return Simulator(make_config(values))


def _rtf_row(sim: Simulator, scene: str, state: str, n: int, ticks: int, repeat: int) -> dict:
    """The real-time factor at the sim's rate over ``ticks`` ticks from its current state
    (threads as the node picks them), with the cloud the node builds per tick."""
    sim.threads = None
    sim.step()  # warm-up: the first tick of a process loads the kernels from Numba's cache
    walls = []
    subs = []
    for _ in range(ticks):
        t0 = time.perf_counter()
        sim.step()
        walls.append(time.perf_counter() - t0)
        subs.append(sim.last_substeps)
    cloud = _cloud_s(sim, repeat)
    med = float(np.median(walls))
    rtf = (1 / sim.cfg.rate_hz) / (med + cloud)
    row = {'scene': scene, 'state': state, 'model': sim.fluid.name if sim.fluid else '',
           'n': sim.state.n, 'radius': sim.cfg.radius, 'substeps': float(np.median(subs)),
           'tick_median_s': med, 'cloud_s': cloud, 'rtf_60hz': rtf,
           'us_per_particle_substep': med / sim.state.n / float(np.median(subs)) * 1e6}
    target = WATER_TARGETS.get((row['model'], scene, state, n))  # at the sizes the issues name
    if target is not None:
        row['target'] = f'>= {target:g}x: ' + (
            'met' if rtf >= target else f'{rtf / target:.2f} of it')
    return row


def _same_bits(sim: Simulator, ticks: int = 2) -> bool:
    """Whether ``ticks`` ticks of copies of ``sim`` on 1 and on 2 threads end bit for bit
    alike (positions and velocities; sim unchanged)."""
    out = []
    for threads in (1, 2):
        run = copy.deepcopy(sim)
        run.threads = threads
        for _ in range(ticks):
            run.step()
        n = run.state.n
        out.append((run.state.pos[:n].copy(), run.state.vel[:n].copy()))
    return all(np.array_equal(a, b) for a, b in zip(out[0], out[1]))


def bench_water(tilt_n: int | list[int], dam_n: list[int], ticks: int, repeat: int,
                still_s: float = 0.1, slosh_s: float = 0.35,
                models: tuple[str, ...] = ('pbf', 'flip'), pbf_max: int = 100_000) -> list[dict]:
    """Real-time factor at 60 Hz of the water scenes at their run-time defaults: tilt with its
    water still (before the tilt, commanded at ``still_s`` instead of its tilt_time) and
    sloshing (``slosh_s`` after it: the tank has arrived and the water runs up its side), and
    the dam break after the release (peers.T0), each at ~n particles, for each of ``models``
    that has the scene (flip: ``tilt``; others ``tilt_<model>``; models other than flip only up
    to ``pbf_max`` particles). flip's rows say whether 1 and 2 threads give the same bits."""
    rows = []
    sizes = [tilt_n] if isinstance(tilt_n, int) else list(tilt_n)
    for model in models:
        if model_scene('tilt', model) not in scenes.SCENES:
            continue
        for n in sizes:
            if model != 'flip' and n > pbf_max:
                continue
            sim = _scaled_sim(model_scene('tilt', model), n,
                              {'tilt_time': still_s + ticks / 60.0})
            rows.append(_rtf_row(sim, 'tilt', 'still', n, ticks, repeat))
            sim.run(max(0.0, sim.cfg.tilt_time + slosh_s - sim.time))
            rows.append(_rtf_row(sim, 'tilt', 'sloshing', n, ticks, repeat))
            if model == 'flip':
                rows[-1]['bits_1_2'] = rows[-2]['bits_1_2'] = _same_bits(sim)
    for model in models:
        for n in dam_n:
            if model != 'flip' and n > pbf_max:
                continue
            sim = _scaled_sim(_dam_scene(model), n)
            sim.run(peers.T0)
            rows.append(_rtf_row(sim, 'dam_break', 'released', n, ticks, repeat))
            if model == 'flip':
                rows[-1]['bits_1_2'] = _same_bits(sim)
    return rows


def _table(rows: list[dict], cols: list[str]) -> str:
    def fmt(v):
        if isinstance(v, float):
            return f'{v:.4g}'
        return str(v)
    head = '| ' + ' | '.join(cols) + ' |\n|' + '---|' * len(cols)
    body = '\n'.join('| ' + ' | '.join(fmt(r.get(c, '')) for c in cols) + ' |' for r in rows)
    return head + '\n' + body


def _write_csv(path: Path, rows: list[dict]) -> None:
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with open(path, 'w', newline='') as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


def versions() -> str:
    """Versions of the peers and tools measured (scipy: absent from a peers-only venv)."""
    try:
        import scipy
        kd = f'scipy (cKDTree) {scipy.__version__}'
    except ImportError:
        kd = 'no scipy'
    return (f'python {sys.version.split()[0]}, numpy {np.__version__}, numba {nb.__version__}, '
            f'{kd}, {os.cpu_count()} cores')


PEER_COLS = ['who', 'method', 'threads', 'n', 'sim_per_wall', 'over_PBF', 'target_PBF',
             'over_DFSPH', 'target_DFSPH', 'steps', 'dt_mean_s', 'sim_s', 'wall_s', 'front_m',
             'note']
WATER_COLS = ['scene', 'state', 'model', 'n', 'radius', 'substeps', 'tick_median_s', 'cloud_s',
              'rtf_60hz', 'target', 'us_per_particle_substep', 'bits_1_2']
BALL_PEER_COLS = (['who', 'version', 'n', 'dt_s', 'setup_s'] + list(ball_peers.PHASES)
                  + ['total', 'reached_s', 'speed_p90', 'speed_max', 'com_drift_m', 'escaped',
                     'note'])
SECTIONS = ('search', 'steps', 'node', 'peers', 'mpm_peers', 'balls', 'balls_peers', 'water',
            'startup')


def _peer_section(peer: list[dict], skipped: str | None) -> str:
    if skipped:
        return f'SPlisHSPlasH rows skipped: {skipped}\n'
    return (peers.DIFFERENCES + '\n\n' + _table(peer, PEER_COLS) + '\n')


def main(argv: list[str] | None = None) -> int:
    """`water-tank bench perf [--quick] [--out DIR] [--no-startup] [--only SECTION,...]`."""
    p = argparse.ArgumentParser(prog='water-tank bench perf', description=__doc__)
    p.add_argument('--quick', action='store_true', help='small sizes, seconds; checks only')
    p.add_argument('--out', default=None, help='directory for perf.csv and perf.md')
    p.add_argument('--no-startup', action='store_true', help='skip the node start-up timing')
    p.add_argument('--only', default=','.join(SECTIONS),
                   help=f'comma-separated sections to run, of {",".join(SECTIONS)}')
    p.add_argument('--peer-boundary', choices=sorted(peers.BOUNDARIES), default='volume',
                   help="SPlisHSPlasH's walls: volume maps (its default) or boundary particles")
    p.add_argument('--peer-python', default='',
                   help='mpm_peers: interpreters of the peers, comma-separated NAME=PATH (NAME: '
                        'taichi, genesis or a peer of --mpm-peers); default this one')
    p.add_argument('--mpm-peers', default=','.join(mpm_peers.PEERS),
                   help=f'mpm_peers: comma-separated, of {",".join(mpm_peers.PEERS)}')
    p.add_argument('--mpm-sizes', default=None,
                   help=f'mpm_peers: particle counts, of {",".join(map(str, mpm_peers.RADII))} '
                        f'(default {",".join(map(str, mpm_peers.SIZES))}; skipped in --quick)')
    p.add_argument('--mpm-cap', type=float, default=math.inf,
                   help='mpm_peers: wall seconds a peer may take over its timed window (it stops '
                        'after the tick past it; default none)')
    p.add_argument('--ball-block', type=int, default=None,
                   help='balls_peers: balls per block edge (k: k^3 balls; default 10, quick 5)')
    p.add_argument('--ball-end', type=float, default=None,
                   help='balls_peers: sim time [s] of the run (default 8, quick 2.5)')
    p.add_argument('--ball-cap', type=float, default=None,
                   help='balls_peers: wall time [s] each contender may step (default 300, '
                        'quick 60)')
    p.add_argument('--ball-peers', default=','.join(ball_peers.DEFAULT_PEERS),
                   help=f'balls_peers: comma-separated, of {",".join(ball_peers.PEERS)}')
    args = p.parse_args(argv)
    only = {x.strip() for x in args.only.split(',') if x.strip()}
    bad = only - set(SECTIONS)
    if bad:
        p.error(f'--only: unknown section(s) {", ".join(sorted(bad))}; choose from '
                f'{", ".join(SECTIONS)}')
    if args.no_startup:
        only.discard('startup')
    # The node's malloc policy (node.main), so the tick and cloud figures are the node's.
    heap.keep_freed_memory()
    t_all = time.perf_counter()
    search_n = [2000, 10000] if args.quick else [10_000, 100_000, 1_000_000]
    # A 1M-particle fluid tick takes about a minute (x2 models x2 threads x repeats): at 1M
    # only the balls run.
    step_n = [2000] if args.quick else [10_000, 100_000, 1_000_000]
    ball_only = () if args.quick else (1_000_000,)
    repeat = 1 if args.quick else 3
    print(versions())
    md = [versions()]
    search: list[dict] = []
    steps: list[dict] = []
    node: list[dict] = []
    if 'search' in only or 'steps' in only:
        # The search runs take 1 ms - 1.3 s: best of 7 for every contender (interference on
        # this shared machine only ever slows a run down, and 3 runs of ~0.1 s often all catch
        # some). The step rows are ratios to its cKDTree times.
        search = bench_search(search_n, 1 if args.quick else 7)
        print('\n## Neighbour search (pairs within 2r, ~10 neighbours each)\n')
        cols = ['n', 'pairs', 'octree_s', 'tree_s', 'ckdtree_s', 'speedup', 'brute_s',
                'identical']
        print(_table(search, cols))
        md.append('### Neighbour search\n\n' + _table(search, cols))
    if 'steps' in only:
        kd = {r['n']: r['ckdtree_s'] for r in search}
        steps = bench_steps(step_n, repeat, kd, ball_only)
        bw = bench_bandwidth(2_000_000 if args.quick else 20_000_000, repeat + 1)
        for r in steps:
            r['floor_s'] = r['floor_bytes'] / bw
            r['tick_over_floor'] = r['tick_s'] / r['floor_s']
        print(f'\n## One tick by model (stream triad bandwidth {bw / 1e9:.2f} GB/s)\n')
        stage_cols = sorted({k for r in steps for k in r if k.startswith('stage_')})
        print(_table(steps, ['model', 'state', 'n', 'threads', 'substeps', 'tick_s', 'step_s',
                             'step_over_ckdtree', 'us_per_particle_substep',
                             'tick_over_floor'] + stage_cols))
        md.append(f'### One tick (bandwidth {bw / 1e9:.2f} GB/s)\n\n'
                  + _table(steps, ['model', 'state', 'n', 'threads', 'substeps', 'tick_s',
                                   'step_s', 'step_over_ckdtree', 'tick_over_ckdtree',
                                   'us_per_particle_substep', 'tick_over_floor'])
                  + '\n\n### Stages of one tick [s]\n\n'
                  + _table(steps, ['model', 'state', 'n', 'threads'] + stage_cols))
    if 'node' in only:
        node = bench_node_overhead([2000] if args.quick else [10_000, 20_000, 100_000],
                                   repeat, 3 if args.quick else 30)
        print('\n## Node overhead (cloud build + CDR serialisation; balls)\n')
        print(_table(node, ['n', 'state', 'tick_s', 'cloud_s', 'cloud_bytes',
                            'cloud_fraction', 'rtf_60hz', 'tick_median_s', 'rtf_60hz_median']))
        md.append('### Node overhead\n\n'
                  + _table(node, ['n', 'state', 'tick_s', 'cloud_s', 'cloud_fraction',
                                  'rtf_60hz', 'tick_median_s', 'rtf_60hz_median']))
    peer: list[dict] = []
    if 'peers' in only:
        # Windows of sim time after the warm-up: 6 ticks (0.1 s) at 10k, 3 (0.05 s) at 100k.
        skipped = '--quick' if args.quick else None
        if not args.quick:
            peer = bench_peers([10_000, 100_000], {10_000: 6, 100_000: 3},
                               boundary=args.peer_boundary)
        print('\n## Dam break in sim s per wall s: ours vs SPlisHSPlasH 2.19 (same lattice, '
              'same window, interleaved)\n')
        print(_peer_section(peer, skipped))
        md.append('### Dam break vs SPlisHSPlasH (sim s per wall s)\n\n'
                  + _peer_section(peer, skipped))
    mpm: list[dict] = []
    if 'mpm_peers' in only:
        head = ('Dam break in sim s per wall s and its front against Martin & Moyce: ours vs '
                'particle-grid and robotics peers (same lattice, same window, interleaved)')
        print(f'\n## {head}\n')
        if args.quick:  # minutes of peer runs: never in --quick (make test)
            text = 'mpm_peers rows skipped: --quick\n'
        else:
            sizes = ([int(x) for x in args.mpm_sizes.split(',')] if args.mpm_sizes
                     else list(mpm_peers.SIZES))
            names = tuple(x.strip() for x in args.mpm_peers.split(',') if x.strip())
            pythons = dict(x.split('=', 1) for x in args.peer_python.split(',') if '=' in x)
            mpm = mpm_peers.bench(sizes, names=names, pythons=pythons, cap_s=args.mpm_cap)
            text = mpm_peers.DIFFERENCES + '\n\n' + _table(mpm, mpm_peers.COLS) + '\n'
        print(text)
        md.append(f'### {head}\n\n' + text)
    phases: list[dict] = []
    if 'balls' in only:
        phases = bench_ball_phases(BALL_REST_SIZES[:1], settle=3.0, hold=0.5) if args.quick \
            else bench_ball_phases(BALL_REST_SIZES)
        head = ('Balls by phase at 60 Hz (cube_drop, threads as the node picks them; '
                'target: the real-time factor tilted and resting)')
        print(f'\n## {head}\n')
        print(_table(phases, BALL_PHASE_COLS))
        md.append(f'### {head}\n\n' + _table(phases, BALL_PHASE_COLS))
    ballp: list[dict] = []
    if 'balls_peers' in only:
        k = args.ball_block or (5 if args.quick else 10)
        end = args.ball_end or (2.5 if args.quick else 8.0)
        cap = args.ball_cap or (60.0 if args.quick else 300.0)
        names = tuple(x.strip() for x in args.ball_peers.split(',') if x.strip())
        ballp = bench_balls_peers(k, end, cap, names, quick=args.quick)
        head = (f'Ball scene (cube_drop, {ballp[0]["n"]} balls) in sim s per wall s by phase: '
                f'ours vs {", ".join(names)} (same centres, interleaved phase by phase, '
                f'1 thread, cap {cap:g} s each)')
        print(f'\n## {head}\n')
        print(ball_peers.DIFFERENCES + '\n\n' + _table(ballp, BALL_PEER_COLS))
        md.append(f'### {head}\n\n' + ball_peers.DIFFERENCES + '\n\n'
                  + _table(ballp, BALL_PEER_COLS))
    water: list[dict] = []
    if 'water' in only:
        if args.quick:
            water = bench_water(1000, [1000], 2, 1, still_s=0.0, slosh_s=0.1)
        else:
            water = bench_water([16_000, 128_000], [20_000, 100_000], 6, repeat)
        print('\n## Water at 60 Hz (scenes at their run-time defaults, radius scaled)\n')
        print(_table(water, WATER_COLS))
        md.append('### Water at 60 Hz\n\n' + _table(water, WATER_COLS))
    start = bench_startup() if 'startup' in only else {}
    if start:
        line = (f'Start-up to first cloud: cold {start["cold_s"]:.1f} s, '
                f'warm {start["warm_s"]:.1f} s')
        print(f'\n## {line}')
        md.append(line)
    ok = all(r['identical'] for r in search)
    print(f'\npair sets identical: {ok}; total {time.perf_counter() - t_all:.0f} s')
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        for name, rows in (('search', search), ('steps', steps), ('node', node),
                           ('peers', peer), ('mpm_peers', mpm), ('balls', phases),
                           ('balls_peers', ballp), ('water', water)):
            if rows:
                _write_csv(out / f'{name}.csv', rows)
        (out / 'perf.md').write_text('\n\n'.join(md) + '\n')
    return 0 if ok else 1
