"""Simulator configuration: one frozen, validated object per run, the single source of defaults."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from .errors import ConfigError


@dataclass(frozen=True)
class ParamSpec:
    """One configuration key: its default, allowed range and meaning.

    The node declares one ROS parameter per spec (descriptor, range, description) and the CLI's
    ``--set key=value`` parses through the same table, so defaults live here and nowhere else.
    Scenes may override defaults (see ``scenes/``); users override both.
    """

    name: str
    default: Any
    description: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] | None = None
    length: int | None = None  # for float vectors
    live: bool = False  # True: may change while running; False: needs a rebuild (reset)

    @property
    def kind(self) -> type:
        if isinstance(self.default, bool):
            return bool
        if isinstance(self.default, tuple):
            return tuple
        return type(self.default)

    def range_text(self) -> str:
        """Human-readable allowed values, for error messages."""
        if self.choices is not None:
            return 'one of ' + ', '.join(self.choices)
        kind = self.kind
        if kind is bool:
            return 'true or false'
        if kind is str:
            return 'a string'
        if kind is tuple:
            unit = (f'{self.length} numbers each ' if self.length is not None
                    else 'pairs of numbers (x, y), each ')
        else:
            unit = ''
        if self.lo is not None and self.hi is not None:
            return f'{unit}in [{self.lo:g}, {self.hi:g}]'
        if self.lo is not None:
            return f'{unit}>= {self.lo:g}'
        return f'{unit}any number'.strip()


def _spec(*args: Any, **kw: Any) -> ParamSpec:
    return ParamSpec(*args, **kw)


# Every key of the configuration. Units are SI; frames as stated.
SPECS: tuple[ParamSpec, ...] = (
    _spec('scene', 'cube_drop', 'scene name (see `water-tank scenes`)', choices=None),
    _spec('seed', 0, 'random seed for spawn jitter; same seed and inputs give the same output',
          lo=0, hi=2**31 - 1),
    _spec('rate_hz', 60.0, 'ticks per second; one tick advances sim time by 1/rate_hz [Hz]',
          lo=1.0, hi=1000.0),
    _spec('substeps', 8, 'substeps per tick (more: smaller dt, more accurate, slower)',
          lo=1, hi=200),
    _spec('cfl', 0.4, 'max travel per substep as a fraction of the smallest radius, '
          'counting wall speed |v|+|omega|*R; extra substeps are added to respect it (0 = off)',
          lo=0.0, hi=2.0, live=True),
    _spec('max_substeps', 64, 'upper bound on substeps per tick after the CFL rule', lo=1, hi=4096),
    _spec('radius', 0.025, 'particle radius [m]', lo=0.0005, hi=0.5),
    _spec('density', 1000.0, 'particle material density (balls) or fluid rest density [kg/m^3]',
          lo=1.0, hi=20000.0),
    _spec('restitution', 0.5, 'coefficient of restitution e of ball-ball and ball-wall impacts',
          lo=0.0, hi=1.0, live=True),
    _spec('friction', 0.3, 'Coulomb friction coefficient mu of contacts', lo=0.0, hi=2.0,
          live=True),
    _spec('rolling_friction', 0.02, 'rolling resistance mu_r of ball contacts: a torque of at '
          'most mu_r r N against the relative spin (r the contact radius, N the normal force; '
          '0 = ideal rolling)', lo=0.0, hi=1.0, live=True),
    _spec('sleep_speed', 0.005, 'balls fall asleep once every ball moves slower than this '
          '(its displacement over a tick) for sleep_time with the tank still: ticks then skip '
          'the solver until the tank moves, a ball is spawned or a parameter changes [m/s] '
          '(0 = never)',
          lo=0.0, hi=10.0, live=True),
    _spec('sleep_time', 0.5, 'how long every ball must stay slower than sleep_speed before '
          'the balls sleep [s]', lo=0.0, hi=3600.0, live=True),
    _spec('gravity', 9.81, 'gravitational acceleration along world -z [m/s^2]', lo=0.0,
          hi=2000.0, live=True),
    _spec('tank_size', (1.0, 1.0, 1.0), 'inner size of the box tank along tank x, y, z [m]',
          lo=0.01, hi=100.0, length=3),
    _spec('max_particles', 200000, 'particle capacity (spawns beyond it are dropped and counted)',
          lo=1, hi=5_000_000),
    _spec('iterations', 2, 'contact solver sweeps per substep (warm started from the substep '
          'before)', lo=1, hi=200, live=True),
    _spec('block', (10.0, 10.0, 10.0), 'particles per side of the spawn block (nx, ny, nz)',
          lo=0.0, hi=200.0, length=3),
    _spec('block_center', (0.0, 0.0, 0.15), 'default centre of the spawn block [m, tank frame]',
          lo=-100.0, hi=100.0, length=3),
    _spec('spawn_jitter', 0.02, 'random offset of spawned particles as a fraction of radius',
          lo=0.0, hi=0.5),
    _spec('emit_interval', 0.25, 'emitter: seconds between particles [s]', lo=0.001, hi=3600.0,
          live=True),
    _spec('emit_max', 200, 'emitter: stop after this many particles', lo=0, hi=5_000_000,
          live=True),
    _spec('emit_position', (0.0, 0.0, 0.35), 'emitter nozzle position [m, tank frame]',
          lo=-100.0, hi=100.0, length=3),
    _spec('emit_velocity', (0.4, 0.15, 0.0), 'emitter exit velocity [m/s, tank frame]',
          lo=-100.0, hi=100.0, length=3),
    _spec('max_angular_speed', 2.0, 'slew limit toward tank/orientation and tank/pose_cmd, and '
          '|cmd_vel.angular| clamp [rad/s]', lo=0.0, hi=100.0, live=True),
    _spec('max_linear_speed', 2.0, '|cmd_vel.linear| clamp, and the speed limit toward '
          'tank/pose_cmd [m/s]', lo=0.0, hi=100.0, live=True),
    _spec('max_linear_accel', 2.0, 'acceleration limit of the tank centre toward tank/pose_cmd '
          '[m/s^2]', lo=0.001, hi=1000.0, live=True),
    _spec('max_angular_accel', 4.0, 'angular acceleration limit toward tank/pose_cmd '
          '[rad/s^2]', lo=0.001, hi=10000.0, live=True),
    _spec('max_travel', 0.5, 'tank centre stays within this distance of its start (a '
          'tank/pose_cmd beyond it is refused) [m]',
          lo=0.0, hi=100.0, live=True),
    _spec('cmd_timeout', 1.0, 'tank/cmd_vel is zeroed after this long without a command [s]',
          lo=0.01, hi=3600.0, live=True),
    _spec('gauges', (), 'wave gauges: a flat list x1, y1, x2, y2, ... of points on the tank '
          'floor [m, tank frame]; tank/gauges gives the free-surface height above the floor at '
          'each (water scenes only; empty: none)', lo=-100.0, hi=100.0, live=True),
    # Fluid model parameters (used only by fluid scenes).
    _spec('fluid_stiffness', 1.0, 'clavet: pressure stiffness as a multiple of the default k, '
          'whose sound speed is 10*sqrt(2*g*H) (H the tank height); c grows as its square '
          'root and the substeps per tick with c', lo=0.01, hi=1000.0, live=True),
    _spec('viscosity', 1e-6, 'fluids: kinematic viscosity nu [m^2/s] (water: 1e-6), an SPH '
          'Laplacian of the velocity (Morris et al. 1997) between particles; the walls are '
          'free-slip', lo=0.0, hi=1.0, live=True),
    _spec('pbf_xsph', 4.5, 'pbf: XSPH velocity smoothing, a numerical regularisation on top '
          'of the viscosity, as a rate [1/s]: a substep dt smooths by 1 - exp(-rate*dt) '
          '(0 = off)', lo=0.0, hi=1000.0, live=True),
    _spec('clavet_sigma', 0.05, 'clavet: linear viscosity impulses sigma as a multiple of '
          'c/h (its numerical regularisation, on top of the viscosity)', lo=0.0, hi=1.0,
          live=True),
    _spec('fluid_cfl', 0.4, 'fluids: max travel per substep as a fraction of the smoothing '
          'radius h, counting wall speed |v|+|omega|*R (the SPH CFL rule; extra substeps are '
          'added to respect it; 0 = off)', lo=0.0, hi=2.0, live=True),
    _spec('pbf_iterations', 3, 'pbf: density constraint iterations per substep', lo=1, hi=100,
          live=True),
    # Water (fluids/): sizing, solver and water-scene keys.
    _spec('smoothing_ratio', 2.0, 'fluids: smoothing radius h as a multiple of the particle '
          'spacing 2*radius (h = 4 r by default)', lo=1.5, hi=3.0),
    _spec('pbf_max_iterations', 12, 'pbf: iterations a substep may add after pbf_iterations '
          'while the mean density error stays above pbf_max_error (a deep column released at '
          'once needs them; <= pbf_iterations = never)', lo=1, hi=100, live=True),
    _spec('pbf_max_error', 0.01, 'pbf: mean compression [fraction of rho0] above which a '
          'substep keeps iterating, up to pbf_max_iterations', lo=0.0, hi=0.5, live=True),
    _spec('pbf_tolerance', 0.0, 'pbf: stop iterating once the mean density error is below '
          'this (0 = always pbf_iterations)', lo=0.0, hi=0.5, live=True),
    _spec('pbf_chebyshev', 0.8, 'pbf: spectral radius estimate of the Chebyshev '
          'acceleration of the density iterations (Wang 2015; 0 = plain Jacobi)', lo=0.0,
          hi=0.999, live=True),
    _spec('pbf_scorr', 0.008, 'pbf: artificial pressure s_corr, as the compression whose '
          'multiplier it equals at |r| = 0.2 h, summed over the iterations of a 1/240 s substep '
          '(a force: a substep dt gets (240 dt)^2 of it; 0 = off)', lo=0.0, hi=1.0, live=True),
    _spec('flip_cell_ratio', 2.0, 'flip: MAC grid cell size as a multiple of the particle '
          'spacing 2*radius (2: 8 particles per cell at rest; the cells are then sized to divide '
          'the tank exactly)', lo=0.5, hi=8.0),
    _spec('flip_blend', 0.0, 'flip: FLIP fraction of the grid-to-particle transfer (0 = APIC, '
          'Jiang et al. 2015; 0.95-0.99 = FLIP with a PIC blend)', lo=0.0, hi=1.0, live=True),
    _spec('flip_cfl', 2.0, 'flip: grid CFL number, max travel per substep in cells, counting '
          'wall speed |v|+|omega|*R (0 = off; above 2 a particle can leave the two face layers '
          'the velocity is extended into)', lo=0.0, hi=5.0, live=True),
    _spec('flip_drift', 0.5, 'flip: volume-drift correction, the fraction of a cell\'s excess '
          'density over rest removed per substep by a divergence target (0 = off)', lo=0.0,
          hi=2.0, live=True),
    _spec('fluid_depth', 0.3, 'tilt: depth of the still water at t = 0 [m, tank frame]',
          lo=0.0, hi=100.0),
    _spec('dam_width', 0.25, 'dam_break: width a of the water column at the -x wall [m]; its '
          'height is 2a', lo=0.001, hi=100.0),
    _spec('tilt_angle', 30.0, 'tilt: tank tilt about the tank x axis, commanded through the '
          'orientation input [deg]', lo=-80.0, hi=80.0),
    _spec('tilt_time', 1.5, 'tilt: sim time at which the tilt is commanded [s]', lo=0.0,
          hi=3600.0),
    _spec('nozzle_radius', 0.04, 'pour: radius of the emitter nozzle [m]', lo=0.001, hi=10.0),
    _spec('fluid_color', 'depth', 'fluid particle colour: depth below the free surface or speed',
          choices=('depth', 'speed'), live=True),
)

SPEC_BY_NAME: dict[str, ParamSpec] = {s.name: s for s in SPECS}


@dataclass(frozen=True)
class Config:
    """The effective configuration of one run (defaults <- scene overrides <- user values).

    Build it with :func:`make_config`, which validates; fields mirror :data:`SPECS`.
    """

    scene: str
    seed: int
    rate_hz: float
    substeps: int
    cfl: float
    max_substeps: int
    radius: float
    density: float
    restitution: float
    friction: float
    rolling_friction: float
    sleep_speed: float
    sleep_time: float
    gravity: float
    tank_size: tuple[float, float, float]
    max_particles: int
    iterations: int
    block: tuple[float, float, float]
    block_center: tuple[float, float, float]
    spawn_jitter: float
    emit_interval: float
    emit_max: int
    emit_position: tuple[float, float, float]
    emit_velocity: tuple[float, float, float]
    max_angular_speed: float
    max_linear_speed: float
    max_linear_accel: float
    max_angular_accel: float
    max_travel: float
    cmd_timeout: float
    gauges: tuple[float, ...]
    fluid_stiffness: float
    viscosity: float
    pbf_xsph: float
    clavet_sigma: float
    fluid_cfl: float
    pbf_iterations: int
    smoothing_ratio: float
    pbf_max_iterations: int
    pbf_max_error: float
    pbf_tolerance: float
    pbf_chebyshev: float
    pbf_scorr: float
    flip_cell_ratio: float
    flip_blend: float
    flip_cfl: float
    flip_drift: float
    fluid_depth: float
    dam_width: float
    tilt_angle: float
    tilt_time: float
    nozzle_radius: float
    fluid_color: str

    @property
    def dt(self) -> float:
        """Tick period [s]."""
        return 1.0 / self.rate_hz

    def as_dict(self) -> dict[str, Any]:
        """Plain dict of every key (tuples as lists), e.g. for JSON or a bag's metadata."""
        out = {}
        for s in SPECS:
            v = getattr(self, s.name)
            out[s.name] = list(v) if isinstance(v, tuple) else v
        return out

    def replace(self, **changes: Any) -> Config:
        """A new validated config with some keys changed."""
        values = self.as_dict()
        values.update(changes)
        return make_config(values, apply_scene=False)


def coerce(spec: ParamSpec, value: Any) -> Any:
    """Convert and range-check one value; raise ConfigError naming the key and the range."""
    kind = spec.kind
    bad = f'{spec.name}={value!r} is invalid: expected {spec.range_text()}'
    try:
        if kind is bool:
            if isinstance(value, str):
                if value.lower() not in ('true', 'false', '1', '0'):
                    raise ValueError
                value = value.lower() in ('true', '1')
            out = bool(value)
        elif kind is int:
            if isinstance(value, float) and not value.is_integer():
                raise ValueError
            out = int(float(value)) if isinstance(value, str) else int(value)
        elif kind is float:
            out = float(value)
        elif kind is tuple:
            if isinstance(value, str):
                value = [x for x in value.replace('[', '').replace(']', '').split(',') if x.strip()]
            out = tuple(float(x) for x in value)
            if len(out) != spec.length if spec.length is not None else len(out) % 2:
                raise ValueError
        else:
            out = str(value)
    except (TypeError, ValueError):
        raise ConfigError(bad) from None
    nums = out if kind is tuple else ((out,) if kind in (int, float) else ())
    for x in nums:
        if not math.isfinite(x):
            raise ConfigError(bad)
        if (spec.lo is not None and x < spec.lo) or (spec.hi is not None and x > spec.hi):
            raise ConfigError(bad)
    if spec.choices is not None and out not in spec.choices:
        raise ConfigError(bad)
    return out


# Scene name -> its overrides of the defaults. scenes.register fills it, and the package's
# __init__ imports the scenes, so config itself imports nothing else of the package.
SCENE_DEFAULTS: dict[str, dict[str, Any]] = {}
# Scenes with a free surface (a fluid model): the ones that take wave gauges (scenes.register).
WATER_SCENES: set[str] = set()
# Former scene names -> today's (filled by the scenes), named in the error for an old name.
RENAMED_SCENES: dict[str, str] = {}


def make_config(values: dict[str, Any] | None = None, *, apply_scene: bool = True) -> Config:
    """Resolve and validate a configuration.

    Args:
        values: user values by key (strings are parsed, as from ``--set``).
        apply_scene: start from the scene's overrides (False when ``values`` is already complete).

    Returns:
        The frozen, cross-checked Config.

    Raises:
        ConfigError: an unknown key, a value out of range, or an inconsistent combination.
    """
    values = dict(values or {})
    unknown = sorted(set(values) - set(SPEC_BY_NAME))
    if unknown:
        msg = f'unknown configuration key(s) {", ".join(unknown)}; known keys: ' + ', '.join(
            s.name for s in SPECS)
        raise ConfigError(msg)
    scene = str(values.get('scene', SPEC_BY_NAME['scene'].default))
    if scene in RENAMED_SCENES:
        msg = (f'scene={scene!r} is now called {RENAMED_SCENES[scene]!r} (flip is the default '
               "water model; pbf's scenes end in _pbf)")
        raise ConfigError(msg)
    if scene not in SCENE_DEFAULTS:
        msg = f'scene={scene!r} is invalid: expected one of {", ".join(SCENE_DEFAULTS)}'
        raise ConfigError(msg)
    merged: dict[str, Any] = {s.name: s.default for s in SPECS}
    if apply_scene:
        merged.update(SCENE_DEFAULTS[scene])
    merged.update(values)
    resolved = {name: coerce(SPEC_BY_NAME[name], v) for name, v in merged.items()}
    cfg = Config(**resolved)
    _cross_check(cfg)
    return cfg


def _cross_check(cfg: Config) -> None:
    """Refuse combinations that cannot run stably, with the reason."""
    inner = min(cfg.tank_size)
    if 2.0 * cfg.radius > inner:
        msg = (f'radius={cfg.radius:g} m does not fit the tank: a particle needs 2*radius '
               f'<= the smallest tank size {inner:g} m')
        raise ConfigError(msg)
    if cfg.max_substeps < cfg.substeps:
        msg = f'max_substeps={cfg.max_substeps} must be >= substeps={cfg.substeps}'
        raise ConfigError(msg)
    if cfg.gauges:
        _check_gauges(cfg)


def _check_gauges(cfg: Config) -> None:
    """Wave gauges need a free surface (a water scene) and must lie on the tank floor."""
    if cfg.scene not in WATER_SCENES:
        msg = (f'gauges: scene {cfg.scene!r} has balls, not water; a wave gauge measures a '
               f'free surface, which only the water scenes have')
        raise ConfigError(msg)
    hx, hy = cfg.tank_size[0] / 2.0, cfg.tank_size[1] / 2.0
    for k in range(0, len(cfg.gauges), 2):
        x, y = cfg.gauges[k], cfg.gauges[k + 1]
        if abs(x) > hx + 1e-9 or abs(y) > hy + 1e-9:
            msg = (f'gauges: point {k // 2} ({x:g}, {y:g}) m is outside the tank floor '
                   f'(|x| <= {hx:g}, |y| <= {hy:g} m, tank frame)')
            raise ConfigError(msg)
