"""Free-flight pass: gravity and drift."""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, parallel=True, error_model='numpy')
def kick_drift(pos, vel, n, gz, h):
    """Exact ballistic flight under constant gravity for h seconds, for the first n particles.

    x += v h + g h^2 / 2, then v += g h: exact in free flight (no integrator drift in the
    bounce heights); contacts act on v between substeps.

    Args:
        pos (cap, 3) [m, world], vel (cap, 3) [m/s, world]: updated in place.
        gz [m/s^2]: signed world-z acceleration (-9.81 for Earth gravity); h [s]: substep.
    """
    half = 0.5 * gz * h * h
    for i in nb.prange(n):
        pos[i, 0] += vel[i, 0] * h
        pos[i, 1] += vel[i, 1] * h
        pos[i, 2] += vel[i, 2] * h + half
        vel[i, 2] += gz * h


@nb.njit(cache=True, parallel=True, error_model='numpy')
def constraint_drift(pos, vel, vel0, n, h):
    """Move each of the first n particles by half a substep of the velocity change the contact
    sweeps gave it: x += (v - v0) h / 2 [m].

    The drift (kick_drift) moved every particle by its free flight, gravity's g h^2 / 2
    included, before the sweeps found what the contacts push back with. A contact force that
    is constant over the substep moves a particle by its velocity change times h / 2, so this
    makes the position agree with the solved velocity: a resting ball ends where it started
    instead of sinking g h^2 / 2 and being projected out along the contact normals (which, on a
    slope, ratchets a pile downhill a little every substep).

    Args:
        pos (cap, 3) [m, world]: updated. vel (cap, 3) [m/s]: after the sweeps. vel0 (cap, 3)
            [m/s]: before them (after the impacts). h [s]: substep.

    Returns:
        The largest distance a particle moved [m] (a bound for the wall-clearance skips).
    """
    half = 0.5 * h
    moved = np.zeros(n)
    for i in nb.prange(n):
        dx = (vel[i, 0] - vel0[i, 0]) * half
        dy = (vel[i, 1] - vel0[i, 1]) * half
        dz = (vel[i, 2] - vel0[i, 2]) * half
        pos[i, 0] += dx
        pos[i, 1] += dy
        pos[i, 2] += dz
        moved[i] = abs(dx) + abs(dy) + abs(dz)
    return moved.max() if n else 0.0


@nb.njit(cache=True, error_model='numpy')
def max_speed(vel, n):
    """Largest particle speed [m/s] among the first n (0 when empty)."""
    best = 0.0
    for i in range(n):
        s = vel[i, 0] * vel[i, 0] + vel[i, 1] * vel[i, 1] + vel[i, 2] * vel[i, 2]
        if s > best:
            best = s
    return best ** 0.5


@nb.njit(cache=True, error_model='numpy')
def max_surface_speed(vel, omega, radius, n):
    """Largest |v| + r |omega| among the first n particles [m/s]: a bound of the speed of any
    point of any ball (0 when empty); NaN propagates."""
    best = 0.0
    for i in range(n):
        v = np.sqrt(vel[i, 0] * vel[i, 0] + vel[i, 1] * vel[i, 1] + vel[i, 2] * vel[i, 2])
        w = np.sqrt(omega[i, 0] * omega[i, 0] + omega[i, 1] * omega[i, 1]
                    + omega[i, 2] * omega[i, 2])
        s = v + radius[i] * w
        if not s <= best:
            best = s
    return best


@nb.njit(cache=True, error_model='numpy')
def all_finite(pos, vel, n):
    """True if no position or velocity of the first n particles is NaN or inf."""
    for i in range(n):
        for c in range(3):
            p = pos[i, c]
            v = vel[i, c]
            if not (p - p == 0.0 and v - v == 0.0):
                return False
    return True


@nb.njit(cache=True, error_model='numpy')
def max_displacement(pos, ref, n):
    """Largest |pos[i] - ref[i]| over the first n particles [m]."""
    best = 0.0
    for i in range(n):
        dx = pos[i, 0] - ref[i, 0]
        dy = pos[i, 1] - ref[i, 1]
        dz = pos[i, 2] - ref[i, 2]
        d = dx * dx + dy * dy + dz * dz
        if d > best:
            best = d
    return best ** 0.5


@nb.njit(cache=True, error_model='numpy')
def pair_drift_bound(pos, ref, n):
    """An upper bound on how much any two of the first n particles' distance has changed
    since ``ref`` [m]: |d_i - c| + |d_j - c| over the two largest, d = pos - ref, c the centre
    of the displacements' bounding box. A block falling or carried as a whole has moved far,
    but not relative to itself; one fast particle counts once, not twice."""
    lo0 = lo1 = lo2 = 1e300
    hi0 = hi1 = hi2 = -1e300
    for i in range(n):
        d0 = pos[i, 0] - ref[i, 0]
        d1 = pos[i, 1] - ref[i, 1]
        d2 = pos[i, 2] - ref[i, 2]
        lo0 = min(lo0, d0)
        hi0 = max(hi0, d0)
        lo1 = min(lo1, d1)
        hi1 = max(hi1, d1)
        lo2 = min(lo2, d2)
        hi2 = max(hi2, d2)
    c0 = 0.5 * (lo0 + hi0)
    c1 = 0.5 * (lo1 + hi1)
    c2 = 0.5 * (lo2 + hi2)
    first = 0.0
    second = 0.0
    for i in range(n):
        d0 = pos[i, 0] - ref[i, 0] - c0
        d1 = pos[i, 1] - ref[i, 1] - c1
        d2 = pos[i, 2] - ref[i, 2] - c2
        d = d0 * d0 + d1 * d1 + d2 * d2
        if d > second:
            if d > first:
                second = first
                first = d
            else:
                second = d
    return first ** 0.5 + second ** 0.5
