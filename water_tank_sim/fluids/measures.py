"""Measures of a fluid state: density error, free surface, volume, colours, scene measures."""

# Density error. The reported error of particle i is |rho_i / rho0 - 1| with the SPH density
# (poly6, walls included, fresh neighbour search on the current positions), except that a
# particle at the free surface only counts compression, max(rho_i / rho0 - 1, 0): its kernel
# support sticks out of the water, so its density deficit is the estimator's, not the solver's
# (the usual convention of IISPH / DFSPH / PBF reports, which clamp the whole fluid; here the
# interior still counts both ways). The surface band: particles whose colour-field gradient
# h |grad c| exceeds SURFACE_GRAD (0 in a full neighbourhood, 0.1-0.25 of disorder noise in
# settled water, ~0.8-1.5 in the top layer; the walls complete the field, so wall particles are
# interior) or whose density is below SPARSE_DENSITY rho0 (spray, a jet, a sheet one particle
# thick: their gradient cancels by symmetry), grown by one kernel radius so that every particle
# whose support reaches out of the water is in it. Everything deeper counts both ways. So a
# dilation beyond 20 % counts as spray or a void (PBF's unilateral constraint lets the
# stretching top of a collapsing dam column open up like that for ~0.1 s);
# density_error_raw_mean keeps the two-sided error of every particle, surface included.
#
# Free surface. The world (x, y) plane is binned in cells of 2 spacings; the highest particle of
# each cell is a surface sample, unless it touches a wall that faces down (an overhang of the
# tilted tank caps that column below the free surface). A plane z = a x + b y + c is fitted by
# least squares, samples further than 1.5 spacings from it are dropped once (spray, a wall
# meniscus) and the plane is refitted. surface_tilt_deg is the angle between its normal and
# world +z; surface_deviation_m is the largest distance of any sample (dropped ones included)
# from it.
#
# Dam-break front and column height, robust across the tank width. The tank width (tank y) is
# cut into strips of STRIP_WIDTH spacings; in each strip the front is the largest x reached
# (particle centre + d/2) and the column height the top of the water (centre + d/2) within a
# band of BAND_WIDTH spacings at the back wall (0 when the strip's column has drained); each
# measure is the median over the strips. One particle stuck in a corner, or spray ahead of the
# front, moves one strip, not the median. The side strips' mean is reported too: water that
# clings to the side walls stands out there.

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .base import FluidModel

SURFACE_GRAD = 0.5   # h |grad c| above this: a free-surface particle (seed of the band)
SPARSE_DENSITY = 0.8  # rho / rho0 below this: a sparse neighbourhood (seed of the band)
SURFACE_CELL = 2.0   # surface bins, in particle spacings
SURFACE_TRIM = 1.5   # samples further than this many spacings from the first fit are dropped
STRIP_WIDTH = 2.0    # dam-break strips across the tank width, in particle spacings
BAND_WIDTH = 2.0     # dam-break column: the band at the back wall, in particle spacings

# Scene name -> extra measures of that scene (scenes/water.py registers dam_break's).
SCENE_MEASURES: dict[str, Callable[[FluidModel], dict[str, Any]]] = {}

# Colour maps: (value in [0, 1], R, G, B) stops, linearly interpolated.
DEPTH_MAP = np.array([[0.0, 190, 235, 255], [0.35, 40, 140, 230], [1.0, 5, 25, 100]])
SPEED_MAP = np.array([[0.0, 15, 50, 170], [0.5, 40, 190, 235], [1.0, 255, 255, 255]])


def tank_com(sim: Any) -> np.ndarray:
    """Centre of mass of the particles [m, tank frame] (zeros without particles); sim: anything
    with .state and .tank (a Simulator or a FluidContext)."""
    st = sim.state
    n = st.n
    if n == 0:
        return np.zeros(3)
    m = st.mass[:n]
    com = (m @ st.pos[:n]) / m.sum()
    return sim.tank.to_tank(com[None])[0]


def density_errors(rho: np.ndarray, surface: np.ndarray, rho0: float) -> dict[str, Any]:
    """Density error summary (see the module header for the convention).

    Args:
        rho (n,) [kg/m^3]; surface (n,) bool: the free-surface band; rho0 [kg/m^3].
    """
    if len(rho) == 0:
        return {'density_error_mean': 0.0, 'density_error_max': 0.0,
                'density_error_raw_mean': 0.0, 'surface_particles': 0}
    dev = rho / rho0 - 1.0
    err = np.where(surface, np.maximum(dev, 0.0), np.abs(dev))
    return {
        'density_error_mean': float(err.mean()),
        'density_error_max': float(err.max()),
        'density_error_raw_mean': float(np.abs(dev).mean()),  # two-sided, every particle
        'surface_particles': int(surface.sum()),
    }


def _column_tops(pos: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """(tops, bin_of) for world positions (n, 3): index of the highest particle of each (x, y)
    bin, and each particle's bin number (index into tops)."""
    xy = pos[:, :2]
    ij = np.floor((xy - xy.min(axis=0)) / cell).astype(np.int64)
    key = ij[:, 0] * (int(ij[:, 1].max()) + 1) + ij[:, 1]
    order = np.lexsort((pos[:, 2], key))
    ks = key[order]
    last = np.flatnonzero(np.append(ks[1:] != ks[:-1], True))
    tops = order[last]
    _, bin_of = np.unique(key, return_inverse=True)  # bins sorted by key, like tops
    return tops, bin_of


def surface_fit(pos: np.ndarray, spacing: float, normals: np.ndarray | None = None,
                offsets: np.ndarray | None = None, radius: float = 0.0) -> dict[str, Any]:
    """Plane fit of the free surface in the world frame (see the module header).

    Args:
        pos (n, 3) [m, world]; spacing [m]: particle spacing d.
        normals (M, 3), offsets (M,): world wall planes (inward), to drop samples capped by a
            downward-facing wall; radius [m]: particle radius (contact = gap below d/2).

    Returns:
        surface_tilt_deg, surface_deviation_m, surface_height_m (plane height at the samples'
        mean x, y) and surface_samples; None values when fewer than 3 samples exist.
    """
    none = {'surface_tilt_deg': None, 'surface_deviation_m': None, 'surface_height_m': None,
            'surface_samples': 0}
    if len(pos) < 3:
        return none
    tops, _ = _column_tops(pos, SURFACE_CELL * spacing)
    p = pos[tops]
    if normals is not None and offsets is not None:
        gap = p @ normals.T - offsets - radius                      # (k, M)
        capped = np.any((gap < 0.5 * spacing) & (normals[:, 2] < -0.05), axis=1)
        p = p[~capped]
    if len(p) < 3:
        return none
    a = np.column_stack([p[:, 0], p[:, 1], np.ones(len(p))])
    coef = np.linalg.lstsq(a, p[:, 2], rcond=None)[0]
    keep = np.abs(a @ coef - p[:, 2]) <= SURFACE_TRIM * spacing
    if keep.sum() >= 3:
        coef = np.linalg.lstsq(a[keep], p[keep, 2], rcond=None)[0]
    slope = float(np.hypot(coef[0], coef[1]))
    # distance to the plane, not vertical offset
    dev = np.abs(a @ coef - p[:, 2]) / np.sqrt(1.0 + slope * slope)
    cx, cy = p[:, 0].mean(), p[:, 1].mean()
    return {
        'surface_tilt_deg': float(np.degrees(np.arctan(slope))),
        'surface_deviation_m': float(dev.max()),
        'surface_height_m': float(coef[0] * cx + coef[1] * cy + coef[2]),
        'surface_samples': int(len(p)),
    }


def fluid_metrics(model: FluidModel) -> dict[str, Any]:
    """The measures every fluid scene reports (keys of `water-tank run --json`)."""
    ctx = model.ctx
    st = ctx.state
    n = st.n
    out: dict[str, Any] = {'volume_m3': float(st.mass[:n].sum() / model.rho0)}
    if n:
        rho, band = model.measure_density()
    else:
        rho, band = np.zeros(0), np.zeros(0, dtype=bool)
    out.update(density_errors(rho, band, model.rho0))
    out.update(surface_fit(st.pos[:n], model.spacing, ctx.tank.world_normals,
                           ctx.tank.world_offsets, ctx.cfg.radius))
    extra = SCENE_MEASURES.get(ctx.cfg.scene)
    if extra is not None:
        out.update(extra(model))
    return out


def color_values(model: FluidModel, mode: str) -> np.ndarray:
    """(n,) in [0, 1]: depth below the top of the particle's surface column, over the largest
    depth ('depth'), or speed over sqrt(2 g H) with H the tank height ('speed')."""
    st = model.ctx.state
    n = st.n
    if n == 0:
        return np.zeros(0)
    if mode == 'speed':
        height = float(np.ptp(model.ctx.tank.vertices[:, 2]))
        vref = np.sqrt(2.0 * max(model.ctx.cfg.gravity, 1e-9) * height)
        return np.clip(np.linalg.norm(st.vel[:n], axis=1) / vref, 0.0, 1.0)
    if mode != 'depth':
        msg = f"colour mode {mode!r} is unknown; expected 'depth' or 'speed'"
        raise ValueError(msg)
    from ..cloudcols import column_depths  # a kernel: not loaded by validating a config

    depth = np.empty(n)
    column_depths(st.pos[:n], SURFACE_CELL * model.spacing, depth)
    top = float(depth.max())
    return depth / top if top > 0.0 else np.zeros(n)


_MAP_ARRAYS: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def _map_arrays(mode: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(nodes, values, slopes) of the mode's colour map, for cloudcols.map_colors."""
    got = _MAP_ARRAYS.get(mode)
    if got is None:
        from ..cloudcols import map_slopes  # kernels: see color_values

        cmap = SPEED_MAP if mode == 'speed' else DEPTH_MAP
        nodes = np.ascontiguousarray(cmap[:, 0])
        values = np.ascontiguousarray(cmap[:, 1:])
        got = _MAP_ARRAYS[mode] = (nodes, values, map_slopes(nodes, values))
    return got


def colors(model: FluidModel, mode: str) -> np.ndarray:
    """(n, 3) uint8 RGB from color_values through a water-like colour map."""
    from ..cloudcols import map_colors  # a kernel: see color_values

    vals = color_values(model, mode)
    rgb = np.empty((len(vals), 3), np.uint8)
    map_colors(vals, *_map_arrays(mode), rgb)
    return rgb


def depth_cloud(model: FluidModel, f32: np.ndarray, u32: np.ndarray, speed_col: int) -> int:
    """Write the cloud records of the n particles coloured by depth (colors(model, 'depth'),
    packed 0x00RRGGBB) in one pass: x, y, z [m, world] float32 in words 0..2, the colour in
    word 3, |v| [m/s] float32 in word speed_col if >= 0.

    Args:
        f32 (n, k) float32, u32 (n, k) uint32: views of the same records (k words a point).

    Returns:
        1 if every x, y, z (and speed) is finite, 0 if not; -1 when a position is not finite
        (nothing written; colors' passes are the reference then).
    """
    from ..cloudcols import depth_cloud as kernel  # a kernel: see color_values

    st = model.ctx.state
    n = st.n
    return int(kernel(st.pos[:n], st.vel[:n], SURFACE_CELL * model.spacing,
                      _map_arrays('depth'), f32, u32, speed_col))


def depth_profile(model: FluidModel, bins: int = 4) -> dict[str, np.ndarray]:
    """Mean density and pressure against depth below the fitted free surface (world frame).

    Particles are split into ``bins`` groups of equal count by depth, so every bin holds
    whole layers' worth of particles whatever the packing.

    Returns:
        depth_m, density, pressure_pa: (bins,) means per bin, shallowest first; empty arrays
        when there is no surface fit.
    """
    ctx = model.ctx
    st = ctx.state
    n = st.n
    fit = surface_fit(st.pos[:n], model.spacing, ctx.tank.world_normals,
                      ctx.tank.world_offsets, ctx.cfg.radius)
    if fit['surface_height_m'] is None or n < bins:
        return {'depth_m': np.zeros(0), 'density': np.zeros(0), 'pressure_pa': np.zeros(0)}
    rho, _ = model.measure_density()
    p = model.pressure()
    depth = fit['surface_height_m'] - st.pos[:n, 2]
    order = np.argsort(depth, kind='stable')
    groups = np.array_split(order, bins)
    return {
        'depth_m': np.array([depth[g].mean() for g in groups]),
        'density': np.array([rho[g].mean() for g in groups]),
        'pressure_pa': np.array([p[g].mean() for g in groups]),
    }


def strip_extents(pt: np.ndarray, lo: np.ndarray, hi: np.ndarray, spacing: float
                  ) -> dict[str, np.ndarray]:
    """Per strip across the tank width: the front and the column height of a dam break.

    Args:
        pt (n, 3) [m, tank frame]; lo, hi (3,): the tank's inner box [m, tank frame], the
            column standing against the lo[0] wall; spacing: particle spacing d [m].

    Returns:
        front (k,) [m from the lo[0] wall] and height (k,) [m above the floor] of the k strips
        of about STRIP_WIDTH spacings across tank y (see the module header).
    """
    width = float(hi[1] - lo[1])
    k = max(1, int(round(width / (STRIP_WIDTH * spacing))))
    half = 0.5 * spacing
    front = np.zeros(k)
    height = np.zeros(k)
    if len(pt) == 0:
        return {'front': front, 'height': height}
    strip = np.clip(((pt[:, 1] - lo[1]) / width * k).astype(np.int64), 0, k - 1)
    x = pt[:, 0] + half - lo[0]
    np.maximum.at(front, strip, x)
    band = pt[:, 0] < lo[0] + BAND_WIDTH * spacing
    np.maximum.at(height, strip[band], pt[band, 2] + half - lo[2])
    return {'front': front, 'height': height}


def dam_break_extents(pt: np.ndarray, lo: np.ndarray, hi: np.ndarray, spacing: float
                      ) -> dict[str, float]:
    """Dam-break front and column height [m], medians over strips (see the module header).

    Returns:
        front_position_m, column_height_m (medians over strips), column_height_side_m (mean
        of the two side strips), front_position_max_m and column_height_max_m (the single
        furthest / highest particle: what a corner or a splash shows).
    """
    s = strip_extents(pt, lo, hi, spacing)
    half = 0.5 * spacing
    band = pt[:, 0] < lo[0] + BAND_WIDTH * spacing if len(pt) else np.zeros(0, dtype=bool)
    return {
        'front_position_m': float(np.median(s['front'])),
        'column_height_m': float(np.median(s['height'])),
        'column_height_side_m': float(0.5 * (s['height'][0] + s['height'][-1])),
        'front_position_max_m': float(pt[:, 0].max() + half - lo[0]) if len(pt) else 0.0,
        'column_height_max_m': (float(pt[band, 2].max() + half - lo[2]) if band.any()
                                else 0.0),
    }
