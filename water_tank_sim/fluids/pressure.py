"""flip's pressure solve: -lap q = rhs on the fluid cells of a MAC grid (q = p dt / rho0,
[m^2/s]), ghost fluid at the free surface, Neumann at the walls, by MIC(0)-preconditioned
conjugate gradients (Bridson, "Fluid Simulation for Computer Graphics", 2nd ed., Sec. 5.2-5.4).
"""

# Order of work. MIC(0)'s triangular solves are chains: an unknown waits for its lower
# neighbours (-x, -y, -z), and in grid order the -z neighbour is the one just before it, so
# each cell would wait out the latency of the last. The factor is still the one of grid order
# (the order MIC(0) is tuned for: other orders cost iterations), but the unknowns are numbered,
# stored and swept in a different topological order of it: groups of PIPE neighbouring
# x-slabs are dealt out round-robin, a slab's next cell taken only once the slab before it
# (-x) is past that cell's position in the plane (order_cells). The cells of one round are
# independent, so their chains overlap. Every loop is serial and in a fixed order: the same
# bits on any number of threads.
#
# Storage. On a MAC grid the coupling between neighbouring fluid cells is -1 / h_a^2, so an
# unknown keeps only the numbers of its three lower and three upper neighbours; a wall or air
# neighbour is the dummy unknown m, whose entry is 0 in every vector the loops gather from:
# no branches in the loops. The factor is kept as inv_e = 1 / e (Bridson's precon squared),
# which makes each substitution step one multiply-add per neighbour:
# M = (E + L) E^-1 (E + L)^T.
#
# Iteration. CG runs in Eisenstat's form (pcg): per iteration a backward and a forward
# substitution and one streaming pass, no product with A; A's residual, which the tolerance
# is on, is computed only near the goal.
#
# Warm start. The grid is fixed in the tank frame, so the last solve's q (rescaled by dt /
# dt_prev: q = p dt / rho0) is the initial guess on the cells that are still fluid (q is 0
# elsewhere). The tolerance stays relative to max |rhs| (not to the warm-started residual):
# the same absolute accuracy as from a zero guess.

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

THETA_MIN = 1e-3     # ghost fluid: smallest surface fraction (a floor against 1 / 0; a larger one
# puts the surface of a cell whose centre lies on it above the centre but beside it at the
# centre, and that inconsistency drives currents of ~ 2 g dt THETA_MIN along the surface)
MIC_TUNING = 0.97    # modified incomplete Cholesky (Bridson Sec. 5.2)
MIC_SAFETY = 0.25
PCG_TOL = 1e-6       # residual (max norm) relative to max |rhs|
PCG_MAX_ITER = 400
PIPE = 8             # x-slabs whose cells are dealt out together (independent chains)
CHECK_MARGIN = 100.0  # max |r| is computed once its estimate is within this factor of the goal


class Pressure(NamedTuple):
    """The solve's arrays for a grid of `cells` = nx ny nz cells (m of them fluid at a time):
    index (nx, ny, nz) int32 an unknown's number, -1 off the last solve's fluid cells;
    flat (cells,) int32 the last solve's fluid cells (flat grid index) by number;
    order, nat (cells,) int32 scratch; slab (nx + 1,) int64 scratch; walls (nx, ny, nz) uint8
    a cell's sides on the box's walls (bits 2 a: at -axis a, 2 a + 1: at +axis a);
    lo, up (cells + 1, 3) int32 the numbers of the -x, -y, -z and +x, +y, +z neighbours (m:
    none that is fluid); diag, usum, e, inv_e, kd (cells + 1,) the diagonal [1/m^2], the sum
    of the upper couplings [1/m^2], the MIC(0) factor e [1/m^2] and 1 / e [m^2], 2 e - diag
    [1/m^2]; vec (6, cells + 1) the CG vectors;
    count (1,) int64 the last solve's m."""

    index: np.ndarray
    flat: np.ndarray
    order: np.ndarray
    nat: np.ndarray
    slab: np.ndarray
    walls: np.ndarray
    lo: np.ndarray
    up: np.ndarray
    diag: np.ndarray
    usum: np.ndarray
    e: np.ndarray
    inv_e: np.ndarray
    kd: np.ndarray
    vec: np.ndarray
    count: np.ndarray


def new_pressure(shape: tuple[int, int, int]) -> Pressure:
    """The solve's arrays for a grid of `shape` cells, with no solve behind them (cold)."""
    nx, ny, nz = shape
    cells = nx * ny * nz
    walls = np.zeros(shape, np.uint8)
    for a, size in enumerate(shape):
        at = [slice(None)] * 3
        at[a] = 0
        walls[tuple(at)] |= 1 << (2 * a)
        at[a] = size - 1
        walls[tuple(at)] |= 2 << (2 * a)
    return Pressure(np.full(shape, -1, np.int32), np.zeros(cells, np.int32),
                    np.zeros(cells, np.int32), np.zeros(cells, np.int32),
                    np.zeros(nx + 1, np.int64), walls,
                    np.zeros((cells + 1, 3), np.int32), np.zeros((cells + 1, 3), np.int32),
                    *(np.zeros(cells + 1) for _ in range(5)),
                    np.zeros((6, cells + 1)), np.zeros(1, np.int64))


@nb.njit(cache=True, inline='always')
def _theta(phi_in, phi_out):
    """Ghost fluid: the fraction of the way from a fluid centre (phi_in < 0) to an air centre
    (phi_out >= 0) at which phi is zero, at least THETA_MIN."""
    return max(phi_in / (phi_in - phi_out), THETA_MIN)


# ----------------------------------------------------------------------------- numbering
@nb.njit(cache=True)
def scan_cells(phi, nat, slab):
    """The fluid cells (phi < 0) in grid order: nat[:m] their flat indices, slab[i] the first
    of x-slab i (slab[nx] = m). Returns m."""
    nx, ny, nz = phi.shape
    f = phi.ravel()
    m = 0
    for i in range(nx):
        slab[i] = m
        for j in range(ny):
            base = (i * ny + j) * nz
            # most z-columns are all air or all fluid below the surface: count first (a loop
            # without branches), then copy, one cell at a time only where the surface crosses
            cnt = 0
            for k in range(nz):
                cnt += f[base + k] < 0.0
            if cnt == 0:
                continue
            if cnt == nz:
                for k in range(nz):
                    nat[m + k] = base + k
                m += nz
                continue
            for k in range(nz):
                nat[m] = base + k  # written always, kept if fluid
                m += f[base + k] < 0.0
    slab[nx] = m
    return m


@nb.njit(cache=True)
def order_cells(nat, slab, nx, plane, order):
    """order: the fluid cells (flat indices, from scan_cells' nat and slab) in the order they
    are numbered and swept. PIPE neighbouring slabs at a time, in rounds: each slab, last
    first, takes its next cell if the slab before it is past that cell's place in the plane
    (its -x neighbour is then done, in an earlier round); the first slab of the group always
    does."""
    pos = 0
    ptr = np.empty(PIPE, np.int64)
    end = np.empty(PIPE, np.int64)
    for i0 in range(0, nx, PIPE):
        g = min(PIPE, nx - i0)
        for d in range(g):
            ptr[d] = slab[i0 + d]
            end[d] = slab[i0 + d + 1]
        left = slab[i0 + g] - slab[i0]
        while left > 0:
            for d in range(g - 1, -1, -1):
                if ptr[d] == end[d]:
                    continue
                cell = nat[ptr[d]]
                if d > 0 and ptr[d - 1] < end[d - 1] and nat[ptr[d - 1]] + plane <= cell:
                    continue  # the -x neighbour's place is not passed yet
                order[pos] = cell
                pos += 1
                ptr[d] += 1
                left -= 1


@nb.njit(cache=True)
def renumber(ps, m):
    """index: -1 on the last solve's cells (ps.flat[:count]), then c on order[c] (c < m)."""
    index = ps.index.ravel()
    flat = ps.flat
    order = ps.order
    for c in range(ps.count[0]):
        index[flat[c]] = -1
    for c in range(m):
        index[order[c]] = c


@nb.njit(cache=True)
def number_cells(phi, ps):
    """Number the fluid cells of phi into ps (scan_cells, order_cells, renumber). Returns m."""
    nx, ny, nz = phi.shape
    m = scan_cells(phi, ps.nat, ps.slab)
    order_cells(ps.nat, ps.slab, nx, ny * nz, ps.order)
    renumber(ps, m)
    return m


# ----------------------------------------------------------------------------- matrix
@nb.njit(cache=True, inline='always')
def _side(f, index, gn, pc, inv, m):
    """A neighbour gn of a fluid cell (phi pc) inside the grid: (its number, its term of the
    diagonal): a fluid one (number, inv), an air one (m, ghost-fluid inv / theta)."""
    pn = f[gn]
    if pn < 0.0:
        return index[gn], inv
    return m, inv / _theta(pc, pn)


@nb.njit(cache=True)
def build_matrix(phi, h, ps, m):
    """The 7-point matrix of -lap on the m unknowns: the neighbour numbers lo, up (couplings
    -1 / h_a^2 [1/m^2]), the diagonal: 1 / h_a^2 per fluid neighbour, the ghost-fluid
    1 / (h_a^2 theta) per air one, nothing for a wall (Neumann); usum; h (3,) the cell sizes
    [m]."""
    nx, ny, nz = phi.shape
    f = phi.ravel()
    index = ps.index.ravel()
    walls = ps.walls.ravel()
    order, lo, up, diag, usum = ps.order, ps.lo, ps.up, ps.diag, ps.usum
    steps = (ny * nz, nz, 1)
    inv = (1.0 / (h[0] * h[0]), 1.0 / (h[1] * h[1]), 1.0 / (h[2] * h[2]))
    for c in range(m):
        g = order[c]
        wall = walls[g]
        pc = f[g]
        d = 0.0
        u = 0.0
        for a in range(3):
            n, t = (m, 0.0) if wall & (1 << (2 * a)) else _side(f, index, g - steps[a], pc,
                                                                 inv[a], m)
            lo[c, a] = n
            d += t
            n, t = (m, 0.0) if wall & (2 << (2 * a)) else _side(f, index, g + steps[a], pc,
                                                                inv[a], m)
            up[c, a] = n
            d += t
            u -= inv[a] if n < m else 0.0
        diag[c] = d
        usum[c] = u
    usum[m] = 0.0


@nb.njit(cache=True)
def mic_precon(h, ps, m):
    """The MIC(0) factor e [1/m^2], inv_e = 1 / e [m^2] and kd = 2 e - diag [1/m^2] (Bridson,
    Fig. 5.7: a lower neighbour n's dropped fill towards its other upper neighbours,
    usum[n] - A_cn, goes to the diagonal with weight MIC_TUNING)."""
    lo, diag, usum, inv_e, ee, kd = ps.lo, ps.diag, ps.usum, ps.inv_e, ps.e, ps.kd
    a0 = -1.0 / (h[0] * h[0])
    a1 = -1.0 / (h[1] * h[1])
    a2 = -1.0 / (h[2] * h[2])
    inv_e[m] = 0.0  # the dummy: no fill from a wall or air
    for c in range(m):
        d = diag[c]
        n0 = lo[c, 0]
        n1 = lo[c, 1]
        n2 = lo[c, 2]
        e = (d - a0 * inv_e[n0] * (a0 + MIC_TUNING * (usum[n0] - a0))
             - a1 * inv_e[n1] * (a1 + MIC_TUNING * (usum[n1] - a1))
             - a2 * inv_e[n2] * (a2 + MIC_TUNING * (usum[n2] - a2)))
        if e < MIC_SAFETY * d:
            e = d
        inv_e[c] = 1.0 / e if d > 0.0 else 0.0
        ee[c] = e
        kd[c] = 2.0 * e - d


# ----------------------------------------------------------------------------- CG
@nb.njit(cache=True)
def _apply(ps, inv, m, x, out):
    """out = A x on the m unknowns (inv: 1 / h_a^2 [1/m^2])."""
    lo, up, diag = ps.lo, ps.up, ps.diag
    ix, iy, iz = inv
    for c in range(m):
        out[c] = (diag[c] * x[c] - ix * (x[lo[c, 0]] + x[up[c, 0]])
                  - iy * (x[lo[c, 1]] + x[up[c, 1]]) - iz * (x[lo[c, 2]] + x[up[c, 2]]))


@nb.njit(cache=True, inline='always')
def _lower(w, lo, c, inv):
    """sum over the lower neighbours n of -A_cn w_n."""
    return inv[0] * w[lo[c, 0]] + inv[1] * w[lo[c, 1]] + inv[2] * w[lo[c, 2]]


@nb.njit(cache=True)
def _forward(ps, inv, m, r, w):
    """The forward substitution w = P^-1 r, P = E + L: w_c = inv_e_c (r_c - sum_lower A_cn
    w_n); r and w may be one array."""
    lo, inv_e = ps.lo, ps.inv_e
    for c in range(m):
        w[c] = inv_e[c] * (r[c] + _lower(w, lo, c, inv))


@nb.njit(cache=True)
def _direction(ps, inv, m, beta, vecs):
    """p = E rh + beta p, then t = P^-T p (the backward substitution t_c = inv_e_c (p_c -
    sum_upper A_cn t_n)) in the same pass; vecs (rh, p, t)."""
    rh, p, t = vecs
    up, e, inv_e = ps.up, ps.e, ps.inv_e
    ix, iy, iz = inv
    for c in range(m - 1, -1, -1):
        pc = e[c] * rh[c] + beta * p[c]
        p[c] = pc
        t[c] = inv_e[c] * (pc + ix * t[up[c, 0]] + iy * t[up[c, 1]] + iz * t[up[c, 2]])


@nb.njit(cache=True, inline='always')
def _image_cell(ps, inv, c, vecs):
    """_image at unknown c: v'_c; returns p_c (B p)_c."""
    p, t, vp = vecs
    v = ps.inv_e[c] * (p[c] - ps.kd[c] * t[c] + _lower(vp, ps.lo, c, inv))
    vp[c] = v
    return p[c] * (t[c] + v)


@nb.njit(cache=True)
def _image(ps, inv, m, vecs):
    """v' = P^-1 (p - K t) (K = 2 E - D), so that B p = t + v'; vecs (p, t, v'). Returns
    p . B p."""
    # four partial sums (by c mod 4, added in a fixed order): one sum's chain of dependent
    # additions would be longer than the substitution's own
    d0 = d1 = d2 = d3 = 0.0
    top = m - m % 4
    for c in range(0, top, 4):
        d0 += _image_cell(ps, inv, c, vecs)
        d1 += _image_cell(ps, inv, c + 1, vecs)
        d2 += _image_cell(ps, inv, c + 2, vecs)
        d3 += _image_cell(ps, inv, c + 3, vecs)
    for c in range(top, m):
        d0 += _image_cell(ps, inv, c, vecs)
    return (d0 + d1) + (d2 + d3)


@nb.njit(cache=True, inline='always')
def _advance_cell(ps, c, alpha, vecs):
    """_advance at unknown c; returns rh_c e_c rh_c."""
    x, rh, t, vp = vecs
    x[c] += alpha * t[c]
    rc = rh[c] - alpha * (t[c] + vp[c])
    rh[c] = rc
    return ps.e[c] * rc * rc


@nb.njit(cache=True)
def _advance(ps, m, alpha, vecs):
    """x += alpha t, rh -= alpha B p; vecs (x, rh, t, v'). Returns rh . E rh."""
    d0 = d1 = d2 = d3 = 0.0  # as in _image
    top = m - m % 4
    for c in range(0, top, 4):
        d0 += _advance_cell(ps, c, alpha, vecs)
        d1 += _advance_cell(ps, c + 1, alpha, vecs)
        d2 += _advance_cell(ps, c + 2, alpha, vecs)
        d3 += _advance_cell(ps, c + 3, alpha, vecs)
    for c in range(top, m):
        d0 += _advance_cell(ps, c, alpha, vecs)
    return (d0 + d1) + (d2 + d3)


@nb.njit(cache=True)
def _residual(ps, inv, m, rh):
    """max |r| of A's residual r = P rh."""
    lo, e = ps.lo, ps.e
    big = 0.0
    for c in range(m):
        big = max(big, abs(e[c] * rh[c] - _lower(rh, lo, c, inv)))
    return big


@nb.njit(cache=True)
def _absmax(a, m):
    out = 0.0
    for i in range(m):
        out = max(out, abs(a[i]))
    return out


@nb.njit(cache=True)
def pcg(ps, h, m, rhs, x):
    """Solve A x = rhs on the m unknowns by MIC(0)-preconditioned CG (Bridson, Fig. 5.4) from
    the guess in x, to max |r| <= PCG_TOL max |rhs|; h (3,) the cell sizes [m]. Returns the
    iterations used.

    With M = P E^-1 P^T, P = E + L (L the strict lower part of A), this is CG on B = P^-1 A
    P^-T with the diagonal preconditioner E, B p = t + P^-1 (p - K t), t = P^-T p, K = 2 E -
    D (Eisenstat 1981, "Efficient implementation of a class of preconditioned conjugate
    gradient methods", SIAM J. Sci. Stat. Comput. 2(1)): the same iterates as PCG on A in
    exact arithmetic, without a product with A per iteration. x follows as x += alpha t; the
    residual tested is A's, r = P rh (rh: B's)."""
    inv = (1.0 / (h[0] * h[0]), 1.0 / (h[1] * h[1]), 1.0 / (h[2] * h[2]))
    vec = ps.vec
    rh, p, t, vp = vec[0], vec[1], vec[2], vec[3]
    x[m] = 0.0  # the dummy unknown, in the vectors gathered from
    rh[m] = 0.0
    t[m] = 0.0
    vp[m] = 0.0
    scale = _absmax(rhs, m)
    if scale == 0.0:
        x[:m] = 0.0
        return 0
    _apply(ps, inv, m, x, rh)
    for c in range(m):
        rh[c] = rhs[c] - rh[c]
    big = _absmax(rh, m)
    tol = PCG_TOL * scale
    if big <= tol:
        return 0
    _forward(ps, inv, m, rh, rh)
    e = ps.e
    sigma = 0.0
    for c in range(m):
        sigma += e[c] * rh[c] * rh[c]
    # max |r| costs a pass of its own; it is computed only once sigma = rh . E rh, scaled by
    # the ratio max |r|^2 / sigma of the last time it was, says it may be within CHECK_MARGIN
    # of the tolerance. The decision to stop is always made on max |r| itself.
    ratio = big * big / sigma if sigma > 0.0 else 0.0
    p[:m] = 0.0
    beta = 0.0
    for it in range(1, PCG_MAX_ITER + 1):
        _direction(ps, inv, m, beta, (rh, p, t))
        denom = _image(ps, inv, m, (p, t, vp))
        if denom == 0.0:
            return it
        sigma_new = _advance(ps, m, sigma / denom, (x, rh, t, vp))
        if ratio * sigma_new <= (CHECK_MARGIN * tol) ** 2:
            big = _residual(ps, inv, m, rh)
            if big <= tol:
                return it
            ratio = big * big / sigma_new if sigma_new > 0.0 else 0.0
        beta = sigma_new / sigma
        sigma = sigma_new
    return PCG_MAX_ITER


@nb.njit(cache=True)
def solve_pressure(phi, h, rhs, q, warm, ps):
    """q on the grid [m^2/s] from -lap q = rhs on the fluid cells (phi < 0; q = 0 elsewhere),
    starting from warm times the last solve's q (warm = dt / dt_prev; 0: from zero); h (3,)
    the cell sizes [m]; ps the solve's arrays (Pressure), which also record where q is
    nonzero. Returns (iterations, fluid cells)."""
    m = number_cells(phi, ps)
    build_matrix(phi, h, ps, m)
    mic_precon(h, ps, m)
    b = ps.vec[4]
    x = ps.vec[5]
    order = ps.order
    qf = q.ravel()
    rf = rhs.ravel()
    for c in range(m):
        g = order[c]
        b[c] = rf[g]
        x[c] = warm * qf[g]
    its = pcg(ps, h, m, b, x)
    flat = ps.flat
    for c in range(ps.count[0]):
        qf[flat[c]] = 0.0
    for c in range(m):
        qf[order[c]] = x[c]
        flat[c] = order[c]
    ps.count[0] = m
    return its, m
