"""Wave gauges: the free-surface height above the tank floor at points of the floor."""

# Method. The height of the water column over a floor point g is the water's volume per unit
# floor area there: eta(g) = sum_i V_i W(|p_i - g|), V_i = m_i / rho0 and p_i the particle's
# position projected on the floor (tank x, y), with W a normalised 2D kernel of radius R,
#     W(r) = 4 / (pi R^2) (1 - r^2 / R^2)^3          (integral over the plane: 1).
# Still water of depth d then reads d wherever the kernel sees water, and a wave reads its
# surface smoothed over R (a mode cos(k x) loses k^2 R^2 / 20 of its amplitude: 0.3 % for the
# first mode of a 1 m tank with R = 7.5 cm). The walls are mirrors: a gauge within R of a wall
# also sums the particles' images behind it (x -> 2 x_wall - x), which is what the flat
# surface and the wall's zero normal velocity make of the column there, so a gauge on the
# wall reads the height at the wall. A volume measure counts spray above the column too; it
# has no threshold to tune and no grid.
#
# Sums run over fixed blocks of rows, added in block order: the same bits for any thread count.

from __future__ import annotations

import math

import numba as nb
import numpy as np

BLOCK = 4096
KERNEL_SPACINGS = 3.0  # kernel radius R in particle spacings


@nb.njit(cache=True, parallel=True, error_model='numpy')
def column_heights(pos, inv_mass, n, pose, points, half, reach, rho0, out):
    """Water height over each floor point: sum of particle volumes under a 2D kernel.

    Args:
        pos (cap, 3) [m, world], inv_mass (cap,) [1/kg]: the particles.
        pose (4, 3): rows 0-2 the rotation tank -> world, row 3 the tank centre [m, world].
        points (G, 2) [m, tank frame]: the gauges' floor points (x, y).
        half (2,) [m]: the box's half sizes along tank x and y (the mirror walls).
        reach [m]: the kernel radius R; rho0 [kg/m^3]: the rest density (V = m / rho0).
        out (G,) [m]: the heights.
    """
    g = points.shape[0]
    nblk = (n + BLOCK - 1) // BLOCK
    part = np.zeros((nblk, g))
    r2 = reach * reach
    norm = 4.0 / (math.pi * r2 * rho0)
    cx, cy, cz = pose[3, 0], pose[3, 1], pose[3, 2]
    for b in nb.prange(nblk):
        acc = np.zeros(g)
        for i in range(b * BLOCK, min(n, (b + 1) * BLOCK)):
            dx, dy, dz = pos[i, 0] - cx, pos[i, 1] - cy, pos[i, 2] - cz
            # tank frame: p = R^T (x - c)
            px = pose[0, 0] * dx + pose[1, 0] * dy + pose[2, 0] * dz
            py = pose[0, 1] * dx + pose[1, 1] * dy + pose[2, 1] * dz
            m = 1.0 / inv_mass[i]
            for k in range(g):
                for ix in range(3):
                    # the particle, then its images behind the -x and +x walls
                    qx = px if ix == 0 else (-2.0 * half[0] - px if ix == 1
                                             else 2.0 * half[0] - px)
                    ex = qx - points[k, 0]
                    if ex * ex >= r2:
                        continue
                    for iy in range(3):
                        qy = py if iy == 0 else (-2.0 * half[1] - py if iy == 1
                                                 else 2.0 * half[1] - py)
                        ey = qy - points[k, 1]
                        d2 = ex * ex + ey * ey
                        if d2 < r2:
                            w = 1.0 - d2 / r2
                            acc[k] += m * w * w * w
        part[b] = acc
    for k in range(g):
        out[k] = 0.0
    for b in range(nblk):
        for k in range(g):
            out[k] += part[b, k] * norm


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
    column_heights(st.pos, st.inv_mass, st.n, pose, pts, size[:2] / 2.0,
                   KERNEL_SPACINGS * fluid.spacing, fluid.rho0, out)
    return out


__all__ = ['BLOCK', 'KERNEL_SPACINGS', 'column_heights', 'gauge_names', 'gauge_points',
           'heights']
