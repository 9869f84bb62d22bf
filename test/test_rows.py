"""Cell order of the water (fluids/rows.py): the permutation, its copies, its rows."""

from __future__ import annotations

import numpy as np

from water_tank_sim import octree
from water_tank_sim.fluids import rows
from water_tank_sim.simulator import Simulator


def _cloud(n: int = 3000, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(-0.3, 0.3, size=(n, 3)) * np.array([1.0, 1.0, 0.4])


def test_cell_order_is_a_stable_permutation_by_cell():
    """Every point once; cell keys non-decreasing along the order; ties in index order."""
    p = _cloud()
    grid = rows.grid_of(p, len(p), 0.05)
    order = rows.cell_order(p, len(p), grid)
    assert np.array_equal(np.sort(order), np.arange(len(p)))
    key = np.empty(len(p), np.int64)
    rows._cell_keys(p, len(p), grid.lo, 1.0 / grid.cs, *grid.dims, key)
    k = key[order]
    assert np.all(np.diff(k) >= 0)
    same = np.diff(k) == 0
    assert np.all(np.diff(order)[same] > 0)


def test_sorted_rows_are_the_octree_pairs_and_ascending():
    """Rows of cell-ordered points: the octree's pair set, each row ascending."""
    p = _cloud()
    n, reach = len(p), 0.05
    grid = rows.grid_of(p, n, reach)
    ps = np.ascontiguousarray(p[rows.cell_order(p, n, grid)])
    start, nbr = rows.sorted_rows(ps, n, reach, grid)
    s0, n0 = octree.neighbor_csr(ps, 0.0, n, extra=reach)
    assert nbr.dtype == np.int32
    for i in range(n):
        row = nbr[start[i]:start[i + 1]]
        assert np.all(np.diff(row) > 0)
        assert np.array_equal(row, np.sort(n0[s0[i]:s0[i + 1]]))


def test_gather_then_scatter_is_the_identity():
    """The copies hold the state's rows in cell order, and scatter puts them back (the prange
    stores through the named tuple's arrays land)."""
    p = _cloud(500)
    n = len(p)
    rng = np.random.default_rng(1)
    vel, xprev = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    radius, mass = rng.uniform(1, 2, n), rng.uniform(1, 2, n)
    order = rows.cell_order(p, n, rows.grid_of(p, n, 0.05))
    w = rows.working_copies(n)
    rows.gather(order, n, p, vel, xprev, radius, mass, 1.0 / mass, w)
    assert np.array_equal(w.pos, p[order]) and np.array_equal(w.vel, vel[order])
    assert np.array_equal(w.xprev, xprev[order]) and np.array_equal(w.radius, radius[order])
    assert np.array_equal(w.mass, mass[order])
    w.rho[:] = mass[order]
    w.pressure[:] = radius[order]
    out = [np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n), np.zeros(n)]
    rows.scatter(order, n, w, *out)
    for got, want in zip(out, (p, vel, mass, radius)):
        assert np.array_equal(got, want)


def test_pbf_keeps_the_state_rows_and_is_deterministic():
    """A PBF tick works in cell order but every state row stays the same particle (it moves
    by far less than a spacing), and the same run gives the same bits."""
    runs = []
    for _ in range(2):
        sim = Simulator(scene='tilt_pbf', tank_size=(0.4, 0.4, 0.4), radius=0.02, tilt_time=100.0)
        n = sim.state.n
        before = sim.state.pos[:n].copy()
        for _ in range(3):
            sim.step()
        moved = np.linalg.norm(sim.state.pos[:n] - before, axis=1)
        assert moved.max() < 0.25 * 2 * sim.cfg.radius
        work = sim.fluid.work.pos[:n]
        assert not np.array_equal(work, sim.state.pos[:n])  # worked on in another order
        key = np.lexsort(work.T)  # ... and scattered back: the same rows, permuted
        assert np.array_equal(work[key], sim.state.pos[:n][np.lexsort(sim.state.pos[:n].T)])
        runs.append((sim.state.pos[:n].copy(), sim.state.vel[:n].copy(),
                     sim.fluid.rho[:n].copy()))
    for a, b in zip(*runs):
        assert np.array_equal(a, b)


def test_one_pass_rows_equal_the_two_pass_rows():
    """cellgrid.grid_rows with scratch blocks (one search pass and a copy): the same rows as
    the count and fill passes, also when the blocks are too short for some rows (fallback)."""
    from water_tank_sim import cellgrid

    p = _cloud(4000, seed=3)
    p[:40] = p[0] + 1e-4 * np.arange(40)[:, None]  # a clump: 39+ neighbours in a few rows
    n, reach = len(p), 0.05
    grid = rows.grid_of(p, n, reach)
    ps = np.ascontiguousarray(p[rows.cell_order(p, n, grid)])
    ref = cellgrid.grid_rows(ps, reach, grid.lo, grid.cs, grid.dims, np.int32)
    longest = int(np.diff(ref[0]).max())
    assert longest > 40
    for cap in (16, 40, longest + 8, 2 * longest + 16):
        blocks = np.full(n * cap, -1, np.int32)
        start, nbr = cellgrid.grid_rows(ps, reach, grid.lo, grid.cs, grid.dims, np.int32,
                                        blocks)
        assert np.array_equal(start, ref[0]) and np.array_equal(nbr, ref[1]), cap
