"""flip's particle-grid transfers: particles into the grid's frame, P2G by slabs, G2P and
advection."""

# P2G in parallel with the same bits on any number of threads (Jiang et al. 2015, Eq. (9):
# u_f = sum_p w_fp (u_p + C_p (x_f - x_p)) / sum_p w_fp). The particles are binned by their
# cell's x column into slabs of whole columns, at least two wide, cut by particle count (as
# many slabs as the occupied columns allow at two each, up to SLABS, in fours so that two
# threads split each phase evenly). A particle touches the nodes of its own column and of the
# one either side, so slabs two apart write disjoint nodes: the even slabs scatter in
# parallel, then the odd ones. Within a slab the particles go in their bin order (by column,
# then by index), so every face sums its terms in one fixed order, set by the particles
# alone. SLABS is a constant, not the thread count, for that reason.
#
# G2P is a particle's own: blocks of BLOCK particles in parallel.

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from ..cellgrid import counting_sort
from .macgrid import Faces, stencils, value, value_grad, velocity

BLOCK = 256   # particles a parallel task takes in the particle passes
BIN_BLOCK = 4096  # particles a parallel task takes in the binning pass
SLABS = 16    # P2G slabs at most (fewer where the particles fill fewer columns)


class Pose(NamedTuple):
    """The grid's pose: rot (3, 3) tank -> world and origin (3,) [m, world] its low corner,
    c + R lo."""

    rot: np.ndarray
    origin: np.ndarray


class Bins(NamedTuple):
    """The particles by slab: order (cap,) int64 particle indices, slab by slab; start
    (SLABS + 1,) int64 each slab's first position in order; box (2, 3) int64 the first and
    last cell the particles occupy per axis. Scratch: col (cap,) int64 each particle's x
    column; cstart (columns + 2,) int64 each column's first position in order (with a
    sentinel, cellgrid.counting_sort's); blockbox (blocks, 6) int64 per block of BIN_BLOCK
    particles (blocks = cap / BIN_BLOCK rounded up)."""

    order: np.ndarray
    start: np.ndarray
    box: np.ndarray
    col: np.ndarray
    cstart: np.ndarray
    blockbox: np.ndarray


def make_bins(capacity: int, columns: int) -> Bins:
    """Bins for up to ``capacity`` particles on a grid of ``columns`` x columns."""
    blocks = max(1, -(-capacity // BIN_BLOCK))
    return Bins(np.zeros(capacity, np.int64), np.zeros(SLABS + 1, np.int64),
                np.zeros((2, 3), np.int64), np.zeros(capacity, np.int64),
                np.zeros(columns + 2, np.int64), np.zeros((blocks, 6), np.int64))


class Transfer(NamedTuple):
    """G2P inputs: the projected faces, the faces before the pressure and gravity (FLIP),
    the FLIP fraction (0: APIC), the cells' q [m^2/s] and density over rest, and the factors
    (rho0 / dt, rho0) that turn them into Pa and kg/m^3."""

    new: Faces
    old: Faces
    blend: float
    q: np.ndarray
    dens: np.ndarray
    scale: tuple


class Walls(NamedTuple):
    """The box's walls as G2P keeps the particles inside them, in the grid's frame: radius
    (cap,) [m] each particle's; size (3,) [m] the box (walls at 0 and size per axis); lo (3,)
    [m, tank frame] the grid's low corner; velocity (3,) [m/s] and omega (3,) [rad/s] the tank's
    motion in tank axes (walls.clamp_inside in the tank frame: a box needs one sweep)."""

    radius: np.ndarray
    size: np.ndarray
    lo: np.ndarray
    velocity: np.ndarray
    omega: np.ndarray


class Particles(NamedTuple):
    """G2P outputs, world frame: x (cap, 3) [m], v (cap, 3) [m/s], pressure (cap,) [Pa], rho
    (cap,) [kg/m^3] (each particle's cell, nearest centre)."""

    x: np.ndarray
    v: np.ndarray
    pressure: np.ndarray
    rho: np.ndarray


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


@nb.njit(cache=True, inline='always')
def grid_point(x, q, rot, origin):
    """Particle q's centre in the grid's frame, R^T (x - c) - lo [m] (x (cap, 3) [m, world];
    rot tank -> world, origin the grid's low corner [m, world]). Every pass computes it from
    the world positions instead of keeping a copy: the passes are bound by memory traffic."""
    dx = x[q, 0] - origin[0]
    dy = x[q, 1] - origin[1]
    dz = x[q, 2] - origin[2]
    return (rot[0, 0] * dx + rot[1, 0] * dy + rot[2, 0] * dz,
            rot[0, 1] * dx + rot[1, 1] * dy + rot[2, 1] * dz,
            rot[0, 2] * dx + rot[1, 2] * dy + rot[2, 2] * dz)


@nb.njit(cache=True, inline='always')
def grid_vector(v, q, rot):
    """Particle q's velocity in tank axes, R^T v [m/s] (v (cap, 3) [m/s, world])."""
    return (rot[0, 0] * v[q, 0] + rot[1, 0] * v[q, 1] + rot[2, 0] * v[q, 2],
            rot[0, 1] * v[q, 0] + rot[1, 1] * v[q, 1] + rot[2, 1] * v[q, 2],
            rot[0, 2] * v[q, 0] + rot[1, 2] * v[q, 1] + rot[2, 2] * v[q, 2])


@nb.njit(cache=True, parallel=True)
def turn_affine(cmat, n, d):
    """The first n affine matrices from the tank axes of the last pose to this one's, C = D^T
    C D (d = D = R_old^T R_new)."""
    for q in nb.prange(n):
        _rotate_affine(cmat, q, d)


# ----------------------------------------------------------------------------- P2G
@nb.njit(cache=True)
def _count_block(b, x, n, cells, pose, out):
    """_columns for block b (serial); cells (dims, h) the grid's; out (col, blockbox)."""
    col, box = out
    dims, h = cells
    nx = dims[0]
    ny = dims[1]
    nz = dims[2]
    ix = 1.0 / h[0]
    iy = 1.0 / h[1]
    iz = 1.0 / h[2]
    lx, ly, lz = nx, ny, nz
    ux, uy, uz = -1, -1, -1
    rot, origin = pose
    for q in range(b * BIN_BLOCK, min(n, (b + 1) * BIN_BLOCK)):
        px, py, pz = grid_point(x, q, rot, origin)
        c = min(max(int(px * ix), 0), nx - 1)
        r = min(max(int(py * iy), 0), ny - 1)
        t = min(max(int(pz * iz), 0), nz - 1)
        col[q] = c
        lx = min(lx, c)
        ly = min(ly, r)
        lz = min(lz, t)
        ux = max(ux, c)
        uy = max(uy, r)
        uz = max(uz, t)
    box[b, 0] = lx
    box[b, 1] = ly
    box[b, 2] = lz
    box[b, 3] = ux
    box[b, 4] = uy
    box[b, 5] = uz


@nb.njit(cache=True, parallel=True)
def _columns(x, n, grid, pose, bins):
    """Each particle's x column (bins.col) and, per block of BIN_BLOCK particles, the first and
    last cell occupied per axis (bins.blockbox)."""
    # plain arrays and tuples of them: a parallel loop takes no named tuples
    frame = (pose.rot, pose.origin)
    cells = (grid.dims, grid.h)
    out = (bins.col, bins.blockbox)
    for b in nb.prange((n + BIN_BLOCK - 1) // BIN_BLOCK):
        _count_block(b, x, n, cells, frame, out)


@nb.njit(cache=True)
def bin_slabs(x, n, grid, pose, bins):
    """Bin the first n particles (x [m, world]; pose: the grid's, Pose) by x column of the grid
    into slabs and find the cells they occupy (bins: Bins, filled; grid: Grid); returns the
    number of slabs (1 .. SLABS). The order is the stable counting sort's (by column, then by
    index): the same on any number of threads."""
    columns = grid.dims[0]
    blocks = (n + BIN_BLOCK - 1) // BIN_BLOCK
    count = bins.cstart
    start = bins.start
    box = bins.box
    _columns(x, n, grid, pose, bins)
    counting_sort(bins.col[:n], columns, count, bins.order)
    box[0, :] = grid.dims
    box[1, :] = -1
    for b in range(blocks):
        for a in range(3):
            box[0, a] = min(box[0, a], bins.blockbox[b, a])
            box[1, a] = max(box[1, a], bins.blockbox[b, 3 + a])
    # slabs aimed at: as many as the occupied columns allow at two each, up to SLABS, in fours
    # (two threads then split each phase's slabs evenly)
    aim = min(SLABS, (box[1, 0] - box[0, 0] + 1) // 2)
    aim = aim - aim % 4 if aim >= 4 else max(aim, 1)
    # slab bounds: cut after a column once the slab holds its share and is two columns wide;
    # a last slab narrower than two joins the one before (start: positions in order)
    slabs = 0
    first = 0
    start[0] = 0
    for c in range(columns):  # count[c + 1]: the particles in columns 0 .. c
        if count[c + 1] * aim >= (slabs + 1) * n and c + 1 - first >= 2 and slabs + 1 < aim:
            slabs += 1
            start[slabs] = count[c + 1]
            first = c + 1
    if columns - first < 2 and slabs > 0:
        slabs -= 1
    slabs += 1
    start[slabs] = n
    return slabs


@nb.njit(cache=True, inline='always')
def _splat(mom, wsum, sx, sy, sz, rel, aff):
    """Add one particle's APIC terms to a component's eight nodes: mom += w (u_a + C_a . o)
    and wsum += w, o = node - particle [m]. sx, sy, sz: the stencils (i0, f, live) in the
    component's staggers; rel: (ox, oy, oz), node i0's offset from the particle per axis, and
    the cell sizes (hx, hy, hz); aff: (u_a, C_a0, C_a1, C_a2)."""
    i, fx, _ = sx
    j, fy, _ = sy
    k, fz, _ = sz
    ox, oy, oz, hx, hy, hz = rel
    ua, c0, c1, c2 = aff
    for di in range(2):
        wx = fx if di else 1.0 - fx
        vx = ua + c0 * (ox + hx if di else ox)
        for dj in range(2):
            wxy = wx * (fy if dj else 1.0 - fy)
            vxy = vx + c1 * (oy + hy if dj else oy)
            for dk in range(2):
                wt = wxy * (fz if dk else 1.0 - fz)
                val = vxy + c2 * (oz + hz if dk else oz)
                mom[i + di, j + dj, k + dk] += wt * val
                wsum[i + di, j + dj, k + dk] += wt


@nb.njit(cache=True, inline='always')
def _weight(out, sx, sy, sz):
    """Add one particle's trilinear weights to the cell-centre array's eight nodes."""
    i, fx, _ = sx
    j, fy, _ = sy
    k, fz, _ = sz
    for di in range(2):
        wx = fx if di else 1.0 - fx
        for dj in range(2):
            wxy = wx * (fy if dj else 1.0 - fy)
            out[i + di, j + dj, k] += wxy * (1.0 - fz)
            out[i + di, j + dj, k + 1] += wxy * fz


@nb.njit(cache=True)
def _p2g_slab(first, last, parts, grid, mom, wsum, weights):
    """P2G of the particles order[first:last] (serial, in that order); parts (x, v, cmat,
    order, rot, origin): world positions and velocities, the grid's pose; mom, wsum: the (u,
    v, w) face arrays; weights: the cell-centre weights."""
    x, v, cmat, order, rot, origin = parts
    h = (grid.h[0], grid.h[1], grid.h[2])  # values: see macgrid.value_grad
    inv = (1.0 / h[0], 1.0 / h[1], 1.0 / h[2])
    dims = (grid.dims[0], grid.dims[1], grid.dims[2])
    mu, mv, mw = mom
    wu, wv, ww = wsum
    for s in range(first, last):
        q = order[s]
        px, py, pz = grid_point(x, q, rot, origin)
        ux, uy, uz = grid_vector(v, q, rot)
        sx, sy, sz = stencils(inv, dims, px, py, pz)
        # node i0's offset from the particle, whole-cell and centre staggers per axis
        wx = sx[0][0] * h[0] - px
        cx = (sx[1][0] + 0.5) * h[0] - px
        wy = sy[0][0] * h[1] - py
        cy = (sy[1][0] + 0.5) * h[1] - py
        wz = sz[0][0] * h[2] - pz
        cz = (sz[1][0] + 0.5) * h[2] - pz
        _splat(mu, wu, sx[0], sy[1], sz[1], (wx, cy, cz, h[0], h[1], h[2]),
               (ux, cmat[q, 0, 0], cmat[q, 0, 1], cmat[q, 0, 2]))
        _splat(mv, wv, sx[1], sy[0], sz[1], (cx, wy, cz, h[0], h[1], h[2]),
               (uy, cmat[q, 1, 0], cmat[q, 1, 1], cmat[q, 1, 2]))
        _splat(mw, ww, sx[1], sy[1], sz[0], (cx, cy, wz, h[0], h[1], h[2]),
               (uz, cmat[q, 2, 0], cmat[q, 2, 1], cmat[q, 2, 2]))
        _weight(weights, sx[1], sy[1], sz[1])


@nb.njit(cache=True, parallel=True)
def p2g_slabs(parts, grid, pose, bins, slabs, faces, wsum, weights):
    """P2G of every binned particle: the faces' APIC momentum into ``faces`` and their weights
    into ``wsum`` (Faces, zeroed here), the cell centres' weights into ``weights``; parts (x,
    v, cmat) [m, m/s world; 1/s tank axes]; pose: the grid's (Pose); bins, slabs: from
    bin_slabs. Even slabs in parallel, then odd ones (module header)."""
    mom = (faces.u, faces.v, faces.w)
    ws = (wsum.u, wsum.v, wsum.w)
    # zeroed by x planes in one parallel loop (the u arrays have one plane more)
    for i in nb.prange(faces.u.shape[0]):
        for a in range(3):
            if i < mom[a].shape[0]:
                mom[a][i] = 0.0
                ws[a][i] = 0.0
        if i < weights.shape[0]:
            weights[i] = 0.0
    x, v, cmat = parts
    rot = pose.rot
    origin = pose.origin
    order = bins.order
    start = bins.start
    for phase in range(2):
        for t in nb.prange((slabs - phase + 1) // 2):
            s = 2 * t + phase
            _p2g_slab(start[s], start[s + 1], (x, v, cmat, order, rot, origin), grid, mom, ws,
                      weights)


# ----------------------------------------------------------------------------- G2P
@nb.njit(cache=True, inline='always')
def _contain(p, u, r, walls):
    """A centre p (3-tuple [m, grid frame]) with velocity u (3-tuple [m/s, tank axes]) into
    the box, r [m] from each wall, its velocity into a wall it was pushed onto, relative to the
    wall, removed (walls: (size, lo, velocity, omega) as Walls). Returns (p, u)."""
    size, lo, vel, om = walls
    px, py, pz = p
    ux, uy, uz = u
    for a in range(3):
        x = px if a == 0 else (py if a == 1 else pz)
        if x >= r and x <= size[a] - r:
            continue
        inward = 1.0 if x < r else -1.0
        x = r if x < r else size[a] - r
        if a == 0:
            px = x
        elif a == 1:
            py = x
        else:
            pz = x
        # the wall's velocity at the particle, v + omega x (p + lo), component a
        cx = px + lo[0]
        cy = py + lo[1]
        cz = pz + lo[2]
        if a == 0:
            wall = vel[0] + om[1] * cz - om[2] * cy
            if (ux - wall) * inward < 0.0:
                ux = wall
        elif a == 1:
            wall = vel[1] + om[2] * cx - om[0] * cz
            if (uy - wall) * inward < 0.0:
                uy = wall
        else:
            wall = vel[2] + om[0] * cy - om[1] * cx
            if (uz - wall) * inward < 0.0:
                uz = wall
    return (px, py, pz), (ux, uy, uz)


@nb.njit(cache=True)
def _g2p_block(first, last, cmat, fields, cells, pose, out, dt, walls):
    """g2p_advect for the particles first .. last - 1 (serial); fields (h, dims, new, old,
    blend): the cell sizes and counts, the (u, v, w) face arrays after and before the
    projection, the FLIP fraction; cells (q, dens, q to Pa, dens to kg/m^3); pose (rot,
    origin); out (x, v, pressure, rho), x and v read first; walls (radius, size, lo,
    velocity, omega)."""
    hs, ds, new, old, blend = fields
    nu, nv, nw = new
    ou, ov, ow = old
    qc, dens, to_pa, to_rho = cells
    rot, origin = pose
    x, v, pressure, rho = out
    h = (hs[0], hs[1], hs[2])  # values: see macgrid.value_grad
    inv = (1.0 / h[0], 1.0 / h[1], 1.0 / h[2])
    dims = (ds[0], ds[1], ds[2])
    r00, r01, r02 = rot[0, 0], rot[0, 1], rot[0, 2]
    r10, r11, r12 = rot[1, 0], rot[1, 1], rot[1, 2]
    r20, r21, r22 = rot[2, 0], rot[2, 1], rot[2, 2]
    o0, o1, o2 = origin[0], origin[1], origin[2]
    nx, ny, nz = dims
    box = (walls[1], walls[2], walls[3], walls[4])
    for q in range(first, last):
        px, py, pz = grid_point(x, q, rot, origin)
        sx, sy, sz = stencils(inv, dims, px, py, pz)
        ux, gux, guy, guz = value_grad(nu, sx[0], sy[1], sz[1], inv)
        uy, gvx, gvy, gvz = value_grad(nv, sx[1], sy[0], sz[1], inv)
        uz, gwx, gwy, gwz = value_grad(nw, sx[1], sy[1], sz[0], inv)
        if blend > 0.0:
            vx, vy, vz = grid_vector(v, q, rot)
            pu = value(ou, sx[0], sy[1], sz[1])
            pv = value(ov, sx[1], sy[0], sz[1])
            pw = value(ow, sx[1], sy[1], sz[0])
            vx = blend * (vx + ux - pu) + (1.0 - blend) * ux
            vy = blend * (vy + uy - pv) + (1.0 - blend) * uy
            vz = blend * (vz + uz - pw) + (1.0 - blend) * uz
            for a in range(3):
                for b in range(3):
                    cmat[q, a, b] = 0.0
        else:
            vx = ux
            vy = uy
            vz = uz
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
        ux, uy, uz = velocity(nu, nv, nw, inv, dims, mx, my, mz)
        pos, vel = _contain((px + dt * ux, py + dt * uy, pz + dt * uz), (vx, vy, vz),
                            walls[0][q], box)
        px, py, pz = pos
        vx, vy, vz = vel
        i = min(max(int(px * inv[0]), 0), nx - 1)
        j = min(max(int(py * inv[1]), 0), ny - 1)
        k = min(max(int(pz * inv[2]), 0), nz - 1)
        pressure[q] = qc[i, j, k] * to_pa
        rho[q] = dens[i, j, k] * to_rho
        x[q, 0] = o0 + r00 * px + r01 * py + r02 * pz
        x[q, 1] = o1 + r10 * px + r11 * py + r12 * pz
        x[q, 2] = o2 + r20 * px + r21 * py + r22 * pz
        v[q, 0] = r00 * vx + r01 * vy + r02 * vz
        v[q, 1] = r10 * vx + r11 * vy + r12 * vz
        v[q, 2] = r20 * vx + r21 * vy + r22 * vz


@nb.njit(cache=True, parallel=True)
def g2p_advect(cmat, n, grid, tr, dt, pose, out, walls):
    """G2P (APIC or FLIP blend) into the particles' velocity and cmat, then their centres
    advanced by RK2 through tr.new and kept inside the box (walls: Walls); out (Particles)
    holds the world positions and velocities on entry (read in the grid's frame at ``pose``)
    and on return; cmat (cap, 3, 3) [1/s] stays in tank axes.

    Blocks of BLOCK particles in parallel: a particle's result is its own (same bits on any
    number of threads); the loop body lives in _g2p_block because a parallel loop around it
    took Numba minutes to compile.
    """
    # plain arrays and tuples of them: a parallel loop takes no named tuples
    h = grid.h
    dims = grid.dims
    new = (tr.new.u, tr.new.v, tr.new.w)
    old = (tr.old.u, tr.old.v, tr.old.w)
    blend = tr.blend
    cells = (tr.q, tr.dens, tr.scale[0], tr.scale[1])
    frame = (pose.rot, pose.origin)
    dest = (out.x, out.v, out.pressure, out.rho)
    box = (walls.radius, walls.size, walls.lo, walls.velocity, walls.omega)
    for b in nb.prange((n + BLOCK - 1) // BLOCK):
        _g2p_block(b * BLOCK, min(n, (b + 1) * BLOCK), cmat, (h, dims, new, old, blend),
                   cells, frame, dest, dt, box)
