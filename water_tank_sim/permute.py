"""Row gathers and scatters by a permutation: the ball passes' working cell order."""

from __future__ import annotations

import numba as nb


@nb.njit(cache=True, parallel=True, error_model='numpy')
def gather_rows(order, n, pos, vel, omega, radius, inv_mass, wpos, wvel, womega, wradius,
                winv_mass):
    """Working row k = state row order[k], for k < n (pos, vel, omega (cap, 3); radius, inv_mass
    (cap,)). A permutation: every output row is written once (deterministic, any threads)."""
    for k in nb.prange(n):
        i = order[k]
        wpos[k, 0] = pos[i, 0]
        wpos[k, 1] = pos[i, 1]
        wpos[k, 2] = pos[i, 2]
        wvel[k, 0] = vel[i, 0]
        wvel[k, 1] = vel[i, 1]
        wvel[k, 2] = vel[i, 2]
        womega[k, 0] = omega[i, 0]
        womega[k, 1] = omega[i, 1]
        womega[k, 2] = omega[i, 2]
        wradius[k] = radius[i]
        winv_mass[k] = inv_mass[i]


@nb.njit(cache=True, parallel=True, error_model='numpy')
def scatter_rows(order, n, wpos, wvel, womega, pos, vel, omega):
    """State row order[k] = working row k, for k < n (pos, vel, omega (cap, 3)): gather_rows undone
    (numpy's fancy-index assignment took 0.45 ms per array at 20k; this ~0.03 ms)."""
    for k in nb.prange(n):
        i = order[k]
        pos[i, 0] = wpos[k, 0]
        pos[i, 1] = wpos[k, 1]
        pos[i, 2] = wpos[k, 2]
        vel[i, 0] = wvel[k, 0]
        vel[i, 1] = wvel[k, 1]
        vel[i, 2] = wvel[k, 2]
        omega[i, 0] = womega[k, 0]
        omega[i, 1] = womega[k, 1]
        omega[i, 2] = womega[k, 2]
