"""Tests of the simulator core: bounces, pair impacts, piles, tilt, containment, determinism."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from water_tank_sim.config import make_config
from water_tank_sim.errors import ConfigError, InputError
from water_tank_sim.quaternion import quat_from_axis_angle
from water_tank_sim.simulator import SPAWN_WAIT, Simulator


def _empty(**values) -> Simulator:
    values.setdefault('scene', 'cube_drop')
    values.setdefault('block', (0, 0, 0))
    return Simulator(make_config(values))


def test_bounce_apex_falls_by_e_squared():
    """A ball dropped from 0.5 m with e = 0.8: apex heights fall by e^2 each, within 2 %."""
    sim = _empty(restitution=0.8, friction=0.0)
    r, floor, g = sim.cfg.radius, -0.5, sim.cfg.gravity
    sim.spawn(np.array([[0.0, 0.0, floor + r + 0.5]]))
    apex, rising = [0.5], False
    while len(apex) < 4 and sim.time < 5.0:
        sim.step()
        z, vz = sim.state.pos[0, 2] - floor - r, sim.state.vel[0, 2]
        if vz > 0 and not rising:
            apex.append(z + vz * vz / (2 * g))  # ballistic apex of the new arc
        rising = vz > 0
    ratios = np.array(apex[1:]) / np.array(apex[:-1])
    assert len(ratios) == 3
    np.testing.assert_allclose(ratios, 0.64, rtol=0.02)


@pytest.mark.parametrize('offset', [0.0, 0.03])
def test_pair_impact_conserves_momentum_and_energy(offset):
    """Head-on and oblique impacts: momentum to round-off; e = 1 keeps kinetic energy to 1e-9."""
    sim = _empty(restitution=1.0, friction=0.0, gravity=0.0)
    sim.spawn(np.array([[-0.2, 0.0, 0.0]]), np.array([[2.0, 0.0, 0.0]]), radius=0.04)
    sim.spawn(np.array([[0.2, offset, 0.0]]), np.array([[-1.0, 0.0, 0.0]]), radius=0.025)
    st = sim.state
    p0 = st.mass[:2] @ st.vel[:2]
    e0 = st.kinetic_energy()
    v0 = st.vel[:2].copy()
    for _ in range(10):  # they meet at t ~ 0.11 s, long before either reaches a wall
        sim.step()
    assert not np.allclose(st.vel[:2], v0), 'the balls must have collided'
    p1 = st.mass[:2] @ st.vel[:2]
    np.testing.assert_allclose(p1, p0, atol=1e-14 * np.abs(st.mass[:2]).sum() * 3)
    assert abs(st.kinetic_energy() - e0) <= 1e-9 * e0
    if offset:
        assert abs(st.vel[0, 1]) > 0.01  # an oblique impact deflects


def test_inelastic_pair_conserves_momentum():
    """e = 0.3 with friction: momentum still conserved to round-off, energy lost."""
    sim = _empty(restitution=0.3, friction=0.5, gravity=0.0)
    sim.spawn(np.array([[-0.2, 0.0, 0.0]]), np.array([[2.0, 0.3, 0.0]]))
    sim.spawn(np.array([[0.2, 0.02, 0.0]]), np.array([[-1.0, 0.0, 0.1]]))
    st = sim.state
    p0, e0 = st.mass[:2] @ st.vel[:2], st.kinetic_energy()
    for _ in range(10):
        sim.step()
    np.testing.assert_allclose(st.mass[:2] @ st.vel[:2], p0, atol=1e-15)
    assert st.kinetic_energy() < 0.9 * e0


@pytest.fixture(scope='module')
def settled():
    """cube_drop after 5 s simulated, with its initial potential energy above the floor."""
    sim = Simulator(scene='cube_drop')
    st = sim.state
    floor = -0.5
    pe0 = sim.cfg.gravity * float(st.mass[: st.n] @ (st.pos[: st.n, 2] - floor - st.radius[: st.n]))
    sim.run(5.0)
    return sim, pe0


def test_cube_drop_settles(settled):
    """After 5 s: KE < 1e-4 of the initial PE, overlap < 1 % of a diameter, nothing outside."""
    sim, pe0 = settled
    m = sim.metrics()
    assert m['particles'] == 1000
    assert m['kinetic_energy'] < 1e-4 * pe0
    assert m['max_overlap'] < 0.01 * 2 * sim.cfg.radius
    assert m['contained'] and m['finite']


def test_cube_drop_settles_again_after_the_lattice_gives_way():
    """The landed lattice stands on friction for a while (as at the finest settings), then
    gives way; 25 s after the drop the heap is at rest again and still overlap-free."""
    sim = Simulator(scene='cube_drop')
    st = sim.state
    pe0 = sim.cfg.gravity * float(st.mass[: st.n] @ (st.pos[: st.n, 2] + 0.5 - st.radius[: st.n]))
    z0 = sim.metrics(overlap=False)['com_world'][2]
    sim.run(25.0)
    m = sim.metrics()
    assert m['com_world'][2] < z0 - 0.2             # it did fall and collapse into a heap
    assert m['kinetic_energy'] < 1e-4 * pe0
    assert m['max_overlap'] < 0.01 * 2 * sim.cfg.radius
    assert m['contained'] and m['finite']


def test_settled_pile_flows_when_tilted(settled):
    """Not sticky: tilting the tank 45 deg moves the pile's tank-frame COM > 10 cm within 1 s."""
    sim, _ = settled
    c0 = np.array(sim.metrics(overlap=False)['com_tank'])
    sim.driver.set_target_orientation(quat_from_axis_angle([1.0, 0.0, 0.0], np.pi / 4))
    sim.run(1.0)
    m = sim.metrics()
    assert np.linalg.norm(np.array(m['com_tank']) - c0) > 0.10
    assert m['contained']


def test_containment_under_abuse():
    """100 m/s particles in a tank spinning at 20 rad/s at dt = 1/30 s never leave the tank."""
    sim = Simulator(make_config({'scene': 'cube_drop', 'rate_hz': 30.0,
                                 'max_angular_speed': 20.0, 'cmd_timeout': 100.0}))
    rng = np.random.default_rng(1)
    v = rng.normal(size=(sim.state.n, 3))
    sim.state.vel[: sim.state.n] = 100.0 * v / np.linalg.norm(v, axis=1)[:, None]
    sim.driver.set_cmd_vel(np.zeros(3), np.array([0.0, 0.0, 20.0]), now=0.0)
    for _ in range(30):
        sim.step()
        m = sim.metrics(overlap=False)
        assert m['contained'], m['max_wall_penetration']
        assert m['finite']
    assert np.linalg.norm(sim.tank.omega) == pytest.approx(20.0)


@pytest.mark.parametrize('scene,reorder,elastic', [('cube_drop', False, False),
                                                   ('cube_drop', True, False),
                                                   ('cube_drop', False, True),
                                                   ('rain', False, False)])
def test_wall_clearance_skips_are_exact(scene, reorder, elastic, monkeypatch):
    """wall_contacts skips the plane tests of particles that the last substep's clamp found
    clear by more than they and the walls can have moved since, and clamp_inside those that
    wall_contacts found clear by more than the contact passes can have moved them. With slow
    balls in a spinning, sliding tank (in working cell order too), and an elastic block
    (e = 1, mu = 0) whose impacts push balls through the walls: every skipped particle really
    is beyond the skin, or inside, by the true plane distances at every substep (without the
    walls' reach some would not be, so the case tests it); every clearance the kernels hand
    on is a lower bound of the true one; most particles are skipped; and the run is
    bit-identical to one that tests every particle every time."""
    from water_tank_sim import simulator as simmod
    from water_tank_sim import walls

    monkeypatch.setattr(simmod, 'REORDER_MIN', 1 if reorder else 10**9)
    wall_contacts, clamp_inside = walls.wall_contacts, walls.clamp_inside

    def true_clearance(pos, radius, n, normals, offsets):
        out = np.empty(n)
        walls.wall_clearance(pos, radius, n, normals, offsets, out)
        return out

    def run(use_clear):
        values = {'scene': scene, 'max_angular_speed': 12.0, 'cmd_timeout': 100.0, 'seed': 5}
        if elastic:
            values.update(restitution=1.0, friction=0.0)
        sim = Simulator(make_config(values))
        if not elastic:
            sim.state.vel[: sim.state.n] = 0.0
            sim.driver.set_cmd_vel(np.array([0.5, 0.0, 0.2]), np.array([2.0, 0.0, 10.0]),
                                   now=0.0)
        seen = dict.fromkeys(['walls_skipped', 'walls_seen', 'walls_wrong', 'without_reach',
                              'clamp_skipped', 'clamp_seen', 'clamp_wrong', 'clamp_moved',
                              'not_a_bound', 'clamp_pushed'], 0)

        def check_bound(pos, radius, n, normals, offsets, clear):
            true = true_clearance(pos, radius, n, normals, offsets)
            seen['not_a_bound'] += int(np.count_nonzero(clear[:n] > true))

        def walls_spy(pos, vel, omega, radius, n, tank, params, scratch, reach):
            normals, offsets = tank.normals, tank.offsets
            skin, h, clear = params.skin, params.h, scratch.clear
            if not use_clear:
                reach = np.inf
            elif np.isfinite(reach):
                true = true_clearance(pos, radius, n, normals, offsets)
                drift = np.abs(vel[:n]).sum(axis=1) * h
                skip = clear[:n] - (drift + reach) >= skin
                seen['walls_skipped'] += int(np.count_nonzero(skip))
                seen['walls_seen'] += n
                seen['walls_wrong'] += int(np.count_nonzero(skip & (true < skin)))
                seen['without_reach'] += int(np.count_nonzero(
                    (clear[:n] - drift >= skin) & (true < skin)))
            out = wall_contacts(pos, vel, omega, radius, n, tank, params, scratch, reach)
            if use_clear:
                check_bound(pos, radius, n, normals, offsets, clear)
            return out

        def clamp_spy(pos, vel, radius, n, tank, sweeps, clear, moved):
            normals, offsets = tank.normals, tank.offsets
            if not use_clear:
                clear, moved = np.empty(0), np.inf
            elif clear.shape[0]:
                true = true_clearance(pos, radius, n, normals, offsets)
                skip = clear[:n] - moved >= 0.0
                seen['clamp_skipped'] += int(np.count_nonzero(skip))
                seen['clamp_seen'] += n
                seen['clamp_wrong'] += int(np.count_nonzero(skip & (true < 0.0)))
                seen['clamp_moved'] += moved > 1e-9
                seen['clamp_pushed'] += int(np.count_nonzero(true < 0.0))
            out = clamp_inside(pos, vel, radius, n, tank, sweeps, clear, moved)
            if use_clear and clear.shape[0]:
                check_bound(pos, radius, n, normals, offsets, clear)
            return out
        monkeypatch.setattr(walls, 'wall_contacts', walls_spy)
        monkeypatch.setattr(walls, 'clamp_inside', clamp_spy)
        sim.run(1.0)
        monkeypatch.setattr(walls, 'wall_contacts', wall_contacts)
        monkeypatch.setattr(walls, 'clamp_inside', clamp_inside)
        return sim.state.copy_arrays(), seen
    a, seen = run(True)
    b, _ = run(False)
    assert seen['walls_wrong'] == 0, seen
    if not elastic:
        assert seen['without_reach'] > 0, seen
    assert seen['clamp_wrong'] == 0 and seen['not_a_bound'] == 0, seen
    if elastic:
        assert seen['clamp_pushed'] > 0, seen  # the clamp's projection ran between skips
    assert seen['walls_skipped'] > 0.5 * seen['walls_seen'], seen
    assert seen['clamp_skipped'] > 0.5 * seen['clamp_seen'], seen
    if scene == 'cube_drop':
        assert seen['clamp_moved'] > 0, seen  # the contact passes' bound was exercised
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])


def test_same_seed_same_arrays():
    """Same scene, seed and inputs give bit-identical state; another seed differs."""
    def run(seed):
        sim = Simulator(scene='cube_drop', seed=seed)
        sim.run(0.5)
        sim.driver.set_target_orientation(quat_from_axis_angle([0.0, 1.0, 0.0], 0.3))
        sim.spawn_block([0.0, 0.0, 0.3])
        sim.run(0.3)
        return sim.state.copy_arrays()
    a, b, c = run(3), run(3), run(4)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert not np.array_equal(a['pos'], c['pos'])


def test_landing_block_leaves_no_deep_overlap():
    """A 22-layer lattice dropped onto the floor: while the impacts run up the block, no pair
    overlaps by more than 5 % of a radius at the end of any tick (0.83 r when the projection
    only saw this substep's contacts: a ball lifted from below into a pair that was not one)."""
    from benchmarks.perf import _ball_sim

    sim = _ball_sim(10000, 'landing')
    r = sim.cfg.radius
    worst = 0.0
    for _ in range(6):
        sim.step()
        worst = max(worst, sim.metrics()['max_overlap'])
    assert worst < 0.05 * r
    assert sim.metrics()['contained']


def test_speculative_contacts_only_where_the_gap_can_close():
    """A resting side neighbour 4 % of a diameter away is no constraint (its gap cannot close
    within a substep); at 0.5 % it is a speculative one; approaching fast it is none either
    (next substep's impact)."""
    from water_tank_sim import balls

    r, h, v_rest = 0.01, 1.0 / 480, 2 * 9.81 / 480
    rad = np.full(2, r)
    inv_mass = np.ones(2)

    def contacts(gap, v_approach):
        pos = np.array([[0.0, 0.0, 0.0], [(2.0 + gap) * r, 0.0, 0.0]])
        vel = np.array([[v_approach, 0.0, 0.0], [0.0, 0.0, 0.0]])
        out = balls.Contacts(ci=np.empty(1, np.int64), cj=np.empty(1, np.int64),
                             normal=np.empty((1, 3)), target=np.empty(1), lam=np.empty(1),
                             ft=np.empty((1, 3)), fr=np.empty((1, 3)),
                             cp=np.empty(1, np.int64), mass=np.empty((1, 8)))
        acc = balls.Accumulated(np.zeros(1), np.zeros((1, 3)), np.zeros((1, 3)),
                                np.full(1, -2, np.int64))
        params = balls.ContactParams(restitution=0.5, friction=0.3, rolling=0.0, v_rest=v_rest,
                                     skin=0.1 * r, h=h, v_spec=2 * v_rest, stamp=1)
        spheres = balls.Spheres(pos, vel, np.zeros((2, 3)), rad, inv_mass)
        return balls.pair_contacts(spheres, np.array([0]), np.array([1]), params, out, acc)[0]

    assert contacts(0.04, 0.0) == 0
    assert contacts(0.005, 0.0) == 1
    assert contacts(0.04, 0.5) == 0


def _cell_order_run(monkeypatch, reorder: bool, seed: int = 3) -> Simulator:
    from water_tank_sim import simulator as simmod
    monkeypatch.setattr(simmod, 'REORDER_MIN', 1 if reorder else 10**9)
    sim = Simulator(scene='cube_drop', seed=seed)
    sim.run(0.3)
    sim.spawn_block([0.0, 0.0, 0.3])  # rows appended mid-run: their slots join the order
    sim.run(0.2)
    return sim


def test_cell_order_keeps_rows_and_physics(monkeypatch):
    """The solver's working copies in cell order (REORDER_MIN and up) leave the state's rows
    where they were: the same particle in the same row as without re-ordering, to within the
    round-off of another Gauss-Seidel order, deterministic, and actually re-ordered."""
    plain = _cell_order_run(monkeypatch, False)
    a = _cell_order_run(monkeypatch, True)
    b = _cell_order_run(monkeypatch, True)
    n = plain.state.n
    assert a.state.n == n > 1000
    assert a._order is not None and not np.array_equal(a._order, np.arange(n))
    np.testing.assert_array_equal(np.sort(a._order), np.arange(n))
    np.testing.assert_array_equal(a.state.ids[:n], plain.state.ids[:n])
    # Another sweep order changes the result by round-off, which the landing block's
    # collapse (balls rolling off one another: an unstable equilibrium) amplifies to a few
    # percent of a radius within 0.5 s; a particle in the wrong row would be a diameter (the
    # lattice spacing) or more off.
    d = np.linalg.norm(a.state.pos[:n] - plain.state.pos[:n], axis=1) / plain.cfg.radius
    print('row displacement vs plain order / r: median %.2e, p99 %.2e, max %.2e'
          % (np.median(d), np.quantile(d, 0.99), d.max()))
    assert np.median(d) < 0.05 and d.max() < 0.5
    for k, v in a.state.copy_arrays().items():
        np.testing.assert_array_equal(v, b.state.copy_arrays()[k])
    m = a.metrics()
    assert m['contained'] and m['finite'] and m['max_overlap'] < 0.01 * 2 * a.cfg.radius


def test_core_does_not_import_ros():
    """Importing and running the core loads neither rclpy nor rosbags."""
    code = ('import sys; from water_tank_sim.simulator import Simulator; '
            'Simulator(scene="cube_drop").step(); '
            'print(any(m.split(".")[0] in ("rclpy", "rosbags") for m in sys.modules))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == 'False'


def test_scene_without_contacts_builds_no_octree():
    """`rain` declares no contacts: the neighbour search never runs."""
    sim = Simulator(scene='rain')
    sim.run(0.2)
    assert 'neighbours' not in sim.stage_time
    assert 'contacts' not in sim.components
    sim2 = Simulator(scene='cube_drop')
    sim2.run(0.05)
    assert 'neighbours' in sim2.stage_time


def test_spawn_beyond_capacity_spawns_what_fits():
    """A block into a nearly full capacity spawns what fits and says how many were dropped."""
    sim = Simulator(scene='cube_drop', max_particles=1500, tank_size=(1.0, 1.0, 2.0))
    res = sim.spawn_block([0.0, 0.0, 0.8])  # above the first block: room for all of it
    assert (res.added, res.dropped_capacity) == (500, 500)
    assert 'max_particles' in res.message()
    assert sim.state.n == 1500


def test_spawn_into_full_tank_is_refused():
    """Past the packing limit of the tank volume, particles are dropped with a message."""
    sim = Simulator(scene='cube_drop', tank_size=(0.5, 0.5, 0.5))
    assert sim.state.n == 1000  # 52 % of the tank volume
    sim.state.pos[: sim.state.n, 2] -= 5.0  # (out of the way: test the volume rule alone)
    res = sim.spawn_block()
    assert 0 < res.added < 1000 and res.dropped_full == 1000 - res.added
    assert 'full' in res.message()


def test_spawn_block_delivers_the_whole_block_falling_or_settled():
    """Issue 16: a second block while the first falls, and after it settled, is delivered
    whole (sites that are taken move to the nearest free room), overlapping nothing."""
    for t0 in (0.2, 3.0):
        sim = Simulator(scene='cube_drop')
        sim.run(t0)
        res = sim.spawn_block()  # exactly where the first block was dropped
        assert res.added + res.pending == 1000 and res.dropped == 0, res.message()
        for _ in range(int(3 * sim.cfg.rate_hz)):
            if not sim.pending_spawns:
                break
            sim.step()
        assert sim.state.n == 2000, (t0, sim.spawn_reports)
        m = sim.metrics()
        assert m['contained'] and m['max_overlap'] < 0.05 * sim.cfg.radius, m


def test_spawn_block_waits_for_room_then_drops_what_never_fits():
    """A tank whose lattice is full: the sites wait SPAWN_WAIT, then are dropped and said."""
    sim = Simulator(scene='cube_drop', tank_size=(0.3, 0.3, 0.3), block=(5.0, 5.0, 5.0),
                    block_center=(0.0, 0.0, 0.0))
    assert sim.state.n == 125
    sim.run(1.0)
    res = sim.spawn_block()
    assert res.pending > 0 and 'as room appears' in res.message()
    sim.run(SPAWN_WAIT + 0.5)
    assert sim.pending_spawns == 0
    assert sum(r.dropped_occupied for r in sim.spawn_reports) > 0
    assert 'no room' in sim.spawn_reports[-1].message()


def test_a_block_larger_than_the_capacity_or_the_tank_is_refused_at_once():
    """block=[200,200,200] is 8M balls: refused before any lattice is built, with the reason."""
    sim = Simulator(scene='cube_drop', block=(200.0, 200.0, 200.0))
    t0 = time.perf_counter()
    res = sim.spawn_block()
    assert time.perf_counter() - t0 < 0.5
    assert res.added == 0 and 'max_particles' in res.refused and res.dropped == 8_000_000
    sim = Simulator(scene='cube_drop', block=(100.0, 100.0, 20.0))  # 200k balls, 1 m^3 tank
    res = sim.spawn_block()
    assert res.added == 0 and 'more than the tank holds' in res.refused, res.message()


def test_spawn_outside_is_clipped_inside():
    """A block centred outside the tank lands inside it, flagged as clipped."""
    sim = Simulator(scene='rain')
    sim.state.clear()
    res = sim.spawn_block([5.0, 0.0, 0.0])
    assert res.added == 1000 and res.clipped > 0 and 'clipped' in res.message()
    assert sim.metrics(overlap=False)['contained']


def test_spawn_rejects_nan():
    """Non-finite spawn positions raise InputError and add nothing."""
    sim = _empty()
    with pytest.raises(InputError, match='finite'):
        sim.spawn(np.array([[np.nan, 0.0, 0.0]]))
    assert sim.state.n == 0


def test_large_emitter_emits_one_per_interval():
    """large_emitter adds one big particle every emit_interval."""
    sim = Simulator(scene='large_emitter')
    sim.run(1.0)
    assert sim.state.n == 4  # ticks start at t = 0, 0.25, 0.5, 0.75 (t = 1 s is the end)
    assert np.all(sim.state.radius[:4] == 0.06)


@pytest.mark.parametrize('key,value,match', [
    ('radius', '7', r'radius=.* expected in \[0.0005, 0.5\]'),
    ('restitution', '-1', 'restitution'),
    ('scene', 'nope', 'expected one of'),
    ('bogus', '1', 'unknown configuration key'),
    ('tank_size', '1,2', 'tank_size'),
])
def test_config_refuses_bad_values(key, value, match):
    """Bad keys and values raise ConfigError naming the key and the allowed range."""
    with pytest.raises(ConfigError, match=match):
        make_config({key: value})


def test_cli_run_json():
    """`water-tank run --json` prints the documented keys; a bad --set exits non-zero."""
    out = subprocess.run([sys.executable, '-m', 'water_tank_sim.cli', 'run', '--scene',
                          'cube_drop', '--duration', '0.2', '--json'], capture_output=True,
                         text=True, check=True)
    data = json.loads(out.stdout)
    for key in ('scene', 'particles', 'sim_time', 'steps', 'wall_time_s', 'components', 'finite',
                'contained', 'max_wall_penetration', 'max_overlap', 'kinetic_energy',
                'max_speed'):
        assert key in data
    assert data['particles'] == 1000 and data['steps'] == 12 and data['contained']
    bad = subprocess.run([sys.executable, '-m', 'water_tank_sim.cli', 'run', '--set',
                          'substeps=0'], capture_output=True, text=True)
    assert bad.returncode == 2 and 'substeps' in bad.stderr


def test_height_order_is_bottom_up_with_side_pairs_first_in_a_layer():
    """Pairs come out by height layer of their lower ball; within a layer the side-by-side
    pairs before the stacked ones (|dz| > |d| / 2), each group in its input order."""
    from water_tank_sim import balls

    rng = np.random.default_rng(0)
    pos = rng.uniform(-1.0, 1.0, size=(400, 3))
    pi = rng.integers(0, 400, size=3000)
    pj = rng.integers(0, 400, size=3000)
    layer = 0.1
    order = balls.height_order(pos, pi, pj, layer)
    assert sorted(order) == list(range(3000))
    d = pos[pj] - pos[pi]
    stacked = 4.0 * d[:, 2] ** 2 > (d ** 2).sum(axis=1)
    zlo = np.minimum(pos[pi, 2], pos[pj, 2])
    key = np.floor((zlo - zlo.min()) / layer).astype(np.int64) * 2 + stacked
    expect = np.lexsort((np.arange(3000), key))  # stable by (layer, kind)
    np.testing.assert_array_equal(order, expect)
    assert stacked.any() and (~stacked).any()


def test_ordinary_commands_round_as_the_plain_formulas():
    """Bounding overflowing inputs must not change the rounding of ordinary ones (old bags
    resim bit-identically): q / |q| and v * (limit / |v|) exactly, scaling only on overflow."""
    import math

    import msg_adapters as ma
    from water_tank_sim.tank import TankDriver, clamp_norm

    rng = np.random.default_rng(3)
    for _ in range(200):
        q = rng.normal(size=4) * rng.uniform(0.1, 10.0)
        unit, _ = ma.quaternion_from_xyzw(q)
        assert np.array_equal(unit, q / float(np.sqrt(np.dot(q, q))))
        v = rng.normal(size=3) * 100.0
        n = float(np.linalg.norm(v))
        assert np.array_equal(clamp_norm(v, 5.0), v * (5.0 / n) if n > 5.0 else v)
    huge = np.array([1e200, -1e200, 0.0])
    assert np.allclose(clamp_norm(huge, 2.0), np.array([1.0, -1.0, 0.0]) * math.sqrt(2.0))
    assert np.allclose(ma.quaternion_from_xyzw([0.0, 0.0, 0.0, 1e160])[0], [0, 0, 0, 1])
    driver = TankDriver.__new__(TankDriver)
    q = np.array([0.1, 0.2, 0.3, 0.9])
    driver.set_target_orientation(q)
    assert np.array_equal(driver.target, q / float(np.linalg.norm(q)))


def test_wall_kernels_write_through_their_bundles():
    """The parallel wall kernels write into the arrays of the named tuples they take (Numba
    0.6x drops writes to arrays tuple-unpacked inside a parallel function; the kernels read
    the fields by name)."""
    from water_tank_sim import walls
    from water_tank_sim.tank import Tank

    tk = Tank.box((1.0, 1.0, 1.0))
    n = 3
    pos = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -0.495], [0.2, 0.1, 0.0]])
    vel = np.zeros((n, 3))
    rad = np.full(n, 0.01)
    sc = walls.WallScratch(target=np.empty((n, 6)), lam=np.ones((n, 6)),
                           ft=np.ones((n, 6, 3)), fr=np.ones((n, 6, 3)),
                           near=np.zeros(n, np.uint8), clear=np.full(n, -np.inf))
    omega = np.zeros((n, 3))
    params = walls.WallParams(gz=-9.81, restitution=0.5, friction=0.2, v_rest=0.04, skin=0.01,
                              h=1.0 / 240)
    walls.wall_contacts(pos, vel, omega, rad, n, tk.walls(), params, sc, np.inf)
    np.testing.assert_allclose(sc.clear[[0, 2]], [0.49, 0.29])
    assert list(sc.near) == [0, 1, 0] and sc.clear[1] == -np.inf
    assert np.all(sc.lam[1] == 0.0) and np.all(sc.ft[1] == 0.0) and np.all(sc.fr[1] == 0.0)
    vel[1, 2] = -1.0
    walls.solve_walls(pos, vel, omega, rad, n, tk.walls(), 0.2, 0.0, sc)
    assert vel[1, 2] > -1.0  # the floor constraint acted
