"""What every fluid model shares: sizing, neighbour lists, SPH density, walls, measures, colours."""

# Sizing (one rule for both models, documented in FluidModel):
#   spacing d = 2 r            a particle stands for a cube d^3 of water (lattice spacing at rest)
#   mass      m = rho0 d^3     so volume = sum(m) / rho0 = n d^3 (the reported volume_m3)
#   smoothing h = ratio * d    (cfg.smoothing_ratio, default 2: 26 neighbours at rest; the poly6
#                              sum over the rest lattice is then 1.0098 rho0)
#   rest density rho0 = cfg.density
# Walls are the analytic half-space continuum of kernels.py, shifted by a calibrated distance
# so that the first lattice layer at a wall has the interior's density (see wall_shift()).
# Where walls meet, the sum of half-spaces counts the region behind both twice (+4 % poly6
# density at a lattice edge, +11 % in a corner); a model with wall_union = True (both) takes
# the union instead, T (1 - prod_k (1 - F_k / T)), in its solver and in its reported density.
# Positions stay at least r from every wall (hard projection, as for the balls).
# Pair loops are compiled with fastmath but no reassociation (kernels.PAIR_FASTMATH); the code
# and the order are the same every run, so results stay bit-for-bit reproducible.

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import numba as nb
import numpy as np

from .. import cellgrid, octree, walls
from ..integrate import max_displacement  # noqa: F401  (also used as base.max_displacement)
from ..integrate import pair_drift_bound
from . import measures
from .pairsimd import viscous_row
from .kernels import (PAIR_FASTMATH, POLY6_NORM, SPIKY_GRAD_NORM, HalfSpace, halfspace_even,
                      halfspace_f, lattice_offsets, poly6, poly6_np, spiky_grad_over_r)

if TYPE_CHECKING:
    from .context import FluidContext

R_FLOOR = 1e-9  # pair loops floor r at R_FLOOR h (a zero vector at r = 0, no division by 0)
_NO_CLEAR = np.empty(0)  # clamp_inside records no clearances for the fluid passes

# Neighbour rows reach (1 + skin) h around the positions they are built on (the predicted
# ones). Both kernels fall smoothly to 0 at h and a solve moves particles by << h, so a pair
# that enters the support during the substep's iterations is negligible (W(0.95 h) ~ 1e-3
# W(0)); a skin would only make every pass slower, unless the rows are reused over several
# substeps (neighbors_reused; clavet reads them through the two-level cut_rows). PBF moves
# ~0.1 h per substep (relative, the two fastest particles), so Verlet rows do not pay there:
# measured, the search saved was spent again in the first pass over the longer rows.
NEIGHBOUR_SKIN = 0.0
# The models' neighbour rows (neighbor_rows, FluidModel.cut_rows) hold int32 indices: half the
# memory traffic of the octree's int64 rows in every pass that reads them.
ROW_DTYPE = np.int32
# The hot pair passes (pbf_lambda, pbf_delta, viscous_velocities) visit their rows in blocks of
# STRIPE_BLOCK consecutive particles, block b on lane b mod STRIPE_LANES, the lanes split over
# the threads. Why: in cell order (rows.py) the floor's rows come first, and a particle a wall
# reaches costs ~2x in pbf_lambda, so a prange's contiguous halves would give one thread most
# of the walls. Blocks keep a row's neighbours close in memory; every particle is computed the
# same way whatever the lanes and threads (the results do not depend on them).
STRIPE_BLOCK = 64
STRIPE_LANES = 16
NO_KEEP = np.zeros(1, ROW_DTYPE)  # a pass's recording outputs when it does not record
NO_STOP = np.zeros(1, np.int64)


class Rows(NamedTuple):
    """CSR neighbour rows: row i is nbr[start[i]:start[i + 1]] (start (n + 1,), nbr (pairs,))."""

    start: np.ndarray
    nbr: np.ndarray


class WallTerms(NamedTuple):
    """The walls as the pair passes see them: world planes normals (M, 3), offsets (M,) [m];
    poly6's half-space F coefficients c_f and whole-support value total_f; spiky's plane
    integral A coefficients c_a [1/m]; the continuum's shift [m] (wall_shift)."""

    normals: np.ndarray
    offsets: np.ndarray
    c_f: np.ndarray
    total_f: float
    c_a: np.ndarray
    shift: float


class Viscosity(NamedTuple):
    """One viscous pass's constants: nu_dt [m^2] (kinematic viscosity times the substep);
    c_xsph (the XSPH fraction of this substep); inv_k (the model's density normalisation)."""

    nu_dt: float
    c_xsph: float
    inv_k: float


# Neighbour rows (neighbor_rows): the same rows as octree.neighbor_csr(pos, 0.0, n, extra=reach),
# built for the fluids' equal radii. cellgrid.grid_rows writes every particle's whole
# neighbourhood (27 cells, 8 candidates per vector test) straight into its row, in the grid's
# slot order, and one stable scatter makes each row ascending (ascending_rows). Ascending
# rows matter: the passes then read x[j] forwards through memory, and Clavet's passes took
# 1.2-1.3x as long on rows in slot order. The half-shell pairs and two scatters this replaces
# took 1.35-1.7x as long at 98k. Same float test as the octree (no fastmath), so the same pair set.


@nb.njit(cache=True, parallel=True)
def ascending_rows(start, rows, n, nblk, nbr):
    """Each row of the symmetric CSR rows (start, rows) in ascending order, into nbr.

    A stable scatter instead of a sort per row: column c visited in ascending order appends
    c to each row r that holds c (r holds c exactly when c holds r). It runs in nblk blocks of
    destination rows (each block reads everything and writes only its own rows, in the same
    order), so the result does not depend on nblk or the threads.
    """
    fill = start[:n].copy()
    step = (n + nblk - 1) // nblk
    for blk in nb.prange(nblk):
        lo = blk * step
        hi = min(n, lo + step)
        for c in range(n):
            for q in range(start[c], start[c + 1]):
                r = rows[q]
                if lo <= r < hi:
                    nbr[fill[r]] = c
                    fill[r] += 1


def neighbor_rows(pos, n, reach):
    """octree.neighbor_csr(pos, 0.0, n, extra=reach), the same rows entry for entry (int32
    indices), built as described above. Falls back to the octree when a
    dense cell grid does not apply (a sparse cloud)."""
    p = np.ascontiguousarray(pos[:n], dtype=np.float64)
    if n < 2 or not (np.isfinite(p).all() and reach > 0.0):
        return octree.neighbor_csr(pos, 0.0, n, extra=reach)
    lo = p.min(axis=0)
    plan = cellgrid.grid_dims(lo, p.max(axis=0), reach, n)
    if plan is None:
        return octree.neighbor_csr(pos, 0.0, n, extra=reach)
    cs, dims = plan
    start, rows = cellgrid.grid_rows(p, float(reach), lo, cs, dims, ROW_DTYPE)
    nbr = np.empty_like(rows)
    ascending_rows(start, rows, n, nb.get_num_threads(), nbr)
    return start, nbr


@nb.njit(cache=True, parallel=True, fastmath=PAIR_FASTMATH)
def sph_density(x, n, mass, rows, wall, h, rho0, union, rho):
    """SPH density with the wall continuum: rho_i = sum_j m_j W_ij + rho0 sum_k F(s_ik).

    Macklin & Müller 2013, Eq. (2), poly6 kernel, self term included; the wall term is the
    half-space integral F of kernels.py at s_ik + shift. With ``union`` the walls add the union
    of their half-spaces instead, rho0 T (1 - prod_k (1 - F(s_ik) / T)) (T = total_f), which
    does not count the region behind two walls twice where they meet (clavet.py).

    Args:
        x (cap, 3) [m, world]; n; mass (cap,) [kg]; rows: Rows, the CSR neighbour rows.
        wall: WallTerms (world inward planes, poly6 half-space c_f / total_f, shift [m]);
        h [m]; rho0 [kg/m^3]. union: bool, the union of the half-spaces (else their sum).
        rho (cap,) out [kg/m^3].
    """
    start = rows.start
    nbr = rows.nbr
    normals = wall.normals
    offsets = wall.offsets
    c_f = wall.c_f
    total_f = wall.total_f
    shift = wall.shift
    h2 = h * h
    c6 = POLY6_NORM / h ** 9
    w0 = poly6(0.0, h2, c6)
    m = normals.shape[0]
    for i in nb.prange(n):
        xi = x[i, 0]
        yi = x[i, 1]
        zi = x[i, 2]
        acc = mass[i] * w0
        for p in range(np.uint64(start[i]), np.uint64(start[i + 1])):
            j = np.uint64(nbr[p])
            dx = xi - x[j, 0]
            dy = yi - x[j, 1]
            dz = zi - x[j, 2]
            t = max(h2 - (dx * dx + dy * dy + dz * dz), 0.0)  # poly6, no branch
            acc += mass[j] * (c6 * t * t * t)
        out = 1.0
        for k in range(m):
            s = normals[k, 0] * xi + normals[k, 1] * yi + normals[k, 2] * zi - offsets[k]
            f = halfspace_f(c_f, total_f, s + shift, h)
            if union:
                out *= 1.0 - f / total_f
            else:
                acc += rho0 * f
        if union:
            acc += rho0 * total_f * (1.0 - out)
        rho[i] = acc


@nb.njit(cache=True, parallel=True, fastmath=PAIR_FASTMATH)
def color_gradient(x, n, mass, rho, rows, wall, h, out):
    """h |grad c_i|: the colour-field gradient (Müller et al. 2003), walls completing it.

    c is 1 inside the fluid; sum_j (m_j / rho_j) grad W_ij (spiky) vanishes for a full
    neighbourhood and reaches ~1.5 / h at a free surface. The walls add their half-space part,
    so particles at a wall are not taken for surface particles. Dimensionless output.
    rows: Rows (CSR); wall: WallTerms (its spiky plane integral c_a and shift).
    """
    start = rows.start
    nbr = rows.nbr
    normals = wall.normals
    offsets = wall.offsets
    c_a = wall.c_a
    shift = wall.shift
    cg = SPIKY_GRAD_NORM / h ** 6
    m = normals.shape[0]
    for i in nb.prange(n):
        gx = 0.0
        gy = 0.0
        gz = 0.0
        for p in range(np.uint64(start[i]), np.uint64(start[i + 1])):
            j = np.uint64(nbr[p])
            dx = x[i, 0] - x[j, 0]
            dy = x[i, 1] - x[j, 1]
            dz = x[i, 2] - x[j, 2]
            r = math.sqrt(dx * dx + dy * dy + dz * dz)
            f = mass[j] / rho[j] * spiky_grad_over_r(r, h, cg)
            gx += f * dx
            gy += f * dy
            gz += f * dz
        for k in range(m):
            s = (normals[k, 0] * x[i, 0] + normals[k, 1] * x[i, 1] + normals[k, 2] * x[i, 2]
                 - offsets[k])
            a = halfspace_even(c_a, s + shift, h)
            gx -= a * normals[k, 0]
            gy -= a * normals[k, 1]
            gz -= a * normals[k, 2]
        out[i] = h * math.sqrt(gx * gx + gy * gy + gz * gz)


@nb.njit(cache=True, parallel=True)
def dilate(mask, start, nbr, n, out):
    """out[i] = mask[i] or mask[j] for some neighbour j of i (one kernel radius of growth)."""
    for i in nb.prange(n):
        hit = mask[i]
        if not hit:
            for p in range(start[i], start[i + 1]):
                if mask[nbr[p]]:
                    hit = True
                    break
        out[i] = hit


@nb.njit(cache=True, parallel=True)
def add_scaled(x, dx, n, scale):
    """x[:n] += scale * dx[:n] (a Jacobi update: all corrections were computed first)."""
    for i in nb.prange(n):
        x[i, 0] += scale * dx[i, 0]
        x[i, 1] += scale * dx[i, 1]
        x[i, 2] += scale * dx[i, 2]


@nb.njit(cache=True, parallel=True)
def predict(x, v, xprev, n, gz, dt):
    """Symplectic Euler prediction: v += g dt, remember x, x += v dt (world frame)."""
    for i in nb.prange(n):
        v[i, 2] += gz * dt
        xprev[i, 0] = x[i, 0]
        xprev[i, 1] = x[i, 1]
        xprev[i, 2] = x[i, 2]
        x[i, 0] += v[i, 0] * dt
        x[i, 1] += v[i, 1] * dt
        x[i, 2] += v[i, 2] * dt


@nb.njit(cache=True, parallel=True)
def velocity_from_positions(x, xprev, v, n, dt):
    """v = (x - x_prev) / dt: the position solve's corrections (and wall motion) become velocity."""
    inv = 1.0 / dt
    for i in nb.prange(n):
        v[i, 0] = (x[i, 0] - xprev[i, 0]) * inv
        v[i, 1] = (x[i, 1] - xprev[i, 1]) * inv
        v[i, 2] = (x[i, 2] - xprev[i, 2]) * inv


@nb.njit(cache=True)
def compression_error(rho, n, rho0):
    """(mean, max) of max(rho / rho0 - 1, 0) over the first n (serial: deterministic sum)."""
    acc = 0.0
    worst = 0.0
    for i in range(n):
        e = rho[i] / rho0 - 1.0
        if e > 0.0:
            acc += e
            if e > worst:
                worst = e
    return (acc / n if n > 0 else 0.0), worst


# Viscosity (viscous_velocities): the physical term is an SPH Laplacian of the velocity
# (Morris, Fox & Zhu 1997, Eq. 8, constant nu),
#   (nu lap v)_i = 2 nu sum_j (m_j / rho_j) (x_ij . grad W_ij) / (r_ij^2 + eta^2) (v_i - v_j)
# with spiky's gradient and eta = 0.1 h (Morris' guard against r -> 0), applied explicitly as
# v += dt nu lap v (stable for dt <= 0.125 h^2 / nu: FluidModel.max_substep). It conserves
# momentum pair by pair and acts only between particles, so the walls are free-slip: no
# tangential drag, no water held in corners. XSPH (Macklin & Müller 2013, Eq. 17) is a separate
# numerical smoothing, v_i += c sum_j (m_j / rho_j)(v_j - v_i) W_ij, c = 1 - exp(-rate dt) for
# a rate [1/s] (cfg.pbf_xsph), so its effect per second does not depend on the substeps.
MORRIS_ETA = 0.1  # eta / h


@nb.njit(cache=True, parallel=True, fastmath=PAIR_FASTMATH)
def viscous_velocities(x, v, n, mass, rho, rows, h, visc, v_out):
    """v_out = v + dt nu lap v (Morris) + c_xsph * XSPH sum, one gather over the rows.

    Args:
        x (cap, 3) [m, world]; v (cap, 3) [m/s, world]; mass (cap,) [kg]; rho (cap,) [kg/m^3]
            (the density the sums divide by, normalised as the model reports it).
        rows: Rows, CSR rows holding every pair within h. h [m].
        visc: Viscosity (nu_dt [m^2]: kinematic viscosity times dt; c_xsph: XSPH fraction
            this substep; inv_k: the model's density normalisation, 1 / kernel sum or 1).
        v_out (cap, 3) out [m/s]. Jacobi (reads v only), so pairs conserve momentum.
    """
    start = rows.start
    nbr = rows.nbr
    nu_dt = visc.nu_dt
    c_xsph = visc.c_xsph
    inv_k = visc.inv_k
    h2 = h * h
    c6 = POLY6_NORM / h ** 9 * inv_k
    cg = SPIKY_GRAD_NORM / h ** 6 * inv_k
    eta2 = (MORRIS_ETA * h) ** 2
    lap = 2.0 * nu_dt * cg  # times (m_j / rho_j) (h - r)^2 r / (r^2 + eta^2) per pair
    r2_floor = (R_FLOOR * h) ** 2
    consts = (h, h2, c_xsph * c6, lap, eta2, r2_floor)
    # each particle's x, y, z, m / rho and v in one 64-byte row: one load a neighbour
    # (pairsimd.viscous_row), and the division m_j / rho_j once per particle, not per pair
    xv = np.empty((n, 8))
    for i in nb.prange(n):
        for a in range(3):
            xv[i, a] = x[i, a]
            xv[i, 4 + a] = v[i, a]
        xv[i, 3] = mass[i] / rho[i]
        xv[i, 7] = 0.0
    nblk = (n + STRIPE_BLOCK - 1) // STRIPE_BLOCK
    for lane in nb.prange(STRIPE_LANES):  # interleaved blocks: see STRIPE_LANES
        for b in range(lane, nblk, STRIPE_LANES):
            for i in range(b * STRIPE_BLOCK, min(n, (b + 1) * STRIPE_BLOCK)):
                vxi = v[i, 0]
                vyi = v[i, 1]
                vzi = v[i, 2]
                # x_ij . grad W_ij = r dW/dr = cg (h - r)^2 r (< 0): the term smooths v_i - v_j;
                # the row's sums LANES pairs at a time
                ax, ay, az = viscous_row(xv, nbr, np.int64(start[i]), np.int64(start[i + 1]),
                                         (x[i, 0], x[i, 1], x[i, 2]), (vxi, vyi, vzi), consts)
                v_out[i, 0] = vxi + ax
                v_out[i, 1] = vyi + ay
                v_out[i, 2] = vzi + az


def xsph_coefficient(rate: float, dt: float) -> float:
    """XSPH fraction of a substep of dt seconds for a smoothing rate [1/s]: 1 - exp(-rate dt)."""
    return -math.expm1(-rate * dt) if rate > 0.0 else 0.0


def wall_shift(kind: str, spacing: float, h: float, scale: float = 1.0) -> float:
    """Offset [m] of the wall continuum that gives the first rest layer the interior density.

    The rest lattice has its first layer at s = d/2; the continuum behind the plane replaces the
    missing layers only approximately (for poly6 at h = 2d it over-counts by ~2.4 %). Moving the
    continuum back by ``shift`` (F evaluated at s + shift) makes the first layer's kernel sum
    equal to the interior's exactly; found by bisection (F decreases with s).
    """
    off = lattice_offsets(spacing, h)
    r = np.linalg.norm(off, axis=1)
    hs = HalfSpace(kind, h, scale)
    if kind == 'poly6':
        w = poly6_np(r, h) * spacing ** 3
    else:  # 'clavet<p>'
        w = (1.0 - r / h) ** int(kind[-1])
    s0 = spacing / 2.0
    missing = float(w[off[:, 2] <= -s0].sum())  # lattice sites behind the wall
    lo, hi = -s0, h
    if hs.f(s0 + lo) < missing:
        return lo
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if hs.f(s0 + mid) > missing:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


class FluidModel:
    """Base of the fluid models: a model owns the whole substep of a fluid scene.

    Sizing, tied together (SI units):
        spacing d = 2 * cfg.radius [m]: the rest lattice spacing; each particle is a cube d^3.
        mass m = cfg.density * d^3 [kg] (spawned particles get it on their first substep).
        smoothing radius h = cfg.smoothing_ratio * d [m] (default 2 d = 4 r).
        rest density rho0 = cfg.density [kg/m^3]; volume = sum(m) / rho0 [m^3].

    Subclasses implement ``_substep(dt)``. Per-particle arrays are allocated once at capacity.

    Attributes:
        rho (cap,) [kg/m^3]: SPH density of the last substep (after the solve).
        pressure_pa (cap,) [Pa]: pressure of the last substep (model-specific estimate).
        last_error: (mean, max) compression error max(rho/rho0 - 1, 0) after the last substep.
    """

    name = 'fluid'
    # a fluid's substep costs ~1-5 us a particle: from a few thousand particles on, the second
    # thread pays for its hand-offs (simulator.PARALLEL_MIN is the balls' threshold)
    parallel_min = 3000
    wall_union = False  # the walls' density term: the union of their half-spaces (else the sum)

    def __init__(self, ctx: FluidContext) -> None:
        self.ctx = ctx
        cfg = ctx.cfg
        self.spacing = 2.0 * cfg.radius
        self.h = cfg.smoothing_ratio * self.spacing
        self.rho0 = cfg.density
        self.mass = self.rho0 * self.spacing ** 3
        cap = ctx.state.capacity
        self.xprev = np.zeros((cap, 3))
        self.dx = np.zeros((cap, 3))
        self.vtmp = np.zeros((cap, 3))
        self.rho = np.zeros(cap)
        self.pressure_pa = np.zeros(cap)
        self.poly6_wall = HalfSpace('poly6', self.h)
        self.spiky_wall = HalfSpace('spiky', self.h)
        self.shift = wall_shift('poly6', self.spacing, self.h)
        self.last_error = (0.0, 0.0)
        self._known = 0
        self._relaxed = 0        # rows already relaxed (settle_new)
        self.rest_iterations = 0  # passes of the last relax_new
        self._nbr: tuple[np.ndarray, np.ndarray] | None = None
        self._nbr_pos = np.zeros((cap, 3))  # positions the Verlet rows were built on
        self._nbr_n = -1                     # their particle count (-1: none)
        self._nbr_skin = 0.0
        self.neighbour_builds = 0
        self._cut_pos = np.zeros((cap, 3))  # positions level 2 of cut_rows was cut on
        self._cut_n = -1
        self._cut_of = None                 # the level-1 rows it was cut from
        self.row_cuts = 0                   # level-2 cuts (cut_rows), for diagnostics
        self._cut_keep = np.zeros(1, ROW_DTYPE)
        self._cut_stop = np.zeros(1, np.int64)

    # ------------------------------------------------------------------ lifecycle
    def reset(self) -> None:
        """Forget per-run state (the simulator calls this before populating)."""
        self._known = 0
        self._relaxed = 0
        self.rest_iterations = 0
        self._nbr = None
        self._nbr_n = -1
        self._cut_n = -1
        self._cut_of = None
        self.row_cuts = 0
        self.neighbour_builds = 0
        self.last_error = (0.0, 0.0)
        self.rho[:] = 0.0
        self.pressure_pa[:] = 0.0

    def adopt(self) -> None:
        """Give newly spawned rows the fluid mass rho0 (2 r)^3 (spawn gives sphere masses)."""
        st = self.ctx.state
        if st.n < self._known:
            self._known = 0
        if st.n > self._known:
            s = slice(self._known, st.n)
            st.mass[s] = self.rho0 * (2.0 * st.radius[s]) ** 3
            st.inv_mass[s] = 1.0 / st.mass[s]
            self.rho[s] = self.rho0
            self._known = st.n

    def settle_new(self) -> None:
        """Make newly spawned rows fluid and place them at the model's rest (relax_new).

        Called by the water scenes right after they spawn, and at the start of every substep
        (spawns from elsewhere); never from a measure, so metrics() does not move particles.
        Rows are relaxed once: rest_iterations holds the passes of the last relax_new.
        """
        self.adopt()
        n = self.ctx.state.n
        if n < self._relaxed:
            self._relaxed = 0
        if n > self._relaxed:
            self.rest_iterations = self.relax_new(self._relaxed)
            self._relaxed = n

    def relax_new(self, first: int) -> int:
        """Move the new rows first..n to the model's rest state; returns the passes made.

        Here nothing (0): a model whose spawned lattice stores energy overrides it.
        """
        return 0

    def substep(self, dt: float) -> None:
        """One substep of dt seconds: the whole pipeline of this model."""
        self.adopt()
        if self.ctx.state.n == 0:
            return
        self._substep(dt)

    def _substep(self, dt: float) -> None:
        raise NotImplementedError

    def max_substep(self, speed: float) -> float:
        """Largest substep [s] for water whose fastest point (fluid plus wall) moves at
        ``speed`` [m/s]: the SPH CFL condition on the smoothing length, dt <= lambda h / speed
        with lambda = cfg.fluid_cfl (Monaghan 1992, Annu. Rev. Astron. Astrophys. 30, Eq. 4.13;
        lambda = 0.4 in Bender & Koschier 2017, DFSPH, Sec. 5), and the explicit viscosity's
        dt <= 0.125 h^2 / nu (Morris et al. 1997, Eq. 10). inf when neither limits."""
        cfg = self.ctx.cfg
        out = math.inf
        if cfg.fluid_cfl > 0.0 and speed > 0.0:
            out = cfg.fluid_cfl * self.h / speed
        if cfg.viscosity > 0.0:
            out = min(out, 0.125 * self.h * self.h / cfg.viscosity)
        return out

    def min_substeps(self, dt: float) -> int:
        """Substeps per tick of dt seconds this model needs for stability (beyond the CFL rule)."""
        return 1

    # ------------------------------------------------------------------ helpers
    def _gz(self) -> float:
        return self.ctx.gz()

    def neighbors(self, skin: float = NEIGHBOUR_SKIN) -> tuple[np.ndarray, np.ndarray]:
        """CSR neighbour rows of the current positions within (1 + skin) h (octree)."""
        with self.ctx.timer('neighbours'):
            st = self.ctx.state
            self._nbr = neighbor_rows(st.pos, st.n, self.h * (1.0 + skin))
            self._nbr_n = -1  # not rows that neighbors_reused() may keep
        return self._nbr

    def neighbors_reused(self, skin: float, margin: float = 0.0
                          ) -> tuple[np.ndarray, np.ndarray]:
        """CSR rows within (1 + skin) h of the positions they were built on (a Verlet list).

        Rows built on positions x0 hold every pair closer than (1 + skin) h there; while no
        pair's distance can have changed by more than skin h since x0 (integrate.
        pair_drift_bound: the two largest displacements relative to the common motion) they
        still hold every pair closer than h, which is all the kernels use (each pair loop skips
        r >= h). Rebuilt when the count changed or particles moved further (a reset, a spawn or
        a teleport trips the same test). The decision depends on the state only, so runs stay
        deterministic; the extra
        rows do change how each row's sum is grouped (fastmath), so results differ in the last
        bits from a search every substep. With ``margin`` the rows must hold every pair closer
        than (1 + margin) h (rebuilt once pairs may have moved by (skin - margin) h).
        """
        st = self.ctx.state
        n = st.n
        if (self._nbr is not None and n == self._nbr_n and skin == self._nbr_skin
                and pair_drift_bound(st.pos, self._nbr_pos, n) <= (skin - margin) * self.h):
            return self._nbr
        with self.ctx.timer('neighbours'):
            self._nbr = neighbor_rows(st.pos, n, self.h * (1.0 + skin))
            self._nbr_pos[:n] = st.pos[:n]
            self._nbr_n = n
            self._nbr_skin = skin
            self.neighbour_builds += 1
        return self._nbr

    def cut_rows(self, skin: float, cut: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool, np.ndarray, np.ndarray]:
        """Rows for a pair pass at the current positions, from a two-level Verlet list.

        Level 1 is neighbors_reused(skin): rows of reach (1 + skin) h from a search. Level 2
        are the level-1 entries within (1 + cut) h of the positions x_c they were cut on, each
        row in level-1 (ascending) order: nbr[start[i]:stop[i]] (int32, in level 1's slots).
        While no pair can have moved by more than cut h since x_c (pair_drift_bound) level 2
        holds every pair within h, which is all the kernels use; level 1 then is not read at
        all. Otherwise the pass gets level 1 (made to hold every pair within (1 + cut) h now)
        and must cut level 2 while it reads it: writing each row's entries closer than
        (1 + cut) h, in order, to keep[start[i]:kstop[i]] (the two buffers returned; recording
        True). Every decision depends on the state only: deterministic.

        Returns:
            (start, stop, nbr, recording, keep, kstop).
        """
        st = self.ctx.state
        n = st.n
        with self.ctx.timer('neighbours'):
            kept = (self._cut_n == n and self._cut_of is self._nbr
                    and pair_drift_bound(st.pos, self._cut_pos, n) <= cut * self.h)
        if kept:
            return self._nbr[0], self._cut_stop, self._cut_keep, False, NO_KEEP, NO_STOP
        start, vnbr = self.neighbors_reused(skin, cut)
        with self.ctx.timer('neighbours'):
            if self._cut_keep.shape[0] < vnbr.shape[0] or self._cut_stop.shape[0] != n:
                self._cut_keep = np.empty(vnbr.shape[0], ROW_DTYPE)
                self._cut_stop = np.empty(n, np.int64)
            self._cut_pos[:n] = st.pos[:n]
            self.row_cuts += 1
            self._cut_n = n
            self._cut_of = self._nbr
        return start, start[1:], vnbr, True, self._cut_keep, self._cut_stop

    def project(self) -> None:
        """Positions into every wall (radius margin); velocities are left to the model."""
        st, tk = self.ctx.state, self.ctx.tank
        walls.project_walls(st.pos, st.radius, st.n, tk.world_normals, tk.world_offsets)

    def wall_terms(self) -> WallTerms:
        """The tank's current world planes with this model's wall continuum."""
        tk = self.ctx.tank
        pw, sw = self.poly6_wall, self.spiky_wall
        return WallTerms(tk.world_normals, tk.world_offsets, pw.F, float(pw.total), sw.A,
                         float(self.shift))

    def finish(self) -> None:
        """Final containment of the substep (exact for any convex tank)."""
        st, tk = self.ctx.state, self.ctx.tank
        walls.clamp_inside(st.pos, st.vel, st.radius, st.n, tk.walls(), 8, _NO_CLEAR, math.inf)

    def density(self, start: np.ndarray, nbr: np.ndarray, out: np.ndarray) -> None:
        """Poly6 SPH density (with walls) of the current positions into out [kg/m^3]."""
        st = self.ctx.state
        sph_density(st.pos, st.n, st.mass, Rows(start, nbr), self.wall_terms(), self.h,
                    self.rho0, self.wall_union, out)

    # ------------------------------------------------------------------ measures
    def measure_density(self) -> tuple[np.ndarray, np.ndarray]:
        """Fresh density and free-surface band of the current positions.

        Returns:
            (rho (n,) [kg/m^3], band (n,) bool): band marks particles within one kernel radius
            of a surface seed (see measures: one-sided or sparse neighbourhoods).
        """
        self.adopt()
        st = self.ctx.state
        n = st.n
        start, nbr = octree.neighbor_csr(st.pos, 0.0, n, extra=self.h)
        rho = np.empty(n)
        self.density(start, nbr, rho)
        grad = np.empty(n)
        color_gradient(st.pos, n, st.mass, rho, Rows(start, nbr), self.wall_terms(), self.h,
                       grad)
        band = np.empty(n, dtype=np.bool_)
        seeds = (grad > measures.SURFACE_GRAD) | (rho < measures.SPARSE_DENSITY * self.rho0)
        dilate(seeds, start, nbr, n, band)
        return rho, band

    def pressure(self) -> np.ndarray:
        """(n,) pressure of the last substep [Pa] (hydrostatic at rest: rho0 g depth)."""
        return self.pressure_pa[: self.ctx.state.n].copy()

    def metrics(self) -> dict:
        """Fluid measures merged into Simulator.metrics() (see measures.fluid_metrics)."""
        self.adopt()
        out = measures.fluid_metrics(self)
        out['fluid_model'] = self.name
        out['solver_density_error_mean'] = float(self.last_error[0])
        out['solver_density_error_max'] = float(self.last_error[1])
        out['smoothing_radius_m'] = self.h
        out['particle_mass_kg'] = self.mass
        return out

    def colors(self, mode: str | None = None) -> np.ndarray:
        """(n, 3) uint8 RGB per particle, by depth below the free surface or by speed.

        Args:
            mode: 'depth' or 'speed'; None uses cfg.fluid_color.
        """
        return measures.colors(self, mode or self.ctx.cfg.fluid_color)

    def color_values(self, mode: str | None = None) -> np.ndarray:
        """(n,) float in [0, 1] per particle (the scalar behind colors())."""
        return measures.color_values(self, mode or self.ctx.cfg.fluid_color)

    def depth_cloud(self, f32: np.ndarray, u32: np.ndarray, speed_col: int) -> int:
        """The cloud records x, y, z, colors('depth') packed, |v| written in one pass (see
        measures.depth_cloud); 1/0: the floats are all finite or not, -1: nothing written."""
        return measures.depth_cloud(self, f32, u32, speed_col)
