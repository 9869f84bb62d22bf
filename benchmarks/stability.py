"""Stability benchmark: stiff and extreme cases, each checked for finite, contained, bounded."""

# Every case runs headless and is checked after EVERY tick:
#   finite     no NaN/inf in any position or velocity;
#   contained  every sphere inside every wall (clearance >= -1e-9 m);
#   bounded    energy never exceeds what the inputs can supply, by a stated margin:
#              fixed tank:  KE + PE <= E0 + margin (gravity is in PE; nothing else does work);
#              moving tank: a wall moving at <= U returns a particle at most e(|v|+U)+U, whose
#              fixed point is v* = U (1+e)/(1-e); so every particle's speed stays below
#              max(v0, v*) + sqrt(2 g H) (H the tank height), and KE <= 1/2 M that^2;
#              a tank that stops (Case.still_from): the moving-tank bound until then, after
#              it the fixed-tank bound from the energy at that moment (the sloshing cases:
#              nothing does work on the water once the tank is level again).
# The worst ball overlap (fraction of a diameter) and, for fluids, the worst density error are
# reported (the density each model's solver holds: pbf and clavet the SPH sum at the
# particles, surface band excluded; flip its cells' compression, HELD_DENSITY, as it does not
# keep the SPH sum at rest per particle); a case also fails if its overlap has not recovered
# below 5 % of a diameter by the end (a solver that leaves particles inside each other is not
# stable, just contained).

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from water_tank_sim.config import make_config
from water_tank_sim.fluids import sloshing
from water_tank_sim.quaternion import quat_from_axis_angle
from water_tank_sim.simulator import Simulator

# The sloshing cases' tank is level and still from here [s]: the scene's tilt time, the hold
# and the slew back (sloshing.SETTLE_AFTER_LEVEL).
SLOSH_STILL = (make_config({'scene': 'slosh'}).tilt_time + sloshing.SLOSH_HOLD
               + sloshing.SETTLE_AFTER_LEVEL)
ENERGY_MARGIN = 0.01  # relative, of the initial mechanical energy above the tank floor
RECOVERED_OVERLAP = 0.05  # final overlap must be below this fraction of a diameter
HELD_DENSITY = {'flip': 'solver_density_error_max'}  # per fluid_model; else the SPH sum's
REST_P90 = 1e-3  # [m/s] a resting pile's 90th-percentile ball speed, at most
REST_MAX = 1e-2  # [m/s] and its fastest ball
REST_COM = 1e-3  # [m] how far its centre of mass may move while it rests


@dataclass
class Case:
    """One stability case: a config, how to set it up, how long to run, how to drive it."""

    name: str
    what: str
    values: dict
    duration: float
    quick_duration: float
    setup: Callable[[Simulator], None] | None = None
    drive: Callable[[Simulator], None] | None = None  # called before every tick
    moving_tank: bool = False
    overlap_every: int = 1  # ticks between overlap checks (they build a neighbour list)
    settle: float = 0.0  # seconds run after the drive stops, before the final overlap check
    still_from: float = 0.0  # [s] a moving tank is still from then on (0: moving_tank decides)
    # [s] from then on the balls must rest (0: not checked): every tick's 90th-percentile
    # speed <= REST_P90 and largest <= REST_MAX, the centre of mass moving < REST_COM to the end
    rest_from: float = 0.0


@dataclass
class Result:
    """What one case did."""

    name: str
    what: str
    particles: int = 0
    ticks: int = 0
    wall_s: float = 0.0
    finite: bool = True
    contained: bool = True
    bounded: bool = True
    worst_overlap: float = 0.0  # fraction of the smallest diameter
    final_overlap: float = 0.0
    worst_density_error: float | None = None
    energy_ratio: float = 0.0  # worst (E or KE) / its bound
    rest: tuple[float, float, float] | None = None  # worst p90, max [m/s], COM move [m]
    notes: list[str] = field(default_factory=list)

    @property
    def rests(self) -> bool:
        return self.rest is None or (self.rest[0] <= REST_P90 and self.rest[1] <= REST_MAX
                                     and self.rest[2] < REST_COM)

    @property
    def passed(self) -> bool:
        return (self.finite and self.contained and self.bounded and self.rests
                and self.final_overlap < RECOVERED_OVERLAP)


def _mech_energy(sim: Simulator, floor_z: float) -> float:
    st = sim.state
    n = st.n
    z = st.pos[:n, 2] - floor_z
    return st.kinetic_energy() + sim.cfg.gravity * float(st.mass[:n] @ z)


def _spawn_coincident(sim: Simulator) -> None:
    pts = np.repeat(np.array([[0.0, 0.0, 0.0], [0.1, 0.05, -0.1]]), 200, axis=0)
    sim.spawn(pts)


def _spawn_giants(sim: Simulator) -> None:
    sim.spawn(np.array([[0.0, 0.0, -1.0], [0.02, 0.0, 0.0], [0.0, 0.03, 1.0]]))


def _spin_shake(sim: Simulator) -> None:
    # 50 rad/s about a tilted axis, linear velocity +-10 m/s along x reversing every 0.1 s.
    sign = 1.0 if int(sim.time / 0.1 + 1e-9) % 2 == 0 else -1.0
    axis = np.array([0.3, 0.2, 1.0]) / np.linalg.norm([0.3, 0.2, 1.0])
    sim.driver.set_cmd_vel(np.array([10.0 * sign, 0.0, 0.0]), 50.0 * axis, sim.time)


def _spawn_every_tick(sim: Simulator) -> None:
    # Each tick's block at another place (deterministic in seed and tick): sites that overlap
    # the blocks before go to the nearest free room or wait for it, so the tank fills.
    if sim.state.free > 0:
        centre = np.random.default_rng([sim.cfg.seed, sim.tick]).uniform(-0.3, 0.3, 3)
        sim.spawn_block(centre)  # what exceeds capacity or the packing is dropped


def _tilt_at(t: float, axis: tuple[float, float, float], deg: float):
    """A drive that commands the tank to ``deg`` about ``axis`` at sim time t [s]."""
    q = quat_from_axis_angle(np.array(axis), math.radians(deg))

    def drive(sim: Simulator) -> None:
        if abs(sim.time - t) < 0.5 / sim.cfg.rate_hz:
            sim.driver.set_target_orientation(q)
    return drive


def _rest_cases() -> tuple[Case, ...]:
    """A dropped pile at rest for 60 s, level, tilted 30 deg about x, and on a 90 deg wall, at
    1,000 balls (r 25 mm) and 8,000 (r 12.5 mm): resting from 5 s after the last command."""
    cases = []
    for label, extra in (('', {}), ('_8k', {'radius': 0.0125, 'block': (20, 20, 20)})):
        n = '8,000' if extra else '1,000'
        values = {'scene': 'cube_drop', **extra}
        cases.append(Case(f'rest_level_60s{label}', f'{n} balls dropped, then at rest for 60 s',
                          values, 65.0, 8.0, rest_from=5.0))
        for name, axis, deg in (('rest_tilted_60s', (1.0, 0.0, 0.0), 30.0),
                                ('rest_wall_60s', (1.0, 0.0, 0.0), 90.0)):
            slew = math.radians(deg) / make_config(values).max_angular_speed
            cases.append(Case(f'{name}{label}', f'{n} balls at rest, tilted {deg:g} deg about x '
                              f'at 5 s, at rest for 60 s from 5 s after the command', values,
                              70.0 + slew, 11.0 + slew, drive=_tilt_at(5.0, axis, deg),
                              moving_tank=False, still_from=5.0 + slew + 0.1,
                              rest_from=10.0))
    slew = math.radians(30.0) / make_config({'scene': 'cube_drop'}).max_angular_speed
    cases.append(Case('rest_tilted_awake', '1,000 balls, sleep off: the contacts alone bring '
                      'the drop and a 30 deg tilt at 5 s to rest', {'scene': 'cube_drop',
                                                                   'sleep_speed': 0.0},
                      20.0, 11.0 + slew, drive=_tilt_at(5.0, (1.0, 0.0, 0.0), 30.0),
                      still_from=5.0 + slew + 0.1, rest_from=10.0))
    return tuple(cases)


CASES: tuple[Case, ...] = (
    Case('elastic_60s', 'restitution 1, no friction, 1,000 balls, 60 s: no energy growth',
         {'scene': 'cube_drop', 'restitution': 1.0, 'friction': 0.0}, 60.0, 10.0),
    Case('gravity_100g', '100 g on a 1,000-ball pile',
         {'scene': 'cube_drop', 'gravity': 981.0}, 5.0, 2.0),
    Case('zero_g_overlap', 'zero gravity, 400 balls spawned on top of each other',
         {'scene': 'cube_drop', 'gravity': 0.0, 'block': (0, 0, 0)}, 5.0, 2.0,
         setup=_spawn_coincident),
    Case('spin_shake', 'tank at 50 rad/s, shaken at 10 m/s reversing every 0.1 s',
         {'scene': 'cube_drop', 'max_angular_speed': 50.0, 'max_linear_speed': 10.0,
          'max_travel': 1.0, 'cmd_timeout': 0.05}, 5.0, 1.0, drive=_spin_shake,
         moving_tank=True, settle=1.0),
    Case('packed_100k', '100,000 balls in a tank only just big enough (lattice 47x47x46)',
         {'scene': 'cube_drop', 'radius': 0.01, 'block': (47, 47, 46),
          'tank_size': (0.97, 0.97, 1.0), 'block_center': (0.0, 0.0, 0.0),
          'max_particles': 110000}, 2.0, 0.25, overlap_every=10),
    Case('tiny_particles', '1,000 balls of radius 0.5 mm in a 5 cm tank',
         {'scene': 'cube_drop', 'radius': 0.0005, 'tank_size': (0.05, 0.05, 0.05),
          'block_center': (0.0, 0.0, 0.005), 'max_substeps': 512}, 3.0, 1.0),
    Case('giant_particles', '3 balls of radius 0.45 m stacked in a 1 x 1 x 3 m tank',
         {'scene': 'cube_drop', 'radius': 0.45, 'tank_size': (1.0, 1.0, 3.0),
          'block': (0, 0, 0)}, 5.0, 2.0, setup=_spawn_giants),
    Case('clavet_stiff_10', 'Clavet dam break at 10x the default pressure stiffness (c = 108 '
         'm/s: needs 73 substeps; max_substeps raised, else the validator refuses it)',
         {'scene': 'dam_break_clavet', 'fluid_stiffness': 10.0, 'max_substeps': 128}, 3.0, 1.0),
    Case('clavet_stiff_100', 'Clavet dam break at 100x the default stiffness (c = 343 m/s: '
         'needs 229 substeps; max_substeps raised, else the validator refuses it)',
         {'scene': 'dam_break_clavet', 'fluid_stiffness': 100.0, 'max_substeps': 256},
         2.0, 0.5),
    Case('pbf_largest_dt', 'PBF dam break at the largest dt the CLI accepts (rate_hz 1)',
         {'scene': 'dam_break_pbf', 'rate_hz': 1.0}, 10.0, 4.0),
    Case('clavet_largest_dt', 'Clavet dam break at the largest dt the CLI accepts (rate_hz 1: '
         'its sound speed needs 1,373 substeps a tick; max_substeps raised, else refused)',
         {'scene': 'dam_break_clavet', 'rate_hz': 1.0, 'max_substeps': 2048}, 10.0, 4.0),
    Case('slosh_60s', 'PBF sloshing (scene slosh_pbf, 2,000 particles), 60 s after a 6 deg tilt '
         'and back: energy never above its value once level, finite',
         {'scene': 'slosh_pbf'}, 60.0, 10.0, still_from=SLOSH_STILL),
    Case('slosh_clavet_60s', 'Clavet sloshing (scene slosh_clavet at r = 1/32 m, 1,024 '
         'particles), 60 s after the tilt: energy never above its value once level, finite',
         {'scene': 'slosh_clavet', 'radius': 0.03125}, 60.0, 10.0, still_from=SLOSH_STILL),
    Case('flip_largest_dt', 'FLIP dam break at the largest dt the CLI accepts (rate_hz 1: the '
         'grid CFL asks for more than max_substeps, so a substep crosses cells)',
         {'scene': 'dam_break', 'rate_hz': 1.0}, 10.0, 4.0),
    Case('slosh_flip_60s', 'FLIP sloshing (scene slosh, 16,000 particles), 60 s after '
         'the tilt: energy never above its value once level, finite',
         {'scene': 'slosh'}, 60.0, 10.0, still_from=SLOSH_STILL),
    Case('spawn_every_tick', 'a 1,000-ball block dropped every tick until the tank is full',
         {'scene': 'cube_drop', 'max_particles': 20000}, 3.0, 1.5, drive=_spawn_every_tick,
         overlap_every=5, settle=1.0),
) + _rest_cases()

# quick: slosh_60s runs 10 s, rest_tilted_60s 11 s
QUICK = ('elastic_60s', 'gravity_100g', 'zero_g_overlap', 'spin_shake', 'giant_particles',
         'clavet_stiff_10', 'pbf_largest_dt', 'slosh_60s', 'rest_tilted_60s')


def _overlap(sim: Simulator) -> float:
    m = sim.metrics(overlap=True)
    return m['max_overlap'] / (2.0 * float(sim.state.radius[: sim.state.n].min()))


def run_case(case: Case, quick: bool = False) -> Result:
    """Run one case and check it after every tick."""
    sim = Simulator(make_config(case.values))
    if case.setup is not None:
        case.setup(sim)
    res = Result(case.name, case.what)
    floor_z = float(sim.tank.to_world(sim.tank.vertices)[:, 2].min())
    height = float(np.ptp(sim.tank.vertices[:, 2]))
    e = sim.cfg.restitution
    st = sim.state
    e0 = _mech_energy(sim, floor_z) if st.n else 0.0
    v0 = float(np.linalg.norm(st.vel[: st.n], axis=1).max()) if st.n else 0.0
    margin = ENERGY_MARGIN * max(e0, 1e-12) + 1e-9
    driven = int(round((case.quick_duration if quick else case.duration) * sim.cfg.rate_hz))
    ticks = driven + int(round(case.settle * sim.cfg.rate_hz))
    fluid = sim.fluid is not None
    u = 0.0  # largest wall speed so far [m/s]
    still = int(round(case.still_from * sim.cfg.rate_hz))  # first tick of a still tank
    t0 = time.perf_counter()
    rest_tick = int(round(case.rest_from * sim.cfg.rate_hz)) if case.rest_from else -1
    rest_com = None
    for k in range(ticks):
        if case.drive is not None and k < driven:
            before = _mech_energy(sim, floor_z)
            case.drive(sim)
            e0 += _mech_energy(sim, floor_z) - before  # what a spawn brings in
        if sim.pending_spawns:  # block sites placed late, as room appears: brought in too
            before = _mech_energy(sim, floor_z)
            sim.deliver_pending()
            e0 += _mech_energy(sim, floor_z) - before
        if still and k == still:  # from here nothing does work: bound by the energy now
            e0 = _mech_energy(sim, floor_z)
            margin = ENERGY_MARGIN * max(e0, 1e-12) + 1e-9
        sim.step()
        m = sim.metrics(overlap=False)
        res.finite &= m['finite']
        res.contained &= m['contained']
        if not m['finite']:
            res.notes.append(f'non-finite at tick {k}')
            break
        if case.moving_tank or k < still:
            u = max(u, float(np.linalg.norm(sim.tank.velocity))
                    + float(np.linalg.norm(sim.tank.omega)) * sim.tank.bounding_radius)
            vstar = u * (1 + e) / (1 - e) if e < 1 else math.inf
            vmax = max(v0, vstar) + math.sqrt(2 * sim.cfg.gravity * height)
            bound = 0.5 * float(st.mass[: st.n].sum()) * vmax ** 2
            ratio = m['kinetic_energy'] / bound if bound > 0 else 0.0
        else:
            if st.n and e0 == 0.0 and k == 0:
                e0 = _mech_energy(sim, floor_z)  # particles spawned by the first tick
                margin = ENERGY_MARGIN * max(e0, 1e-12) + 1e-9
            ratio = _mech_energy(sim, floor_z) / (e0 + margin) if e0 > 0 else 0.0
            if e0 == 0.0:
                ratio = m['kinetic_energy'] / margin
        res.energy_ratio = max(res.energy_ratio, ratio)
        if 0 <= rest_tick <= k:
            speed = np.linalg.norm(st.vel[:st.n], axis=1)
            com = np.array(m['com_world'])
            rest_com = com if rest_com is None else rest_com
            worst = res.rest or (0.0, 0.0, 0.0)
            res.rest = (max(worst[0], float(np.percentile(speed, 90))),
                        max(worst[1], float(speed.max())),
                        max(worst[2], float(np.linalg.norm(com - rest_com))))
        held = HELD_DENSITY.get(m.get('fluid_model'), 'density_error_max')
        if fluid and m.get(held) is not None:
            res.worst_density_error = max(res.worst_density_error or 0.0, float(m[held]))
        if not fluid and (k % case.overlap_every == 0 or k == ticks - 1):
            ov = _overlap(sim)
            res.worst_overlap = max(res.worst_overlap, ov)
            res.final_overlap = ov
    res.bounded = res.energy_ratio <= 1.0
    res.wall_s = time.perf_counter() - t0
    res.ticks = sim.tick
    res.particles = st.n
    return res


def run(quick: bool = False, names: tuple[str, ...] | None = None,
        echo: Callable[[str], None] = print) -> list[Result]:
    """Run the cases (the quick subset with shorter durations when quick) and print a table."""
    chosen = [c for c in CASES if (names is None or c.name in names)
              and (not quick or names is not None or c.name in QUICK)]
    results = []
    for case in chosen:
        r = run_case(case, quick=quick)
        results.append(r)
        echo(format_row(r))
    return results


HEADER = ('| case | particles | ticks | finite | contained | bounded (E/bound) | worst overlap | '
          'final overlap | worst density error | at rest (p90, max m/s; COM m) | wall s | '
          'result |\n'
          '|---|---|---|---|---|---|---|---|---|---|---|---|')


def format_row(r: Result) -> str:
    """One Markdown table row."""
    dens = '-' if r.worst_density_error is None else f'{r.worst_density_error:.3f}'
    yes = {True: 'yes', False: '**no**'}
    rest = '-' if r.rest is None else (f'{yes[r.rests]} ({r.rest[0]:.1e}, {r.rest[1]:.1e}; '
                                       f'{r.rest[2]:.1e})')
    return (f'| {r.name} | {r.particles} | {r.ticks} | {yes[r.finite]} | {yes[r.contained]} | '
            f'{yes[r.bounded]} ({r.energy_ratio:.3f}) | {100 * r.worst_overlap:.2f} % | '
            f'{100 * r.final_overlap:.2f} % | {dens} | {rest} | {r.wall_s:.1f} | '
            f'{"pass" if r.passed else "**FAIL**"} |')



def main(argv: list[str] | None = None) -> int:
    """`water-tank bench stability [--quick] [--case NAME ...] [--out FILE.md]`."""
    import argparse

    p = argparse.ArgumentParser(prog='water-tank bench stability', description=__doc__)
    p.add_argument('--quick', action='store_true', help='a subset with short durations')
    p.add_argument('--case', action='append', help='run only this case (repeatable)')
    p.add_argument('--out', help='also write the Markdown table to this file')
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    print(HEADER)
    results = run(quick=args.quick, names=tuple(args.case) if args.case else None)
    total = time.perf_counter() - t0
    failed = [r.name for r in results if not r.passed]
    summary = (f'stability: {len(results) - len(failed)} of {len(results)} cases pass'
               f'{" (failed: " + ", ".join(failed) + ")" if failed else ""}; '
               f'{total:.0f} s{", quick" if args.quick else ""}')
    print(summary)
    if args.out:
        rows = '\n'.join(format_row(r) for r in results)
        with open(args.out, 'w') as f:
            f.write(f'{HEADER}\n{rows}\n\n{summary}\n')
    return 1 if failed else 0
