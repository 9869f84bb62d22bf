"""flip's MAC grid: its cells and faces, and the trilinear stencils that read them."""

# A face array of component a has its nodes at whole cells along axis a and at cell centres
# along the other two (Bridson 2015, Sec. 2.4); the cell-centre arrays (weights, level set,
# pressure) at centres along all three. Along one axis a node row has one of two staggers, so
# a particle's six axis stencils (two per axis, `axis_pair`) serve all four arrays: component
# a takes the whole-cell stencil along a and the centre stencils along the others.
#
# Interpolation is separable: the eight nodes are reduced along z, then y, then x (seven
# lerps a value, the gradient from the differences of the same partial sums), the order the
# arrays lie in memory.

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np


class Grid(NamedTuple):
    """The substep's MAC grid: cell sizes h (3,) [m]; the box's low corner lo (3,) [m, tank
    frame]; cell counts dims (3,) int64."""

    h: np.ndarray
    lo: np.ndarray
    dims: np.ndarray


class Faces(NamedTuple):
    """MAC face velocities [m/s, tank axes]: u (nx+1, ny, nz), v (nx, ny+1, nz),
    w (nx, ny, nz+1)."""

    u: np.ndarray
    v: np.ndarray
    w: np.ndarray


class Motion(NamedTuple):
    """The tank's rigid motion in tank axes: velocity (3,) [m/s] of the origin, omega (3,)
    [rad/s]; the wall faces move at velocity + omega x p (p [m, tank frame])."""

    velocity: np.ndarray
    omega: np.ndarray


@nb.njit(cache=True, inline='always')
def _axis(x, inv_h, shift, count):
    """Trilinear stencil along one axis: nodes at (i + shift) h, i in [0, count) (inv_h = 1 / h
    [1/m]: a product, where a quotient would be the stencil's slowest step).

    Returns (i0, f, live): the first node (the second is i0 + 1), the weight f of the second
    (1 - f of the first) and whether the weight varies with x (False where x lies beyond the
    outermost node: clamped, and the gradient along this axis is zero).
    """
    g = x * inv_h - shift
    if count < 2:
        return 0, 0.0, False
    if g <= 0.0:
        return 0, 0.0, False
    if g >= count - 1:
        return count - 2, 1.0, False
    i0 = int(math.floor(g))
    return i0, g - i0, True


@nb.njit(cache=True, inline='always')
def axis_pair(x, inv_h, cells):
    """A particle's two stencils along one axis (x [m, from grid.lo]; inv_h [1/m] one over the
    cell size; cells along the axis): (whole, centre), each (i0, f, live) as _axis, for the
    cells + 1 nodes at whole cells and the cells nodes at centres."""
    return _axis(x, inv_h, 0.0, cells + 1), _axis(x, inv_h, 0.5, cells)


@nb.njit(cache=True, inline='always')
def lerp(a, b, f):
    """a + f (b - a)."""
    return a + f * (b - a)


@nb.njit(cache=True, inline='always')
def value(field, sx, sy, sz):
    """Trilinear value of ``field`` at the point whose stencils along x, y, z are sx, sy, sz
    ((i0, f, live) each, the field's staggers)."""
    i, fx, _ = sx
    j, fy, _ = sy
    k, fz, _ = sz
    a00 = lerp(field[i, j, k], field[i, j, k + 1], fz)
    a01 = lerp(field[i, j + 1, k], field[i, j + 1, k + 1], fz)
    a10 = lerp(field[i + 1, j, k], field[i + 1, j, k + 1], fz)
    a11 = lerp(field[i + 1, j + 1, k], field[i + 1, j + 1, k + 1], fz)
    return lerp(lerp(a00, a01, fy), lerp(a10, a11, fy), fx)


@nb.njit(cache=True, inline='always')
def value_grad(field, sx, sy, sz, inv_h):
    """Trilinear value of ``field`` and its gradient [field units / m] (zero along an axis
    whose stencil is clamped); stencils as in value, inv_h one over the cell sizes [1/m] (a
    tuple: values the compiler keeps in registers)."""
    i, fx, lx = sx
    j, fy, ly = sy
    k, fz, lz = sz
    f000 = field[i, j, k]
    f001 = field[i, j, k + 1]
    f010 = field[i, j + 1, k]
    f011 = field[i, j + 1, k + 1]
    f100 = field[i + 1, j, k]
    f101 = field[i + 1, j, k + 1]
    f110 = field[i + 1, j + 1, k]
    f111 = field[i + 1, j + 1, k + 1]
    a00 = lerp(f000, f001, fz)
    a01 = lerp(f010, f011, fz)
    a10 = lerp(f100, f101, fz)
    a11 = lerp(f110, f111, fz)
    b0 = lerp(a00, a01, fy)
    b1 = lerp(a10, a11, fy)
    val = lerp(b0, b1, fx)
    gx = (b1 - b0) * inv_h[0] if lx else 0.0
    gy = lerp(a01 - a00, a11 - a10, fx) * inv_h[1] if ly else 0.0
    if lz:
        gz = lerp(lerp(f001 - f000, f011 - f010, fy), lerp(f101 - f100, f111 - f110, fy),
                  fx) * inv_h[2]
    else:
        gz = 0.0
    return val, gx, gy, gz


@nb.njit(cache=True, inline='always')
def stencils(inv_h, dims, px, py, pz):
    """The six axis stencils of a point [m, from grid.lo] (inv_h one over the cell sizes
    [1/m], dims cell counts: tuples): ((x whole, x centre), (y ...), (z ...))."""
    return (axis_pair(px, inv_h[0], dims[0]), axis_pair(py, inv_h[1], dims[1]),
            axis_pair(pz, inv_h[2], dims[2]))


@nb.njit(cache=True, inline='always')
def velocity(fu, fv, fw, inv_h, dims, px, py, pz):
    """The face velocity [m/s, tank axes] at a point [m, from grid.lo] (fu, fv, fw: the three
    components' face arrays; inv_h, dims: tuples as in stencils)."""
    sx, sy, sz = stencils(inv_h, dims, px, py, pz)
    return (value(fu, sx[0], sy[1], sz[1]), value(fv, sx[1], sy[0], sz[1]),
            value(fw, sx[1], sy[1], sz[0]))
