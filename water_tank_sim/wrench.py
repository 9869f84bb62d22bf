"""The force and torque that the tank's contents exert on it: their momentum balance."""

# Method. The walls are the only thing besides gravity that changes the contents' momentum:
# ball-ball impulses, pbf's and clavet's pair corrections and flip's pressure between cells act
# between particles, equal and opposite. So over one substep of h seconds the walls gave the
# contents the impulse
#     J = P1 - P0 - M g h,         P = sum m v                            (Newton II)
# and the angular impulse about a fixed point o (the tank centre at the substep's start)
#     K = L1 - L0 - G,             L = sum m (x - o) x v + I omega (balls: I = 2/5 m r^2)
# where G is gravity's angular impulse: (S0 h + P0 h^2 / 2) x g for the balls' exact ballistic
# drift, S0 x g h for the water models' x += v h after v += g h (S0 = sum m (x0 - o)). By
# action and reaction the contents push the tank with F = -J / h and, about the tank centre c
# at the substep's end, tau = -K / h + (o - c) x F. A force/torque sensor at the tank centre
# reads these in tank axes; a tick reports the mean over its substeps. This is the force the
# sloshing literature takes from the fluid's momentum (its time derivative), and it holds for
# every model without a pressure integral over the walls.
#
# Sums run over fixed blocks of rows, added in block order: the same bits for any thread count.

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

BLOCK = 4096  # rows per partial sum


@nb.njit(cache=True, parallel=True, error_model='numpy')
def momentum_sums(pos, vel, omega, radius, inv_mass, n, origin, out):
    """Linear momentum, angular momentum about ``origin`` and first mass moment of n particles.

    Args:
        pos (cap, 3) [m, world], vel (cap, 3) [m/s], omega (cap, 3) [rad/s], radius (cap,) [m],
            inv_mass (cap,) [1/kg]: the particles (solid spheres; water has omega = 0).
        origin (3,) [m, world]: the point of the moments.
        out (10,): P (3) [kg m/s], L (3) [kg m^2/s], S = sum m (x - origin) (3) [kg m], M [kg].
    """
    nblk = (n + BLOCK - 1) // BLOCK
    part = np.zeros((nblk, 10))
    ox, oy, oz = origin[0], origin[1], origin[2]
    for b in nb.prange(nblk):
        acc = np.zeros(10)
        for i in range(b * BLOCK, min(n, (b + 1) * BLOCK)):
            m = 1.0 / inv_mass[i]
            rx, ry, rz = pos[i, 0] - ox, pos[i, 1] - oy, pos[i, 2] - oz
            vx, vy, vz = vel[i, 0], vel[i, 1], vel[i, 2]
            inertia = 0.4 * m * radius[i] * radius[i]
            acc[0] += m * vx
            acc[1] += m * vy
            acc[2] += m * vz
            acc[3] += m * (ry * vz - rz * vy) + inertia * omega[i, 0]
            acc[4] += m * (rz * vx - rx * vz) + inertia * omega[i, 1]
            acc[5] += m * (rx * vy - ry * vx) + inertia * omega[i, 2]
            acc[6] += m * rx
            acc[7] += m * ry
            acc[8] += m * rz
            acc[9] += m
        part[b] = acc
    out[:] = 0.0
    for b in range(nblk):
        out += part[b]


class Wrench(NamedTuple):
    """What the contents exert on the tank: force (3,) [N] and torque (3,) [N m] about the
    tank centre, both in tank axes."""

    force: np.ndarray
    torque: np.ndarray


class WrenchMeter:
    """Measures the contents' wrench on the tank over the substeps of a tick.

    Call begin() before a tick's substeps, before() and after() around each substep, and
    end() after them; ``ballistic``: the drift is exact ballistic flight (balls) rather than
    x += v h after v += g h (water), which sets gravity's angular impulse (module header).
    The moments are summed about the world origin once per substep boundary (a substep's end
    is the next one's start) and moved to the tank centre by L_o = L - o x P, S_o = S - M o.
    """

    def __init__(self, ballistic: bool) -> None:
        self.ballistic = ballistic
        self._p0 = np.zeros(10)
        self._p1 = np.zeros(10)
        self._origin = np.zeros(3)
        self._sum = np.zeros(6)
        self._count = 0

    def begin(self, parts) -> None:
        """Moments at the tick's start. ``parts``: pos, vel, omega, radius, inv_mass, n (a
        ParticleState or the working copies)."""
        self._sum[:] = 0.0
        self._count = 0
        _moments(parts, self._p0)

    def before(self, tank) -> None:
        """A substep starts: its moment point is the tank centre now."""
        self._origin = tank.position.copy()

    def after(self, parts, tank, h: float, g: np.ndarray) -> None:
        """Moments at the substep's end; adds the substep's wrench (tank axes) to the tick's.

        Args:
            h: the substep [s]; g (3,): gravity [m/s^2, world] (zero without gravity).
        """
        o = self._origin
        _moments(parts, self._p1)
        p0, p1 = self._p0, self._p1
        mass = p0[9]
        impulse = p1[0:3] - p0[0:3] - mass * g * h
        s0 = p0[6:9] - mass * o
        arm = s0 * h + (0.5 * h * h * p0[0:3] if self.ballistic else 0.0)
        angular = (p1[3:6] - np.cross(o, p1[0:3])) - (p0[3:6] - np.cross(o, p0[0:3]))
        angular -= np.cross(arm, g)
        force = -impulse / h
        torque = -angular / h + np.cross(o - tank.position, force)
        rot = tank.rotation()
        self._sum[0:3] += force @ rot
        self._sum[3:6] += torque @ rot
        self._count += 1
        self._p0, self._p1 = p1, p0

    def end(self) -> Wrench:
        """The tick's wrench: the mean over its substeps."""
        mean = self._sum / max(self._count, 1)
        return Wrench(mean[0:3].copy(), mean[3:6].copy())


_ZERO = np.zeros(3)


def _moments(parts, out: np.ndarray) -> None:
    momentum_sums(parts.pos, parts.vel, parts.omega, parts.radius, parts.inv_mass, parts.n,
                  _ZERO, out)


def static_wrench(parts, tank, g: np.ndarray) -> Wrench:
    """The wrench of contents at rest (asleep): their weight, F = M g and tau = S x g about the
    tank centre (S = sum m (x - c)), in tank axes."""
    out = np.zeros(10)
    momentum_sums(parts.pos, parts.vel, parts.omega, parts.radius, parts.inv_mass, parts.n,
                  tank.position.copy(), out)
    rot = tank.rotation()
    return Wrench((out[9] * g) @ rot, np.cross(out[6:9], g) @ rot)


__all__ = ['BLOCK', 'Wrench', 'WrenchMeter', 'momentum_sums', 'static_wrench']
