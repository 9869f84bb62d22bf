"""Tests of the multi-level linear octree neighbour search (water_tank_sim.octree)."""
from __future__ import annotations

import numba
import numpy as np
import pytest
from scipy.spatial import cKDTree

from water_tank_sim import octree
from water_tank_sim.octree import brute_force_pairs, neighbor_csr, pairs


@pytest.fixture(autouse=True, params=['grid', 'tree'])
def search_path(request, monkeypatch):
    """Every test runs on both paths: the uniform cell grid (near-uniform radii) and the tree."""
    monkeypatch.setattr(octree, 'GRID', request.param == 'grid')
    return request.param


def _check(pos, radius, n, extra=0.0, **box):
    """Assert pairs() and neighbor_csr() both agree exactly with the brute-force reference."""
    bi, bj = brute_force_pairs(pos, radius, n, extra)
    pi, pj = pairs(pos, radius, n, extra, **box)
    assert pi.dtype == np.int64 and pj.dtype == np.int64
    np.testing.assert_array_equal(pi, bi)
    np.testing.assert_array_equal(pj, bj)
    start, nbr = neighbor_csr(pos, radius, n, extra, **box)
    assert start.shape == (n + 1,) and start.dtype == np.int64 and nbr.dtype == np.int64
    rows = np.repeat(np.arange(n), np.diff(start))
    upper = nbr > rows
    np.testing.assert_array_equal(rows[upper], bi)
    np.testing.assert_array_equal(nbr[upper], bj)
    assert nbr.size == 2 * bi.size       # the lower half is the mirror image (no self pairs)
    return bi.size


def _on_one_thread(fn, *args, **kwargs):
    """fn(*args, **kwargs) with Numba limited to one thread (restored afterwards)."""
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        return fn(*args, **kwargs)
    finally:
        numba.set_num_threads(threads)


def _blobs(rng, n, nblob=5, sigma=0.02):
    """Gaussian blobs in the unit cube."""
    centres = rng.random((nblob, 3))
    return centres[rng.integers(0, nblob, n)] + sigma * rng.standard_normal((n, 3))


@pytest.mark.parametrize('seed', [0, 1, 2])
@pytest.mark.parametrize('extra', [0.0, 0.01])
def test_uniform_matches_brute_force(seed, extra):
    """Uniform random points, equal radii: exactly the brute-force pair set."""
    rng = np.random.default_rng(seed)
    pos = rng.random((2000, 3))
    assert _check(pos, np.full(2000, 0.02), 2000, extra) > 0


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_clustered_matches_brute_force(seed):
    """Gaussian blobs plus many coincident points (distance 0) and a far outlier."""
    rng = np.random.default_rng(seed)
    pos = _blobs(rng, 1800)
    pos[:150] = pos[0]                          # a stack of identical points
    pos[150:400] = np.round(pos[150:400], 2)    # points snapped to a lattice: many duplicates
    pos[-1] = (25.0, -3.0, 7.0)                 # stretches the box: most levels go sparse
    radius = np.full(len(pos), 0.01)
    assert _check(pos, radius, len(pos)) > 0
    assert _check(pos, radius, len(pos), extra=0.02) > 0


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_mixed_radii_few_huge(seed):
    """2000 small particles (r = 0.01) plus 5 huge ones (r = 0.3)."""
    rng = np.random.default_rng(seed)
    pos = rng.random((2005, 3))
    radius = np.full(2005, 0.01)
    radius[rng.choice(2005, 5, replace=False)] = 0.3
    assert _check(pos, radius, 2005) > 0
    assert _check(pos, radius, 2005, extra=0.005) > 0


@pytest.mark.parametrize(('dense_min', 'per_particle'), [(0, 0), (1 << 15, 2)])
def test_dense_and_sparse_cell_tables(monkeypatch, dense_min, per_particle):
    """Mixed radii with every level forced to binary search, or to dense prefix tables."""
    monkeypatch.setattr(octree, '_DENSE_MIN', dense_min)
    monkeypatch.setattr(octree, '_DENSE_PER_PARTICLE', per_particle)
    rng = np.random.default_rng(11)
    pos = rng.random((2005, 3))
    radius = np.full(2005, 0.01)
    radius[:5] = 0.3
    radius[5:50] = 0.06
    assert _check(pos, radius, 2005, extra=0.001) > 0


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_log_uniform_radii(seed):
    """Radii spread log-uniformly over 3 decades (many occupied levels)."""
    rng = np.random.default_rng(seed)
    pos = rng.random((2500, 3))
    radius = np.exp(rng.uniform(np.log(2e-4), np.log(0.2), 2500))
    assert _check(pos, radius, 2500) > 0
    assert _check(_blobs(rng, 2500, sigma=0.05), radius, 2500, extra=0.003) > 0


def test_zero_radius():
    """Radius 0: coincident points are not closer than 0, but are within any extra > 0."""
    rng = np.random.default_rng(3)
    pos = rng.random((1500, 3))
    pos[:20] = pos[0]
    radius = np.where(rng.random(1500) < 0.5, 0.0, 0.02)
    _check(pos, radius, 1500)
    assert _check(pos, np.zeros(1500), 1500) == 0
    assert _check(pos, np.zeros(1500), 1500, extra=1e-9) == 20 * 19 // 2


def test_fixed_smoothing_length():
    """Scalar radius 0 with extra = h (the fluid solvers' call) matches brute force within h."""
    rng = np.random.default_rng(12)
    pos = rng.random((3000, 3)) * (0.4, 0.3, 0.2)
    bi, bj = brute_force_pairs(pos, np.zeros(3000), 3000, extra=0.02)
    start, nbr = neighbor_csr(pos, 0.0, 3000, extra=0.02)
    rows = np.repeat(np.arange(3000), np.diff(start))
    np.testing.assert_array_equal(rows[nbr > rows], bi)
    np.testing.assert_array_equal(nbr[nbr > rows], bj)
    assert bi.size > 0 and nbr.size == 2 * bi.size


def test_capacity_larger_than_n():
    """Only the first n rows are live; garbage (NaN, negative radius) beyond n is ignored."""
    rng = np.random.default_rng(4)
    pos = np.full((3000, 3), np.nan)
    radius = np.full(3000, -1.0)
    pos[:2100] = rng.random((2100, 3))
    radius[:2100] = rng.uniform(0.005, 0.03, 2100)
    assert _check(pos, radius, 2100, extra=0.002) > 0


def test_box_boundary_and_outside():
    """Points exactly on a given box's faces and corners, and outside it, are all handled."""
    rng = np.random.default_rng(5)
    pos = rng.random((1500, 3))
    pos[:200] = np.round(pos[:200])             # corners of the unit cube
    pos[200:400, 0] = 1.0                       # on the x = hi face
    pos[400:450] -= 0.5                         # partly outside the box below
    pos[450:500] += 0.6                         # partly outside the box above
    radius = np.full(1500, 0.02)
    box = {'lo': np.zeros(3), 'hi': np.ones(3)}
    assert _check(pos, radius, 1500, **box) > 0
    assert _check(pos, radius, 1500, lo=np.full(3, 0.25), hi=np.full(3, 0.75)) > 0


def test_flat_and_degenerate_domains():
    """A flat layer (zero extent on one axis) and a single repeated point."""
    rng = np.random.default_rng(6)
    pos = rng.random((1500, 3))
    pos[:, 2] = 0.5
    assert _check(pos, np.full(1500, 0.01), 1500) > 0
    same = np.ones((50, 3))
    assert _check(same, np.full(50, 0.1), 50) == 50 * 49 // 2


def test_csr_symmetric_and_ascending():
    """Every CSR row is strictly ascending, has no self entry, and j in row i <=> i in row j."""
    rng = np.random.default_rng(7)
    pos = _blobs(rng, 3000, sigma=0.05)
    radius = rng.uniform(0.002, 0.03, 3000)
    start, nbr = neighbor_csr(pos, radius, 3000, extra=0.001)
    rows = np.repeat(np.arange(3000), np.diff(start))
    assert np.all(nbr != rows)
    within = rows[1:] == rows[:-1]
    assert np.all(nbr[1:][within] > nbr[:-1][within])
    fwd = rows * 3000 + nbr
    bwd = nbr * 3000 + rows
    np.testing.assert_array_equal(np.sort(fwd), np.sort(bwd))


@pytest.mark.parametrize('n', [0, 1])
def test_empty_and_single(n):
    """n = 0 and n = 1 give empty results of the right shape and dtype."""
    pos = np.zeros((4, 3))
    radius = np.ones(4)
    start, nbr = neighbor_csr(pos, radius, n)
    np.testing.assert_array_equal(start, np.zeros(n + 1, np.int64))
    assert nbr.shape == (0,) and nbr.dtype == np.int64 and start.dtype == np.int64
    pi, pj = pairs(pos, radius, n)
    assert pi.shape == pj.shape == (0,) and pi.dtype == pj.dtype == np.int64


def test_input_coercion():
    """float32 / list / Fortran-ordered / integer inputs and a scalar radius are coerced."""
    rng = np.random.default_rng(8)
    pos32 = rng.random((800, 3)).astype(np.float32)
    pos64 = pos32.astype(np.float64)
    ref = pairs(pos64, np.full(800, 0.04), 800)
    assert ref[0].size > 0
    for got in (pairs(pos32, np.full(800, 0.04), 800),
                pairs(pos32.tolist(), 0.04, np.int32(800)),
                pairs(np.asfortranarray(pos64), [0.04] * 800, 800)):
        np.testing.assert_array_equal(got[0], ref[0])
        np.testing.assert_array_equal(got[1], ref[1])
    grid = np.indices((5, 5, 5)).reshape(3, -1).T       # integer lattice, spacing 1
    assert pairs(grid, 0.5, 125, extra=1e-9)[0].size == 3 * 4 * 25


@pytest.mark.parametrize(('kwargs', 'match'), [
    ({'pos': np.zeros((5, 2))}, 'pos must have shape'),
    ({'pos': np.zeros(15)}, 'pos must have shape'),
    ({'n': 6}, 'rows but n'),
    ({'n': -1}, 'n must be >= 0'),
    ({'n': 2.5}, 'n must be an integer'),
    ({'radius': np.ones(3)}, 'radius has 3 entries'),
    ({'radius': np.ones((5, 1))}, 'radius must have shape'),
    ({'radius': np.array([1.0, -0.1, 1.0, 1.0, 1.0])}, 'radius must be finite and >= 0'),
    ({'radius': np.array([1.0, 1.0, np.inf, 1.0, 1.0])}, 'radius must be finite and >= 0'),
    ({'pos': np.array([[0.0, 0.0, 0.0]] * 4 + [[np.nan, 0.0, 0.0]])}, 'pos must be finite'),
    ({'pos': [['a', 'b', 'c']] * 5}, 'pos must be a numeric array'),
    ({'extra': -1e-3}, 'extra must be finite'),
    ({'extra': np.nan}, 'extra must be finite'),
    ({'lo': np.ones(3), 'hi': np.zeros(3)}, 'hi must be >= lo'),
    ({'lo': np.zeros(2)}, 'lo must be a finite'),
    ({'hi': np.array([1.0, np.inf, 1.0])}, 'hi must be a finite'),
])
def test_bad_input_raises(kwargs, match):
    """Bad shapes, counts, radii, positions, skin and box raise ValueError with a clear message."""
    args = {'pos': np.zeros((5, 3)), 'radius': np.ones(5), 'n': 5} | kwargs
    with pytest.raises(ValueError, match=match):
        neighbor_csr(**args)
    with pytest.raises(ValueError, match=match):
        pairs(**args)


def test_matches_ckdtree_20k():
    """20k uniform points, equal radii: identical pairs to cKDTree.query_pairs(2r)."""
    rng = np.random.default_rng(9)
    n = 20_000
    pos = rng.random((n, 3))
    r = 0.5 * (10.0 / (n * 4.0 / 3.0 * np.pi)) ** (1.0 / 3.0)
    ref = cKDTree(pos).query_pairs(2.0 * r, output_type='ndarray')
    ref = ref[np.lexsort((ref[:, 1], ref[:, 0]))]
    pi, pj = pairs(pos, np.full(n, r), n)
    np.testing.assert_array_equal(pi, ref[:, 0])
    np.testing.assert_array_equal(pj, ref[:, 1])


def test_deterministic_across_calls_and_threads():
    """Same input twice, and with 1 thread instead of all: bit-identical output arrays."""
    rng = np.random.default_rng(10)
    pos = _blobs(rng, 20_000, sigma=0.1)
    radius = np.exp(rng.uniform(np.log(1e-3), np.log(2e-2), 20_000))
    first = neighbor_csr(pos, radius, 20_000, extra=1e-3)
    second = neighbor_csr(pos.copy(), radius.copy(), 20_000, extra=1e-3)
    single = _on_one_thread(neighbor_csr, pos, radius, 20_000, extra=1e-3)
    for other in (second, single):
        np.testing.assert_array_equal(first[0], other[0])
        np.testing.assert_array_equal(first[1], other[1])
    assert first[1].size > 0


def test_unsorted_pairs_same_set_and_deterministic(search_path):
    """sort=False: the same pair set in an order that repeats exactly, on 1 thread or all."""
    rng = np.random.default_rng(12)
    n = 30_000
    pos = rng.random((n, 3))
    radius = np.full(n, 0.01)
    radius[::7] = 0.0112  # near-uniform: still the grid
    ref = pairs(pos, radius, n, extra=0.001)
    got = pairs(pos, radius, n, extra=0.001, sort=False)
    order = np.lexsort((got[1], got[0]))
    np.testing.assert_array_equal(got[0][order], ref[0])
    np.testing.assert_array_equal(got[1][order], ref[1])
    assert np.all(got[0] < got[1])
    single = _on_one_thread(pairs, pos, radius, n, extra=0.001, sort=False)
    np.testing.assert_array_equal(got[0], single[0])
    np.testing.assert_array_equal(got[1], single[1])


def test_grid_used_for_uniform_radii(monkeypatch):
    """The dispatch: uniform radii take the grid, a few huge particles the tree."""
    calls = []
    real = octree.cellgrid.grid_pairs
    monkeypatch.setattr(octree.cellgrid, 'grid_pairs',
                        lambda *a, **k: calls.append(1) or real(*a, **k))
    rng = np.random.default_rng(13)
    pos = rng.random((3000, 3))
    radius = np.full(3000, 0.04)  # ~5 particles per cell: dense enough for the grid
    pairs(pos, radius, 3000)
    used_uniform = bool(calls) == octree.GRID
    calls.clear()
    radius[:3] = 0.2
    pairs(pos, radius, 3000)
    assert used_uniform and not calls


def test_dense_clump_in_a_uniform_cloud(search_path):
    """Equal radii in a uniform cloud with a tight clump: the clump's runs are ~200 candidates
    long (many vector chunks, ending anywhere in a chunk) next to runs of a few; the pairs
    still equal the brute force, with the brute force's (r + r) + extra, and repeat exactly
    on 1 thread."""
    rng = np.random.default_rng(21)
    n = 4000
    pos = rng.random((n, 3))
    pos[:200] = 0.5 + 0.004 * rng.random((200, 3))  # every clump pair is a pair
    radius = np.full(n, 0.02)  # dense enough for the grid (about one pair per particle)
    found = _check(pos, radius, n, extra=0.001)
    assert found > 200 * 199 // 2
    single = _on_one_thread(pairs, pos, radius, n, extra=0.001, sort=False)
    got = pairs(pos, radius, n, extra=0.001, sort=False)
    np.testing.assert_array_equal(got[0], single[0])
    np.testing.assert_array_equal(got[1], single[1])


@pytest.mark.parametrize('equal', [True, False])
def test_near_ties_match_the_brute_force_rounding(equal):
    """Partners placed within a few ulps of the contact distance, and a lattice whose
    neighbours sit exactly at it: the vector test rounds as the brute force does (no FMA),
    so exactly the same pairs are in and out."""
    rng = np.random.default_rng(33)
    m = 3000
    base = 0.2 * rng.random((m, 3))  # dense enough for the grid
    u = rng.standard_normal((m, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    r = np.full(2 * m, 0.01) if equal else rng.uniform(0.009, 0.011, 2 * m)
    d = r[:m] + r[m:] + 0.001
    ulps = rng.uniform(-2.0, 2.0, m)
    partner = base + u * (d * (1.0 + ulps * np.finfo(float).eps))[:, None]
    pos = np.concatenate([base, partner])
    _check(pos, r, 2 * m, extra=0.001)
    bi, bj = brute_force_pairs(pos, r, 2 * m, 0.001)
    ties = np.count_nonzero(bj == bi + m)
    assert 0.2 * m < ties < 0.8 * m  # a share of the near ties is in, a share out
    lattice = 0.125 * np.stack(np.meshgrid(*[np.arange(8.0)] * 3), -1).reshape(-1, 3)
    assert _check(lattice, np.full(512, 0.0625), 512) == 0  # distance == 2r is not a pair


@pytest.mark.parametrize('nch', [1, 2, 3, 7])
def test_chunked_counting_sort_equals_the_serial_one(nch):
    """The parallel counting sort (large clouds) gives the serial stable sort's slots and cell
    starts exactly, for any chunk count: repeated keys, empty cells, n not a multiple."""
    from water_tank_sim import cellgrid
    rng = np.random.default_rng(nch)
    n, ncell = 10_007, 3000
    key = rng.integers(0, ncell // 2, n) * 2  # every odd cell empty
    ref_start, ref_idx = np.empty(ncell + 2, np.int64), np.empty(n, np.int64)
    cellgrid.counting_sort(key, ncell, ref_start, ref_idx)
    start, idx = np.empty(ncell + 2, np.int64), np.empty(n, np.int64)
    cellgrid._counting_sort_chunks(key, ncell, start, idx, nch)
    np.testing.assert_array_equal(start, ref_start)
    np.testing.assert_array_equal(idx, ref_idx)
