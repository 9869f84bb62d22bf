"""Particle state as structure-of-arrays with preallocated capacity."""

from __future__ import annotations

import numpy as np


class ParticleState:
    """All particles of one simulation; rows ``[0, n)`` are live, the rest is capacity.

    Arrays (length ``capacity``; only the first ``n`` rows mean anything):
        pos (cap, 3) float64 [m, world frame]: particle centres.
        vel (cap, 3) float64 [m/s, world frame]: particle velocities.
        omega (cap, 3) float64 [rad/s, world frame]: angular velocities (balls: solid spheres,
            moment of inertia (2/5) m r^2; water particles keep zeros).
        radius (cap,) float64 [m].
        mass (cap,) float64 [kg].
        inv_mass (cap,) float64 [1/kg].
        ids (cap,) int64: stable id, assigned in spawn order and never reused within a run;
            rows are never reordered, so row order == id order and published clouds are stable.

    Jitted passes take these arrays (and ``n``) directly, never this object.
    """

    def __init__(self, capacity: int) -> None:
        self.capacity = int(capacity)
        self.n = 0
        self.next_id = 0
        self.min_radius = 0.0  # smallest live radius [m] (0 when empty), kept up to date here
        self.pos = np.zeros((self.capacity, 3))
        self.vel = np.zeros((self.capacity, 3))
        self.omega = np.zeros((self.capacity, 3))
        self.radius = np.zeros(self.capacity)
        self.mass = np.zeros(self.capacity)
        self.inv_mass = np.zeros(self.capacity)
        self.ids = np.zeros(self.capacity, dtype=np.int64)

    @property
    def free(self) -> int:
        """Rows left before capacity."""
        return self.capacity - self.n

    def add(self, pos: np.ndarray, vel: np.ndarray, radius: np.ndarray,
            mass: np.ndarray, omega: np.ndarray | None = None) -> int:
        """Append particles (world frame) up to capacity.

        Args:
            pos: (k, 3) [m, world]; vel: (k, 3) [m/s, world]; radius, mass: (k,) [m], [kg];
            omega: (k, 3) [rad/s, world], or None for no spin.

        Returns:
            How many were added (the first ones; the rest did not fit).
        """
        k = min(len(pos), self.free)
        s = slice(self.n, self.n + k)
        self.pos[s] = pos[:k]
        self.vel[s] = vel[:k]
        self.omega[s] = 0.0 if omega is None else omega[:k]
        self.radius[s] = radius[:k]
        self.mass[s] = mass[:k]
        self.inv_mass[s] = 1.0 / mass[:k]
        self.ids[s] = np.arange(self.next_id, self.next_id + k)
        if k:
            rmin = float(radius[:k].min())
            self.min_radius = rmin if self.n == 0 else min(self.min_radius, rmin)
        self.n += k
        self.next_id += k
        return k

    def clear(self) -> None:
        """Remove every particle (ids restart at 0, as after a reset)."""
        self.n = 0
        self.next_id = 0
        self.min_radius = 0.0

    def live(self, name: str) -> np.ndarray:
        """View of the live rows of one array, e.g. ``state.live('pos')``."""
        return getattr(self, name)[: self.n]

    def kinetic_energy(self) -> float:
        """Total kinetic energy [J]: translational plus rotational, (1/2) m v^2 + (1/5) m r^2
        omega^2 (solid spheres)."""
        n = self.n
        v = self.vel[:n]
        w = self.omega[:n]
        r2 = self.radius[:n] ** 2
        return float(np.sum(self.mass[:n] * (0.5 * np.einsum('ij,ij->i', v, v)
                                             + 0.2 * r2 * np.einsum('ij,ij->i', w, w))))

    def copy_arrays(self) -> dict[str, np.ndarray]:
        """Copies of the live rows of every array (for tests and determinism checks)."""
        return {k: getattr(self, k)[: self.n].copy()
                for k in ('pos', 'vel', 'omega', 'radius', 'mass', 'ids')}
