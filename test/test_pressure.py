"""Tests of flip's pressure solve (fluids/pressure.py) against a plain numpy ghost-fluid
Laplacian: the tolerance, warm starts, and the cells cleared between solves."""

from __future__ import annotations

import numpy as np

from water_tank_sim.fluids import pressure

H = np.array([0.05, 0.04, 0.03])


def _phi(shape, level, tilt, rng):
    """A level set with a tilted, bumpy surface at height `level` [cells] plus a drop above."""
    i, j, k = np.meshgrid(*(np.arange(n) for n in shape), indexing='ij')
    surface = level + tilt * (i - shape[0] / 2) + 0.7 * np.sin(1.3 * j) * np.cos(0.9 * i)
    phi = (k + 0.5 - surface) + 0.05 * rng.standard_normal(shape)
    drop = (i - 3) ** 2 + (j - 4) ** 2 + (k - shape[2] + 3) ** 2 <= 2
    phi[drop] = -0.5
    return phi


def _laplacian(phi, q):
    """-lap q on the fluid cells (phi < 0) with the ghost fluid at the surface and Neumann at
    the walls, written out cell by cell [1/s]."""
    out = np.zeros_like(q)
    for c in zip(*np.nonzero(phi < 0.0)):
        acc = 0.0
        for a in range(3):
            for s in (-1, 1):
                n = list(c)
                n[a] += s
                if not 0 <= n[a] < phi.shape[a]:
                    continue
                n = tuple(n)
                if phi[n] < 0.0:
                    acc += (q[c] - q[n]) / H[a] ** 2
                else:
                    theta = max(phi[c] / (phi[c] - phi[n]), pressure.THETA_MIN)
                    acc += q[c] / (theta * H[a] ** 2)
        out[c] = acc
    return out


def _solve(phi, rhs, q, warm, ps):
    its, m = pressure.solve_pressure(phi, H, rhs, q, warm, ps)
    fluid = phi < 0.0
    assert m == int(fluid.sum())
    assert 0 <= its < pressure.PCG_MAX_ITER
    assert np.all(q[~fluid] == 0.0)  # also where the last solve's fluid was
    res = np.abs((rhs - _laplacian(phi, q))[fluid]).max()
    assert res <= pressure.PCG_TOL * np.abs(rhs[fluid]).max() * 1.0001
    return its


def test_pressure_meets_the_tolerance_cold_and_warm_and_clears_old_cells():
    """Two different fluid sets in a row on one Pressure: each solve meets max |r| <= PCG_TOL
    max |rhs| of the written-out Laplacian, q is 0 off the fluid (the first solve's cells
    included), and a warm start from the solution of the same problem takes fewer
    iterations (none here: it starts within the tolerance) and still meets it."""
    rng = np.random.default_rng(3)
    shape = (19, 10, 12)
    ps = pressure.new_pressure(shape)
    q = np.zeros(shape)
    first = _phi(shape, 7.0, 0.2, rng)
    rhs = np.where(first < 0.0, rng.standard_normal(shape), 0.0)
    cold = _solve(first, rhs, q, 0.0, ps)
    second = _phi(shape, 4.5, -0.1, rng)
    rhs2 = np.where(second < 0.0, rng.standard_normal(shape), 0.0)
    _solve(second, rhs2, q, 0.0, ps)
    q_first = np.zeros(shape)
    _solve(first, rhs, q_first, 0.0, pressure.new_pressure(shape))
    q[...] = 0.0
    ps = pressure.new_pressure(shape)
    _solve(first, rhs, q, 0.0, ps)
    assert _solve(first, rhs, q, 1.0, ps) < cold
    assert _solve(first, rhs, q, 0.5, ps) < cold  # a guess half the solution
    assert np.allclose(q, q_first, rtol=0.0, atol=1e-5 * np.abs(q_first).max())


def test_pressure_without_fluid_or_rhs_is_zero():
    """No fluid cell, or a zero rhs: q is 0 everywhere, 0 iterations."""
    shape = (6, 5, 4)
    ps = pressure.new_pressure(shape)
    q = np.zeros(shape)
    phi = np.ones(shape)
    assert pressure.solve_pressure(phi, H, np.zeros(shape), q, 0.0, ps) == (0, 0)
    phi[:, :, :2] = -1.0
    assert pressure.solve_pressure(phi, H, np.zeros(shape), q, 1.0, ps) == (0, 60)
    assert np.all(q == 0.0)
