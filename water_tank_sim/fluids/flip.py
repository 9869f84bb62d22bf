"""FLIP/APIC water: particles carry the velocity, a MAC grid makes it incompressible."""

# Method: a hybrid particle-grid solver (Zhu & Bridson 2005, "Animating sand as a fluid";
# Bridson, "Fluid Simulation for Computer Graphics", 2nd ed. 2015, ch. 2-7), with the affine
# particle-in-cell transfers of Jiang et al. 2015 ("The affine particle-in-cell method",
# ACM TOG 34(4)) and an optional FLIP blend. Per substep dt (the only grid state kept between
# substeps is the last q, the pressure solve's initial guess):
#   1. a MAC grid on the tank's box at its current pose (tank axes, cells of about
#      cfg.flip_cell_ratio particle spacings, sized to divide the box exactly); particles go to
#      tank coordinates p = R^T (x - c), their world velocities to tank axes u = R^T v (the
#      affine matrices live in tank axes: turned in the same pass, only when the tank turns,
#      C = D^T C D)
#   2. P2G, trilinear weights w_ip, APIC: u_f = sum_p w_fp (u_p + C_p (x_f - x_p)) / sum w_fp
#      (serial scatter: deterministic)                                   Jiang 2015, Eq. (9)
#   3. u += g dt on every face that holds fluid (g in tank axes)
#   4. a level set from the particles' trilinear weight at the cell centres over its rest
#      value rho_c (density_level_set: the distance to a flat surface with that weight):
#      fluid cells are phi < 0; the free surface is a
#      ghost-fluid Dirichlet condition p = 0 at the interpolated zero of phi (Gibou et al.
#      2002; Bridson Sec. 5.4). Why the density and not Zhu & Bridson's distance to the
#      particles: a distance test either misses the bulk cell centres (0.87 d from the
#      nearest lattice site) or puts the surface up to a spacing too high, and inside the
#      water it does not grow with depth, so theta would not follow the surface
#   5. solid faces (the box walls) take the wall's normal velocity, v_wall(x) = v + omega x
#      (x - c) in tank axes (free slip: the tangential components are left free)
#   6. pressure projection: -lap q = s - div u on fluid cells (q = p dt / rho0), Neumann at the
#      walls, MIC(0)-preconditioned CG (Bridson Sec. 5.2, tuning 0.97), serial: deterministic;
#      warm-started from the last substep's q rescaled by dt / dt_prev (pressure.py)
#      s is the volume-drift target: s = cfg.flip_drift (rho_c / rho_rest - 1) / dt (drift_target:
#      the positive part only in cells at the surface, which are part-filled by nature)
#      where rho_c is the particles' trilinear weight at the cell centre over its rest value
#      (cells denser than at rest expand; Kugelstadt et al. 2019, "Implicit density projection
#      for volume conserving liquids", IEEE TVCG, in its divergence form)
#   7. u -= grad q on the faces next to fluid; faces with particle weight more than a layer
#      from those (spray, droplets) keep P2G + gravity (ballistic_faces: else a drop above
#      the water took the still water's extension and hovered); the other faces within two
#      layers take the mean of their defined neighbours (extrapolate)
#   8. G2P: APIC u_p = sum w u_f, C_p = sum u_f grad w^T (for trilinear weights B D^-1 is the
#      weight gradient, Jiang 2015 Sec. 5.3); with cfg.flip_blend > 0 the FLIP update
#      u_p = a (u_p + sum w (u_f - u_f_old)) + (1 - a) sum w u_f, a = flip_blend, and C_p = 0
#   9. advection through the substep's grid velocity (RK2, midpoint), back to world
#      coordinates; walls.clamp_inside (never leaves the tank)
# The substep: grid CFL, dt <= cfg.flip_cfl min(h) / u_max (max_substep); at the default 2 a
# particle stays within the EXTRAPOLATE_LAYERS face layers the velocity is extended into.
# Physical viscosity (1e-6 m^2/s) is not applied: at these cell sizes it is far below the
# transfers' own smoothing.
# Only box tanks (six axis-aligned walls in the tank frame): the grid's faces are the walls.
# All passes are either serial or write only their own rows: same bits for 1 and 2 threads.

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from typing import TYPE_CHECKING, NamedTuple

import numba as nb
import numpy as np

from ..errors import ConfigError
from ..walls import clamp_inside
from .base import FluidModel
from .pressure import _theta, new_pressure, solve_pressure

if TYPE_CHECKING:
    from .context import FluidContext

NO_CLEAR = np.empty(0)  # clamp_inside records no clearances here
EXTRAPOLATE_LAYERS = 2  # face layers the velocity is extended into the air
BLOCK = 256          # particles a parallel task takes in the particle passes
# Cells below which the grid passes (level set, drift target, extrapolation) run on one
# thread: on a small grid the second thread's wake-up after the serial pressure solve and
# P2G costs more than its half of the work (same bits either way).
GRID_PARALLEL_MIN = 40_000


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


# ----------------------------------------------------------------------------- stencils
@nb.njit(cache=True, inline='always')
def _axis(x, h, shift, count):
    """Trilinear stencil along one axis: nodes at (i + shift) h, i in [0, count).

    Returns (i0, i1, f, live): the two nodes, the weight f of i1 (1 - f of i0) and whether the
    weight varies with x (False where x lies beyond the outermost node: clamped).
    """
    g = x / h - shift
    if count < 2:
        return 0, 0, 0.0, False
    if g <= 0.0:
        return 0, 1, 0.0, False
    if g >= count - 1:
        return count - 2, count - 1, 1.0, False
    i0 = int(math.floor(g))
    return i0, i0 + 1, g - i0, True


@nb.njit(cache=True, inline='always')
def _shift(a, b):
    """Stagger of component a's nodes along axis b: faces sit on whole cells along their own
    axis, centres elsewhere (a = 3: cell centres)."""
    return 0.0 if a == b else 0.5


@nb.njit(cache=True)
def p2g(p, vel, cmat, n, grid, a, mom, wsum):
    """Scatter component a of the particles' APIC velocity to its faces (serial).

    Args:
        p (cap, 3) [m, from grid.lo, tank axes]; vel (cap, 3) [m/s, tank axes];
        cmat (cap, 3, 3) [1/s, tank axes]: APIC affine matrix (row a: grad of component a);
        grid: Grid; a: component (0, 1, 2); mom, wsum: the component's face arrays, out.
    """
    h = (grid.h[0], grid.h[1], grid.h[2])  # values: see sample
    mom[:] = 0.0
    wsum[:] = 0.0
    dims = mom.shape
    sx = _shift(a, 0)
    sy = _shift(a, 1)
    sz = _shift(a, 2)
    for q in range(n):
        px = p[q, 0]
        py = p[q, 1]
        pz = p[q, 2]
        i0, i1, fx, _ = _axis(px, h[0], sx, dims[0])
        j0, j1, fy, _ = _axis(py, h[1], sy, dims[1])
        k0, k1, fz, _ = _axis(pz, h[2], sz, dims[2])
        ua = vel[q, a]
        c0 = cmat[q, a, 0]
        c1 = cmat[q, a, 1]
        c2 = cmat[q, a, 2]
        for di in range(2):
            ii = i1 if di else i0
            wx = fx if di else 1.0 - fx
            ox = (ii + sx) * h[0] - px
            for dj in range(2):
                jj = j1 if dj else j0
                wy = fy if dj else 1.0 - fy
                oy = (jj + sy) * h[1] - py
                for dk in range(2):
                    kk = k1 if dk else k0
                    wz = fz if dk else 1.0 - fz
                    oz = (kk + sz) * h[2] - pz
                    wt = wx * wy * wz
                    mom[ii, jj, kk] += wt * (ua + c0 * ox + c1 * oy + c2 * oz)
                    wsum[ii, jj, kk] += wt


@nb.njit(cache=True, parallel=True)
def p2g_all(p, vel, cmat, n, grid, faces, wsum, weights):
    """The three components' p2g and the cell-centre weights (cell_weights), one task each:
    every task scatters serially in particle order into its own arrays (deterministic)."""
    # arrays bound to locals: prange drops stores made through a named tuple's attribute
    fu = faces.u
    fv = faces.v
    fw = faces.w
    wu = wsum.u
    wv = wsum.v
    ww = wsum.w
    for task in nb.prange(4):
        if task == 0:
            p2g(p, vel, cmat, n, grid, 0, fu, wu)
        elif task == 1:
            p2g(p, vel, cmat, n, grid, 1, fv, wv)
        elif task == 2:
            p2g(p, vel, cmat, n, grid, 2, fw, ww)
        else:
            cell_weights(p, n, grid, weights)


@nb.njit(cache=True)
def normalise(mom, wsum):
    """mom / wsum where a face received weight (else 0): the face velocity, in place."""
    flat_m = mom.ravel()
    flat_w = wsum.ravel()
    for i in range(flat_m.shape[0]):
        flat_m[i] = flat_m[i] / flat_w[i] if flat_w[i] > 0.0 else 0.0


@nb.njit(cache=True, inline='always')
def sample(field, a, h, px, py, pz):
    """Trilinear value of component a's face array at (px, py, pz) [m, from grid.lo] and its
    gradient [1/s] (zero along an axis where the stencil is clamped); h the cell sizes [m], a
    tuple in the particle loops (values, not memory the loop's stores might alias, so the
    compiler keeps them in registers)."""
    dims = field.shape
    i0, i1, fx, lx = _axis(px, h[0], _shift(a, 0), dims[0])
    j0, j1, fy, ly = _axis(py, h[1], _shift(a, 1), dims[1])
    k0, k1, fz, lz = _axis(pz, h[2], _shift(a, 2), dims[2])
    val = 0.0
    gx = 0.0
    gy = 0.0
    gz = 0.0
    for di in range(2):
        ii = i1 if di else i0
        wx = fx if di else 1.0 - fx
        dwx = (1.0 if di else -1.0) / h[0] if lx else 0.0
        for dj in range(2):
            jj = j1 if dj else j0
            wy = fy if dj else 1.0 - fy
            dwy = (1.0 if dj else -1.0) / h[1] if ly else 0.0
            for dk in range(2):
                kk = k1 if dk else k0
                wz = fz if dk else 1.0 - fz
                dwz = (1.0 if dk else -1.0) / h[2] if lz else 0.0
                f = field[ii, jj, kk]
                val += wx * wy * wz * f
                gx += dwx * wy * wz * f
                gy += wx * dwy * wz * f
                gz += wx * wy * dwz * f
    return val, gx, gy, gz


@nb.njit(cache=True, inline='always')
def sample_velocity(fu, fv, fw, h, px, py, pz):
    """The face velocity [m/s, tank axes] at a point [m, from grid.lo] (fu, fv, fw: the
    three components' face arrays)."""
    u = sample(fu, 0, h, px, py, pz)[0]
    v = sample(fv, 1, h, px, py, pz)[0]
    w = sample(fw, 2, h, px, py, pz)[0]
    return u, v, w


# ----------------------------------------------------------------------------- cells
@nb.njit(cache=True)
def cell_weights(p, n, grid, out):
    """Sum of the particles' trilinear weights at each cell centre (serial; out (nx, ny, nz))."""
    h = (grid.h[0], grid.h[1], grid.h[2])  # values: see sample
    out[:] = 0.0
    dims = out.shape
    for q in range(n):
        i0, i1, fx, _ = _axis(p[q, 0], h[0], 0.5, dims[0])
        j0, j1, fy, _ = _axis(p[q, 1], h[1], 0.5, dims[1])
        k0, k1, fz, _ = _axis(p[q, 2], h[2], 0.5, dims[2])
        for di in range(2):
            ii = i1 if di else i0
            wx = fx if di else 1.0 - fx
            for dj in range(2):
                jj = j1 if dj else j0
                wy = fy if dj else 1.0 - fy
                for dk in range(2):
                    kk = k1 if dk else k0
                    wz = fz if dk else 1.0 - fz
                    out[ii, jj, kk] += wx * wy * wz


@nb.njit(cache=True, parallel=True)
def density_level_set(weights, rest, h, dens, phi):
    """dens = weights / rest (the particles' trilinear weight at each cell centre over its
    value at rest) and the signed distance phi [m] to the surface that weight implies.

    Water filling the half-space below a flat surface at signed distance s h above a centre
    gives it dens = F(s), F the integral of the hat function (1 - |x|) up to s:
    (1 + s)^2 / 2 on [-1, 0], 1 - (1 - s)^2 / 2 on [0, 1]. Its inverse, phi = -h F^-1(dens),
    is the distance exactly (gain 1: the surface moves with the water, wherever it lies in
    the cell), within one cell h of the surface; beyond, +-h.
    """
    nx, ny, nz = weights.shape
    for i in nb.prange(nx):
        for j in range(ny):
            for k in range(nz):
                d = weights[i, j, k] / rest
                dens[i, j, k] = d
                if d <= 0.0:
                    s = -1.0
                elif d < 0.5:
                    s = math.sqrt(2.0 * d) - 1.0
                elif d < 1.0:
                    s = 1.0 - math.sqrt(2.0 * (1.0 - d))
                else:
                    s = 1.0
                phi[i, j, k] = -h * s


@nb.njit(cache=True, parallel=True)
def drift_target(phi, dens, gain, target):
    """The volume-drift divergence target [1/s] (gain: the fraction removed per substep over
    dt): gain (rho_c - 1) in the interior (a fluid cell whose six neighbours are fluid or
    wall), where a deficit is drift too; gain max(rho_c - 1, 0) in a fluid cell at the
    surface, which is part-filled by nature; 0 in the air."""
    nx, ny, nz = phi.shape
    for i in nb.prange(nx):
        for j in range(ny):
            for k in range(nz):
                if phi[i, j, k] >= 0.0:
                    target[i, j, k] = 0.0
                    continue
                inner = True
                for a in range(3):
                    for sgn in (-1, 1):
                        ii = i + (sgn if a == 0 else 0)
                        jj = j + (sgn if a == 1 else 0)
                        kk = k + (sgn if a == 2 else 0)
                        if 0 <= ii < nx and 0 <= jj < ny and 0 <= kk < nz:
                            if phi[ii, jj, kk] >= 0.0:
                                inner = False
                e = dens[i, j, k] - 1.0
                target[i, j, k] = gain * (e if inner else max(e, 0.0))


# ----------------------------------------------------------------------------- boundary
@nb.njit(cache=True)
def wall_faces(faces, grid, motion):
    """The wall faces (the box's six sides) take the wall's normal velocity v + omega x p."""
    u = faces.u
    v = faces.v
    w = faces.w
    h = grid.h
    lo = grid.lo
    vel = motion.velocity
    om = motion.omega
    nx, ny, nz = grid.dims[0], grid.dims[1], grid.dims[2]
    for i in (0, nx):
        for j in range(ny):
            for k in range(nz):
                py = lo[1] + (j + 0.5) * h[1]
                pz = lo[2] + (k + 0.5) * h[2]
                u[i, j, k] = vel[0] + om[1] * pz - om[2] * py
    for j in (0, ny):
        for i in range(nx):
            for k in range(nz):
                px = lo[0] + (i + 0.5) * h[0]
                pz = lo[2] + (k + 0.5) * h[2]
                v[i, j, k] = vel[1] + om[2] * px - om[0] * pz
    for k in (0, nz):
        for i in range(nx):
            for j in range(ny):
                px = lo[0] + (i + 0.5) * h[0]
                py = lo[1] + (j + 0.5) * h[1]
                w[i, j, k] = vel[2] + om[0] * py - om[1] * px


@nb.njit(cache=True)
def add_gravity(field, wsum, g_dt):
    """field += g_dt on every face that received fluid weight."""
    f = field.ravel()
    ws = wsum.ravel()
    for i in range(f.shape[0]):
        if ws[i] > 0.0:
            f[i] += g_dt


# ----------------------------------------------------------------------------- pressure
@nb.njit(cache=True)
def divergence_rhs(faces, grid, phi, target, rhs):
    """rhs = target - div u on fluid cells (phi < 0), 0 elsewhere [1/s]."""
    u = faces.u
    v = faces.v
    w = faces.w
    h = grid.h
    nx, ny, nz = phi.shape
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                if phi[i, j, k] < 0.0:
                    div = ((u[i + 1, j, k] - u[i, j, k]) / h[0]
                           + (v[i, j + 1, k] - v[i, j, k]) / h[1]
                           + (w[i, j, k + 1] - w[i, j, k]) / h[2])
                    rhs[i, j, k] = target[i, j, k] - div
                else:
                    rhs[i, j, k] = 0.0


@nb.njit(cache=True)
def subtract_gradient(faces, grid, phi, q, valid):
    """u -= grad q on every face next to a fluid cell (ghost fluid at the surface); marks in
    valid (a tuple of uint8 arrays, one per component, shaped as ``faces``) the faces whose
    velocity is now defined: those next to fluid and the walls."""
    h = grid.h
    nx, ny, nz = phi.shape
    for a in range(3):
        field = faces.u if a == 0 else (faces.v if a == 1 else faces.w)
        ok = valid[a]
        dims = field.shape
        for i in range(dims[0]):
            for j in range(dims[1]):
                for k in range(dims[2]):
                    idx = (i, j, k)[a]
                    if idx == 0 or idx == dims[a] - 1:
                        ok[i, j, k] = 1  # a wall face: its velocity is the wall's
                        continue
                    bi = i - (1 if a == 0 else 0)
                    bj = j - (1 if a == 1 else 0)
                    bk = k - (1 if a == 2 else 0)
                    pb = phi[bi, bj, bk]
                    pf = phi[i, j, k]
                    if pb >= 0.0 and pf >= 0.0:
                        continue
                    qb = q[bi, bj, bk]
                    qf = q[i, j, k]
                    if pb < 0.0 and pf < 0.0:
                        grad = (qf - qb) / h[a]
                    elif pb < 0.0:  # air in front: q = 0 at theta of the way
                        grad = -qb / (_theta(pb, pf) * h[a])
                    else:
                        grad = qf / (_theta(pf, pb) * h[a])
                    field[i, j, k] -= grad
                    ok[i, j, k] = 1


@nb.njit(cache=True)
def _extend_plane(field, ok, i, mark):
    """One layer of extrapolate on the face plane i: an unmarked face next to marked ones
    (6-neighbours) takes their mean; mark records the faces it defined."""
    nx, ny, nz = field.shape
    for j in range(ny):
        for k in range(nz):
            if ok[i, j, k]:
                continue
            acc = 0.0
            cnt = 0
            if i > 0 and ok[i - 1, j, k]:
                acc += field[i - 1, j, k]
                cnt += 1
            if i + 1 < nx and ok[i + 1, j, k]:
                acc += field[i + 1, j, k]
                cnt += 1
            if j > 0 and ok[i, j - 1, k]:
                acc += field[i, j - 1, k]
                cnt += 1
            if j + 1 < ny and ok[i, j + 1, k]:
                acc += field[i, j + 1, k]
                cnt += 1
            if k > 0 and ok[i, j, k - 1]:
                acc += field[i, j, k - 1]
                cnt += 1
            if k + 1 < nz and ok[i, j, k + 1]:
                acc += field[i, j, k + 1]
                cnt += 1
            if cnt:
                field[i, j, k] = acc / cnt
                mark[i, j, k] = 1


@nb.njit(cache=True, parallel=True)
def extrapolate(field, ok, layers, scratch):
    """Extend the face velocities marked ok into the others, ``layers`` times: an unmarked
    face next to marked ones (6-neighbours, same component) takes their mean. A layer reads
    only marked faces and writes only unmarked ones, so its planes run in parallel (same
    bits on any number of threads)."""
    nx = field.shape[0]
    for _ in range(layers):
        scratch[:] = ok
        for i in nb.prange(nx):
            _extend_plane(field, ok, i, scratch)
        ok[:] = scratch


@nb.njit(cache=True)
def ballistic_faces(ok, wsum, axis, near):
    """Mark as ok the faces that hold particle weight more than one face layer from the ok
    faces next to fluid (6-neighbours, same component; the wall faces, first and last along
    ``axis``, do not count): spray and droplets keep their P2G velocity plus gravity, where
    the faces just above the water take its extension. near: scratch."""
    nx, ny, nz = ok.shape
    last = ok.shape[axis] - 1
    near[:] = 0
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                w = (i, j, k)[axis]
                if not ok[i, j, k] or w == 0 or w == last:
                    continue
                for di in range(max(i - 1, 0), min(i + 2, nx)):
                    near[di, j, k] = 1
                for dj in range(max(j - 1, 0), min(j + 2, ny)):
                    near[i, dj, k] = 1
                for dk in range(max(k - 1, 0), min(k + 2, nz)):
                    near[i, j, dk] = 1
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                if wsum[i, j, k] > 0.0 and not near[i, j, k]:
                    ok[i, j, k] = 1


# ----------------------------------------------------------------------------- particles
@nb.njit(cache=True, inline='always')
def _rotate_affine(cmat, q, r):
    """C = r^T C r for particle q, in place (r = D: from one pose's tank axes to the next's)."""
    # t = C r, then r^T t, through scalars (no allocation per particle)
    t00 = cmat[q, 0, 0] * r[0, 0] + cmat[q, 0, 1] * r[1, 0] + cmat[q, 0, 2] * r[2, 0]
    t01 = cmat[q, 0, 0] * r[0, 1] + cmat[q, 0, 1] * r[1, 1] + cmat[q, 0, 2] * r[2, 1]
    t02 = cmat[q, 0, 0] * r[0, 2] + cmat[q, 0, 1] * r[1, 2] + cmat[q, 0, 2] * r[2, 2]
    t10 = cmat[q, 1, 0] * r[0, 0] + cmat[q, 1, 1] * r[1, 0] + cmat[q, 1, 2] * r[2, 0]
    t11 = cmat[q, 1, 0] * r[0, 1] + cmat[q, 1, 1] * r[1, 1] + cmat[q, 1, 2] * r[2, 1]
    t12 = cmat[q, 1, 0] * r[0, 2] + cmat[q, 1, 1] * r[1, 2] + cmat[q, 1, 2] * r[2, 2]
    t20 = cmat[q, 2, 0] * r[0, 0] + cmat[q, 2, 1] * r[1, 0] + cmat[q, 2, 2] * r[2, 0]
    t21 = cmat[q, 2, 0] * r[0, 1] + cmat[q, 2, 1] * r[1, 1] + cmat[q, 2, 2] * r[2, 1]
    t22 = cmat[q, 2, 0] * r[0, 2] + cmat[q, 2, 1] * r[1, 2] + cmat[q, 2, 2] * r[2, 2]
    for a in range(3):
        cmat[q, a, 0] = r[0, a] * t00 + r[1, a] * t10 + r[2, a] * t20
        cmat[q, a, 1] = r[0, a] * t01 + r[1, a] * t11 + r[2, a] * t21
        cmat[q, a, 2] = r[0, a] * t02 + r[1, a] * t12 + r[2, a] * t22


class Pose(NamedTuple):
    """The grid's pose: rot (3, 3) tank -> world and origin (3,) [m, world] its low corner,
    c + R lo."""

    rot: np.ndarray
    origin: np.ndarray


@nb.njit(cache=True, parallel=True)
def to_tank(x, v, n, pose, p, u, cmat, d, turned):
    """p = R^T (x - c) - lo and u = R^T v (the particles in the grid's frame); where the tank
    has turned (``turned``), the affine matrices from the tank axes of the last pose to this
    one's in the same pass, C = D^T C D (d = D = R_old^T R_new)."""
    rot = pose.rot
    origin = pose.origin
    for q in nb.prange(n):
        dx = x[q, 0] - origin[0]
        dy = x[q, 1] - origin[1]
        dz = x[q, 2] - origin[2]
        for a in range(3):
            p[q, a] = rot[0, a] * dx + rot[1, a] * dy + rot[2, a] * dz
            u[q, a] = rot[0, a] * v[q, 0] + rot[1, a] * v[q, 1] + rot[2, a] * v[q, 2]
        if turned:
            _rotate_affine(cmat, q, d)


class Transfer(NamedTuple):
    """G2P inputs: the projected faces, the faces before the pressure and gravity (FLIP),
    the FLIP fraction (0: APIC), the cells' pressure [Pa] and density [kg/m^3]."""

    new: Faces
    old: Faces
    blend: float
    pres: np.ndarray
    dens: np.ndarray


class Particles(NamedTuple):
    """G2P outputs, world frame: x (cap, 3) [m], v (cap, 3) [m/s], pressure (cap,) [Pa], rho
    (cap,) [kg/m^3] (each particle's cell, nearest centre)."""

    x: np.ndarray
    v: np.ndarray
    pressure: np.ndarray
    rho: np.ndarray


@nb.njit(cache=True)
def _g2p_block(first, last, parts, fields, cells, pose, out, dt):
    """g2p_advect for the particles first .. last - 1 (serial); parts (p, u, cmat); fields
    (h, new, old, blend): the cell sizes, the (u, v, w) face arrays after and before the
    projection, the FLIP fraction; cells (pressure, density) per cell; pose (rot, origin);
    out (x, v, pressure, rho)."""
    p, u, cmat = parts
    hs, new, old, blend = fields
    nu, nv, nw = new
    ou, ov, ow = old
    pres, dens = cells
    rot, origin = pose
    x, v, pressure, rho = out
    h = (hs[0], hs[1], hs[2])  # values: see sample
    r00, r01, r02 = rot[0, 0], rot[0, 1], rot[0, 2]
    r10, r11, r12 = rot[1, 0], rot[1, 1], rot[1, 2]
    r20, r21, r22 = rot[2, 0], rot[2, 1], rot[2, 2]
    o0, o1, o2 = origin[0], origin[1], origin[2]
    nx, ny, nz = pres.shape
    for q in range(first, last):
        px = p[q, 0]
        py = p[q, 1]
        pz = p[q, 2]
        ux, gux, guy, guz = sample(nu, 0, h, px, py, pz)
        uy, gvx, gvy, gvz = sample(nv, 1, h, px, py, pz)
        uz, gwx, gwy, gwz = sample(nw, 2, h, px, py, pz)
        if blend > 0.0:
            pu, pv, pw = sample_velocity(ou, ov, ow, h, px, py, pz)
            u[q, 0] = blend * (u[q, 0] + ux - pu) + (1.0 - blend) * ux
            u[q, 1] = blend * (u[q, 1] + uy - pv) + (1.0 - blend) * uy
            u[q, 2] = blend * (u[q, 2] + uz - pw) + (1.0 - blend) * uz
            for a in range(3):
                for b in range(3):
                    cmat[q, a, b] = 0.0
        else:
            u[q, 0] = ux
            u[q, 1] = uy
            u[q, 2] = uz
            cmat[q, 0, 0] = gux
            cmat[q, 0, 1] = guy
            cmat[q, 0, 2] = guz
            cmat[q, 1, 0] = gvx
            cmat[q, 1, 1] = gvy
            cmat[q, 1, 2] = gvz
            cmat[q, 2, 0] = gwx
            cmat[q, 2, 1] = gwy
            cmat[q, 2, 2] = gwz
        # RK2 (midpoint) through the grid velocity; its first stage is the value just sampled
        mx = px + 0.5 * dt * ux
        my = py + 0.5 * dt * uy
        mz = pz + 0.5 * dt * uz
        ux, uy, uz = sample_velocity(nu, nv, nw, h, mx, my, mz)
        px = px + dt * ux
        py = py + dt * uy
        pz = pz + dt * uz
        p[q, 0] = px
        p[q, 1] = py
        p[q, 2] = pz
        i = min(max(int(px / h[0]), 0), nx - 1)
        j = min(max(int(py / h[1]), 0), ny - 1)
        k = min(max(int(pz / h[2]), 0), nz - 1)
        pressure[q] = pres[i, j, k]
        rho[q] = dens[i, j, k]
        x[q, 0] = o0 + r00 * px + r01 * py + r02 * pz
        x[q, 1] = o1 + r10 * px + r11 * py + r12 * pz
        x[q, 2] = o2 + r20 * px + r21 * py + r22 * pz
        vx = u[q, 0]
        vy = u[q, 1]
        vz = u[q, 2]
        v[q, 0] = r00 * vx + r01 * vy + r02 * vz
        v[q, 1] = r10 * vx + r11 * vy + r12 * vz
        v[q, 2] = r20 * vx + r21 * vy + r22 * vz


@nb.njit(cache=True, parallel=True)
def g2p_advect(p, u, cmat, n, grid, tr, dt, pose, out):
    """G2P (APIC or FLIP blend) into u and cmat, p advanced by RK2 through tr.new, then the
    particles back to the world (out: Particles; cmat stays in tank axes).

    p (cap, 3) [m, from grid.lo], u (cap, 3) [m/s], cmat (cap, 3, 3) [1/s], tank axes in.
    Blocks of BLOCK particles in parallel: a particle's result is its own (same bits on any
    number of threads); the loop body lives in _g2p_block because a parallel loop around it
    took Numba minutes to compile.
    """
    # plain arrays and tuples of them: a parallel loop takes no named tuples
    h = grid.h
    new = (tr.new.u, tr.new.v, tr.new.w)
    old = (tr.old.u, tr.old.v, tr.old.w)
    blend = tr.blend
    cells = (tr.pres, tr.dens)
    frame = (pose.rot, pose.origin)
    dest = (out.x, out.v, out.pressure, out.rho)
    for b in nb.prange((n + BLOCK - 1) // BLOCK):
        _g2p_block(b * BLOCK, min(n, (b + 1) * BLOCK), (p, u, cmat), (h, new, old, blend),
                   cells, frame, dest, dt)


# ----------------------------------------------------------------------------- model
@contextlib.contextmanager
def _threads(count: int) -> Iterator[None]:
    """Run the block's parallel passes on ``count`` Numba threads, then restore the count."""
    before = nb.get_num_threads()
    if count != before:
        nb.set_num_threads(count)
    try:
        yield
    finally:
        if count != before:
            nb.set_num_threads(before)


def box_of(tank) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) of a box tank [m, tank frame].

    Raises:
        ConfigError: the tank is not a box of six axis-aligned walls.
    """
    nrm = np.asarray(tank.normals)
    axis_aligned = np.all(np.sum(np.abs(nrm) > 1e-12, axis=1) == 1)
    if nrm.shape[0] != 6 or not axis_aligned:
        msg = ('flip: the MAC grid needs a box tank (six axis-aligned walls); '
               'use pbf or clavet for this tank')
        raise ConfigError(msg)
    return tank.vertices.min(axis=0), tank.vertices.max(axis=0)


class FLIP(FluidModel):
    """FLIP/APIC water on a MAC grid aligned with the tank (see the module header).

    Attributes (besides FluidModel's):
        last_pcg_iterations: the pressure solve's iterations in the last substep.
        fluid_cells: cells with phi < 0 in the last substep.
    """

    name = 'flip'

    def __init__(self, ctx: FluidContext) -> None:
        super().__init__(ctx)
        cap = ctx.state.capacity
        self.lo, self.hi = box_of(ctx.tank)
        size = self.hi - self.lo
        target = ctx.cfg.flip_cell_ratio * self.spacing
        dims = np.maximum(1, np.round(size / target)).astype(np.int64)
        self.grid = Grid(size / dims, self.lo.copy(), dims)
        nx, ny, nz = (int(d) for d in dims)
        self.p = np.zeros((cap, 3))      # [m, from grid.lo, tank axes]
        self.u = np.zeros((cap, 3))      # [m/s, tank axes]
        # APIC affine velocity [1/s] in the tank axes of _affine_rot (tank -> world), kept
        # between substeps and turned only when the tank turns: a still tank costs no rotation
        self.cmat = np.zeros((cap, 3, 3))
        self._affine_rot: np.ndarray | None = None
        self._affine_n = 0
        self.faces = Faces(np.zeros((nx + 1, ny, nz)), np.zeros((nx, ny + 1, nz)),
                           np.zeros((nx, ny, nz + 1)))
        self.old = Faces(*(f.copy() for f in self.faces))
        self.wsum = Faces(*(f.copy() for f in self.faces))
        self.valid = tuple(np.zeros(f.shape, np.uint8) for f in self.faces)
        self.scratch = tuple(np.zeros(f.shape, np.uint8) for f in self.faces)
        self.weights = np.zeros((nx, ny, nz))
        self.phi = np.zeros((nx, ny, nz))
        self.dens = np.zeros((nx, ny, nz))
        self.target = np.zeros((nx, ny, nz))
        self.rhs = np.zeros((nx, ny, nz))
        self.q = np.zeros((nx, ny, nz))
        # the pressure solve's arrays; with q and _dt_prev the state it starts the next from
        self.solver = new_pressure((nx, ny, nz))
        self._dt_prev = 0.0
        # the trilinear weight a cell centre gets from water at rest: particles per cell
        self.rest_weight = float(np.prod(self.grid.h)) / self.spacing ** 3
        self.last_pcg_iterations = 0
        self.fluid_cells = 0

    def reset(self) -> None:
        super().reset()
        self.cmat[:] = 0.0
        self._affine_rot = None
        self._affine_n = 0
        self.last_pcg_iterations = 0
        self.q[:] = 0.0
        self.solver = new_pressure(self.q.shape)
        self._dt_prev = 0.0

    def max_substep(self, speed: float) -> float:
        """Grid CFL: dt <= cfg.flip_cfl min(h) / speed [s] (speed: fluid plus wall, m/s)."""
        cfl = self.ctx.cfg.flip_cfl
        if cfl <= 0.0 or speed <= 0.0:
            return math.inf
        return cfl * float(self.grid.h.min()) / speed

    def to_grid_frame(self, rot: np.ndarray, origin: np.ndarray, n: int) -> Pose:
        """The first n particles into the grid's frame (self.p, self.u) at the pose (rot tank
        -> world, origin [m, world] the grid's low corner), and their affine matrices into
        its tank axes where the tank has turned since the last call (else untouched).
        Returns the pose (G2P takes the particles back through it)."""
        st = self.ctx.state
        last = self._affine_rot
        turned = last is not None and not np.array_equal(rot, last)
        d = last.T @ rot if turned else np.eye(3)
        pose = Pose(rot, origin)
        to_tank(st.pos, st.vel, n, pose, self.p, self.u, self.cmat, d, turned)
        self._affine_rot = np.array(rot, dtype=np.float64)
        return pose

    def _substep(self, dt: float) -> None:
        st, tk, cfg = self.ctx.state, self.ctx.tank, self.ctx.cfg
        n = st.n
        grid = self.grid
        rot = tk.rotation()
        origin = tk.position + rot @ self.lo
        if n < self._affine_n:
            self._affine_n = 0
        if n > self._affine_n:  # new water starts without an affine part
            self.cmat[self._affine_n:n] = 0.0
            self._affine_n = n
        with self.ctx.timer('transfer'):
            pose = self.to_grid_frame(rot, origin, n)
            p2g_all(self.p, self.u, self.cmat, n, grid, self.faces, self.wsum, self.weights)
            for a in range(3):
                normalise(self.faces[a], self.wsum[a])
                self.old[a][...] = self.faces[a]
                # defined after the projection: the faces next to fluid (and the walls); the
                # ones a layer from them are extended (not left at P2G + gravity, which made
                # the top layer fall where the surface lies on a cell centre), those farther
                # with particle weight keep it (ballistic_faces)
                self.valid[a][...] = 0
            g_t = rot.T @ np.array([0.0, 0.0, self._gz()])
            for a in range(3):
                add_gravity(self.faces[a], self.wsum[a], float(g_t[a] * dt))
            motion = Motion(rot.T @ tk.velocity, rot.T @ tk.omega)
            wall_faces(self.faces, grid, motion)
        small = self.phi.size < GRID_PARALLEL_MIN
        with self.ctx.timer('pressure'), _threads(1) if small else contextlib.nullcontext():
            dens = self.dens
            density_level_set(self.weights, self.rest_weight, float(grid.h.min()), dens,
                              self.phi)
            drift_target(self.phi, dens, cfg.flip_drift / dt, self.target)
            divergence_rhs(self.faces, grid, self.phi, self.target, self.rhs)
            # warm start: the last substep's q at the pressure it stood for (q = p dt / rho0)
            warm = dt / self._dt_prev if self._dt_prev > 0.0 else 0.0
            self.last_pcg_iterations, self.fluid_cells = solve_pressure(
                self.phi, grid.h, self.rhs, self.q, warm, self.solver)
            self._dt_prev = dt
            subtract_gradient(self.faces, grid, self.phi, self.q, self.valid)
            for a in range(3):
                ballistic_faces(self.valid[a], self.wsum[a], a, self.scratch[a])
                extrapolate(self.faces[a], self.valid[a], EXTRAPOLATE_LAYERS, self.scratch[a])
                if cfg.flip_blend > 0.0:
                    self.valid[a][...] = self.wsum[a] > 0.0
                    extrapolate(self.old[a], self.valid[a], EXTRAPOLATE_LAYERS,
                                self.scratch[a])
        with self.ctx.timer('transfer'):
            tr = Transfer(self.faces, self.old, float(cfg.flip_blend), self.q * (self.rho0 / dt),
                          dens * self.rho0)
            out = Particles(st.pos, st.vel, self.pressure_pa, self.rho)
            g2p_advect(self.p, self.u, self.cmat, n, grid, tr, dt, pose, out)
            clamp_inside(st.pos, st.vel, st.radius, n, tk.walls(), 8, NO_CLEAR, math.inf)
        fl = dens[self.phi < 0.0]
        self.last_error = ((float(np.maximum(fl - 1.0, 0.0).mean()),
                            float(np.maximum(fl - 1.0, 0.0).max())) if fl.size else (0.0, 0.0))

    def metrics(self) -> dict:
        out = super().metrics()
        out['solver_iterations'] = self.last_pcg_iterations
        out['flip_fluid_cells'] = self.fluid_cells
        return out
