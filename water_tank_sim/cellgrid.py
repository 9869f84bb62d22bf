"""Uniform cell grid: the neighbour search when every particle has (nearly) the same radius."""
# Method
# ------
# This is the octree's single-level case (octree.py dispatches here when the largest search
# diameter 2 r_max + extra is within GRID_RADIUS_RATIO of the smallest), done without the
# multi-level machinery: cells of edge cs >= 2 r_max + extra over the points' bounding box,
# cell index k = (cz * ny + cy) * nx + cx (x fastest), a counting sort of the particles by k
# (stable: ties keep the index order, so the result is deterministic) into contiguous copies of
# positions (and radii, unless all are equal), and a dense table of each cell's first sorted
# particle.
#
# Pairs are found once each, from the lower end of a half shell: sorted particle a tests the
# later particles of its own cell and of the cell at +x (one contiguous run, because x is the
# fastest index), and the three x-adjacent cells of each of the rows (dy, dz) = (+1, 0),
# (-1, +1), (0, +1), (+1, +1) (one contiguous run each). Five runs, ~half the 27-cell
# candidates, every candidate read from memory that the sort made contiguous.
#
# Output: one parallel pass (over rows of cells: a cell's runs are found once for all its
# particles) tests each candidate once and writes the sorted slots of a's partners into a
# block of k slots of its own (k = twice the mean pairs of a deterministic sample, plus 8); a
# prefix sum of the counts places them, and a parallel compaction writes (i, j) with
# original indices. A particle with k or more pairs (a clump) overflowed its block and is
# searched again straight into its place. No slot is written by two threads, so the result
# does not depend on the thread count; it is the same set, in the same order, as a count
# pass followed by a fill pass (0.66-0.72x of that at 100k-1M). With equal radii no radius is
# loaded per candidate. grid_half gives the same pairs by sorted slot (the fluids' rows).
# The candidate test is the brute force's float expression, so the pair set is identical to
# it. Order: the grid's (deterministic) order, or sorted by (i, j) on request.
from __future__ import annotations

import numba as nb
import numpy as np

# The grid is used when (2 r_max + extra) <= GRID_RADIUS_RATIO * (2 r_min + extra): cells sized
# for the largest particle then hold at most ~2x the candidates the smallest would need.
GRID_RADIUS_RATIO = 1.26
# Cells beyond this many per particle (a sparse or clustered cloud in a big box) are not worth
# a dense table; the octree handles those.
GRID_CELLS_PER_PARTICLE = 8
_CELL_SLACK = 1.0 + 1e-9  # cell edge over the search diameter: float rounding of floor()


@nb.njit(cache=True, parallel=True, error_model='numpy')
def _cell_index(p, lo, inv_cs, nx, ny, nz, key):
    for i in nb.prange(p.shape[0]):
        cx = min(max(np.int64((p[i, 0] - lo[0]) * inv_cs), 0), nx - 1)
        cy = min(max(np.int64((p[i, 1] - lo[1]) * inv_cs), 0), ny - 1)
        cz = min(max(np.int64((p[i, 2] - lo[2]) * inv_cs), 0), nz - 1)
        key[i] = (cz * ny + cy) * nx + cx


@nb.njit(cache=True, error_model='numpy')
def _counting_sort(key, ncell, cstart, sidx):
    """Stable counting sort by cell: cstart (ncell + 2,) first sorted index per cell (with a
    sentinel cell past the end), sidx the original index of each sorted slot. Only the index
    is scattered here (serial); _gather_sorted copies the rest in parallel."""
    cstart[:] = 0
    n = key.shape[0]
    for i in range(n):
        cstart[key[i] + 1] += 1
    for k in range(ncell + 1):
        cstart[k + 1] += cstart[k]
    fill = cstart[:ncell].copy()
    for i in range(n):
        k = key[i]
        s = fill[k]
        fill[k] = s + 1
        sidx[s] = i


@nb.njit(cache=True, parallel=True, error_model='numpy')
def _gather_sorted(key, p, r, sidx, skey, sp, sr):
    """Contiguous copies of the keys, positions and radii in sorted order (no radii when r is
    empty: equal-radius callers)."""
    radii = r.shape[0] > 0
    for s in nb.prange(sidx.shape[0]):
        i = sidx[s]
        skey[s] = key[i]
        sp[s, 0] = p[i, 0]
        sp[s, 1] = p[i, 1]
        sp[s, 2] = p[i, 2]
        if radii:
            sr[s] = r[i]


COUNT, FILL = 0, 1  # _run modes


@nb.njit(cache=True, error_model='numpy', inline='always')
def _run(a, b0, b1, sp, sr, extra, mode, sidx, out_i, out_j, o):
    """Test sorted particle a against sorted slots [b0, b1); count or write its pairs.

    COUNT vectorises (a sum of comparisons). FILL stores each hit (a conditional store: a
    mispredicted branch for about one candidate in six); with out_i empty it stores only
    the partner, into out_j."""
    xa = sp[a, 0]
    ya = sp[a, 1]
    za = sp[a, 2]
    # Equal radii (sr empty): extra is then the whole (r + r) + extra, as the caller computed
    # it, and no radius is loaded per candidate.
    radii = sr.shape[0] > 0
    ra = sr[a] if radii else 0.0
    # Unsigned slots and candidates: Numba then skips its negative-index test on every access
    # (they come from memory, so it cannot prove them >= 0).
    lo = np.uint64(b0)
    hi = np.uint64(b1)
    if mode == FILL:
        ia = sidx[a]
        pairs = out_i.shape[0] > 0  # else only the partners, into out_j (grid_half)
        q = np.uint64(o)
        for b in range(lo, hi):
            dx = xa - sp[b, 0]
            dy = ya - sp[b, 1]
            dz = za - sp[b, 2]
            rr = ra + sr[b] + extra if radii else extra
            if dx * dx + dy * dy + dz * dz < rr * rr:
                jb = sidx[b]
                if pairs:
                    out_i[q] = min(ia, jb)
                    out_j[q] = max(ia, jb)
                else:
                    out_j[q] = jb
                q += np.uint64(1)
        o = np.int64(q)
    else:
        for b in range(lo, hi):
            dx = xa - sp[b, 0]
            dy = ya - sp[b, 1]
            dz = za - sp[b, 2]
            rr = ra + sr[b] + extra if radii else extra
            o += np.int64(dx * dx + dy * dy + dz * dz < rr * rr)
    return o


@nb.njit(cache=True, error_model='numpy', inline='always')
def _run_slots(a, b0, b1, sp, sr, extra, out, o, cap):
    """_run's test, storing every candidate's sorted slot into out[min(o, cap)] and advancing
    o on a hit, branch-free: a's own block of slots, complete while fewer hits than the block
    holds (the caller checks)."""
    xa = sp[a, 0]
    ya = sp[a, 1]
    za = sp[a, 2]
    radii = sr.shape[0] > 0  # see _run
    ra = sr[a] if radii else 0.0
    lo = np.uint64(b0)
    hi = np.uint64(b1)
    q = np.uint64(o)
    c = np.uint64(cap)
    for b in range(lo, hi):
        dx = xa - sp[b, 0]
        dy = ya - sp[b, 1]
        dz = za - sp[b, 2]
        rr = ra + sr[b] + extra if radii else extra
        out[min(q, c)] = b  # the sorted slot: _compact looks up the index of hits only
        q += np.uint64(dx * dx + dy * dy + dz * dz < rr * rr)
    return np.int64(q)


@nb.njit(cache=True, error_model='numpy', inline='always')
def _row_run(cstart, nx, ny, nz, x0, x1, ry, rz):
    """Sorted slots [lo, hi) of the cells x0..x1 of row (ry, rz); empty outside the grid."""
    if ry < 0 or ry >= ny or rz >= nz:
        return 0, 0
    base = (rz * ny + ry) * nx
    return cstart[base + x0], cstart[base + x1 + 1]


@nb.njit(cache=True, error_model='numpy')
def _shell(a, sp, sr, sidx, skey, cstart, nx, ny, nz, extra, mode, out_i, out_j, o):
    """The five half-shell runs of sorted particle a; returns o + the pairs found. For the
    sample and the overflowed blocks only (the main pass walks rows, _fill_slots): compiled
    once, with one copy of the run's loop per mode (Numba compile time)."""
    k = skey[a]
    cx = k % nx
    cy = (k // nx) % ny
    cz = k // (nx * ny)
    x0 = max(cx - 1, 0)
    x1 = min(cx + 1, nx - 1)
    # Own cell (later particles) and the +x cell: one run; then the rows (dy, dz) = (+1, 0),
    # (-1, +1), (0, +1), (+1, +1).
    runs = (a + 1, cstart[k + 2] if cx + 1 < nx else cstart[k + 1],
            *_row_run(cstart, nx, ny, nz, x0, x1, cy + 1, cz),
            *_row_run(cstart, nx, ny, nz, x0, x1, cy - 1, cz + 1),
            *_row_run(cstart, nx, ny, nz, x0, x1, cy, cz + 1),
            *_row_run(cstart, nx, ny, nz, x0, x1, cy + 1, cz + 1))
    for r in range(5):
        o = _run(a, runs[2 * r], runs[2 * r + 1], sp, sr, extra, mode, sidx, out_i, out_j, o)
    return o


@nb.njit(cache=True, parallel=True, error_model='numpy')
def _fill_slots(sp, sr, sidx, cstart, nx, ny, nz, extra, k, buf, cnt):
    """One pass that tests and writes: the sorted slots of a's partners into its block
    buf[a k : (a + 1) k] (_run_slots), cnt[a] = its pairs; a block with cnt[a] >= k is incomplete
    (see _compact). The half shell of _shell, walked by rows of cells (parallel over rows):
    a cell's runs are found once for all its particles, and no cell index is divided."""
    for row in nb.prange(ny * nz):
        cz = row // ny
        cy = row - cz * ny
        for cx in range(nx):
            kc = row * nx + cx
            a0 = cstart[kc]
            a1 = cstart[kc + 1]
            if a0 == a1:
                continue
            hi = cstart[kc + 2] if cx + 1 < nx else a1  # own cell and the +x cell
            x0 = max(cx - 1, 0)
            x1 = min(cx + 1, nx - 1)
            rows = (*_row_run(cstart, nx, ny, nz, x0, x1, cy + 1, cz),
                    *_row_run(cstart, nx, ny, nz, x0, x1, cy - 1, cz + 1),
                    *_row_run(cstart, nx, ny, nz, x0, x1, cy, cz + 1),
                    *_row_run(cstart, nx, ny, nz, x0, x1, cy + 1, cz + 1))
            for a in range(a0, a1):
                o0 = a * k
                c = o0 + k - 1
                o = _run_slots(a, a + 1, hi, sp, sr, extra, buf, o0, c)
                for r in range(4):  # one copy of the loop: a quarter of the compile time
                    o = _run_slots(a, rows[2 * r], rows[2 * r + 1], sp, sr, extra, buf, o, c)
                cnt[a] = o - o0


@nb.njit(cache=True, error_model='numpy')
def _sample_count(sp, sr, sidx, skey, cstart, nx, ny, nz, extra, stride):
    """Mean pairs per sorted particle over every stride-th one (a deterministic sample)."""
    none = np.empty(0, np.int64)
    total = 0
    m = 0
    for a in range(0, sp.shape[0], stride):
        total += _shell(a, sp, sr, sidx, skey, cstart, nx, ny, nz, extra, COUNT, none, none, 0)
        m += 1
    return total / max(m, 1)


@nb.njit(cache=True, parallel=True, error_model='numpy')
def _compact(sp, sr, sidx, skey, cstart, nx, ny, nz, extra, k, buf, cnt, offs, out_i, out_j):
    """Pairs (i < j, original indices) from the slot blocks into slots offs[a] on; a block
    that overflowed is searched again and written directly (FILL): same pairs, same order.
    With out_i empty, out_j gets only a's partners (the rows of a's half shell), as in FILL."""
    half = out_i.shape[0] == 0
    for a in nb.prange(sp.shape[0]):
        c = cnt[a]
        o = offs[a]
        if c >= k:
            _shell(a, sp, sr, sidx, skey, cstart, nx, ny, nz, extra, FILL, out_i, out_j, o)
            continue
        ia = sidx[a]
        b0 = a * k
        if half:
            for s in range(c):
                out_j[o + s] = sidx[buf[b0 + s]]
        else:
            for s in range(c):
                jb = sidx[buf[b0 + s]]
                out_i[o + s] = min(ia, jb)
                out_j[o + s] = max(ia, jb)


@nb.njit(cache=True)
def sort_small(a, lo, hi):
    """Sort a[lo:hi] in place (insertion sort for the typical short row; np.sort past 32)."""
    if hi - lo > 32:
        a[lo:hi].sort()
        return
    for k in range(lo + 1, hi):
        v = a[k]
        m = k - 1
        while m >= lo and a[m] > v:
            a[m + 1] = a[m]
            m -= 1
        a[m + 1] = v


@nb.njit(cache=True, error_model='numpy')
def _sort_pairs(pi, pj, n, out_i, out_j):
    """Pairs sorted by (i, j): a counting sort by i, then each (short) row by j."""
    start = np.zeros(n + 1, np.int64)
    for p in range(pi.shape[0]):
        start[pi[p] + 1] += 1
    for i in range(n):
        start[i + 1] += start[i]
    fill = start[:n].copy()
    for p in range(pi.shape[0]):
        i = pi[p]
        s = fill[i]
        fill[i] = s + 1
        out_j[s] = pj[p]
    for i in range(n):
        a = start[i]
        b = start[i + 1]
        for s in range(a, b):
            out_i[s] = i
        sort_small(out_j, a, b)


@nb.njit(cache=True, error_model='numpy')
def _csr_from_pairs(pi, pj, n, start, nbr):
    """Full symmetric rows from unique pairs; each row ascending."""
    start[:] = 0
    for p in range(pi.shape[0]):
        start[pi[p] + 1] += 1
        start[pj[p] + 1] += 1
    for i in range(n):
        start[i + 1] += start[i]
    fill = start[:n].copy()
    for p in range(pi.shape[0]):
        i = pi[p]
        j = pj[p]
        nbr[fill[i]] = j
        fill[i] += 1
        nbr[fill[j]] = i
        fill[j] += 1
    for i in range(n):
        sort_small(nbr, start[i], start[i + 1])


def grid_dims(plo, phi, diameter, n):
    """(cs, (nx, ny, nz)) of a grid over [plo, phi] for the search diameter, or None when it
    would need more than GRID_CELLS_PER_PARTICLE cells per particle (or the box is degenerate
    in a way the grid does not handle: diameter 0)."""
    if not (diameter > 0.0 and np.isfinite(diameter)):
        return None
    cs = diameter * _CELL_SLACK
    ext = np.maximum(np.asarray(phi) - np.asarray(plo), 0.0)
    dims = np.floor(ext / cs).astype(np.int64) + 1
    if float(np.prod(dims.astype(np.float64))) > GRID_CELLS_PER_PARTICLE * n + 4096:
        return None
    return cs, (int(dims[0]), int(dims[1]), int(dims[2]))


def grid_pairs(p, r, extra, plo, cs, dims, r_equal=-1.0, sort=True):
    """Unique pairs i < j with |p_i - p_j| < r_i + r_j + extra on a grid of edge cs >= the
    largest search diameter (validated inputs: contiguous (n, 3), (n,) float64). ``r_equal``
    >= 0: every radius is this one (the candidate test then loads no radii).

    Returns:
        (pi, pj) int64, sorted by (i, j) when ``sort``, else in the grid's deterministic order.
    """
    g = _slot_pass(p, r, extra, plo, cs, dims, r_equal)
    total = g[-1]
    pi = np.empty(total, np.int64)
    pj = np.empty(total, np.int64)
    _compact(*g[:-1], pi, pj)
    if not sort:
        return pi, pj
    si = np.empty(total, np.int64)
    sj = np.empty(total, np.int64)
    _sort_pairs(pi, pj, p.shape[0], si, sj)
    return si, sj


def _slot_pass(p, r, extra, plo, cs, dims, r_equal):
    """Sort, gather and the single test pass of grid_pairs: (sp, sr, sidx, skey, cstart, nx,
    ny, nz, extra, k, buf, cnt, offs, total), with extra the test's (see grid_pairs)."""
    n = p.shape[0]
    nx, ny, nz = dims
    ncell = nx * ny * nz
    key = np.empty(n, np.int64)
    _cell_index(p, np.asarray(plo, np.float64), 1.0 / cs, nx, ny, nz, key)
    cstart = np.empty(ncell + 2, np.int64)
    sidx = np.empty(n, np.int64)
    sp = np.empty((n, 3), np.float64)
    skey = np.empty(n, np.int64)
    _counting_sort(key, ncell, cstart, sidx)
    if r_equal >= 0.0:
        sr = np.empty(0, np.float64)
        extra = (r_equal + r_equal) + extra  # the brute force's (r_i + r_j) + extra
    else:
        sr = np.empty(n, np.float64)
    _gather_sorted(key, p, r if sr.shape[0] else sr, sidx, skey, sp, sr)
    # Test each candidate once: a's partners go to a block of k slots (k from a sample:
    # twice the mean plus 8, so blocks rarely overflow; those are searched again).
    mean = _sample_count(sp, sr, sidx, skey, cstart, nx, ny, nz, extra, max(1, n // 1024))
    k = int(2.0 * mean) + 8
    buf = np.empty(n * k, np.int32)
    cnt = np.empty(n, np.int64)
    _fill_slots(sp, sr, sidx, cstart, nx, ny, nz, extra, k, buf, cnt)
    offs = np.zeros(n, np.int64)  # exclusive prefix sum: the first slot of a's pairs
    np.cumsum(cnt[:-1], out=offs[1:])
    total = int(offs[-1] + cnt[-1])
    return sp, sr, sidx, skey, cstart, nx, ny, nz, extra, k, buf, cnt, offs, total


def grid_half(p, extra, plo, cs, dims, dtype=np.int64):
    """The half-shell pairs of equal zero-radius points (|p_a - p_b| < extra), by sorted
    slot: (sidx, offs, cnt, hj), the pairs of sorted slot a being (sidx[a], hj[q]) for q in
    [offs[a], offs[a] + cnt[a]), in the order grid_pairs finds them; hj of ``dtype``."""
    g = _slot_pass(p, np.empty(0), extra, plo, cs, dims, 0.0)
    hj = np.empty(g[-1], dtype)
    _compact(*g[:-1], hj[:0], hj)
    return g[2], g[12], g[11], hj


def grid_csr(p, r, extra, plo, cs, dims, r_equal=-1.0):
    """Neighbour rows (CSR, each row ascending) from the grid's pairs."""
    n = p.shape[0]
    pi, pj = grid_pairs(p, r, extra, plo, cs, dims, r_equal, sort=False)
    start = np.empty(n + 1, np.int64)
    nbr = np.empty(2 * len(pi), np.int64)
    _csr_from_pairs(pi, pj, n, start, nbr)
    return start, nbr


@nb.njit(cache=True, error_model='numpy')
def _order_by_key(key, ncell, order):
    """Stable counting sort of indices by key: order[s] = the index in sorted slot s."""
    count = np.zeros(ncell + 1, np.int64)
    for i in range(key.shape[0]):
        count[key[i] + 1] += 1
    for k in range(ncell):
        count[k + 1] += count[k]
    for i in range(key.shape[0]):
        k = key[i]
        order[count[k]] = i
        count[k] += 1


def spatial_order(p, cell):
    """Permutation of the points (n, 3) [m] into cell order: cells of edge ``cell`` [m] over
    their bounding box, z slowest, x fastest; stable (points of a cell keep their order).

    Gathering arrays by it puts neighbours next to each other in memory, and a bottom-up
    sweep then walks memory forwards. Cells are capped at 8 per point (a sparse cloud gets
    coarser cells: the order stays spatial, only less fine).
    """
    n = p.shape[0]
    order = np.empty(n, np.int64)
    if n == 0:
        return order
    lo = p.min(axis=0)
    ext = np.maximum(p.max(axis=0) - lo, 0.0)
    cs = max(float(cell), 1e-300)
    dims = np.floor(ext / cs).astype(np.int64) + 1
    while float(np.prod(dims.astype(np.float64))) > GRID_CELLS_PER_PARTICLE * n + 4096:
        cs *= 2.0
        dims = np.floor(ext / cs).astype(np.int64) + 1
    nx, ny, nz = (int(d) for d in dims)
    key = np.empty(n, np.int64)
    _cell_index(p, lo, 1.0 / cs, nx, ny, nz, key)
    _order_by_key(key, nx * ny * nz, order)
    return order


__all__ = ['GRID_RADIUS_RATIO', 'grid_dims', 'grid_pairs', 'grid_csr', 'spatial_order']
