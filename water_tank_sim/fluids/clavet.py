"""Double density relaxation with viscosity impulses (Clavet, Beaudoin & Poulin 2005), in SI."""

# Method: Clavet, Beaudoin & Poulin, "Particle-based Viscoelastic Fluid Simulation", SCA 2005,
# Algorithm 1 (prediction-relaxation), Algorithm 2 (double density relaxation) and Algorithm 5
# (viscosity impulses), per substep dt (q = r / h):
#   0. new water (spawned since the last substep) is first relaxed to rest (Energy, below)
#   1. v += g dt; x* = x + v dt; project x* into the walls; neighbour rows of x* (octree,
#      reused across substeps: Stability, below)
#   2. viscosity impulses on approaching pairs, u = (v_i - v_j) . r_hat_ij > 0:
#        I = dt (1 - q)(sigma u + beta u^2) r_hat_ij,  v_i -= I / 2, v_j += I / 2     (Alg. 5)
#      then x* = x + v dt again (applied on the predicted geometry, so that one neighbour
#      search serves the whole substep)
#   3. density rho_i = sum_j (1 - q)^2, near-density rho_near_i = sum_j (1 - q)^3, the walls
#      adding the rest-fluid continuum (below); pressures, unilateral (below):
#        P = k max(rho - rho0^, 0),   P_near = k_near max(rho_near - rho_near0^, 0)
#   4. displacements D_ij = dt^2 (P (1 - q) + P_near (1 - q)^2) r_hat_ij, half to each end
#      (Alg. 2), gathered from one snapshot (Jacobi: deterministic, parallel, momentum-conserving):
#        dx_i = -(dt^2 / 2) sum_j [(P_i + P_j)(1 - q) + (P_near_i + P_near_j)(1 - q)^2] r_hat_ij
#   5. project x* into the walls; v = (x* - x) / dt; x = x*; walls.clamp_inside
# Springs and plasticity (Alg. 3-4) are not implemented: no scene asks for elasticity.
#
# Energy. Step 4 is dx_i = dt^2 a_i, a_i = -grad_i Phi / m, with the internal energy
#   Phi / m = (h / 4) sum_i e(rho_i) + (h / 6) sum_i e_near(rho_near_i),   e' = P, e_near' = P_near
# (test_fluids checks it by finite differences); the step only removes energy, so KE + PE can
# exceed its start by at most Phi(0). Hence both pressures are unilateral and measured from the
# rest lattice (Phi >= 0, Phi = 0 at rest; no surface tension), and new water is relaxed to
# rest before it moves (relax_new: gradient descent on Phi over the new rows only, until they
# store < REST_TOL m g H). Why, with the energies measured: docs/decisions.md (Clavet).
#
# SI units and the sound speed. In the continuum limit a ~ -(h / 4) rho^ grad P, and with
# P = k rho^ that is -c^2 grad(rho) / rho with c^2 = (h / 4) k rho0^2. Hence
#   k = 4 c^2 / (h rho0^2) [m/s^2] (rho^ are dimensionless kernel sums; P is an acceleration),
#   k_near = NEAR_RATIO k,   sigma = cfg.clavet_sigma c / h [1/s],   beta = BETA / h [1/m],
#   c = sqrt(cfg.fluid_stiffness) c0,   c0 = 10 sqrt(2 g H)  (Monaghan's c0^2 = 200 g H)
# with H the tank's inner height and g = max(cfg.gravity, 9.81 m/s^2); Mach <= 0.1.
# rho0^, rho_near0^ are the (1 - q)^2, (1 - q)^3 sums of the rest lattice of spacing d (self
# excluded). sigma and beta are the model's numerical viscosity; the physical kinematic
# viscosity cfg.viscosity [m^2/s] is base.py's SPH Laplacian (Morris et al. 1997) on top.
#
# Walls. The continuum behind a wall does not move and has no pressure of its own: its force is
# the gradient of its density contribution. Where walls meet, the walls' kernel sum is the union
#   rho_w = T (1 - prod_k (1 - F(s_k) / T)),
#   d rho_w / d x_i = -sum_k A(s_k) n_k prod_{l != k} (1 - F(s_l) / T)      (A = -dF/ds)
# (T the whole support's sum), F evaluated at s + base.wall_shift so the first lattice layer
# has the interior's sums. The reported SPH density uses the same union (FluidModel.wall_union).
#
# Stability. Step 4 is explicit; min_substeps() keeps the stiffness number kappa = (c dt / h)^2
# <= KAPPA_MAX (c dt_sub <= h / 2), and the simulator refuses a config that needs more than
# max_substeps (Simulator.check_stable). The neighbour rows are a two-level Verlet list
# (base.FluidModel.cut_rows): rows of reach (1 + SKIN) h from a search, cut to (1 + CUT) h by
# the first pass that needs them, read while no pair has moved by more than CUT h.
# Pressure (reported): p = rho0 ((h / 4) rho0^ P + (h / 6) rho_near0^ P_near) [Pa].

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import numba as nb
import numpy as np

from .. import octree
from . import base
from .base import FluidModel, wall_shift
from .kernels import PAIR_FASTMATH, HalfSpace, halfspace_even, halfspace_f, lattice_offsets

if TYPE_CHECKING:
    from .context import FluidContext

KAPPA_MAX = 0.25   # largest stiffness number (c dt_sub / h)^2 (stable to 0.42, unstable at 0.53)
MACH_FACTOR = 10.0  # c0 / sqrt(2 g H): sound speed over the largest free-fall speed
G_MIN = 9.81       # [m/s^2] gravity below this still sizes c0 as for standard gravity
NEAR_RATIO = 0.1   # k_near / k (see the module header)
BETA = 0.5         # quadratic viscosity beta h (dimensionless)
REST_KAPPA = 0.2   # stiffness number of the rest relaxation of new particles (stable < ~0.3)
REST_TOL = 1e-4    # ... which stops once they store less than this times their m g H
REST_MAX_ITER = 200  # ... or after this many passes (a lattice takes 7-70: more when stiffer)
SKIN = 0.3         # searched rows reach (1 + SKIN) h (cut_rows: rebuilt after (SKIN - CUT) h)
R_FLOOR = 1e-9      # pair loops floor r at R_FLOOR h (a zero vector at r = 0, no division by 0)
NU_RESOLVED = 1e-6  # the physical viscosity pass runs when nu dt / h^2 exceeds this: below, it
                    # changes a velocity by under a millionth per substep, far under sigma's
CUT = 0.1          # the passes read rows cut from those to (1 + CUT) h (FluidModel.cut_rows)


class Rows(NamedTuple):
    """Neighbour rows nbr[start[i]:stop[i]] (a superset of the pairs within h)."""

    start: np.ndarray
    stop: np.ndarray
    nbr: np.ndarray


class RowCut(NamedTuple):
    """Recording of cut rows (FluidModel.cut_rows): with ``record`` a pass also writes the
    entries closer than sqrt(reach2) [m^2], in order, to keep[start[i]:kstop[i]] (keep as
    long as nbr): the shorter rows the substep's later passes use."""

    record: bool
    reach2: float
    keep: np.ndarray
    kstop: np.ndarray


class ClavetWalls(NamedTuple):
    """The wall continuum of both kernels: world planes normals (M, 3), offsets (M,); for
    (1 - q)^2 and (1 - q)^3 the half-space tables F (c2, c3), totals T (t2, t3), gradient
    tables A (a2, a3) and offsets shift2, shift3 [m] (kernels.HalfSpace, wall_shift)."""

    normals: np.ndarray
    offsets: np.ndarray
    c2: np.ndarray
    t2: float
    a2: np.ndarray
    c3: np.ndarray
    t3: float
    a3: np.ndarray
    shift2: float
    shift3: float


class Stiffness(NamedTuple):
    """The relaxation's pressure constants: k, k_near [m/s^2] and the rest sums rho0,
    rho_near0 (dimensionless): P = k max(rho - rho0, 0)."""

    k: float
    k_near: float
    rho0: float
    rho_near0: float


NO_CUT = RowCut(False, 0.0, base.NO_KEEP, base.NO_STOP)


@nb.njit(cache=True, parallel=True, fastmath=PAIR_FASTMATH)
def clavet_viscosity(x, v, n, rows, h, dt, sigma, beta, cut, v_out):
    """Linear and quadratic viscosity impulses (Alg. 5), gathered: v_out = v + sum of halves.

    Rows: Rows; cut: RowCut (recording the cut rows while reading them).
    """
    start = rows.start
    stop = rows.stop
    nbr = rows.nbr
    record = cut.record
    reach2 = cut.reach2
    keep = cut.keep
    kstop = cut.kstop
    h2 = h * h
    inv_h = 1.0 / h
    hdt = 0.5 * dt
    r2_floor = (R_FLOOR * h) ** 2
    for i in nb.prange(n):
        xi = x[i, 0]
        yi = x[i, 1]
        zi = x[i, 2]
        vxi = v[i, 0]
        vyi = v[i, 1]
        vzi = v[i, 2]
        ax = 0.0
        ay = 0.0
        az = 0.0
        if record:
            # Verlet rows, most entries beyond h: skip those (and record the cut rows)
            o = start[i]
            for p in range(np.uint64(start[i]), np.uint64(stop[i])):
                j = np.uint64(nbr[p])
                rx = x[j, 0] - xi
                ry = x[j, 1] - yi
                rz = x[j, 2] - zi
                r2 = rx * rx + ry * ry + rz * rz
                keep[o] = j  # branch-free: the slot is overwritten unless the entry is kept
                o += np.int64(r2 < reach2)
                if r2 >= h2 or r2 <= 0.0:
                    continue
                # r_hat = (rx, ry, rz) / r: one reciprocal instead of four divisions
                inv_r = 1.0 / math.sqrt(r2)
                u = ((vxi - v[j, 0]) * rx + (vyi - v[j, 1]) * ry + (vzi - v[j, 2]) * rz) * inv_r
                # only approaching pairs (u > 0): a clamp, not an (unpredictable) branch
                u = max(u, 0.0)
                imp = hdt * (1.0 - r2 * inv_r * inv_h) * (sigma * u + beta * u * u) * inv_r
                ax -= imp * rx
                ay -= imp * ry
                az -= imp * rz
            kstop[i] = o
        else:
            # cut rows, most entries within h: no branch at all (cheaper); an entry at or
            # beyond h gets w = 0, one at r = 0 a zero vector (r is floored at R_FLOOR h)
            for p in range(np.uint64(start[i]), np.uint64(stop[i])):
                j = np.uint64(nbr[p])
                rx = x[j, 0] - xi
                ry = x[j, 1] - yi
                rz = x[j, 2] - zi
                r2 = rx * rx + ry * ry + rz * rz
                inv_r = 1.0 / math.sqrt(max(r2, r2_floor))
                w = max(1.0 - r2 * inv_r * inv_h, 0.0)
                u = ((vxi - v[j, 0]) * rx + (vyi - v[j, 1]) * ry + (vzi - v[j, 2]) * rz) * inv_r
                u = max(u, 0.0)
                imp = hdt * w * (sigma * u + beta * u * u) * inv_r
                ax -= imp * rx
                ay -= imp * ry
                az -= imp * rz
        v_out[i, 0] = vxi + ax
        v_out[i, 1] = vyi + ay
        v_out[i, 2] = vzi + az


@nb.njit(cache=True, fastmath=PAIR_FASTMATH, inline='always')
def _wall_distance(normals, offsets, x, i, k, shift):
    return (normals[k, 0] * x[i, 0] + normals[k, 1] * x[i, 1] + normals[k, 2] * x[i, 2]
            - offsets[k] + shift)


@nb.njit(cache=True, parallel=True, fastmath=PAIR_FASTMATH)
def clavet_density(x, n, rows, walls, h, cut, rho, rho_near):
    """Density and near-density (dimensionless kernel sums, Alg. 2) with the wall continuum.

    The walls (ClavetWalls) add T (1 - prod_k (1 - F(s_k + shift) / T)) per kernel (the
    union of the half-spaces behind them; see the module header). rows and cut as in
    clavet_viscosity.
    """
    start = rows.start
    stop = rows.stop
    nbr = rows.nbr
    normals = walls.normals
    offsets = walls.offsets
    c2 = walls.c2
    t2 = walls.t2
    c3 = walls.c3
    t3 = walls.t3
    shift2 = walls.shift2
    shift3 = walls.shift3
    record = cut.record
    reach2 = cut.reach2
    keep = cut.keep
    kstop = cut.kstop
    inv_h = 1.0 / h
    m = normals.shape[0]
    for i in nb.prange(n):
        d2 = 0.0
        d3 = 0.0
        xi = x[i, 0]
        yi = x[i, 1]
        zi = x[i, 2]
        o = start[i]
        for p in range(np.uint64(start[i]), np.uint64(stop[i])):
            j = np.uint64(nbr[p])
            dx = xi - x[j, 0]
            dy = yi - x[j, 1]
            dz = zi - x[j, 2]
            r2 = dx * dx + dy * dy + dz * dz
            if record:  # branch-free: the slot is overwritten unless the entry is kept
                keep[o] = j
                o += np.int64(r2 < reach2)
            w = max(1.0 - math.sqrt(r2) * inv_h, 0.0)  # 0 at and beyond h: no branch
            d2 += w * w
            d3 += w * w * w
        if record:
            kstop[i] = o
        out2 = 1.0
        out3 = 1.0
        for k in range(m):
            out2 *= 1.0 - halfspace_f(c2, t2, _wall_distance(normals, offsets, x, i, k, shift2),
                                      h) / t2
            out3 *= 1.0 - halfspace_f(c3, t3, _wall_distance(normals, offsets, x, i, k, shift3),
                                      h) / t3
        rho[i] = d2 + t2 * (1.0 - out2)
        rho_near[i] = d3 + t3 * (1.0 - out3)


@nb.njit(cache=True, parallel=True, fastmath=PAIR_FASTMATH)
def clavet_relax(x, n, rows, walls, h, dt, stiff, rho, rho_near, dx_out):
    """Gathered double density relaxation displacements (Alg. 2, Jacobi form) [m].

    Unilateral pressures from the rest sums (module header; stiff: Stiffness). Walls
    (ClavetWalls): dt^2 times the gradient of their density term, dx_i += dt^2 ((h / 4) P_i
    A_2(s_k) prod_2 + (h / 6) P_near_i A_3(s_k) prod_3) n_k, prod_p = prod_{l != k}
    (1 - F_p(s_l) / T_p). rows: Rows.
    """
    start = rows.start
    stop = rows.stop
    nbr = rows.nbr
    normals = walls.normals
    offsets = walls.offsets
    c2 = walls.c2
    t2 = walls.t2
    a2 = walls.a2
    c3 = walls.c3
    t3 = walls.t3
    a3 = walls.a3
    shift2 = walls.shift2
    shift3 = walls.shift3
    k = stiff.k
    k_near = stiff.k_near
    rho0 = stiff.rho0
    rho_near0 = stiff.rho_near0
    inv_h = 1.0 / h
    r2_floor = (R_FLOOR * h) ** 2
    dt2 = dt * dt
    hdt2 = 0.5 * dt2
    m = normals.shape[0]
    for i in nb.prange(n):
        pi = k * max(rho[i] - rho0, 0.0)
        ni = k_near * max(rho_near[i] - rho_near0, 0.0)
        xi = x[i, 0]
        yi = x[i, 1]
        zi = x[i, 2]
        ax = 0.0
        ay = 0.0
        az = 0.0
        for p in range(np.uint64(start[i]), np.uint64(stop[i])):
            j = np.uint64(nbr[p])
            rx = x[j, 0] - xi
            ry = x[j, 1] - yi
            rz = x[j, 2] - zi
            r2 = rx * rx + ry * ry + rz * rz
            # no branch: w = 0 at and beyond h, a zero vector at r = 0 (floored r)
            inv_r = 1.0 / math.sqrt(max(r2, r2_floor))
            w = max(1.0 - r2 * inv_r * inv_h, 0.0)
            pj = k * max(rho[j] - rho0, 0.0)
            nj = k_near * max(rho_near[j] - rho_near0, 0.0)
            d = hdt2 * ((pi + pj) * w + (ni + nj) * w * w) * inv_r
            ax -= d * rx
            ay -= d * ry
            az -= d * rz
        if pi > 0.0 or ni > 0.0:
            # prod_{l != k} (1 - f_l) = prod / (1 - f_k): f_k < 1/2 for a centre in front of the
            # plane (s > 0), which the projection keeps
            out2 = 1.0
            out3 = 1.0
            for kk in range(m):
                out2 *= 1.0 - halfspace_f(
                    c2, t2, _wall_distance(normals, offsets, x, i, kk, shift2), h) / t2
                out3 *= 1.0 - halfspace_f(
                    c3, t3, _wall_distance(normals, offsets, x, i, kk, shift3), h) / t3
            for kk in range(m):
                s2 = _wall_distance(normals, offsets, x, i, kk, shift2)
                s3 = _wall_distance(normals, offsets, x, i, kk, shift3)
                g2 = halfspace_even(a2, s2, h)
                g3 = halfspace_even(a3, s3, h)
                if g2 == 0.0 and g3 == 0.0:
                    continue
                o2 = out2 / (1.0 - halfspace_f(c2, t2, s2, h) / t2)
                o3 = out3 / (1.0 - halfspace_f(c3, t3, s3, h) / t3)
                d = dt2 * h * (pi * g2 * o2 / 4.0 + ni * g3 * o3 / 6.0)
                ax += d * normals[kk, 0]
                ay += d * normals[kk, 1]
                az += d * normals[kk, 2]
        dx_out[i, 0] = ax
        dx_out[i, 1] = ay
        dx_out[i, 2] = az


class Clavet(FluidModel):
    """Double density relaxation (see the module header for the SI derivation).

    Attributes:
        rho0_hat, rho_near0_hat: rest kernel sums of (1 - q)^2, (1 - q)^3 (lattice, self out).
        sound_speed0: c0 [m/s], the sound speed at fluid_stiffness 1 (10 sqrt(2 g H), H the
            tank's inner height); sound_speed() is c at the current stiffness.
        rest_iterations: passes the last relaxation of new water took (relax_new).
    """

    name = 'clavet'
    wall_union = True

    def __init__(self, ctx: FluidContext) -> None:
        super().__init__(ctx)
        cap = ctx.state.capacity
        self.rho_hat = np.zeros(cap)
        self.rho_near_hat = np.zeros(cap)
        self.rho_rest = np.full(cap, self.rho0)  # m_j / rho_j of the viscosity: the rest volume
        off = lattice_offsets(self.spacing, self.h)
        q = np.linalg.norm(off, axis=1) / self.h
        self.rho0_hat = float(np.sum((1.0 - q) ** 2))
        self.rho_near0_hat = float(np.sum((1.0 - q) ** 3))
        scale = (self.h / self.spacing) ** 3  # number density 1 / d^3 times the h^3 of dV
        self.w2 = HalfSpace('clavet2', self.h, scale)
        self.w3 = HalfSpace('clavet3', self.h, scale)
        self.shift2 = wall_shift('clavet2', self.spacing, self.h, scale)
        self.shift3 = wall_shift('clavet3', self.spacing, self.h, scale)
        self.tank_height = float(np.ptp(ctx.tank.vertices[:, 2]))

    @property
    def sound_speed0(self) -> float:
        """c0 = MACH_FACTOR sqrt(2 g H) [m/s]: the sound speed at fluid_stiffness 1."""
        g = max(self.ctx.cfg.gravity, G_MIN)
        return MACH_FACTOR * math.sqrt(2.0 * g * self.tank_height)

    def sound_speed(self) -> float:
        """c = sqrt(fluid_stiffness) c0 [m/s] (k is proportional to fluid_stiffness)."""
        return self.sound_speed0 * math.sqrt(self.ctx.cfg.fluid_stiffness)

    def reset(self) -> None:
        super().reset()
        self.rho_hat[:] = 0.0
        self.rho_near_hat[:] = 0.0

    def relax_new(self, first: int) -> int:
        """Move rows first..n (the others fixed) until they store almost no energy.

        Gradient descent on Phi, x += dt_r^2 a(x) with the relaxation's own step (kappa =
        REST_KAPPA, so independent of c); stops when the energy of the new rows is below REST_TOL
        times their m g H (H the tank height), or after REST_MAX_ITER passes. Returns the passes.
        """
        st = self.ctx.state
        n = st.n
        cw = self.walls()
        dt_r = math.sqrt(REST_KAPPA) * self.h / self.sound_speed()
        k, k_near, _, _ = self.constants()
        g = max(self.ctx.cfg.gravity, G_MIN)
        allowed = REST_TOL * float(st.mass[first:n].sum()) * g * self.tank_height
        start, nbr = octree.neighbor_csr(st.pos, 0.0, n, extra=self.h * (1.0 + SKIN))
        ref = st.pos[:n].copy()
        passes = 0
        while True:
            if base.max_displacement(st.pos, ref, n) > 0.5 * SKIN * self.h:
                start, nbr = octree.neighbor_csr(st.pos, 0.0, n, extra=self.h * (1.0 + SKIN))
                ref = st.pos[:n].copy()
            rows = Rows(start, start[1:], nbr)
            clavet_density(st.pos, n, rows, cw, self.h, NO_CUT, self.rho_hat, self.rho_near_hat)
            if passes >= REST_MAX_ITER or self._energy(first, n) <= allowed:
                return passes
            clavet_relax(st.pos, n, rows, cw, self.h, dt_r, self.stiffness(k, k_near),
                         self.rho_hat, self.rho_near_hat, self.dx)
            st.pos[first:n] += self.dx[first:n]
            self.project()
            passes += 1

    def _energy(self, lo: int, hi: int, rho=None, rho_near=None) -> float:
        """Phi [J] of rows lo..hi from their kernel sums (default: the last computed ones)."""
        rho = self.rho_hat[lo:hi] if rho is None else rho
        rho_near = self.rho_near_hat[lo:hi] if rho_near is None else rho_near
        k, k_near, _, _ = self.constants()
        e = 0.5 * k * float(np.sum(np.maximum(rho - self.rho0_hat, 0.0) ** 2))
        e_near = 0.5 * k_near * float(np.sum(np.maximum(rho_near - self.rho_near0_hat, 0.0)
                                             ** 2))
        return self.mass * self.h * (e / 4.0 + e_near / 6.0)

    def walls(self) -> ClavetWalls:
        """The wall continuum tables of the current tank pose, as the kernels take them."""
        tk, w2, w3 = self.ctx.tank, self.w2, self.w3
        return ClavetWalls(tk.world_normals, tk.world_offsets, w2.F, w2.total, w2.A, w3.F,
                           w3.total, w3.A, self.shift2, self.shift3)

    def stiffness(self, k: float, k_near: float) -> Stiffness:
        """Stiffness for k, k_near (constants()) and this model's rest sums."""
        return Stiffness(k, k_near, self.rho0_hat, self.rho_near0_hat)

    def constants(self) -> tuple[float, float, float, float]:
        """(k [m/s^2], k_near [m/s^2], sigma [1/s], beta [1/m]) for the current config.

        P = k (rho - rho0) is an acceleration scale (D = dt^2 P (1 - q) is a displacement).
        """
        c = self.sound_speed()
        k = 4.0 * c * c / (self.h * self.rho0_hat ** 2)
        return k, NEAR_RATIO * k, self.ctx.cfg.clavet_sigma * c / self.h, BETA / self.h

    def kappa(self, dt_sub: float) -> float:
        """Stiffness number (c dt_sub / h)^2 of a substep of dt_sub seconds."""
        return (self.sound_speed() * dt_sub / self.h) ** 2

    def min_substeps(self, dt: float) -> int:
        """Substeps per tick that keep (c dt_sub / h)^2 <= KAPPA_MAX at the current stiffness."""
        c = self.sound_speed()
        return max(1, math.ceil(dt * c / (math.sqrt(KAPPA_MAX) * self.h) - 1e-9))

    def _substep(self, dt: float) -> None:
        st = self.ctx.state
        n = st.n
        with self.ctx.timer('settle'):
            self.settle_new()
        k, k_near, sigma, beta = self.constants()
        with self.ctx.timer('integrate'):
            base.predict(st.pos, st.vel, self.xprev, n, self._gz(), dt)
            self.project()
        reach = self.h * (1.0 + CUT)
        if sigma > 0.0 or beta > 0.0:
            start, stop, nbr, rec, keep, kstop = self.cut_rows(SKIN, CUT)
            with self.ctx.timer('viscosity'):
                clavet_viscosity(st.pos, st.vel, n, Rows(start, stop, nbr), self.h, dt, sigma,
                                 beta, RowCut(rec, reach * reach, keep, kstop), self.vtmp)
                # re-predict with the new velocities: x* = x_prev + v dt
                st.pos[:n] = self.xprev[:n] + self.vtmp[:n] * dt
                st.vel[:n] = self.vtmp[:n]
                self.project()
        start, stop, nbr, rec, keep, kstop = self.cut_rows(SKIN, CUT)
        with self.ctx.timer('density_solve'):
            cw = self.walls()
            clavet_density(st.pos, n, Rows(start, stop, nbr), cw, self.h,
                           RowCut(rec, reach * reach, keep, kstop), self.rho_hat,
                           self.rho_near_hat)
            if rec:  # the rows just cut
                stop, nbr = kstop, keep
            clavet_relax(st.pos, n, Rows(start, stop, nbr), cw, self.h, dt,
                         self.stiffness(k, k_near), self.rho_hat, self.rho_near_hat, self.dx)
            base.add_scaled(st.pos, self.dx, n, 1.0)
            self.project()
            base.velocity_from_positions(st.pos, self.xprev, st.vel, n, dt)
        nu_dt = self.ctx.cfg.viscosity * dt
        if nu_dt > NU_RESOLVED * self.h * self.h:  # physical viscosity, on level-1 rows
            with self.ctx.timer('viscosity'):
                vstart, vnbr = self._nbr
                base.viscous_velocities(st.pos, st.vel, n, st.mass, self.rho_rest,
                                        base.Rows(vstart, vnbr), self.h,
                                        base.Viscosity(nu_dt, 0.0, 1.0), self.vtmp)
                st.vel[:n] = self.vtmp[:n]
        with self.ctx.timer('walls'):
            p_hat = k * np.maximum(self.rho_hat[:n] - self.rho0_hat, 0.0)
            pn_hat = k_near * np.maximum(self.rho_near_hat[:n] - self.rho_near0_hat, 0.0)
            self.pressure_pa[:n] = self.rho0 * self.h * (self.rho0_hat * p_hat / 4.0
                                                          + self.rho_near0_hat * pn_hat / 6.0)
            self.finish()

    def internal_energy(self) -> float:
        """Phi [J] of the current positions: the energy the pressures store (module header)."""
        st = self.ctx.state
        n = st.n
        if n == 0:
            return 0.0
        start, nbr = octree.neighbor_csr(st.pos, 0.0, n, extra=self.h)
        rho = np.empty(n)
        rho_near = np.empty(n)
        clavet_density(st.pos, n, Rows(start, start[1:], nbr), self.walls(), self.h, NO_CUT,
                       rho, rho_near)
        return self._energy(0, n, rho, rho_near)

    def measure_density(self) -> tuple[np.ndarray, np.ndarray]:
        """As FluidModel's; the fresh density is also the solver's (rho, last_error): Clavet
        does not need the SPH density to step, so it is computed when measured, not every
        substep (the positions are those after the last substep)."""
        rho, band = super().measure_density()
        n = len(rho)
        self.rho[:n] = rho
        self.last_error = base.compression_error(self.rho, n, self.rho0)
        return rho, band

    def metrics(self) -> dict:
        out = super().metrics()
        k, k_near, _, _ = self.constants()
        out['sound_speed_m_s'] = self.sound_speed()
        out['clavet_k'] = k
        out['clavet_k_near'] = k_near
        return out
