"""The water scenes: dam_break, tilt, pour and slosh with flip (the default water model,
no suffix), pbf (``*_pbf``) and clavet (``*_clavet``)."""

# Every scene places water as a simple cubic lattice of spacing d = 2 r: as many whole d^3
# cells as fit in the water region, the first centres r from the walls, so the volume is
# n d^3 and the lattice starts at the rest density (fluids/base.py); the defaults are sized so the
# cells fill the regions exactly. The jitter is seeded (sim.rng): same seed, same run.
# Scene events (the tilt command, the nozzle) run through Scene.on_tick at the start of a tick.

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from ..config import RENAMED_SCENES
from ..errors import ConfigError
from ..fluids import measures
from ..fluids.measures import tank_com
from ..fluids.names import MODEL_SUFFIX, scene_name
from ..quaternion import quat_from_axis_angle
from .base import Scene, register

if TYPE_CHECKING:
    from ..fluids.base import FluidModel
    from ..simulator import Simulator

SLOSH_HOLD = 0.25  # [s] slosh scenes: from the tilt command to the level command


def tank_box(sim: Simulator) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) of the tank's bounding box [m, tank frame] (the box tank's inner walls)."""
    return sim.tank.vertices.min(axis=0), sim.tank.vertices.max(axis=0)


def lattice(sim: Simulator, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Lattice points [m, tank frame] whose d^3 cells fill the box [lo, hi], jittered by
    cfg.spawn_jitter * r with the run's generator."""
    r = sim.cfg.radius
    d = 2.0 * r
    counts = np.floor((np.asarray(hi) - np.asarray(lo)) / d + 1e-9).astype(int)
    if np.any(counts <= 0):
        return np.zeros((0, 3))
    axes = [lo[a] + r + np.arange(counts[a]) * d for a in range(3)]
    g = np.stack(np.meshgrid(*axes, indexing='ij'), axis=-1).reshape(-1, 3)
    return g + sim.rng.uniform(-1.0, 1.0, size=g.shape) * sim.cfg.spawn_jitter * r


def fill(sim: Simulator, lo: np.ndarray, hi: np.ndarray) -> None:
    """Spawn still water in the tank-frame box [lo, hi].

    Raises:
        ConfigError: the water does not fit (max_particles, the packing limit): a scene builds
            the water it describes or refuses to start, never a truncated region.
    """
    pts = lattice(sim, lo, hi)
    if len(pts):
        res = sim.spawn(pts)
        if res.added < len(pts):
            cfg = sim.cfg
            size = ' x '.join(f'{v:g}' for v in np.asarray(hi) - np.asarray(lo))
            msg = (f'{cfg.scene}: its water ({size} m) needs {len(pts)} particles at radius='
                   f'{cfg.radius:g} m, but {res.message()}; raise max_particles to at least '
                   f'{len(pts)} or use a larger radius')
            raise ConfigError(msg)
        _adopt(sim)


def _adopt(sim: Simulator) -> None:
    # Fluid masses (and, for clavet, rest positions) at once, so measures taken before the
    # first substep see the water as it will start.
    if sim.fluid is not None:
        sim.fluid.settle_new()


# ----------------------------------------------------------------------- populate / events
def populate_still(sim: Simulator) -> None:
    """Still water of depth cfg.fluid_depth over the whole floor."""
    lo, hi = tank_box(sim)
    top = hi.copy()
    top[2] = min(hi[2], lo[2] + sim.cfg.fluid_depth)
    fill(sim, lo, top)


def populate_dam(sim: Simulator) -> None:
    """A column of width a = cfg.dam_width and height 2a against the -x wall, full tank width."""
    lo, hi = tank_box(sim)
    a = sim.cfg.dam_width
    top = hi.copy()
    top[0] = min(hi[0], lo[0] + a)
    top[2] = min(hi[2], lo[2] + 2.0 * a)
    fill(sim, lo, top)


def tilt_event(sim: Simulator) -> None:
    """At cfg.tilt_time, command the tank to cfg.tilt_angle about tank x (the node's input)."""
    cfg = sim.cfg
    if sim.tick == int(round(cfg.tilt_time * cfg.rate_hz)):
        q = quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), math.radians(cfg.tilt_angle))
        sim.driver.set_target_orientation(q)


def nozzle_disc(sim: Simulator) -> tuple[np.ndarray, np.ndarray, float]:
    """Nozzle cross-section: (points (k, 3) about the nozzle centre [m, tank frame], unit jet
    direction, jet speed [m/s]). Square lattice of spacing d within cfg.nozzle_radius (at least
    the centre point), in the plane normal to cfg.emit_velocity."""
    cfg = sim.cfg
    d = 2.0 * cfg.radius
    v = np.asarray(cfg.emit_velocity, dtype=np.float64)
    speed = float(np.linalg.norm(v))
    axis = v / speed if speed > 0 else np.array([0.0, 0.0, -1.0])
    e1 = np.cross(axis, [1.0, 0.0, 0.0])
    if np.linalg.norm(e1) < 1e-6:
        e1 = np.cross(axis, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    m = int(cfg.nozzle_radius // d)
    ij = np.array([(i, j) for i in range(-m, m + 1) for j in range(-m, m + 1)
                   if math.hypot(i, j) * d <= cfg.nozzle_radius + 1e-12] or [(0, 0)], float)
    pts = d * (ij[:, :1] * e1 + ij[:, 1:] * e2)
    return pts, axis, speed


def pour_event(sim: Simulator) -> None:
    """Emit a disc of water every d / |v| seconds from cfg.emit_position (tank frame) until
    cfg.emit_max particles; a disc due earlier in the tick starts as far along as it would be,
    so discs stay one spacing apart whatever the tick rate."""
    cfg = sim.cfg
    disc, axis, speed = nozzle_disc(sim)
    if speed <= 0.0:
        return
    d = 2.0 * cfg.radius
    period = d / speed
    per = len(disc)
    limit = cfg.emit_max // per
    due = min(limit, int(math.floor(sim.time / period + 1e-9)) + 1)
    vel = np.broadcast_to(np.asarray(cfg.emit_velocity, dtype=np.float64), (per, 3))
    centre = np.asarray(cfg.emit_position, dtype=np.float64)
    while sim.emitted // per < due:
        k = sim.emitted // per
        ahead = (sim.time - k * period) * speed
        sim.spawn(centre + disc + ahead * axis, vel)
        sim.emitted += per
    _adopt(sim)


def dam_measures(model: FluidModel) -> dict[str, Any]:
    """Surge front and column height of the dam break [m, tank frame, from the -x wall / floor]:
    medians over strips across the tank width (measures.dam_break_extents). At t = 0 they are
    a and 2a."""
    ctx = model.ctx
    n = ctx.state.n
    lo, hi = tank_box(ctx)
    return measures.dam_break_extents(ctx.tank.to_tank(ctx.state.pos[:n]), lo, hi,
                                      model.spacing)


# ----------------------------------------------------------------------- registry
_WATER = ('gravity', 'walls', 'tank_motion')

_COMMON: dict[str, Any] = {'spawn_jitter': 0.02}

# Per model: PBF's substeps come from the CFL rule on h (simulator.substeps_for_tick); its
# floor of 2 (with 3 accelerated iterations each) damped sloshing less than 1 substep of 6
# at the same cost, and still water settles at both (docs/decisions.md, water method).
# Clavet's substeps follow from its sound speed (clavet.min_substeps: 23 for
# dam_break_clavet, 15 for tilt_clavet and pour_clavet at 60 Hz), its 8 is only a floor.
# FLIP's substeps come from its grid CFL rule (flip.FLIP.max_substep): 1 is only a floor.
_MODEL: dict[str, dict[str, Any]] = {'pbf': {'substeps': 2}, 'clavet': {'substeps': 8},
                                     'flip': {'substeps': 1}}
# Per scene and model: flip's still-water scenes with 16,000 particles (a 40 x 40 x 10 lattice),
# which flip keeps at 60 Hz on 2 cores (18,490 at 1.0-3.9x as the host varies;
# docs/perf/water.md). Its still surface lies on a face of flip's cells (2 spacings): the
# first sloshing mode's period is then within 0.3 % of linear theory, where a surface in the
# middle of a cell (44 x 44 x 11, 21,296 particles) is 2.3 % long; pour fills the same
# 0.25 m^3 at that spacing.
FLIP_RADIUS = 0.0125  # [m]
FLIP_PARTICLES = 40 * 40 * 10
_SCENE_MODEL: dict[tuple[str, str], dict[str, Any]] = {
    ('tilt', 'flip'): {'radius': FLIP_RADIUS},
    ('pour', 'flip'): {'radius': FLIP_RADIUS, 'emit_max': FLIP_PARTICLES},
    ('slosh', 'flip'): {'radius': FLIP_RADIUS},
}

# Defaults: spacings 2 r that divide the water region exactly, a few thousand particles
# (but _SCENE_MODEL).
_SCENES: dict[str, tuple[str, dict[str, Any], Any, Any]] = {
    'dam_break': (
        'a water column a x 2a released at t = 0 at one end of a long box tank (tank_size, '
        'dam_width)',
        {'tank_size': (1.2, 0.3, 0.6), 'radius': 0.0125, 'dam_width': 0.2,
         'block': (6.0, 6.0, 6.0)},
        populate_dam, None),
    'tilt': (
        'still water in the 1 m cube; at tilt_time the tank tilts by tilt_angle and the '
        'surface must end level in the world',
        {'radius': 0.025, 'fluid_depth': 0.25, 'tilt_angle': 30.0, 'tilt_time': 1.5},
        populate_still, tilt_event),
    'pour': (
        'a nozzle (emit_position, emit_velocity, nozzle_radius) fills the empty tank from above',
        {'radius': 0.025, 'emit_position': (-0.3, 0.0, 0.3), 'emit_velocity': (0.6, 0.0, -0.6),
         'nozzle_radius': 0.08, 'emit_max': 3000},
        None, pour_event),
}

for _name, (_desc, _over, _populate, _event) in _SCENES.items():
    for _model, _suffix in MODEL_SUFFIX.items():
        register(Scene(
            name=_name + _suffix,
            description=f'{_desc} [{_model}]',
            components=(*_WATER, _model),
            overrides={**_COMMON, **_MODEL[_model], **_over,
                       **_SCENE_MODEL.get((_name, _model), {})},
            populate=_populate,
            on_tick=_event,
        ))

for _suffix in MODEL_SUFFIX.values():
    measures.SCENE_MEASURES['dam_break' + _suffix] = dam_measures

# Names of bag format 1 (before flip became the default water model): pbf had no suffix and
# flip's ended in _flip. Re-simulation maps a format-1 bag's scene through this table.
BAG1_NAMES = {**{b: scene_name(b, 'pbf') for b in (*_SCENES, 'slosh')},
              **{b + '_flip': scene_name(b, 'flip') for b in ('dam_break', 'tilt', 'slosh')}}
RENAMED_SCENES.update({old: new for old, new in BAG1_NAMES.items() if old.endswith('_flip')})


# ----------------------------------------------------------------------- slosh (sloshing.py)
def slosh_event(sim: Simulator) -> None:
    """At cfg.tilt_time, command cfg.tilt_angle about tank y; SLOSH_HOLD later, level
    (both through the orientation input, as the tilt scene)."""
    cfg = sim.cfg
    if sim.tick == int(round(cfg.tilt_time * cfg.rate_hz)):
        q = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), math.radians(cfg.tilt_angle))
        sim.driver.set_target_orientation(q)
    elif sim.tick == int(round((cfg.tilt_time + SLOSH_HOLD) * cfg.rate_hz)):
        sim.driver.set_target_orientation(np.array([0.0, 0.0, 0.0, 1.0]))


def slosh_measures(model: FluidModel) -> dict[str, Any]:
    """com_x_m: the water's centre of mass along tank x [m, tank frame] (the sloshing signal)."""
    return {'com_x_m': float(tank_com(model.ctx)[0])}


for _model, _suffix in MODEL_SUFFIX.items():
    register(Scene(
        name='slosh' + _suffix,
        description=('still water tilt_angle-tilted about tank y at tilt_time and levelled '
                     'again: the first sloshing mode rings down (fluids/sloshing.py) '
                     f'[{_model}]'),
        components=(*_WATER, _model),
        overrides={**_COMMON, **_MODEL[_model], 'radius': 0.025, 'fluid_depth': 0.25,
                   'tilt_angle': 6.0, 'tilt_time': 0.5,
                   **_SCENE_MODEL.get(('slosh', _model), {})},
        populate=populate_still,
        on_tick=slosh_event,
    ))
    measures.SCENE_MEASURES['slosh' + _suffix] = slosh_measures
