"""FLIP/APIC water: particles carry the velocity, a MAC grid makes it incompressible."""

# Method: a hybrid particle-grid solver (Zhu & Bridson 2005, "Animating sand as a fluid";
# Bridson, "Fluid Simulation for Computer Graphics", 2nd ed. 2015, ch. 2-7), with the affine
# particle-in-cell transfers of Jiang et al. 2015 ("The affine particle-in-cell method",
# ACM TOG 34(4)) and an optional FLIP blend. Per substep dt (the only grid state kept between
# substeps is the last q, the pressure solve's initial guess):
#   1. a MAC grid on the tank's box at its current pose (tank axes, cells of about
#      cfg.flip_cell_ratio particle spacings, sized to divide the box exactly); every pass
#      reads the particles in tank coordinates p = R^T (x - c) and their world velocities in
#      tank axes u = R^T v, computed from the world arrays as it goes (the affine matrices
#      live in tank axes: turned only when the tank turns, C = D^T C D)
#   2. P2G, trilinear weights w_ip, APIC: u_f = sum_p w_fp (u_p + C_p (x_f - x_p)) / sum w_fp
#      (Jiang 2015, Eq. (9)), by slabs of x columns in parallel, each face's terms in one
#      order set by the particles (transfers.py: the same bits on any number of threads)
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
#      coordinates; in the same pass each centre is kept r inside the box, its velocity into a
#      wall it was pushed onto (relative to the wall) removed: walls.clamp_inside in the tank
#      frame (transfers._contain; never leaves the tank)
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
from typing import TYPE_CHECKING

import numba as nb
import numpy as np

from ..errors import ConfigError
from .base import FluidModel
from .macgrid import Faces, Grid, Motion
from .pressure import _theta, new_pressure, solve_pressure
from .transfers import (Particles, Pose, Transfer, Walls, bin_slabs, g2p_advect, make_bins,
                        p2g_slabs, turn_affine)

if TYPE_CHECKING:
    from .context import FluidContext

EXTRAPOLATE_LAYERS = 2  # face layers the velocity is extended into the air
# Cells beyond the particles' own that the face passes after the pressure solve cover
# (region_box): G2P reads the nodes next to a particle's cell and, at the RK2 midpoint, up to
# ceil(flip_cfl / 2) cells further (1 at the default 2); each extension layer reads one layer
# beyond the one it writes. Faces further out keep their P2G value and are never read.
REGION_MARGIN = EXTRAPOLATE_LAYERS + 2  # at flip_cfl 2
# Cells below which the grid passes (level set, drift target, extrapolation) run on one
# thread: on a small grid the second thread's wake-up after the serial pressure solve and
# P2G costs more than its half of the work (same bits either way).
GRID_PARALLEL_MIN = 40_000


@nb.njit(cache=True, parallel=True)
def face_velocity(mom, wsum, g_dt, old, keep):
    """The face velocities after P2G, in place (mom, wsum, old: tuples of the three
    components' arrays): mom / wsum where a face received weight (else 0), copied into old
    if ``keep`` (FLIP's faces before the forces), then g_dt[a] [m/s] (gravity over the
    substep along component a) added to it. One parallel loop over x planes."""
    for i in nb.prange(mom[0].shape[0]):  # u has one plane more than v and w
        for a in range(3):
            m = mom[a]
            if i >= m.shape[0]:
                continue
            w = wsum[a]
            o = old[a]
            g = g_dt[a]
            for j in range(m.shape[1]):
                for k in range(m.shape[2]):
                    ws = w[i, j, k]
                    u = m[i, j, k] / ws if ws > 0.0 else 0.0
                    if keep:
                        o[i, j, k] = u
                    m[i, j, k] = u + g if ws > 0.0 else u


# ----------------------------------------------------------------------------- cells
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


@nb.njit(cache=True, inline='always')
def _span(box, a, b):
    """The index range along axis b of component a's faces (a = 3: cells) in the region box
    ((2, 3) int64: its first and last cell per axis): one more along the component's own
    axis."""
    return box[0, b], box[1, b] + (2 if a == b else 1)


@nb.njit(cache=True)
def _gradient_plane(field, a, i, phi, q, ok, box, h):
    """subtract_gradient on component a's face plane i (serial)."""
    last = field.shape[a] - 1
    j0, j1 = _span(box, a, 1)
    k0, k1 = _span(box, a, 2)
    for j in range(j0, j1):
        for k in range(k0, k1):
            idx = (i, j, k)[a]
            if idx == 0 or idx == last:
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


@nb.njit(cache=True, parallel=True)
def subtract_gradient(faces, grid, phi, q, valid, box):
    """u -= grad q on every face next to a fluid cell (ghost fluid at the surface) within the
    region box (see _span); marks in valid (a tuple of uint8 arrays, one per component, shaped
    as ``faces``) the faces whose velocity is now defined: those next to fluid and the walls.
    A face reads its two cells and writes itself: the x planes of all three components run
    in one parallel loop."""
    h = (grid.h[0], grid.h[1], grid.h[2])
    fields = (faces.u, faces.v, faces.w)
    i0, i1 = _span(box, 0, 0)  # u's planes; v's and w's stop one short
    for i in nb.prange(i0, i1):
        for a in range(3):
            if i < _span(box, a, 0)[1]:
                _gradient_plane(fields[a], a, i, phi, q, valid[a], box, h)


@nb.njit(cache=True)
def _extend_plane(field, ok, i, mark, box_jk):
    """One layer of extrapolate on the face plane i within rows j0..j1 - 1, k0..k1 - 1
    (box_jk): an unmarked face next to marked ones (6-neighbours) takes their mean; mark
    records the faces it defined."""
    nx, ny, nz = field.shape
    j0, j1, k0, k1 = box_jk
    for j in range(j0, j1):
        for k in range(k0, k1):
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
def extrapolate(fields, valid, layers, scratch, box):
    """Extend the face velocities marked valid into the others within the region box (see
    _span), ``layers`` times, for each component (fields, valid, scratch: tuples of the three
    components' arrays): an unmarked face next to marked ones (6-neighbours, same component)
    takes their mean. A layer reads only marked faces and writes only unmarked ones, so its
    planes run in parallel (same bits on any number of threads); the marks it makes join the
    others after it."""
    i0, i1 = _span(box, 0, 0)  # u's planes; v's and w's stop one short
    for _ in range(layers):
        for i in nb.prange(i0, i1):
            for a in range(3):
                if i < _span(box, a, 0)[1]:
                    j0, j1 = _span(box, a, 1)
                    k0, k1 = _span(box, a, 2)
                    scratch[a][i, j0:j1, k0:k1] = 0
                    _extend_plane(fields[a], valid[a], i, scratch[a], (j0, j1, k0, k1))
        for i in nb.prange(i0, i1):
            for a in range(3):
                if i < _span(box, a, 0)[1]:
                    j0, j1 = _span(box, a, 1)
                    k0, k1 = _span(box, a, 2)
                    valid[a][i, j0:j1, k0:k1] |= scratch[a][i, j0:j1, k0:k1]


@nb.njit(cache=True, inline='always')
def _inner_ok(ok, i, j, k, axis, last):
    """ok[i, j, k], a wall face (first or last along axis) not counted."""
    w = (i, j, k)[axis]
    return ok[i, j, k] and w != 0 and w != last


@nb.njit(cache=True)
def _near_plane(ok, axis, i, near, box):
    """ballistic_faces' first gather on component ``axis``'s face plane i: near = some ok face
    that is not a wall among the face and its 6-neighbours."""
    nx, ny, nz = ok.shape
    last = ok.shape[axis] - 1
    j0, j1 = _span(box, axis, 1)
    k0, k1 = _span(box, axis, 2)
    for j in range(j0, j1):
        for k in range(k0, k1):
            hit = _inner_ok(ok, i, j, k, axis, last)
            if not hit and i > 0:
                hit = _inner_ok(ok, i - 1, j, k, axis, last)
            if not hit and i + 1 < nx:
                hit = _inner_ok(ok, i + 1, j, k, axis, last)
            if not hit and j > 0:
                hit = _inner_ok(ok, i, j - 1, k, axis, last)
            if not hit and j + 1 < ny:
                hit = _inner_ok(ok, i, j + 1, k, axis, last)
            if not hit and k > 0:
                hit = _inner_ok(ok, i, j, k - 1, axis, last)
            if not hit and k + 1 < nz:
                hit = _inner_ok(ok, i, j, k + 1, axis, last)
            near[i, j, k] = 1 if hit else 0


@nb.njit(cache=True, parallel=True)
def ballistic_faces(valid, wsum, near, box):
    """Mark as valid the faces (within the region box, see _span) that hold particle weight
    more than one face layer from the valid faces next to fluid (6-neighbours, same
    component; the wall faces, first and last along the component's axis, do not count):
    spray and droplets keep their P2G velocity plus gravity, where the faces just above the
    water take its extension. valid, wsum, near (scratch): tuples of the three components'
    arrays. Two gathers (near, then valid), each a face's own: parallel planes."""
    i0, i1 = _span(box, 0, 0)  # u's planes; v's and w's stop one short
    for i in nb.prange(i0, i1):
        for a in range(3):
            if i < _span(box, a, 0)[1]:
                _near_plane(valid[a], a, i, near[a], box)
    for i in nb.prange(i0, i1):
        for a in range(3):
            if i < _span(box, a, 0)[1]:
                j0, j1 = _span(box, a, 1)
                k0, k1 = _span(box, a, 2)
                ok = valid[a]
                ws = wsum[a]
                nr = near[a]
                for j in range(j0, j1):
                    for k in range(k0, k1):
                        if ws[i, j, k] > 0.0 and not nr[i, j, k]:
                            ok[i, j, k] = 1


@nb.njit(cache=True)
def excess_density(phi, dens):
    """(mean, max) over the fluid cells (phi < 0) of the density excess max(dens - 1, 0)
    (dens: over rest); (0, 0) without fluid."""
    acc = 0.0
    top = 0.0
    m = 0
    flat_p = phi.ravel()
    flat_d = dens.ravel()
    for i in range(flat_p.shape[0]):
        if flat_p[i] < 0.0:
            e = max(flat_d[i] - 1.0, 0.0)
            acc += e
            top = max(top, e)
            m += 1
    return (acc / m, top) if m else (0.0, 0.0)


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
        if dims.min() < 2:
            msg = (f'flip: the MAC grid needs at least 2 cells along each axis; this tank '
                   f'({size[0]:g} x {size[1]:g} x {size[2]:g} m) gives {dims.tolist()} cells of '
                   f'{target:g} m: use smaller particles or a larger tank')
            raise ConfigError(msg)
        self.grid = Grid(size / dims, self.lo.copy(), dims)
        nx, ny, nz = (int(d) for d in dims)
        self.bins = make_bins(cap, nx)
        self.region = np.zeros((2, 3), np.int64)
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
        """The grid's pose (rot tank -> world, origin [m, world] the grid's low corner: the
        passes read the particles through it), and the first n affine matrices into its tank
        axes where the tank has turned since the last call (else untouched)."""
        last = self._affine_rot
        if last is not None and not np.array_equal(rot, last):
            turn_affine(self.cmat, n, last.T @ rot)
        self._affine_rot = np.array(rot, dtype=np.float64)
        return Pose(rot, origin)

    def region_box(self) -> np.ndarray:
        """The cells the face passes after the pressure solve cover [first, last per axis]:
        the particles' cells (bins.box) and a margin more each way (REGION_MARGIN at the
        default CFL number, more above it), within the grid; the whole grid without a CFL
        limit or without particles."""
        dims = self.grid.dims
        box = self.bins.box
        cfl = self.ctx.cfg.flip_cfl
        if box[1, 0] < 0 or cfl <= 0.0:
            self.region[0] = 0
            self.region[1] = dims - 1
        else:
            margin = REGION_MARGIN + max(0, math.ceil(cfl / 2.0) - 1)
            np.maximum(box[0] - margin, 0, out=self.region[0])
            np.minimum(box[1] + margin, dims - 1, out=self.region[1])
        return self.region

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
            slabs = bin_slabs(st.pos, n, grid, pose, self.bins)
            box = self.region_box()
            p2g_slabs((st.pos, st.vel, self.cmat), grid, pose, self.bins, slabs, self.faces,
                      self.wsum, self.weights)
            blend = float(cfg.flip_blend)
            g_t = rot.T @ np.array([0.0, 0.0, self._gz()])
            face_velocity(tuple(self.faces), tuple(self.wsum),
                          (float(g_t[0] * dt), float(g_t[1] * dt), float(g_t[2] * dt)),
                          tuple(self.old), blend > 0.0)
            # defined after the projection: the faces next to fluid (and the walls); the ones
            # a layer from them are extended (not left at P2G + gravity, which made the top
            # layer fall where the surface lies on a cell centre), those farther with particle
            # weight keep it (ballistic_faces)
            for a in range(3):
                self.valid[a][...] = 0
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
            subtract_gradient(self.faces, grid, self.phi, self.q, self.valid, box)
            wsum = tuple(self.wsum)
            ballistic_faces(self.valid, wsum, self.scratch, box)
            extrapolate(tuple(self.faces), self.valid, EXTRAPOLATE_LAYERS, self.scratch, box)
            if blend > 0.0:
                for a in range(3):
                    self.valid[a][...] = wsum[a] > 0.0
                extrapolate(tuple(self.old), self.valid, EXTRAPOLATE_LAYERS, self.scratch, box)
        with self.ctx.timer('transfer'):
            tr = Transfer(self.faces, self.old, blend, self.q, dens,
                          (self.rho0 / dt, self.rho0))
            out = Particles(st.pos, st.vel, self.pressure_pa, self.rho)
            walls = Walls(st.radius, self.hi - self.lo, self.lo, motion.velocity, motion.omega)
            g2p_advect(self.cmat, n, grid, tr, dt, pose, out, walls)
        self.last_error = excess_density(self.phi, dens)

    def metrics(self) -> dict:
        out = super().metrics()
        out['solver_iterations'] = self.last_pcg_iterations
        out['flip_fluid_cells'] = self.fluid_cells
        return out
