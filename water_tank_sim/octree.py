"""Pointerless multi-level (loose) linear octree for neighbour search with mixed radii."""
# Method. Positions are quantised to 21-bit integer coordinates q in a cube around the domain
# and interleaved into 63-bit Morton codes; a cell at level L (2**L cells per axis) is the code
# prefix code >> 3*(21 - L). Every particle lives at ONE level, the finest whose cell edge is
# >= its search diameter 2 r + extra (plus _SLACK units), so a few huge particles never inflate
# the cells of the many small ones. Particles are sorted by (level, prefix at their level,
# index): each level is a contiguous segment of sorted keys, each occupied cell ("group") a
# run in it, and the order is fully deterministic. The cube is stretched (< 2x, _scale) so the
# smallest particles' cells are just wider than their search diameter.
#
# Every pair is tested from both ends, so each CSR row is complete on its own (rows are built
# in parallel per group, no atomics; the result does not depend on the thread count). For a
# group and each occupied level L, the <= 27 cells around it at the coarser of the two levels
# (or a little finer, up to _SPAN per axis) are looked up as Morton-aligned blocks that are
# single key runs; a finer level's particles below a cell are one run, since a finer cell's
# prefix is its coarser ancestor. The enumerated cells always cover the quantised reach box,
# so correctness never depends on the level choice. Candidates are tested with the brute
# force's float expression: results match it exactly and are symmetric bit for bit.
#
# Cell look-up: a dense prefix-count table per level (the first sorted index of every key)
# where the level's key space is small; a binary search on the sorted keys elsewhere.
# Output: a count pass sizes the rows and remembers which blocks held hits (hmask); a fill
# pass rescans only those, assembles each group's rows in a small buffer, sorts each row and
# copies it into the preallocated CSR arrays.
from __future__ import annotations

import operator
from typing import NamedTuple

import numba as nb
import numpy as np

from . import cellgrid
from .cellgrid import sort_small as _sort_small

_BITS = 21                      # bits per axis of the quantised coordinates
_QMAX = (1 << _BITS) - 1        # largest quantised coordinate
_FINEST = _BITS - 1             # finest level a particle is assigned to (cells >= 2 units)
_NLEV = _FINEST + 1             # levels 0 .. _FINEST
_SLACK = 4.0                    # quantisation units added to the diameter when picking a level
_REACH_CAP = 1 << (_BITS + 1)   # reach beyond the whole cube, in units (avoids int overflow)
_DENSE_MIN = 4096               # a level gets a dense table if 8**L <= this + ...
_DENSE_PER_PARTICLE = 4         # ... this many keys per particle (bounds its memory)
_SPAN = 4                       # cells per axis when a coarse group searches a finer level
_RANK_SORT = 16                 # rows up to this long are sorted by rank placement
_PRUNE_RUN = 16                 # runs longer than this are tested against each particle's reach
# Near-uniform radii go to the single-level cell grid (cellgrid.py), faster than the general
# tree for that case (docs/decisions.md); False forces the tree (tests run both).
GRID = True


@nb.njit(cache=True)
def _spread(v):
    """Spread the low 21 bits of v so that bit k moves to bit 3k (Morton interleave)."""
    v &= 0x1FFFFF
    v = (v | (v << 32)) & 0x1F00000000FFFF
    v = (v | (v << 16)) & 0x1F0000FF0000FF
    v = (v | (v << 8)) & 0x100F00F00F00F00F
    v = (v | (v << 4)) & 0x10C30C30C30C30C3
    v = (v | (v << 2)) & 0x1249249249249249
    return v


@nb.njit(cache=True)
def _reach_units(reach, scale):
    """Half-width of a search box in quantised units: floor(reach*scale) + 2 covers the floor in
    the quantisation of both ends plus rounding (both << 1 unit), so every particle closer than
    `reach` along an axis has |q_i - q_j| <= the result."""
    v = reach * scale
    if v >= _REACH_CAP:
        return np.int64(_REACH_CAP)
    return np.int64(v) + 2


@nb.njit(cache=True)
def _lower_bound(keys, a, b, v):
    """First index t in [a, b) with keys[t] >= v (b if none); keys[a:b] ascending."""
    while a < b:
        m = (a + b) >> 1
        if keys[m] < v:
            a = m + 1
        else:
            b = m
    return a


@nb.njit(cache=True)
def _scan(p, r):
    """One pass over the live inputs: (first bad position row or -1, first bad radius or -1,
    lo (3,), hi (3,), min radius, max radius)."""
    # Fast path: bounds in registers and no branch per value; a non-finite value turns the
    # sum of v * 0 into NaN (a negative radius shows in rmin), and only then does the slow
    # loop below look for the first bad row.
    x0 = y0 = z0 = rmin = np.inf
    x1 = y1 = z1 = -np.inf
    rmax = 0.0
    acc = 0.0
    for i in range(p.shape[0]):
        x = p[i, 0]
        y = p[i, 1]
        z = p[i, 2]
        v = r[i]
        acc += (x + y + z + v) * 0.0
        x0 = min(x0, x)
        x1 = max(x1, x)
        y0 = min(y0, y)
        y1 = max(y1, y)
        z0 = min(z0, z)
        z1 = max(z1, z)
        rmin = min(rmin, v)
        rmax = max(rmax, v)
    if acc == 0.0 and not rmin < 0.0:
        return -1, -1, np.array([x0, y0, z0]), np.array([x1, y1, z1]), rmin, rmax
    bad_p = -1
    bad_r = -1
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    rmin = np.inf
    rmax = 0.0
    for i in range(p.shape[0]):
        for a in range(3):
            v = p[i, a]
            if not np.isfinite(v):
                if bad_p < 0:
                    bad_p = i
            else:
                lo[a] = min(lo[a], v)
                hi[a] = max(hi[a], v)
        v = r[i]
        if not (np.isfinite(v) and v >= 0.0):
            if bad_r < 0:
                bad_r = i
        else:
            rmin = min(rmin, v)
            rmax = max(rmax, v)
    return bad_p, bad_r, lo, hi, rmin, rmax


@nb.njit(cache=True)
def _quant1(x, lo, scale):
    """Quantised coordinate of x in [0, _QMAX].  Clamping is 1-Lipschitz and monotone, so points
    on or outside the box stay correct (only less efficient)."""
    t = (x - lo) * scale
    if t <= 0.0:
        return np.int64(0)
    if t >= _QMAX:
        return np.int64(_QMAX)
    return np.int64(t)


@nb.njit(cache=True)
def _level(radius, extra, scale):
    """Finest level whose cell edge (in units) is >= the search diameter plus the slack."""
    need = (2.0 * radius + extra) * scale + _SLACK
    level = _FINEST
    width = 2.0  # cell edge at _FINEST, in units
    while level > 0 and width < need:
        level -= 1
        width *= 2.0
    return level


class Packing(NamedTuple):
    """How _quantize writes: pack into one int64 (level << lshift | key << ibits | index)."""

    pack: bool
    lshift: int
    ibits: int


class Keys(NamedTuple):
    """_quantize's outputs: comp (packed) or lev and key (unpacked), int64 (n,) each."""

    comp: np.ndarray
    lev: np.ndarray
    key: np.ndarray


class Tree(NamedTuple):
    """The multi-level octree (_build): particles sorted by (level, key): spr (n, 4) x, y, z,
    r [m]; sq (n, 3) int32 quantised coordinates; skey, slev, sidx (n,) key, level, original
    index; gstart (groups + 1,) first slot of each occupied cell; levs the occupied levels;
    lstart (levels + 1,) first slot per level; lrmax (levels,) largest radius per level [m];
    dtab, doff dense per-level start tables (doff -1: none); extra [m]; scale [1/m]."""

    spr: np.ndarray
    sq: np.ndarray
    skey: np.ndarray
    slev: np.ndarray
    sidx: np.ndarray
    gstart: np.ndarray
    levs: np.ndarray
    lstart: np.ndarray
    lrmax: np.ndarray
    dtab: np.ndarray
    doff: np.ndarray
    extra: float
    scale: float


@nb.njit(parallel=True, cache=True)
def _quantize(pos, radius, extra, lo, scale, packing, out):
    """Level and Morton key (at its own level) of every particle.

    packing: Packing. With pack, out.comp = level << lshift | key << ibits | index (a
    unique, sortable int64); otherwise out.lev and out.key are written separately (the rare
    case where they do not fit). out: Keys.
    """
    pack = packing.pack
    lshift = packing.lshift
    ibits = packing.ibits
    comp = out.comp
    lev = out.lev
    key = out.key
    n = pos.shape[0]
    for i in nb.prange(n):
        level = _level(radius[i], extra, scale)
        code = (_spread(_quant1(pos[i, 0], lo[0], scale))
                | (_spread(_quant1(pos[i, 1], lo[1], scale)) << 1)
                | (_spread(_quant1(pos[i, 2], lo[2], scale)) << 2))
        k = code >> (3 * (_BITS - level))
        if pack:
            comp[i] = (np.int64(level) << lshift) | (k << ibits) | i
        else:
            lev[i] = level
            key[i] = k


@nb.njit(parallel=True, cache=True)
def _gather(pos, radius, lo, scale, sidx, spr, sq):
    """Copy positions and radii into sorted order (x, y, z, r packed for the inner loop) and
    requantise them there: sequential writes, and only pos/radius are read at random."""
    n = sidx.shape[0]
    for s in nb.prange(n):
        i = sidx[s]
        for a in range(3):
            x = pos[i, a]
            spr[s, a] = x
            sq[s, a] = _quant1(x, lo[a], scale)
        spr[s, 3] = radius[i]


@nb.njit(cache=True, inline='always')
def _group_box(sq, spr, g0, g1):
    """Tight bounding box (qx0, qx1, qy0, qy1, qz0, qz1) of the quantised points of sorted
    slots g0..g1 and their largest radius [m]."""
    qx0 = qx1 = sq[g0, 0]
    qy0 = qy1 = sq[g0, 1]
    qz0 = qz1 = sq[g0, 2]
    rg = spr[g0, 3]
    for s in range(g0 + 1, g1):
        qx0 = min(qx0, sq[s, 0])
        qx1 = max(qx1, sq[s, 0])
        qy0 = min(qy0, sq[s, 1])
        qy1 = max(qy1, sq[s, 1])
        qz0 = min(qz0, sq[s, 2])
        qz1 = max(qz1, sq[s, 2])
        rg = max(rg, spr[s, 3])
    return qx0, qx1, qy0, qy1, qz0, qz1, rg


@nb.njit(cache=True, inline='always')
def _emit_rows(gbuf, gofs, g0, g1, sidx, start, nbr):
    """Sort each row of the group assembled in gbuf[gofs[s - g0]:gofs[s - g0 + 1]] (ascending
    j) and copy it to nbr[start[i]:]."""
    for s in range(g0, g1):
        a = gofs[s - g0]
        b = gofs[s - g0 + 1]
        o = start[sidx[s]]
        if b - a <= _RANK_SORT:
            # Short row of distinct indices: place each entry at its rank.
            # Branch-free O(k^2) compares beat an insertion sort's mispredicts.
            for t in range(a, b):
                v = gbuf[t]
                rank = 0
                for u in range(a, b):
                    rank += np.int64(gbuf[u] < v)
                nbr[o + rank] = v
        else:
            _sort_small(gbuf, a, b)
            for t in range(a, b):
                nbr[o + t - a] = gbuf[t]


@nb.njit(cache=True, inline='always')
def _group_rows(gbuf, gofs, ptr, start, sidx, g0, g1):
    """Fill pass: lay the group's rows out in gbuf (row s at gofs[s - g0], its length from
    start) and point ptr[s] at its first slot; returns (gbuf, gofs), grown if too small."""
    if g1 - g0 + 1 > gofs.shape[0]:
        gofs = np.empty(2 * (g1 - g0) + 1, np.int64)
    gofs[0] = 0
    for s in range(g0, g1):
        i = sidx[s]
        ptr[s] = gofs[s - g0]       # local write position of row s
        gofs[s - g0 + 1] = gofs[s - g0] + start[i + 1] - start[i]
    if gofs[g1 - g0] > gbuf.shape[0]:
        gbuf = np.empty(2 * gofs[g1 - g0], np.int64)
    return gbuf, gofs


@nb.njit(cache=True, inline='always')
def _cell_box(gbox, rq, lx, ly):
    """The group's quantised box gbox (qx0, qx1, qy0, qy1, qz0, qz1) grown by rq units, as a
    range of cells: (lc, ax0, ax1, ay0, ay1, az0, az1), cells of level lc."""
    qx0, qx1, qy0, qy1, qz0, qz1 = gbox
    ux0 = max(qx0 - rq, 0)
    ux1 = min(qx1 + rq, _QMAX)
    uy0 = max(qy0 - rq, 0)
    uy1 = min(qy1 + rq, _QMAX)
    uz0 = max(qz0 - rq, 0)
    uz1 = min(qz1 + rq, _QMAX)
    # Cells are enumerated at the coarser of the two levels (<= 3 per axis), but a coarse
    # group searching a finer level refines that while the box still spans <= _SPAN cells per
    # axis: the prefix runs stay contiguous at any level in between, and scanning all small
    # particles in 27 big cells would cost many times their true neighbours.
    lc = min(lx, ly)
    while lc < ly:
        sh = _BITS - lc - 1
        span = max((ux1 >> sh) - (ux0 >> sh),
                   (uy1 >> sh) - (uy0 >> sh),
                   (uz1 >> sh) - (uz0 >> sh)) + 1
        if span > _SPAN:
            break
        lc += 1
    shc = _BITS - lc
    return (lc, ux0 >> shc, ux1 >> shc, uy0 >> shc, uy1 >> shc, uz0 >> shc, uz1 >> shc)


@nb.njit(cache=True, inline='always')
def _runs(tree, cbox, seg, cells, gmask, fill):
    """Look up the occupied runs of the cells cbox (_cell_box) at level seg = (ly, seg0,
    seg1) and write them to cells[m] = (t0, t1, box in units, block bit); returns m.

    The cells are visited as Morton-aligned blocks (2 cells on x, then 2x2 on x-y, then
    2x2x2) whenever the box allows: such a block is ONE contiguous key range, so one run
    replaces up to 8 short runs (fewer look-ups, fewer pruning tests and fewer mispredicted
    loop exits; 27 cells -> 14 runs). In the fill pass (fill) blocks whose bit is not in
    gmask (no hit in the count pass) are not even looked up."""
    lc, ax0, ax1, ay0, ay1, az0, az1 = cbox
    ly, seg0, seg1 = seg
    dtab = tree.dtab
    skey = tree.skey
    base = tree.doff[ly]
    shc = _BITS - lc
    k = 3 * (ly - lc)       # prefix shift from level-lc cells to level-ly keys
    m = 0
    nblock = 0
    cz = az0
    while cz <= az1:
        zl = 2 if (cz & 1) == 0 and cz < az1 else 1
        cy = ay0
        while cy <= ay1:
            yl = 2 if (cy & 1) == 0 and cy < ay1 else 1
            cx = ax0
            while cx <= ax1:
                xl = 2 if (cx & 1) == 0 and cx < ax1 else 1
                mx = xl
                my = yl if mx == 2 else 1
                mz = zl if my == 2 else 1
                nb_ = mx * my * mz
                for oz in range(0, zl, mz):
                    bz = cz + oz
                    kz = _spread(bz) << 2
                    for oy in range(0, yl, my):
                        by = cy + oy
                        kyz = kz | (_spread(by) << 1)
                        for ox in range(0, xl, mx):
                            bx = cx + ox
                            c = kyz | _spread(bx)
                            bit = np.int64(1) << min(nblock, 30)  # >= 30 share
                            nblock += 1
                            if fill and (gmask & bit) == 0:
                                continue
                            if base >= 0:
                                t0 = dtab[base + (c << k)]
                                t1 = dtab[base + ((c + nb_) << k)]
                            else:
                                t0 = _lower_bound(skey, seg0, seg1, c << k)
                                t1 = _lower_bound(skey, t0, seg1, (c + nb_) << k)
                            if t0 < t1:
                                cells[m, 0] = t0
                                cells[m, 1] = t1
                                cells[m, 2] = bx << shc
                                cells[m, 3] = ((bx + mx) << shc) - 1
                                cells[m, 4] = by << shc
                                cells[m, 5] = ((by + my) << shc) - 1
                                cells[m, 6] = bz << shc
                                cells[m, 7] = ((bz + mz) << shc) - 1
                                cells[m, 8] = bit
                                m += 1
                cx += xl
            cy += yl
        cz += zl
    return m


@nb.njit(cache=True, inline='always')
def _count_row(tree, cells, m, s, ry, upper, p, mask):
    """Count pass: add the hits of sorted slot s in the m runs of cells to p, and the bits of
    the runs that held any to mask; returns (p, mask)."""
    spr = tree.spr
    sq = tree.sq
    sidx = tree.sidx
    extra = tree.extra
    i = sidx[s]
    sx = sq[s, 0]
    sy = sq[s, 1]
    sz = sq[s, 2]
    xs = spr[s, 0]
    ys = spr[s, 1]
    zs = spr[s, 2]
    rsr = spr[s, 3]
    rs = _reach_units(rsr + ry, tree.scale)
    rs2 = rs * rs
    for c in range(m):
        if cells[c, 1] - cells[c, 0] > _PRUNE_RUN:
            # Skip a long run farther than this particle's own reach (quantised point-to-box
            # distance, one unit of slack per axis for the floor).  Short runs are cheaper to
            # scan than to test.
            gx = max(max(cells[c, 2] - sx, sx - cells[c, 3]) - 1, 0)
            gy = max(max(cells[c, 4] - sy, sy - cells[c, 5]) - 1, 0)
            gz = max(max(cells[c, 6] - sz, sz - cells[c, 7]) - 1, 0)
            if gx * gx + gy * gy + gz * gz > rs2:
                continue
        p0 = p
        for t in range(cells[c, 0], cells[c, 1]):
            dx = xs - spr[t, 0]
            dy = ys - spr[t, 1]
            dz = zs - spr[t, 2]
            rr = rsr + spr[t, 3] + extra
            ok = (sidx[t] > i) if upper else (t != s)
            # Branch-free: the hit test is unpredictable (~10 % true), so it is added as 0/1
            # instead of branched on.
            hit = (dx * dx + dy * dy + dz * dz < rr * rr) & ok
            p += np.int64(hit)
        if p > p0:
            mask |= cells[c, 8]
    return p, mask


@nb.njit(cache=True, inline='always')
def _fill_row(tree, cells, m, s, upper, mask, p, pend, gbuf):
    """Fill pass: write the neighbours of sorted slot s found in the runs of cells whose bit
    is in mask to gbuf[p:pend]; returns the next free slot."""
    spr = tree.spr
    sidx = tree.sidx
    extra = tree.extra
    i = sidx[s]
    xs = spr[s, 0]
    ys = spr[s, 1]
    zs = spr[s, 2]
    rsr = spr[s, 3]
    for c in range(m):
        # Only the runs that had hits in the count pass are rescanned.
        if (mask & cells[c, 8]) == 0:
            continue
        for t in range(cells[c, 0], cells[c, 1]):
            dx = xs - spr[t, 0]
            dy = ys - spr[t, 1]
            dz = zs - spr[t, 2]
            # Same expression order as brute_force_pairs and as row j, so the test is
            # exactly symmetric.
            rr = rsr + spr[t, 3] + extra
            j = sidx[t]
            ok = (j > i) if upper else (t != s)
            hit = (dx * dx + dy * dy + dz * dz < rr * rr) & ok
            # Branch-free: a miss only writes the next free slot of the SAME row, which a
            # later hit overwrites; a full row is never written past its end.
            if p < pend:
                gbuf[p] = j
            p += np.int64(hit)
    return p


@nb.njit(parallel=True, cache=True)
def _rows(tree, upper, fill, ptr, start, nbr, hmask):
    """Count (fill=False) or write (fill=True) every particle's neighbour row of the Tree.

    ptr is indexed in sorted order: in the count pass it starts at 0 and ends as the row length;
    in the fill pass it is scratch, and each finished row is sorted (ascending j) and copied to
    nbr[start[i]:start[i + 1]].  hmask[s, li] (sorted order, per searched level) is a
    bit set of the cell blocks that held hits: written by the count pass, it lets the fill pass
    look up and rescan only those.  upper=True keeps only j > i.  Each group (occupied cell)
    only touches the rows of its own particles, so the prange is race-free and the result does
    not depend on the thread count.
    """
    spr = tree.spr
    sq = tree.sq
    slev = tree.slev
    sidx = tree.sidx
    gstart = tree.gstart
    levs = tree.levs
    lstart = tree.lstart
    lrmax = tree.lrmax
    extra = tree.extra
    scale = tree.scale
    ngroup = gstart.shape[0] - 1
    # Groups are handed out in chunks so that the per-thread scratch (the looked-up neighbour
    # cells of one group) is allocated once per chunk, not once per group.
    nchunk = min(ngroup, 1024)
    for ch in nb.prange(nchunk):
        cells = np.empty((_SPAN ** 3, 9), np.int64)  # t0, t1, box, block number of each run
        # Fill pass: the group's rows are assembled in this small (L1-resident) buffer, then
        # sorted and copied out once per row, instead of many scattered stores into nbr.
        gbuf = np.empty(256, np.int64)
        gofs = np.empty(65, np.int64)
        for g in range(ngroup * ch // nchunk, ngroup * (ch + 1) // nchunk):
            g0 = gstart[g]
            g1 = gstart[g + 1]
            lx = slev[g0]
            if fill:
                gbuf, gofs = _group_rows(gbuf, gofs, ptr, start, sidx, g0, g1)
            qx0, qx1, qy0, qy1, qz0, qz1, rg = _group_box(sq, spr, g0, g1)
            for li in range(levs.shape[0]):
                ly = levs[li]
                ry = lrmax[ly] + extra
                rq = _reach_units(rg + ry, scale)
                cbox = _cell_box((qx0, qx1, qy0, qy1, qz0, qz1), rq, lx, ly)
                ncell = ((cbox[2] - cbox[1] + 1) * (cbox[4] - cbox[3] + 1)
                         * (cbox[6] - cbox[5] + 1))
                if ncell > cells.shape[0]:
                    # The level choices bound this by _SPAN**3; stay correct regardless.
                    cells = np.empty((ncell, 9), np.int64)
                gmask = 0
                if fill:
                    # Blocks where no particle of the group had a hit are not even looked up.
                    for s in range(g0, g1):
                        gmask |= hmask[s, li]
                    if gmask == 0:
                        continue
                m = _runs(tree, cbox, (ly, lstart[ly], lstart[ly + 1]), cells, gmask, fill)
                if m == 0:
                    continue
                for s in range(g0, g1):
                    if fill:
                        ptr[s] = _fill_row(tree, cells, m, s, upper, hmask[s, li], ptr[s],
                                           gofs[s - g0 + 1], gbuf)
                    else:
                        p, mask = _count_row(tree, cells, m, s, ry, upper, ptr[s],
                                             hmask[s, li])
                        hmask[s, li] = mask
                        ptr[s] = p
            if fill:
                _emit_rows(gbuf, gofs, g0, g1, sidx, start, nbr)


def _as_float_array(name, a):
    """np.asarray(a, float64) with a ValueError (not TypeError) for non-numeric input."""
    try:
        return np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        msg = f'{name} must be a numeric array, got {type(a).__name__}: {exc}'
        raise ValueError(msg) from None


def _prepare(pos, radius, n, extra, lo, hi):
    """Validate and coerce the inputs once, so the kernels only ever see one type signature.

    Returns:
        (p, r, n, extra, lo, scale, rmin, top, rmax): (n, 3) and (n,) contiguous float64
        copies/views of the live particles, n as int, extra as float, lo (3,) float64, the
        quantisation scale [units/m], the smallest radius [m], the upper corner of the box
        and the points (3,) [m] and the largest radius [m] (from the same scan).
    """
    try:
        n = operator.index(n)
    except TypeError:
        msg = f'n must be an integer, got {type(n).__name__}'
        raise ValueError(msg) from None
    if n < 0:
        msg = f'n must be >= 0, got {n}'
        raise ValueError(msg)
    pos = _as_float_array('pos', pos)
    if pos.ndim != 2 or pos.shape[1] != 3:
        msg = f'pos must have shape (>=n, 3), got {pos.shape}'
        raise ValueError(msg)
    if pos.shape[0] < n:
        msg = f'pos has {pos.shape[0]} rows but n = {n}'
        raise ValueError(msg)
    radius = _as_float_array('radius', radius)
    if radius.ndim == 0:
        # A scalar radius (e.g. h/2 for a fixed smoothing length) applies to every particle.
        radius = np.full(n, float(radius))
    if radius.ndim != 1:
        msg = f'radius must have shape (>=n,) or be a scalar, got {radius.shape}'
        raise ValueError(msg)
    if radius.shape[0] < n:
        msg = f'radius has {radius.shape[0]} entries but n = {n}'
        raise ValueError(msg)
    try:
        extra = float(extra)
    except (TypeError, ValueError):
        msg = f'extra must be a float, got {type(extra).__name__}'
        raise ValueError(msg) from None
    if not np.isfinite(extra) or extra < 0.0:
        msg = f'extra must be finite and >= 0, got {extra}'
        raise ValueError(msg)
    p = np.ascontiguousarray(pos[:n])
    r = np.ascontiguousarray(radius[:n])
    bad_p, bad_r, plo, phi, rmin, rmax = _scan(p, r)
    if bad_p >= 0:
        msg = f'pos must be finite; particle {bad_p} is {p[bad_p].tolist()}'
        raise ValueError(msg)
    if bad_r >= 0:
        msg = f'radius must be finite and >= 0; particle {bad_r} has radius {r[bad_r]}'
        raise ValueError(msg)
    if n == 0:
        plo, phi = np.zeros(3), np.ones(3)
    box = []
    for name, b, default in (('lo', lo, plo), ('hi', hi, phi)):
        b = default if b is None else _as_float_array(name, b)
        if b.shape != (3,) or not np.isfinite(b).all():
            msg = f'{name} must be a finite (3,) array, got {b!r}'
            raise ValueError(msg)
        box.append(np.ascontiguousarray(b))
    lo, hi = box
    if (hi < lo).any():
        msg = f'hi must be >= lo on every axis, got lo={lo.tolist()} hi={hi.tolist()}'
        raise ValueError(msg)
    scale = _scale(float((hi - lo).max()), 2.0 * rmin + extra)
    return p, r, n, extra, lo, scale, rmin, np.maximum(hi, phi), rmax


def _scale(extent, dref):
    """Quantisation scale [units/m] of the cube [lo, lo + side)^3 that holds the domain.

    One cubic cell size per level keeps the code a plain bit interleave.  The side is not just
    the extent: it is stretched (by < 2x) so that the smallest search diameter dref = 2 r_min +
    extra is just below a power-of-two cell size.  Otherwise the cells of the (usually
    dominant) small particles would be anywhere between 1x and 2x their diameter, and the 27
    cells would hold up to 8x more candidates than needed.  A degenerate box (one point,
    coincident points) gets an arbitrary positive side.
    """
    side = extent
    if 0.0 < side < np.inf and 0.0 < dref < np.inf:
        lref = max(0, int(np.ceil(np.log2(side / dref))))
        if dref * 2.0 ** lref < side:       # log2 rounding
            lref += 1
        if lref <= 16:
            # Slack of 8 units per cell: the level rule needs d*scale + _SLACK <= cell width.
            side = max(side, dref * 2.0 ** lref * (1.0 + 8.0 * 2.0 ** (lref - _BITS)))
    scale = float(1 << _BITS) / side if side > 0.0 else 0.0
    if not np.isfinite(scale) or scale <= 0.0:
        scale = float(1 << _BITS)
    return scale


def _build(p, r, n, extra, lo, scale, rmin):
    """Sort the particles into the multi-level octree (n >= 2); returns the kernel arguments."""
    # The level only decreases with the radius, so the smallest radius gives the finest level.
    lmax = _level(rmin, extra, scale)
    ibits = max(1, (n - 1).bit_length())
    lshift = 3 * lmax + ibits
    pack = lshift + 5 <= 63
    if pack:
        # (level, key, index) packed into one unique int64 (5 level bits, 3*lmax key bits):
        # a plain np.sort of it is several times faster than a stable argsort, and the order
        # is fully determined, the index breaking ties.
        comp = np.empty(n, np.int64)
        _quantize(p, r, extra, lo, scale, Packing(True, lshift, ibits),
                  Keys(comp, comp[:0], comp[:0]))
        comp.sort()
        sidx = comp & ((1 << ibits) - 1)
        slev = comp >> lshift
        skey = (comp >> ibits) & ((1 << (3 * lmax)) - 1)
    else:
        lev = np.empty(n, np.int64)
        key = np.empty(n, np.int64)
        _quantize(p, r, extra, lo, scale, Packing(False, lshift, ibits), Keys(lev[:0], lev, key))
        sidx = np.lexsort((np.arange(n), key, lev)).astype(np.int64)
        slev = lev[sidx]
        skey = key[sidx]
    spr = np.empty((n, 4), np.float64)
    sq = np.empty((n, 3), np.int32)         # quantised coordinates < 2**21
    _gather(p, r, lo, scale, sidx, spr, sq)
    lstart = np.searchsorted(slev, np.arange(_NLEV + 1)).astype(np.int64)
    lrmax = np.zeros(_NLEV, np.float64)
    doff = np.full(_NLEV, -1, np.int64)
    tables = []
    ntab = 0
    # int32 halves the table's cache footprint (start indices < n); int64 only for huge n.
    tab_type = np.int32 if n < 2 ** 31 else np.int64
    budget = _DENSE_PER_PARTICLE * n + _DENSE_MIN
    levs = []
    for level in range(_NLEV):
        a, b = int(lstart[level]), int(lstart[level + 1])
        if a == b:
            continue
        levs.append(level)
        lrmax[level] = spr[a:b, 3].max()
        nkey = 1 << (3 * level)
        if nkey <= budget:
            tab = np.empty(nkey + 1, tab_type)
            tab[0] = a
            np.cumsum(np.bincount(skey[a:b], minlength=nkey), out=tab[1:])
            tab[1:] += a
            doff[level] = ntab
            ntab += nkey + 1
            tables.append(tab)
    dtab = np.concatenate(tables) if tables else np.zeros(1, tab_type)
    # Groups = runs of equal (level, key), i.e. the occupied cells.
    change = np.flatnonzero((skey[1:] != skey[:-1]) | (slev[1:] != slev[:-1])) + 1
    gstart = np.concatenate(([0], change, [n])).astype(np.int64)
    return Tree(spr, sq, skey, slev, sidx, gstart, np.asarray(levs, np.int64), lstart, lrmax,
                dtab, doff, extra, scale)


def _grid_plan(n, extra, lo, top, rmin, rmax):
    """The uniform grid's (lo, cs, dims, r_equal) when the radii are near-uniform and the box
    is not too sparse for a dense cell table; else None (the multi-level octree). r_equal is
    the common radius when all are equal, else -1."""
    if n < 2 or not GRID:
        return None
    dmin = 2.0 * rmin + extra
    dmax = 2.0 * rmax + extra
    if not dmax <= cellgrid.GRID_RADIUS_RATIO * dmin:
        return None
    plan = cellgrid.grid_dims(lo, top, dmax, n)
    return None if plan is None else (lo, *plan, rmin if rmin == rmax else -1.0)


def _csr(pos, radius, n, extra, lo, hi, upper):
    """Shared driver of neighbor_csr (upper=False) and pairs (upper=True)."""
    p, r, n, extra, lo, scale, rmin, top, rmax = _prepare(pos, radius, n, extra, lo, hi)
    if n < 2:
        return np.zeros(n + 1, np.int64), np.zeros(0, np.int64)
    plan = _grid_plan(n, extra, lo, top, rmin, rmax)
    if plan is not None:
        if upper:
            pi, pj = cellgrid.grid_pairs(p, r, extra, *plan, sort=True)
            start = np.zeros(n + 1, np.int64)
            np.cumsum(np.bincount(pi, minlength=n), out=start[1:])
            return start, pj
        return cellgrid.grid_csr(p, r, extra, *plan)
    tree = _build(p, r, n, extra, lo, scale, rmin)
    sidx = tree.sidx
    ptr = np.zeros(n, np.int64)
    start = np.zeros(n + 1, np.int64)
    hmask = np.zeros((n, tree.levs.shape[0]), np.int32)
    _rows(tree, upper, False, ptr, start, start[:0], hmask)
    cnt = np.empty(n, np.int64)
    cnt[sidx] = ptr
    np.cumsum(cnt, out=start[1:])
    nbr = np.empty(int(start[n]), np.int64)
    _rows(tree, upper, True, ptr, start, nbr, hmask)
    return start, nbr


def neighbor_csr(pos, radius, n, extra=0.0, lo=None, hi=None):
    """Neighbour lists (CSR) of all particle pairs closer than the sum of their radii plus extra.

    Args:
        pos: (>=n, 3) float64 particle centres [m]; only the first n rows are used.
        radius: (>=n,) float64 particle radii [m] (mixed radii allowed, all >= 0); a scalar is
            broadcast to all particles.
        n: number of live particles.
        extra: float >= 0 added to r_i + r_j [m] (a contact skin, or use radius=h/2 for a
            fixed smoothing length h).
        lo, hi: optional (3,) bounding box of the domain [m]; computed from the points when
            None.  Points outside it are still handled correctly (only less efficiently).

    Returns:
        (start, nbr): start is (n+1,) int64, nbr is (start[n],) int64. For each i,
        nbr[start[i]:start[i+1]] lists every j != i with |pos_i - pos_j| < radius_i + radius_j
        + extra, in ascending j.  Symmetric: j in row i  <=>  i in row j.  The test is done
        as dx*dx + dy*dy + dz*dz < (r_i + r_j + extra)**2.

    Raises:
        ValueError: wrong shapes, n out of range, negative or non-finite radius, non-finite
            positions, negative extra, or an invalid box.
    """
    return _csr(pos, radius, n, extra, lo, hi, False)


def pairs(pos, radius, n, extra=0.0, lo=None, hi=None, sort=True):
    """Unique pairs (i < j) with the same criterion: (pi, pj) int64 arrays, sorted by (i, j).

    Args and Raises are as for neighbor_csr; with ``sort=False`` the pairs come in the
    search's own deterministic order (same set, same order for the same input, any thread
    count), which saves the sort when the caller reorders them anyway.

    Returns:
        (pi, pj): (m,) int64 arrays with pi < pj, lexicographically sorted (when ``sort``).
    """
    p, r, m, ex, box_lo, _, rmin, top, rmax = _prepare(pos, radius, n, extra, lo, hi)
    plan = _grid_plan(m, ex, box_lo, top, rmin, rmax)
    if plan is not None:
        return cellgrid.grid_pairs(p, r, ex, *plan, sort=sort)
    start, nbr = _csr(pos, radius, n, extra, lo, hi, True)
    n = start.shape[0] - 1
    pi = np.repeat(np.arange(n, dtype=np.int64), np.diff(start))
    return pi, nbr


def brute_force_pairs(pos, radius, n, extra=0.0):
    """O(N^2) numpy reference for pairs(): (pi, pj) int64 sorted by (i, j); tests only, n <~ 5k.

    Args:
        pos: (>=n, 3) particle centres [m].
        radius: (>=n,) particle radii [m].
        n: number of live particles.
        extra: float >= 0 added to r_i + r_j [m].
    """
    p = np.ascontiguousarray(np.asarray(pos, np.float64)[:n])
    r = np.ascontiguousarray(np.asarray(radius, np.float64)[:n])
    extra = float(extra)
    out_i, out_j = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)]
    block = max(1, 2_000_000 // max(n, 1))
    for a in range(0, n, block):
        b = min(n, a + block)
        dx = p[a:b, None, 0] - p[None, :, 0]
        dy = p[a:b, None, 1] - p[None, :, 1]
        dz = p[a:b, None, 2] - p[None, :, 2]
        rr = r[a:b, None] + r[None, :] + extra      # same expression order as the octree
        hit = dx * dx + dy * dy + dz * dz < rr * rr
        hit &= np.arange(a, b)[:, None] < np.arange(n)[None, :]
        ii, jj = np.nonzero(hit)
        out_i.append(ii.astype(np.int64) + a)
        out_j.append(jj.astype(np.int64))
    return np.concatenate(out_i), np.concatenate(out_j)
