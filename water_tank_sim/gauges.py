"""Wave gauges: the free-surface height above the tank floor at points of the floor."""

# Method. Around each floor point g the particles are weighed by a normalised 2D kernel of
# radius R over their tank x, y,
#     W(r) = 4 / (pi R^2) (1 - r^2 / R^2)^3          (integral over the plane: 1),
# and each spreads its volume V = m / rho0 evenly over its own height [z - r, z + r]. Summed
# in slabs of dz along tank z this gives the column's filled fraction phi(z): 1 in water at
# rest density, 0 in air. The free surface is where phi falls through half of the column's
# own bulk value (the median of phi over the lower half of the water), searched from the top:
# a still lattice of depth d reads d (the top layer's centre plus r), a column whose particles
# pack a few per cent looser than rest (flip's layers next to a wall) still reads its surface,
# and spray above it (a drop or two in the kernel: phi of a few per cent) is not surface.
# The walls are mirrors: a gauge within R of a wall also sums the particles' images behind it
# (x -> 2 x_wall - x), so a gauge on a wall reads the height at the wall. The kernel smooths
# the surface over R (a mode cos(k x) loses k^2 R^2 / 20 of its amplitude: 0.3 % for the
# first mode of a 1 m tank with R = 7.5 cm).
#
# Sums run over fixed blocks of rows, added in block order: the same bits for any thread count.

from __future__ import annotations

import math

import numba as nb
import numpy as np

BLOCK = 4096
KERNEL_SPACINGS = 3.0  # kernel radius R in particle spacings
SLAB_SPACINGS = 0.0625  # slab height dz in particle spacings


@nb.njit(cache=True, parallel=True, error_model='numpy')
def column_profiles(pos, inv_mass, radius, n, pose, points, box, rho0, out):
    """The filled fraction of the water column over each floor point, in slabs along tank z.

    Args:
        pos (cap, 3) [m, world], inv_mass (cap,) [1/kg], radius (cap,) [m]: the particles.
        pose (4, 3): rows 0-2 the rotation tank -> world, row 3 the tank centre [m, world].
        points (G, 2) [m, tank frame]: the gauges' floor points (x, y).
        box (5,): half sizes along tank x and y (the mirror walls) [m], the floor's tank z
            [m], the slab height dz [m] and the kernel radius R [m].
        rho0 [kg/m^3]: the rest density (V = m / rho0).
        out (G, S): filled fraction of each slab (slab s spans floor + [s dz, (s + 1) dz]).
    """
    g, slabs = out.shape
    nblk = (n + BLOCK - 1) // BLOCK
    part = np.zeros((nblk, g, slabs))
    hx, hy, floor, dz, reach = box[0], box[1], box[2], box[3], box[4]
    r2 = reach * reach
    norm = 4.0 / (math.pi * r2 * rho0)
    cx, cy, cz = pose[3, 0], pose[3, 1], pose[3, 2]
    for b in nb.prange(nblk):
        acc = np.zeros((g, slabs))
        for i in range(b * BLOCK, min(n, (b + 1) * BLOCK)):
            dx, dy, dzw = pos[i, 0] - cx, pos[i, 1] - cy, pos[i, 2] - cz
            # tank frame: p = R^T (x - c)
            px = pose[0, 0] * dx + pose[1, 0] * dy + pose[2, 0] * dzw
            py = pose[0, 1] * dx + pose[1, 1] * dy + pose[2, 1] * dzw
            pz = pose[0, 2] * dx + pose[1, 2] * dy + pose[2, 2] * dzw
            rad = radius[i]
            # the particle's volume per unit height over [pz - r, pz + r], per unit area
            vol = norm / inv_mass[i] / (2.0 * rad * dz)
            lo = pz - rad - floor
            hi = pz + rad - floor
            s0 = max(int(math.floor(lo / dz)), 0)
            s1 = min(int(math.floor(hi / dz)), slabs - 1)
            for k in range(g):
                w = 0.0
                for ix in range(3):
                    # the particle, then its images behind the -x and +x walls
                    qx = px if ix == 0 else (-2.0 * hx - px if ix == 1 else 2.0 * hx - px)
                    ex = qx - points[k, 0]
                    if ex * ex >= r2:
                        continue
                    for iy in range(3):
                        qy = py if iy == 0 else (-2.0 * hy - py if iy == 1 else 2.0 * hy - py)
                        ey = qy - points[k, 1]
                        d2 = ex * ex + ey * ey
                        if d2 < r2:
                            q = 1.0 - d2 / r2
                            w += q * q * q
                if w == 0.0:
                    continue
                for s in range(s0, s1 + 1):
                    top = min(hi, (s + 1) * dz)
                    bottom = max(lo, s * dz)
                    if top > bottom:
                        acc[k, s] += w * vol * (top - bottom)
        part[b] = acc
    out[:, :] = 0.0
    for b in range(nblk):
        out += part[b]


def surface_height(phi: np.ndarray, dz: float) -> float:
    """Height [m] above the floor where a column's filled fraction ``phi`` (slabs of dz from the
    floor) falls through half of its bulk value, searched from the top (module header); 0 for
    an empty column."""
    volume = float(phi.sum()) * dz
    if volume <= 0.0:
        return 0.0
    lower = phi[:max(int(0.5 * volume / dz), 1)]
    half = 0.5 * float(np.median(lower))
    above = np.flatnonzero(phi >= half)
    if half <= 0.0 or len(above) == 0:
        return volume
    s = int(above[-1])
    if s + 1 >= len(phi):
        return (s + 1) * dz
    # between the centres of the last slab at or above half and the one above it
    a, b = float(phi[s]), float(phi[s + 1])
    return (s + 0.5 + (a - half) / (a - b)) * dz


def gauge_points(flat: tuple[float, ...]) -> np.ndarray:
    """cfg.gauges (x1, y1, x2, y2, ...) -> (G, 2) floor points [m, tank frame]."""
    return np.asarray(flat, dtype=np.float64).reshape(-1, 2)


def gauge_names(flat: tuple[float, ...]) -> list[str]:
    """One name per gauge, its point: 'x=0.49,y=0' [m, tank frame]."""
    return [f'x={x:g},y={y:g}' for x, y in gauge_points(flat)]


def heights(sim) -> np.ndarray:
    """(G,) free-surface height above the floor [m] at each of sim.cfg.gauges.

    Args:
        sim: a Simulator of a water scene (a box tank: its floor is the plane z = -size_z / 2
            of the tank frame).
    """
    pts = gauge_points(sim.cfg.gauges)
    out = np.zeros(len(pts))
    st, tk, fluid = sim.state, sim.tank, sim.fluid
    if len(pts) == 0 or st.n == 0 or fluid is None:
        return out
    pose = np.empty((4, 3))
    pose[:3] = tk.rotation()
    pose[3] = tk.position
    size = np.asarray(sim.cfg.tank_size, dtype=np.float64)
    dz = SLAB_SPACINGS * fluid.spacing
    slabs = int(math.ceil(size[2] / dz)) + 1
    box = np.array([size[0] / 2.0, size[1] / 2.0, -size[2] / 2.0, dz,
                    KERNEL_SPACINGS * fluid.spacing])
    phi = np.empty((len(pts), slabs))
    column_profiles(st.pos, st.inv_mass, st.radius, st.n, pose, pts, box, fluid.rho0, phi)
    for k in range(len(pts)):
        out[k] = surface_height(phi[k], dz)
    return out


__all__ = ['BLOCK', 'KERNEL_SPACINGS', 'SLAB_SPACINGS', 'column_profiles', 'gauge_names',
           'gauge_points', 'heights', 'surface_height']
