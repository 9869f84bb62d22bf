"""Row gathers and scatters by a permutation: the ball passes' working cell order."""

from __future__ import annotations

import numba as nb


@nb.njit(cache=True, parallel=True, error_model='numpy')
def gather_rows(order, n, src, dst):
    """Working row k = state row order[k], for k < n, of every array of the bundles (src, dst:
    balls.Spheres: pos, vel, omega (cap, 3); radius, inv_mass (cap,)). A permutation: every
    output row is written once (deterministic, any threads)."""
    # Fields read by name before the parallel loop: Numba drops writes through a named
    # tuple's fields inside it.
    pos, vel, omega, radius, inv_mass = src.pos, src.vel, src.omega, src.radius, src.inv_mass
    wpos, wvel, womega = dst.pos, dst.vel, dst.omega
    wradius, winv_mass = dst.radius, dst.inv_mass
    for k in nb.prange(n):
        i = order[k]
        for c in range(3):
            wpos[k, c] = pos[i, c]
            wvel[k, c] = vel[i, c]
            womega[k, c] = omega[i, c]
        wradius[k] = radius[i]
        winv_mass[k] = inv_mass[i]


@nb.njit(cache=True, parallel=True, error_model='numpy')
def scatter_rows(order, n, src, dst):
    """State row order[k] = working row k, for k < n, of pos, vel and omega (src, dst:
    balls.Spheres): gather_rows undone (numpy's fancy-index assignment took 0.45 ms per array
    at 20k; this ~0.03 ms)."""
    wpos, wvel, womega = src.pos, src.vel, src.omega
    pos, vel, omega = dst.pos, dst.vel, dst.omega
    for k in nb.prange(n):
        i = order[k]
        for c in range(3):
            pos[i, c] = wpos[k, c]
            vel[i, c] = wvel[k, c]
            omega[i, c] = womega[k, c]
