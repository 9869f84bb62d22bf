"""Accuracy benchmark: error against run time (work-precision) for balls, pbf, clavet and flip."""

# For each model the cost knobs are swept and every setting is run headless; each row reports
# the wall time per simulated second and the errors of that setting against a stated reference
# (every measure, its units and its reference: LEGEND below, which the report prints).
#
# Knobs. balls: substeps x iterations; pbf: substeps x pbf_iterations; clavet: substeps, with
# fluid_stiffness fixed (its sound speed is a property of the fluid, so it has a stability floor
# of substeps per tick, min_substeps; settings below it would repeat the floor's run and are not
# swept); flip: substeps (its grid CFL rule, flip_cfl cells a substep, raises them where the
# flow is fast). The grid runs with the CFL rule on (balls: cfl = 0.4; fluids: fluid_cfl and
# the model's own rule, the defaults: substeps is a floor that fast motion raises); the series
# 'cfl_off' sets cfl = fluid_cfl = 0, so substeps is exactly the substeps per tick (the raw
# time step, and the push test: every row records whether each of its runs stayed finite and
# contained after every tick).
#
# References. Balls: analytic results (free fall, e^2 per bounce, momentum and energy
# conservation), and for the statistics of the chaotic cube_drop the run at the reference
# setting (finer than every swept one). Fluids: rho0 and the hydrostatic profile (analytic),
# and for the dam_break the reference setting's run. The dam break of every setting starts
# from one state, the column settled behind a gate with the scene defaults (a convergence
# study needs one initial state; PBF's column is then relaxed to its rest density, so that no
# setting starts with the compression its finite iterations leave; see gate_column). The
# reference is also run from a copy of that state moved by PERTURBATION spacings ('seed' row):
# its difference from the reference is the noise floor of the chaotic statistics.
#
# Timing. Wall (and CPU) time around Simulator.step() only, after a warm-up of every scene
# (Numba compile / cache load excluded); single-threaded (these sizes are below
# simulator.PARALLEL_MIN); the fastest of plan.repeats runs. The machine is shared: times still
# vary by ~20 % between runs. Pareto-best: no other row of the model is at most as slow and at
# most as wrong in both ranked errors (RANK_KEYS: the primary and a second), and better in one.

from __future__ import annotations

import argparse
import csv
import functools
import math
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from water_tank_sim import integrate, walls
from benchmarks import resolution
from water_tank_sim.config import SPEC_BY_NAME, make_config
from water_tank_sim.fluids import measures
from water_tank_sim.fluids.names import scene_name
from water_tank_sim.scenes.water import FLIP_RADIUS, dam_measures
from water_tank_sim.simulator import Simulator

MODELS = ('balls', 'pbf', 'clavet', 'flip')
FLUIDS = MODELS[1:]
SCENE = {'balls': 'cube_drop', **{m: scene_name('dam_break', m) for m in FLUIDS}}
REST_SCENE = {m: scene_name('tilt', m) for m in FLUIDS}
# The fluid test sizes (as in test_fluids): a small dam break and still water in a small cube.
DAM = {'tank_size': (0.6, 0.12, 0.3), 'radius': 0.0075, 'dam_width': 0.12}
STILL = {'tank_size': (0.4, 0.4, 0.4), 'radius': 0.02, 'fluid_depth': 0.2, 'tilt_time': 1000.0}
SAMPLE_EVERY = 0.1  # [s] between profile and density samples
GAS_SPEED = 1.5     # [m/s] initial speed of the elastic gas
FLOOR_ERROR = 1e-17  # errors are drawn at least this large on the log axis
# The errors whose convergence tables (substeps x iterations) the report prints, after PRIMARY.
CONVERGENCE = {'balls': ('com_err_m',),
               'pbf': ('dam_err_rel', 'rest_density_error_mean', 'start_speed_m_s'),
               'clavet': ('dam_err_rel',), 'flip': ('dam_err_rel', 'rest_density_error_mean')}
VS_REFERENCE = ('com_err_m', 'ke_err_rel', 'profile_err', 'front_err_rel', 'height_err_rel',
                'dam_err_rel')  # the errors measured against the reference run
GATE_RELAX_ITER = 5000  # pbf: passes allowed to relax the gate column (PBF.relax)
PERTURBATION = 1e-3  # noise-floor run: the dam column moved by this many spacings (RMS)
# The error each model's Pareto marking and plot use: for both fluids the dam_break against the
# reference setting (it converges with the time step; before issue #6 PBF's did not and PBF was
# ranked by its density error, still reported as its second error).
PRIMARY = {'balls': 'gas_energy_drift_rel', 'pbf': 'dam_err_rel', 'clavet': 'dam_err_rel',
           'flip': 'dam_err_rel'}
# The errors the Pareto marking ranks by, with the wall time: the primary and a second one.
RANK_KEYS = {'balls': ('gas_energy_drift_rel', 'com_err_m'),
             'pbf': ('dam_err_rel', 'density_error_rel'),
             'clavet': ('dam_err_rel', 'density_error_rel'),
             'flip': ('dam_err_rel', 'density_error_rel')}
PRIMARY_TEXT = {
    'balls': '|E(T)/E0 - 1|, elastic gas without gravity (analytic: E conserved)',
    'pbf': 'dam_break front + column height vs reference [a]',
    'clavet': 'dam_break front + column height vs reference [a]',
    'flip': 'dam_break front + column height vs reference [a]',
}


@dataclass(frozen=True)
class Setting:
    """One point of a sweep.

    Attributes:
        model: 'balls', 'pbf', 'clavet' or 'flip'; series: 'grid', 'cfl_off', 'reference' or
            'seed'.
        substeps: cfg.substeps; iterations: cfg.iterations (balls) or cfg.pbf_iterations (pbf),
            None for clavet and flip; cfl: cfg.cfl (0: for a fluid also cfg.fluid_cfl, the CFL
            rule off); seed: cfg.seed.
    """

    model: str
    series: str
    substeps: int
    iterations: int | None
    cfl: float = SPEC_BY_NAME['cfl'].default
    seed: int = 0

    @property
    def label(self) -> str:
        it = '' if self.iterations is None else f' i{self.iterations}'
        cfl = '' if self.cfl == SPEC_BY_NAME['cfl'].default else f' cfl{self.cfl:g}'
        seed = f' seed{self.seed}' if self.seed else ''
        return f's{self.substeps}{it}{cfl}{seed}'

    def values(self) -> dict[str, Any]:
        """The config keys this setting sets (on top of each run's own keys)."""
        out: dict[str, Any] = {'substeps': self.substeps, 'cfl': self.cfl, 'seed': self.seed,
                               'max_substeps': max(64, 2 * self.substeps)}
        if self.iterations is not None:
            out['iterations' if self.model == 'balls' else 'pbf_iterations'] = self.iterations
        if self.cfl <= 0.0 and self.model != 'balls':
            out['fluid_cfl'] = 0.0  # a fluid's substeps follow fluid_cfl, not cfl
        return out

    def is_default(self) -> bool:
        """True when this is the scene default (substeps, iterations, cfl, seed)."""
        cfg = make_config({'scene': SCENE[self.model]})
        it = {'balls': cfg.iterations, 'pbf': cfg.pbf_iterations}.get(self.model)
        # clavet runs at least its stability floor: a default below it is the floor's row
        subs = max(cfg.substeps, clavet_floor()) if self.model == 'clavet' else cfg.substeps
        return (self.series == 'grid' and self.substeps == subs
                and self.iterations == it and self.cfl == cfg.cfl and self.seed == cfg.seed)


@dataclass(frozen=True)
class Plan:
    """What to run: the settings per model and the simulated durations [s]."""

    settings: dict[str, tuple[Setting, ...]]
    balls_duration: float = 2.0
    dam_duration: float = 0.8
    settle_duration: float = 1.0
    rest_duration: float = 1.0
    repeats: int = 2  # timed runs per setting; the fastest counts
    name: str = 'full'
    # The resolution study (benchmarks/resolution.py): its settings, the sloshing ring-down [s]
    # and the dam-break duration against experiment [s] (None: the published range).
    resolution: tuple[resolution.ResSetting, ...] = ()
    slosh_duration: float = 3.0
    dam_exp_duration: float | None = None


def _sweep(model: str, substeps: tuple[int, ...], iterations: tuple[int | None, ...],
           ref: tuple[int, int | None], cfl_off: tuple[int, ...] = (),
           cfl_off_iterations: int | None = None, seed_row: bool = True) -> tuple[Setting, ...]:
    """The reference first (the others are compared with its run), its perturbed copy, the
    grid substeps x iterations, then the cfl 0 series."""
    out = [Setting(model, 'reference', ref[0], ref[1])]
    if seed_row:
        out.append(Setting(model, 'seed', ref[0], ref[1], seed=1))
    out += [Setting(model, 'grid', s, i) for s in substeps for i in iterations]
    out += [Setting(model, 'cfl_off', s, cfl_off_iterations, cfl=0.0) for s in cfl_off]
    return tuple(out)


@functools.lru_cache(maxsize=1)
def clavet_floor() -> int:
    """Substeps per tick below which Clavet adds substeps for stability (min_substeps), the
    larger of the dam_break and the still-water sizes: a setting below it runs at it."""
    out = 1
    for scene, values in ((SCENE['clavet'], DAM), (REST_SCENE['clavet'], STILL)):
        sim = Simulator(make_config({'scene': scene, **values}))
        out = max(out, sim.fluid.min_substeps(sim.cfg.dt))
    return out


def _clavet_substeps(base: tuple[int, ...], multiples: tuple[float, ...] = (1.5, 2.0)
                     ) -> tuple[tuple[int, ...], int]:
    """(swept substeps, reference substeps): ``base`` raised to the stability floor F
    (duplicates dropped) plus the given multiples of F; the reference twice the largest."""
    floor = clavet_floor()
    subs = tuple(sorted({max(floor, s) for s in base} | {int(round(m * floor))
                                                          for m in multiples}))
    return subs, 2 * subs[-1]


# Resolution study radii [m]: the dam (a = 0.12 m: a / d = 4, 6, 8, 12 spacings) and the
# sloshing case (0.25 m deep: 3-7 layers; 0.025 m is pbf's and clavet's scene default, 2,000
# particles); flip also at its scene default (10 layers, 16,000 particles) and at 11 layers,
# whose still surface lies in the middle of its cells (FLIP_SLOSH_RADII).
DAM_RADII = (0.015, 0.01, 0.0075, 0.005)
SLOSH_RADII = (1 / 24, 1 / 32, 0.025, 1 / 56)
FLIP_SLOSH_RADII = (*SLOSH_RADII, FLIP_RADIUS, 0.25 / 22)


def full_plan() -> Plan:
    """The full sweep (5-6 minutes on this shared 2-core machine) and the resolution study
    (about 15 more)."""
    csubs, cref = _clavet_substeps((1, 2, 4, 8, 16, 32))
    coff = tuple(s for s in (1, 2, 4, 8, 16) if s >= csubs[0])  # below the floor: the same run
    res = (resolution.sweep(('pbf',), DAM_RADII, SLOSH_RADII, {'pbf': (None, 8)})
           + resolution.sweep(('clavet',), DAM_RADII, SLOSH_RADII[:3], {'clavet': (None,)})
           + resolution.sweep(('flip',), DAM_RADII, FLIP_SLOSH_RADII, {'flip': (None,)}))
    return Plan({
        'balls': _sweep('balls', (1, 2, 4, 8, 16, 32), (1, 2, 4, 8), (64, 32),
                        (1, 2, 4, 8, 16), 8),
        'pbf': _sweep('pbf', (1, 2, 4, 8, 16), (1, 2, 4, 8), (32, 16), (1, 2, 4, 8, 16), 4),
        'clavet': _sweep('clavet', csubs, (None,), (cref, None), coff),
        # no cfl 0 series: at this size and 60 Hz flip's CFL rule never adds a substep (the
        # series repeated the grid's runs); its largest time step is bench stability's
        'flip': _sweep('flip', (1, 2, 4, 8, 16), (None,), (64, None)),
    }, resolution=res)


def quick_plan() -> Plan:
    """A subset with shorter runs (about two minutes): the resolution study at its three
    coarsest radii (clavet sloshing: two), scene substeps, the dam break to T' = 4 and a 2 s
    sloshing ring-down."""
    csubs, _ = _clavet_substeps((1,), (1.5,))
    res = (resolution.sweep(('pbf',), DAM_RADII[:3], (1 / 16, 1 / 24, 1 / 32),
                            {'pbf': (None,)})
           + resolution.sweep(('clavet',), DAM_RADII[:3], (1 / 16, 1 / 24),
                              {'clavet': (None,)})
           + resolution.sweep(('flip',), DAM_RADII[:3], (1 / 16, 1 / 24), {'flip': (None,)}))
    return Plan({
        'balls': _sweep('balls', (1, 4, 16), (1, 8), (64, 32), seed_row=False),
        'pbf': _sweep('pbf', (1, 4, 16), (1, 4), (16, 8), seed_row=False),
        'clavet': _sweep('clavet', csubs[:1], (None,), (csubs[-1], None), seed_row=False),
        'flip': _sweep('flip', (1, 4), (None,), (16, None), seed_row=False),
    }, balls_duration=1.0, dam_duration=0.4, settle_duration=0.5, rest_duration=0.5,
        repeats=1, name='quick', resolution=res, slosh_duration=2.0,
        dam_exp_duration=4.0 * math.sqrt(DAM['dam_width'] / 9.81))


def run_resolution(plan: Plan, echo: Callable[[str], None] = print
                   ) -> list[resolution.ResRow]:
    """The plan's resolution study (benchmarks/resolution.py)."""
    return resolution.run(plan.resolution, plan.dam_exp_duration, plan.slosh_duration, echo)


@dataclass
class Row:
    """The measures of one setting (LEGEND: each error key, its units and its reference)."""

    setting: Setting
    ticks: int = 0
    steps: int = 0  # substeps of the timed run
    sim_s: float = 0.0  # simulated time of the timed run [s]
    wall_s: float = 0.0  # wall time of the timed run, step() only [s]
    cpu_s: float = 0.0
    ok: bool = True  # every run finite and contained after every tick
    errors: dict[str, float] = field(default_factory=dict)
    pareto: bool = False

    @property
    def wall_per_sim_s(self) -> float:
        return self.wall_s / self.sim_s if self.sim_s else math.nan

    @property
    def primary(self) -> float:
        return abs(self.errors.get(PRIMARY[self.setting.model], math.nan))


# ------------------------------------------------------------------------------ running
@dataclass
class Trace:
    """Per-tick statistics of a timed run, for comparison with the reference run."""

    com: list[np.ndarray] = field(default_factory=list)  # [m, tank frame]
    ke: list[float] = field(default_factory=list)  # [J]
    front: list[float] = field(default_factory=list)  # [m]
    height: list[float] = field(default_factory=list)  # [m]
    profiles: list[np.ndarray] = field(default_factory=list)  # fractions per height bin
    density_mean: list[float] = field(default_factory=list)
    density_max: list[float] = field(default_factory=list)


class _Run:
    """Steps a simulator, timing step() only and checking finite / contained every tick."""

    def __init__(self, sim: Simulator) -> None:
        self.sim = sim
        self.wall = 0.0
        self.cpu = 0.0
        self.steps = 0
        self.ok = True
        self._clear = np.empty(sim.state.capacity)

    def step(self) -> None:
        sim = self.sim
        w0, c0 = time.perf_counter(), time.process_time()
        sim.step()
        self.wall += time.perf_counter() - w0
        self.cpu += time.process_time() - c0
        self.steps += sim.last_substeps
        st, tk = sim.state, sim.tank
        n = st.n
        if n:
            walls.wall_clearance(st.pos, st.radius, n, tk.world_normals, tk.world_offsets,
                                 self._clear)
            self.ok &= bool(integrate.all_finite(st.pos, st.vel, n))
            self.ok &= bool(self._clear[:n].min() >= -1e-9)


def _sim(scene: str, setting: Setting, **values: Any) -> Simulator:
    return Simulator(make_config({'scene': scene, **values, **setting.values()}))


def _energy(sim: Simulator) -> float:
    """KE + PE above the floor (centres at rest on it have PE 0) [J]."""
    st = sim.state
    n = st.n
    floor = float(sim.tank.to_world(sim.tank.vertices)[:, 2].min())
    z = st.pos[:n, 2] - floor - st.radius[:n]
    return st.kinetic_energy() + sim.cfg.gravity * float(st.mass[:n] @ z)


def _profile(sim: Simulator, width: float) -> np.ndarray:
    """Fraction of particles per height bin of ``width`` [m] (tank frame, floor up)."""
    st, tk = sim.state, sim.tank
    lo, hi = tk.vertices[:, 2].min(), tk.vertices[:, 2].max()
    edges = np.arange(lo, hi + width, width)
    z = tk.to_tank(st.pos[: st.n])[:, 2]
    hist, _ = np.histogram(z, bins=edges)
    return hist / max(1, st.n)


def _record(sim: Simulator, trace: Trace) -> None:
    st = sim.state
    n = st.n
    m = st.mass[:n]
    com = (m @ st.pos[:n]) / m.sum() if n else np.zeros(3)
    trace.com.append(sim.tank.to_tank(com[None])[0])
    trace.ke.append(st.kinetic_energy())


def _timed_run(sim: Simulator, duration: float, trace: Trace, fluid: bool) -> _Run:
    run = _Run(sim)
    every = max(1, int(round(SAMPLE_EVERY * sim.cfg.rate_hz)))
    width = 2.0 * sim.cfg.radius
    ticks = int(round(duration * sim.cfg.rate_hz))
    for k in range(ticks):
        run.step()
        _record(sim, trace)
        if fluid:
            dm = dam_measures(sim.fluid)
            trace.front.append(dm['front_position_m'])
            trace.height.append(dm['column_height_m'])
        if (k + 1) % every == 0 or (k == ticks - 1 and not trace.profiles):
            trace.profiles.append(_profile(sim, width))
            if fluid:
                mean, worst = density_error(sim)
                trace.density_mean.append(mean)
                trace.density_max.append(worst)
    return run


def density_error(sim: Simulator) -> tuple[float, float]:
    """(mean, max) density error of the water against rho0 (measures.density_errors).

    pbf and clavet: the SPH sum at the particles, surface band excluded. flip: its cells'
    density (the particles' trilinear weight at the fluid cell centres over its rest value,
    what its projection holds at rho0): its particles are not kept evenly spaced, so their
    SPH sum measures how they bunch within a cell, not the water's density.
    """
    fluid = sim.fluid
    if fluid.name == 'flip':
        return float(fluid.last_error[0]), float(fluid.last_error[1])
    rho, band = fluid.measure_density()
    err = measures.density_errors(rho, band, fluid.rho0)
    return err['density_error_mean'], err['density_error_max']


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else math.nan


def compare(trace: Trace, ref: Trace, length: float) -> dict[str, float]:
    """Statistics of ``trace`` against the reference trace (same ticks).

    Args:
        length: the length scale of front and height errors [m] (dam width a).
    """
    com = np.array(trace.com) - np.array(ref.com)
    ke_ref = np.array(ref.ke)
    out = {
        'com_err_m': _rms(np.linalg.norm(com, axis=1)),
        'ke_err_rel': _rms(np.array(trace.ke) - ke_ref) / max(float(ke_ref.max()), 1e-300),
        'profile_err': float(np.mean([0.5 * np.abs(a - b).sum()
                                      for a, b in zip(trace.profiles, ref.profiles)])),
    }
    if trace.front:
        front = _rms(np.array(trace.front) - np.array(ref.front)) / length
        height = _rms(np.array(trace.height) - np.array(ref.height)) / length
        out.update(front_err_rel=front, height_err_rel=height,
                   dam_err_rel=math.sqrt(0.5 * (front * front + height * height)))
    return out


def _stepped(sim: Simulator, ticks: int, row: Row, each: Callable[[], None] | None = None
             ) -> None:
    run = _Run(sim)
    for _ in range(ticks):
        run.step()
        if each is not None:
            each()
    row.ok &= run.ok


def _freefall(setting: Setting, row: Row) -> None:
    """freefall_err_m: a ball thrown in `rain`, against x0 + v0 t + g t^2 / 2 [m]."""
    sim = _sim('rain', setting, block=(0, 0, 0))
    x0, v0 = np.array([0.0, 0.0, 0.3]), np.array([0.3, 0.2, 0.5])
    sim.spawn(x0[None], v0[None])
    g = np.array([0.0, 0.0, -sim.cfg.gravity])
    worst = [0.0]

    def check() -> None:
        t = sim.time
        exact = x0 + v0 * t + 0.5 * g * t * t
        worst[0] = max(worst[0], float(np.abs(sim.state.pos[0] - exact).max()))

    _stepped(sim, int(round(0.4 * sim.cfg.rate_hz)), row, check)  # lands at t ~ 0.45 s
    row.errors['freefall_err_m'] = worst[0]


def _apex(setting: Setting, row: Row) -> None:
    """apex_err_rel: apex ratios of three bounces (e = 0.8, mu = 0) against e^2."""
    e = 0.8
    sim = _sim('cube_drop', setting, block=(0, 0, 0), restitution=e, friction=0.0)
    r, g = sim.cfg.radius, sim.cfg.gravity
    floor = float(sim.tank.vertices[:, 2].min())
    sim.spawn(np.array([[0.0, 0.0, floor + r + 0.5]]))
    apex, rising = [0.5], False
    run = _Run(sim)
    while len(apex) < 4 and sim.time < 5.0:
        run.step()
        z, vz = sim.state.pos[0, 2] - floor - r, sim.state.vel[0, 2]
        if vz > 0 and not rising:
            apex.append(z + vz * vz / (2 * g))  # ballistic apex of the new arc
        rising = vz > 0
    row.ok &= run.ok
    ratios = np.array(apex[1:]) / np.array(apex[:-1])
    err = float(np.abs(ratios / e ** 2 - 1.0).max()) if len(ratios) == 3 else math.inf
    row.errors['apex_err_rel'] = err


def _pair(setting: Setting, row: Row) -> None:
    """pair_momentum_err_rel, pair_energy_err_rel: an oblique e = 1 impact without gravity."""
    sim = _sim('cube_drop', setting, block=(0, 0, 0), restitution=1.0, friction=0.0,
               gravity=0.0)
    sim.spawn(np.array([[-0.2, 0.0, 0.0]]), np.array([[2.0, 0.0, 0.0]]), radius=0.04)
    sim.spawn(np.array([[0.2, 0.03, 0.0]]), np.array([[-1.0, 0.0, 0.0]]), radius=0.025)
    st = sim.state
    p0, e0 = st.mass[:2] @ st.vel[:2], st.kinetic_energy()
    scale = float(st.mass[:2] @ np.linalg.norm(st.vel[:2], axis=1))
    v0 = st.vel[:2].copy()
    _stepped(sim, 10, row)  # they meet at t ~ 0.11 s, long before a wall
    collided = not np.allclose(st.vel[:2], v0)
    row.errors['pair_momentum_err_rel'] = (float(np.linalg.norm(st.mass[:2] @ st.vel[:2] - p0))
                                           / scale if collided else math.inf)
    row.errors['pair_energy_err_rel'] = abs(st.kinetic_energy() - e0) / e0


def gas_points(speed: float = GAS_SPEED, k: int = 7, spacing: float = 0.12,
               seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """A dilute elastic gas: k^3 centres [m, tank frame] and velocities of |v| = speed [m/s]."""
    ax = (np.arange(k) - (k - 1) / 2.0) * spacing
    pts = np.stack(np.meshgrid(ax, ax, ax, indexing='ij'), axis=-1).reshape(-1, 3)
    v = np.random.default_rng(seed).normal(size=pts.shape)
    return pts, speed * v / np.linalg.norm(v, axis=1)[:, None]


def _elastic(setting: Setting, row: Row, duration: float) -> None:
    """Energy with e = 1, mu = 0 over ``duration``: gas_ (no gravity: every collision is an
    elastic impact, E = KE must be conserved), gas_g_ (the same gas under gravity, E = KE + PE:
    approaches slower than the resting threshold 2 g h are resting contacts by design, so
    balls settling on the floor lose energy) and dense_ (the cube_drop block)."""
    for key, gravity in (('gas', 0.0), ('gas_g', None)):
        extra = {} if gravity is None else {'gravity': gravity}
        sim = _sim('cube_drop', setting, block=(0, 0, 0), restitution=1.0, friction=0.0,
                   **extra)
        ticks = int(round(duration * sim.cfg.rate_hz))
        sim.spawn(*gas_points())
        e0 = _energy(sim)
        _stepped(sim, ticks, row)
        row.errors[f'{key}_energy_change_rel'] = _energy(sim) / e0 - 1.0
        row.errors[f'{key}_energy_drift_rel'] = abs(row.errors[f'{key}_energy_change_rel'])
    sim = _sim('cube_drop', setting, restitution=1.0, friction=0.0)
    e0 = _energy(sim)
    _stepped(sim, ticks, row)
    row.errors['dense_energy_change_rel'] = _energy(sim) / e0 - 1.0


def run_balls(setting: Setting, plan: Plan) -> tuple[Row, Trace]:
    """Every ball measure of one setting; the trace is of the timed cube_drop run."""
    row = Row(setting)
    _freefall(setting, row)
    _apex(setting, row)
    _pair(setting, row)
    _elastic(setting, row, plan.balls_duration)
    trace = Trace()
    run = _timed_run(_sim('cube_drop', setting), plan.balls_duration, trace, fluid=False)
    _finish(row, run, plan, lambda: _sim('cube_drop', setting))
    return row, trace


def _settle(sim: Simulator, duration: float, row: Row) -> None:
    """Run ``duration`` [s], then stop every particle (a damped start: still water at the
    setting's own equilibrium, without the start-up transient of the lattice)."""
    _stepped(sim, int(round(duration * sim.cfg.rate_hz)), row)
    sim.state.vel[: sim.state.n] = 0.0


def gate_column(model: str, plan: Plan) -> np.ndarray:
    """The dam column settled behind a gate: positions [m, dam tank frame], lattice order.

    Still water of depth 2a in a tank a wide (the dam's region), settled with the scene
    defaults of the model for plan.settle_duration and stopped (pbf: and relaxed to the rest
    density), shifted against the -x wall of the dam tank. Every setting of the model starts
    its dam break from this same state.
    """
    a = DAM['dam_width']
    size = DAM['tank_size']
    gate = Simulator(make_config({'scene': REST_SCENE[model], 'tank_size': (a, size[1], size[2]),
                                  'radius': DAM['radius'], 'fluid_depth': 2 * a,
                                  'tilt_time': 1000.0}))
    _settle(gate, plan.settle_duration, Row(Setting(model, 'gate', 0, None)))
    if model == 'pbf':
        # PBF's finite iterations leave a compression in the settled column (up to ~3 % at
        # the floor with the defaults) that depends on the setting; a finer setting would
        # release it within its first substep as a speed ~ 1 / dt. The column is relaxed to
        # the rest density (positions only), so every setting starts without stored energy.
        gate.fluid.relax(0, max_iter=GATE_RELAX_ITER)
    pts = gate.tank.to_tank(gate.state.pos[: gate.state.n])
    pts[:, 0] += -size[0] / 2 + a / 2
    return pts


def run_fluid(setting: Setting, plan: Plan, column: np.ndarray | None = None
              ) -> tuple[Row, Trace]:
    """Every fluid measure of one setting; the trace is of the timed dam_break run.

    Args:
        column: the dam's initial positions (gate_column); None computes them.
    """
    row = Row(setting)
    # Start-up: the scene's own lattice without gravity should stay still (reference v = 0).
    sim = _sim(REST_SCENE[setting.model], setting, **STILL, gravity=0.0)
    _stepped(sim, max(1, int(round(SAMPLE_EVERY * sim.cfg.rate_hz))), row)
    row.errors['start_speed_m_s'] = float(integrate.max_speed(sim.state.vel, sim.state.n))
    # Still water at rest: damped settling, then free for rest_duration.
    sim = _sim(REST_SCENE[setting.model], setting, **STILL)
    _settle(sim, plan.settle_duration, row)
    _stepped(sim, int(round(plan.rest_duration * sim.cfg.rate_hz)), row)
    mean, worst = density_error(sim)
    row.errors['rest_density_error_mean'] = mean
    row.errors['rest_density_error_max'] = worst
    prof = measures.depth_profile(sim.fluid, bins=4)
    rho0g = sim.fluid.rho0 * sim.cfg.gravity
    if len(prof['depth_m']):
        dev = np.abs(prof['pressure_pa'] - rho0g * prof['depth_m'])
        row.errors['hydrostatic_err_rel'] = float(dev.max() / (rho0g * STILL['fluid_depth']))
    else:
        row.errors['hydrostatic_err_rel'] = math.nan
    # The dam break, released from the column settled behind a gate (timed).
    if column is None:
        column = gate_column(setting.model, plan)
    if setting.seed:  # the noise-floor run: the same column, perturbed by a hair
        rng = np.random.default_rng(setting.seed)
        column = column + rng.normal(0.0, PERTURBATION * 2.0 * DAM['radius'], column.shape)
    trace = Trace()
    run = _timed_run(_dam_sim(setting, column), plan.dam_duration, trace, fluid=True)
    row.errors['dam_density_error_mean'] = float(np.mean(trace.density_mean))
    row.errors['dam_density_error_max'] = float(np.max(trace.density_max))
    row.errors['density_error_rel'] = max(row.errors['dam_density_error_mean'],
                                          row.errors['rest_density_error_mean'])
    _finish(row, run, plan, lambda: _dam_sim(setting, column))
    return row, trace


def _dam_sim(setting: Setting, column: np.ndarray) -> Simulator:
    """The dam_break of a setting, its particles placed at ``column`` [m, tank frame], still."""
    sim = _sim(SCENE[setting.model], setting, **DAM)
    n = sim.state.n
    if len(column) != n:
        msg = f'dam_break: the gate column has {len(column)} particles, the scene {n}'
        raise RuntimeError(msg)
    sim.state.pos[:n] = sim.tank.to_world(column)
    sim.state.vel[:n] = 0.0
    return sim


def _finish(row: Row, run: _Run, plan: Plan, again: Callable[[], Simulator]) -> None:
    """Record the timed run; with plan.repeats > 1 time fresh copies of it (untraced) and keep
    the fastest (the least disturbed by other load on the machine)."""
    row.ok &= run.ok
    row.ticks = run.sim.tick
    row.steps = run.steps
    row.sim_s = run.sim.time
    row.wall_s = run.wall
    row.cpu_s = run.cpu
    for _ in range(plan.repeats - 1):
        rerun = _Run(again())
        for _ in range(row.ticks):
            rerun.step()
        row.ok &= rerun.ok
        row.wall_s = min(row.wall_s, rerun.wall)
        row.cpu_s = min(row.cpu_s, rerun.cpu)


def warm_up(models: tuple[str, ...] = MODELS) -> None:
    """Compile / load every kernel the benchmark uses, so no timed run pays for it."""
    for model in models:
        s = Setting(model, 'grid', 1, 1 if model in ('balls', 'pbf') else None)
        plan = Plan({}, balls_duration=2 / 60, dam_duration=SAMPLE_EVERY,
                    settle_duration=1 / 60, rest_duration=1 / 60, repeats=1)
        if model == 'balls':
            run_balls(s, plan)
        else:
            run_fluid(s, plan)


def pareto(points: list[tuple[float, ...]]) -> list[bool]:
    """Which points (cost, error, ...) no other point dominates (<= in all, < in one).

    Non-finite points are never Pareto-best and dominate nothing.
    """
    good = [all(math.isfinite(v) for v in p) for p in points]
    out = []
    for i, p in enumerate(points):
        if not good[i]:
            out.append(False)
            continue
        dominated = any(good[j] and all(a <= b for a, b in zip(q, p)) and q != p
                        for j, q in enumerate(points) if j != i)
        out.append(not dominated)
    return out


def ranked(row: Row) -> bool:
    """Whether a row takes part in the Pareto marking: not the noise-floor copy, nor the
    reference when an error it is ranked by is measured against it (0 by definition)."""
    s = row.setting
    return s.series != 'seed' and not (s.series == 'reference'
                                       and any(k in VS_REFERENCE for k in RANK_KEYS[s.model]))


def mark_pareto(rows: list[Row]) -> None:
    """Set Row.pareto per model on (wall time per simulated second, primary error, second
    error): a setting is Pareto-best when no other is at least as fast and as accurate in both
    errors and better in one. Two errors, because each model has two things to get right
    (balls: energy and the pile's motion; fluids: the flow and the density)."""
    for model in MODELS:
        cand = [r for r in rows if r.setting.model == model and ranked(r)]
        pts = [(r.wall_per_sim_s, *(r.errors.get(k, math.inf) for k in RANK_KEYS[model]))
               for r in cand]
        for r, best in zip(cand, pareto(pts)):
            r.pareto = best


def run(plan: Plan, echo: Callable[[str], None] = print) -> list[Row]:
    """Run every setting of the plan (references first) and mark the Pareto-best rows."""
    warm_up(tuple(m for m in MODELS if plan.settings.get(m)))
    rows: list[Row] = []
    for model in MODELS:
        settings = plan.settings.get(model, ())
        if not settings:
            continue
        column = None if model == 'balls' else gate_column(model, plan)
        length = DAM['dam_width']
        ref_trace = None
        for s in settings:
            row, trace = run_balls(s, plan) if column is None else run_fluid(s, plan, column)
            if ref_trace is None:
                ref_trace = trace  # the first setting is the reference
            row.errors.update(compare(trace, ref_trace, length))
            rows.append(row)
            echo(f'{model:6s} {s.series:9s} {s.label:18s} {row.wall_per_sim_s:8.3f} s/sim-s  '
                 f'{PRIMARY[model]} = {row.primary:.3g}{"" if row.ok else "  NOT OK"}')
    mark_pareto(rows)
    return rows


# ------------------------------------------------------------------------------ output
CSV_KEYS = ('gas_energy_drift_rel', 'gas_energy_change_rel', 'gas_g_energy_drift_rel',
            'gas_g_energy_change_rel', 'dense_energy_change_rel',
            'freefall_err_m', 'apex_err_rel', 'pair_momentum_err_rel', 'pair_energy_err_rel',
            'dam_err_rel', 'front_err_rel', 'height_err_rel', 'com_err_m', 'ke_err_rel',
            'density_error_rel',
            'profile_err', 'dam_density_error_mean', 'dam_density_error_max',
            'rest_density_error_mean', 'rest_density_error_max', 'hydrostatic_err_rel',
            'start_speed_m_s')


def write_csv(rows: list[Row], path: Path) -> None:
    """One row per model x setting: knobs, cost, every error (empty where not measured)."""
    head = ['model', 'series', 'setting', 'substeps', 'iterations', 'cfl', 'seed', 'ticks',
            'steps', 'steps_per_sim_s', 'wall_s_per_sim_s', 'cpu_s_per_sim_s', 'ok', 'default',
            'pareto', 'primary_error', *CSV_KEYS]
    with path.open('w', newline='') as f:
        w = csv.writer(f)
        w.writerow(head)
        for r in rows:
            s = r.setting
            w.writerow([s.model, s.series, s.label, s.substeps,
                        '' if s.iterations is None else s.iterations, s.cfl, s.seed, r.ticks,
                        r.steps, f'{r.steps / r.sim_s:.1f}', f'{r.wall_per_sim_s:.4g}',
                        f'{r.cpu_s / r.sim_s:.4g}', int(r.ok), int(s.is_default()),
                        int(r.pareto), f'{r.primary:.4g}',
                        *('' if k not in r.errors else f'{r.errors[k]:.4g}' for k in CSV_KEYS)])


COLUMNS = {
    'balls': (('gas_energy_drift_rel', 'gas \\|dE\\|/E'), ('gas_g_energy_change_rel',
              'gas+g dE/E'), ('dense_energy_change_rel',
              'dense e=1 dE/E'), ('apex_err_rel', 'apex vs e^2'), ('freefall_err_m',
              'free fall [m]'), ('pair_momentum_err_rel', 'pair dp'), ('com_err_m', 'COM [m]'),
              ('ke_err_rel', 'KE'), ('profile_err', 'profile')),
    'pbf': (('dam_err_rel', 'dam [a]'), ('density_error_rel', 'rho'),
            ('front_err_rel', 'front [a]'), ('height_err_rel', 'height [a]'),
            ('com_err_m', 'COM [m]'), ('ke_err_rel', 'KE'), ('profile_err', 'profile'),
            ('dam_density_error_mean', 'dam rho mean'), ('dam_density_error_max', 'dam rho max'),
            ('rest_density_error_mean', 'rest rho mean'), ('rest_density_error_max',
            'rest rho max'), ('hydrostatic_err_rel', 'hydrostatic'),
            ('start_speed_m_s', 'start [m/s]')),
}
COLUMNS['clavet'] = COLUMNS['flip'] = COLUMNS['pbf']


def _fmt(x: float | None) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return '-'
    if x == 0:
        return '0'
    return f'{x:.2g}' if abs(x) < 1e-3 or abs(x) >= 1e3 else f'{x:.3f}'


def table(rows: list[Row], model: str, keys: tuple[tuple[str, str], ...] | None = None) -> str:
    """The Markdown table of one model (**bold** = Pareto-best, (default) = scene default)."""
    keys = COLUMNS[model] if keys is None else keys
    head = ['setting', 'series', 'substeps/s', 'wall s per sim s', *(t for _, t in keys), 'ok']
    lines = ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
    for r in (r for r in rows if r.setting.model == model):
        s = r.setting
        name = s.label + (' (default)' if s.is_default() else '')
        name = f'**{name}**' if r.pareto else name
        cells = [name, s.series, f'{r.steps / r.sim_s:.0f}', f'{r.wall_per_sim_s:.3f}',
                 *(_fmt(r.errors.get(k)) for k, _ in keys), 'yes' if r.ok else '**no**']
        lines.append('| ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


SUMMARY_KEYS = RANK_KEYS


def summary(rows: list[Row]) -> str:
    """The Pareto-best rows, the scene defaults and the references of every model (Markdown).

    Columns: the primary error, and a second one (balls: cube_drop COM against the reference;
    pbf and clavet: density error against rho0).
    """
    head = ['model', 'setting', 'substeps/s', 'wall s per sim s', 'primary error',
            'second error', 'Pareto-best', 'scene default']
    lines = ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
    for r in rows:
        s = r.setting
        if not (r.pareto or s.is_default() or s.series == 'reference'):
            continue
        first, second = SUMMARY_KEYS[s.model]
        cells = [s.model, s.label + (' (reference)' if s.series == 'reference' else ''),
                 f'{r.steps / r.sim_s:.0f}', f'{r.wall_per_sim_s:.3f}',
                 f'{first} {_fmt(abs(r.errors.get(first, math.nan)))}',
                 f'{second} {_fmt(abs(r.errors.get(second, math.nan)))}',
                 'yes' if r.pareto else '', 'yes' if s.is_default() else '']
        lines.append('| ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def convergence(rows: list[Row], model: str, key: str) -> str:
    """One error against substeps (rows) and iterations (columns) of the grid, then the cfl 0
    series and the noise floor (the reference against its perturbed copy)."""
    grid = [r for r in rows if r.setting.model == model and r.setting.series == 'grid']
    subs = sorted({r.setting.substeps for r in grid})
    its = sorted({r.setting.iterations for r in grid}, key=lambda i: -1 if i is None else i)
    head = ['substeps'] + [('-' if i is None else f'i{i}') for i in its]
    lines = ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
    for s in subs:
        cells = [str(s)]
        for i in its:
            hit = [r for r in grid if r.setting.substeps == s and r.setting.iterations == i]
            cells.append(_fmt(abs(hit[0].errors.get(key, math.nan))) if hit else '')
        lines.append('| ' + ' | '.join(cells) + ' |')
    off = sorted((r for r in rows if r.setting.model == model
                  and r.setting.series == 'cfl_off'), key=lambda r: r.setting.substeps)
    if off:
        lines.append('| cfl 0: ' + ', '.join(f's{r.setting.substeps} '
                                             f'{_fmt(abs(r.errors.get(key, math.nan)))}'
                                             for r in off) + ' |' + ' |' * (len(head) - 1))
    seed = [r for r in rows if r.setting.model == model and r.setting.series == 'seed']
    if seed and key in VS_REFERENCE:
        lines.append(f'| noise floor (reference vs its perturbed copy): '
                     f'{_fmt(abs(seed[0].errors.get(key, math.nan)))} |' + ' |' * (len(head) - 1))
    return '\n'.join(lines)


def _model_note(model: str, plan: Plan) -> str:
    """Facts of the model that the reader needs to read its table (measured, not assumed)."""
    if model == 'balls':
        return ''
    note = (' The dam break of every setting starts from the same column, settled behind a gate '
            'with the scene defaults and stopped; the still water settles with the setting '
            f'itself ({plan.settle_duration:g} s, stopped, then {plan.rest_duration:g} s free).')
    if model == 'clavet':
        sim = Simulator(make_config({'scene': SCENE['clavet'], **DAM}))
        speed = getattr(sim.fluid, 'sound_speed', None)
        c = f'c = {speed():.1f} m/s at the dam size, ' if callable(speed) else ''
        note += (f' Clavet needs at least {clavet_floor()} substeps per tick for stability '
                 f'({c}min_substeps); a smaller `substeps` (the scene default is '
                 f'{sim.cfg.substeps}) runs at that floor, so the floor\'s row is the default.')
    if model == 'flip':
        note += (' flip\'s substeps are a floor under its grid CFL rule (flip_cfl cells a '
                 'substep); its density columns are its cells\' density (the measure its '
                 'projection holds at rho0), not the SPH sum at its particles, which are not kept '
                 'evenly spaced (accuracy.density_error).')
    return note


def reference_text(plan: Plan, model: str) -> str:
    """One line naming the reference setting of a model."""
    ref = [s for s in plan.settings.get(model, ()) if s.series == 'reference']
    return ref[0].label if ref else '-'


def markdown(rows: list[Row], plan: Plan, seconds: float, command: str,
             png: str | None, res_rows: list[resolution.ResRow] | None = None,
             res_png: str | None = None) -> str:
    """The report: how it was made, the tables, the Pareto-best settings."""
    cores = f'{platform.machine()}, Python {platform.python_version()}'
    out = [
        '# Accuracy against run time',
        '',
        (f'Made by `{command}` ({plan.name} plan) in {seconds:.0f} s on a shared 2-core '
         f'machine ({cores}); every run single-threaded. Wall times are per simulated second, '
         f'measured around `Simulator.step()` after a warm-up (no Numba compilation), the '
         f'fastest of {plan.repeats} run(s), and vary by ~20 % between runs on this machine. '
         '**Bold** rows are Pareto-best within their model: no other row is at least as fast '
         'and at least as accurate in both the primary and the second error, and better in '
         'one (the plot shows the primary error only). `sN iM` = substeps N, iterations M (pbf: '
         'pbf_iterations); `cfl0` = the CFL rule off, so N is exactly the substeps per tick.'),
        '',
    ]
    if png:
        out += [f'![error against run time]({png})', '']
    out += ['Pareto-best rows, scene defaults and references:', '', summary(rows), '']
    for model in MODELS:
        if not any(r.setting.model == model for r in rows):
            continue
        best = [r.setting.label for r in rows if r.setting.model == model and r.pareto]
        out += [f'## {model}', '',
                f'Primary error: {PRIMARY_TEXT[model]}; reference setting '
                f'{reference_text(plan, model)}. Pareto-best: {", ".join(best) or "-"}.'
                + _model_note(model, plan), '',
                table(rows, model), '']
        for key in dict.fromkeys((PRIMARY[model], *CONVERGENCE[model])):
            what = 'against the reference' if key in VS_REFERENCE else 'analytic'
            out += [f'`{key}` ({what}) by setting, grid with the CFL rule on:', '',
                    convergence(rows, model, key), '']
    out += ['## What the columns mean', '', LEGEND, '']
    if res_rows:
        out += [resolution.markdown(res_rows, res_png)]
    return '\n'.join(out)


LEGEND = """\
- Balls (analytic references): *free fall* max |x - (x0 + v0 t - g t^2 / 2)| [m] of one thrown
  ball (the integrator is exact under constant gravity: round-off); *apex vs e^2* max over 3
  bounces |h_k+1 / h_k / e^2 - 1| (e = 0.8); *pair dp* |p1 - p0| / sum m|v0| of an oblique
  e = 1 impact; *gas \\|dE\\|/E* |E(T) / E0 - 1| of 343 balls thrown at 1.5 m/s in the 1 m cube,
  e = 1, mu = 0, no gravity, E = KE (the primary error: every collision is an impact); *gas+g
  dE/E* the same gas under gravity, E = KE + PE above the floor (approaches slower than the
  resting threshold 2 g h are resting contacts by design, so the balls that settle on the
  floor lose their energy: model, not integration error); *dense e=1 dE/E* the same for the
  cube_drop block of 1,000 balls (a lattice landing flat is one simultaneous multi-contact
  impact, which sequential impulses resolve partly inelastically: mostly model error).
- Balls (statistics of the chaotic cube_drop, e = 0.5, mu = 0.3, against the reference
  setting): *COM* RMS over ticks of |COM - COM_ref| [m]; *KE* RMS |KE - KE_ref| / max KE_ref;
  *profile* mean over samples (every 0.1 s) of the fraction of balls in another height bin
  (one diameter) than in the reference. Its wall time is the balls' cost axis.
- Fluids, dam_break (a = 0.12 m, 1,024 particles) against the reference setting: *front*,
  *height* RMS over ticks of the surge front / column height difference, over a; *dam* =
  sqrt((front^2 + height^2) / 2) (the fluids' primary error); *COM*, *KE*, *profile* as for the
  balls (the flow after the wall impact is chaotic); *dam rho mean / max* the time mean of the
  mean and the worst max density error against rho0 (fluids/measures.py convention, every
  0.1 s; flip: its cells' density, see the flip section). Its wall time is the fluids' cost
  axis.
- Fluids, still water (0.4 m cube, 0.2 m deep, 500 particles) after settling: *rest rho mean /
  max* density error against rho0; *hydrostatic* max over 4 depth bins |p - rho0 g depth| /
  (rho0 g D) of the model's pressure output against the hydrostatic profile. *rho* = the
  larger of *dam rho mean* and *rest rho mean* (the fluids' second error).
- *seed* rows: the reference again, balls with another spawn jitter seed, fluids from the
  same column moved by 1e-3 spacings; their errors against the reference are the noise floor
  of the statistics (chaos), below which a difference means nothing.
- *start [m/s]*: fastest particle after 0.1 s of the scene's own still-water lattice without
  gravity (reference 0: a rest state does not move).
- *ok*: every run of the setting finite and contained after every tick."""


# ------------------------------------------------------------------------------ plot
PANEL = (430, 340)
MARGIN = (62, 18, 28, 44)  # left, right, top, bottom [px]
COLOURS = {'grid': (31, 119, 180), 'cfl_off': (214, 39, 40), 'reference': (60, 60, 60),
           'seed': (150, 150, 150)}


def plot(rows: list[Row], path: Path) -> bool:
    """Log-log error against wall time per simulated second, one panel per model (PNG).

    Returns False (and writes nothing) when Pillow is not installed.
    """
    try:
        from PIL import Image, ImageDraw, ImageFont
    except ImportError:
        return False
    models = [m for m in MODELS if any(r.setting.model == m for r in rows)]
    img = Image.new('RGB', (PANEL[0] * len(models), PANEL[1] + 22), 'white')
    draw = ImageDraw.Draw(img)
    try:
        font = ImageFont.load_default(size=11)
    except TypeError:  # Pillow < 10.1
        font = ImageFont.load_default()
    for k, model in enumerate(models):
        _panel(draw, font, [r for r in rows if r.setting.model == model], model,
               k * PANEL[0])
    legend = ('circle: grid (CFL on)   triangle: cfl 0   square: reference   filled: '
              'Pareto-best   ring: scene default   green line: front in time and primary error   '
              'grey line: noise '
              'floor (reference vs its perturbed copy)')
    draw.text((MARGIN[0], PANEL[1] + 4), legend, fill=(0, 0, 0), font=font)
    img.save(path, optimize=True)
    return True


def _decades(lo: float, hi: float) -> tuple[float, float]:
    a, b = math.floor(math.log10(lo)), math.ceil(math.log10(hi))
    return float(a), float(max(b, a + 1))


def _panel(draw: Any, font: Any, rows: list[Row], model: str, x0: int) -> None:
    w, h = PANEL
    left, right, top, bottom = MARGIN
    pts = [(r.wall_per_sim_s, max(r.primary, FLOOR_ERROR), r) for r in rows
           if math.isfinite(r.wall_per_sim_s) and math.isfinite(r.primary)
           and (ranked(r) or r.setting.series == 'seed')]
    title = f'{model}: {PRIMARY_TEXT[model]}'
    draw.text((x0 + left, 6), title, fill=(0, 0, 0), font=font)
    if not pts:
        return
    xa, xb = _decades(min(p[0] for p in pts), max(p[0] for p in pts))
    ya, yb = _decades(min(p[1] for p in pts), max(p[1] for p in pts))

    def px(c: float, e: float) -> tuple[float, float]:
        u = (math.log10(c) - xa) / (xb - xa)
        v = (math.log10(e) - ya) / (yb - ya)
        return x0 + left + u * (w - left - right), top + (1 - v) * (h - top - bottom)

    box = (x0 + left, top, x0 + w - right, h - bottom)
    draw.rectangle(box, outline=(0, 0, 0))
    ystep = max(1, int(round((yb - ya) / 6)))
    for d in range(int(xa), int(xb) + 1):
        x, _ = px(10.0 ** d, 10.0 ** ya)
        draw.line([(x, box[1]), (x, box[3])], fill=(225, 225, 225))
        draw.text((x - 12, box[3] + 4), f'1e{d}', fill=(0, 0, 0), font=font)
    for d in range(int(ya), int(yb) + 1, ystep):
        _, y = px(10.0 ** xa, 10.0 ** d)
        draw.line([(box[0], y), (box[2], y)], fill=(225, 225, 225))
        draw.text((box[0] - 34, y - 6), f'1e{d}', fill=(0, 0, 0), font=font)
    draw.text((x0 + left + 60, h - 18), 'wall time per simulated second [s]', fill=(0, 0, 0),
              font=font)
    front, low = [], math.inf
    for p in sorted((p for p in pts if p[2].pareto), key=lambda p: p[0]):
        if p[1] < low:  # the 2-D front (time, primary error) of the Pareto-best rows
            front.append(p)
            low = p[1]
    if len(front) > 1:
        draw.line([px(c, e) for c, e, _ in front], fill=(44, 160, 44), width=2)
    seed = [p for p in pts if p[2].setting.series == 'seed']
    if seed and PRIMARY[model] in VS_REFERENCE:
        _, y = px(10.0 ** xa, seed[0][1])
        draw.line([(box[0], y), (box[2], y)], fill=(160, 160, 160), width=1)
        draw.text((box[0] + 4, y - 13), 'noise floor', fill=(120, 120, 120), font=font)
    taken: list[tuple[float, float, float, float]] = []  # label boxes drawn so far
    # the default first, so its label is never the one dropped
    for c, e, r in sorted(pts, key=lambda p: not p[2].setting.is_default()):
        if r.setting.series == 'seed':
            continue
        x, y = px(c, e)
        col = COLOURS[r.setting.series]
        fill = col if r.pareto else None
        if r.setting.series == 'cfl_off':
            draw.polygon([(x, y - 5), (x - 5, y + 4), (x + 5, y + 4)], outline=col, fill=fill)
        elif r.setting.series == 'reference':
            draw.rectangle((x - 4, y - 4, x + 4, y + 4), outline=col, fill=fill)
        else:
            draw.ellipse((x - 4, y - 4, x + 4, y + 4), outline=col, fill=fill)
        if r.setting.is_default():
            draw.ellipse((x - 8, y - 8, x + 8, y + 8), outline=(0, 0, 0), width=2)
        if r.pareto or r.setting.is_default():
            lbox = draw.textbbox((x + 6, y - 12), r.setting.label, font=font)
            if not any(lbox[0] < b[2] and b[0] < lbox[2] and lbox[1] < b[3] and b[1] < lbox[3]
                       for b in taken):  # crowded: the marker speaks for itself
                draw.text((x + 6, y - 12), r.setting.label, fill=(0, 0, 0), font=font)
                taken.append(lbox)


# ------------------------------------------------------------------------------ command
def write_report(rows: list[Row], plan: Plan, out: Path, seconds: float, command: str,
                 res_rows: list[resolution.ResRow] | None = None) -> dict[str, Path]:
    """Write accuracy.csv, accuracy.png (if Pillow is there) and accuracy.md into ``out``, and
    with a resolution study resolution.csv and resolution.png."""
    out.mkdir(parents=True, exist_ok=True)
    paths = {'csv': out / 'accuracy.csv', 'png': out / 'accuracy.png', 'md': out / 'accuracy.md'}
    write_csv(rows, paths['csv'])
    if not rows or not plot(rows, paths['png']):
        del paths['png']
    if res_rows:
        paths.update(resolution.write(res_rows, out, f'Made by `{command}` ({plan.name} '
                                      'plan); the section of accuracy.md.'))
    paths['md'].write_text(markdown(rows, plan, seconds, command,
                                    'accuracy.png' if 'png' in paths else None, res_rows,
                                    'resolution.png' if 'resolution_png' in paths else None))
    return paths


def main(argv: list[str] | None = None) -> int:
    """`water-tank bench accuracy [--quick] [--out DIR]`: 0 if every run of the grid stayed
    finite and contained, 1 otherwise (the resolution study reports, it does not fail)."""
    parser = argparse.ArgumentParser(prog='water-tank bench accuracy',
                                     description='Work-precision report: error against run '
                                     'time for balls, pbf, clavet and flip.')
    parser.add_argument('--quick', action='store_true', help='a subset (under two minutes)')
    parser.add_argument('--out', default='accuracy', type=Path,
                        help='directory for accuracy.csv, .png and .md (default: ./accuracy)')
    parser.add_argument('--model', action='append', choices=MODELS,
                        help='only this model (repeatable; default: all)')
    parser.add_argument('--study', choices=('all', 'grid', 'resolution'), default='all',
                        help='grid: the cost-knob sweep against references (accuracy.*); '
                        'resolution: particle size x substeps against experiment and theory '
                        '(resolution.*); default: both')
    args = parser.parse_args(argv)
    plan = quick_plan() if args.quick else full_plan()
    command = 'water-tank bench accuracy' + (' --quick' if args.quick else '')
    if args.model:
        plan = replace(plan, settings={m: plan.settings[m] for m in args.model},
                       resolution=tuple(s for s in plan.resolution if s.model in args.model))
        command += ''.join(f' --model {m}' for m in args.model)
    if args.study == 'grid':
        plan = replace(plan, resolution=())
    elif args.study == 'resolution':
        plan = replace(plan, settings={})
    command += ('' if args.study == 'all' else f' --study {args.study}') + f' --out {args.out}'
    t0 = time.perf_counter()
    rows = run(plan)
    res_rows = run_resolution(plan)
    seconds = time.perf_counter() - t0
    if rows:
        paths = write_report(rows, plan, args.out, seconds, command, res_rows)
    else:
        paths = resolution.write(res_rows, args.out, f'Made by `{command}` ({plan.name} plan) '
                                 f'in {seconds:.0f} s on a shared 2-core machine.')
    for model in MODELS:
        best = [r.setting.label for r in rows if r.setting.model == model and r.pareto]
        if best:
            print(f'{model}: Pareto-best {", ".join(best)}')
    print(f'{plan.name} run: {seconds:.0f} s; wrote ' + ', '.join(str(p) for p in paths.values()))
    for r in res_rows:
        if r.pareto:
            print(f'{r.setting.model} {r.setting.case}: Pareto-best {r.setting.label} '
                  f'({r.particles} particles)')
    return 0 if all(r.ok for r in rows) else 1


if __name__ == '__main__':
    sys.exit(main())
