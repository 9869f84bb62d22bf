"""Wall passes: particles against the moving convex tank (world-frame planes)."""

# Method. After the drift of a substep each particle is tested against every wall plane
# ``n . x - d >= r``. A particle that went through a wall while approaching faster than the
# resting threshold is *reflected* exactly as a constant-velocity impact inside the substep
# would have left it: position mirrored by (1 + e) times the penetration, relative normal
# velocity -e v_n, Coulomb friction at the contact point (spin included) limited by the normal
# impulse. Slow (resting) contacts become velocity constraints ``v_n >= 0`` for the contact
# solver, with friction and rolling resistance (warm started from the substep before),
# so piles are held up by the solver, not by switching gravity off. Contacts within a small skin
# become speculative constraints ``v_n >= -gap / h`` (the next drift may close the gap but not
# cross it). Wall velocity is the tank's rigid motion at the contact, ``v_tank + omega x r``.
# ``clamp_inside`` runs last in every substep: whatever the solver did, every sphere ends inside
# every wall, at any speed, spin rate or time step (the tank is convex, so the projection
# cannot tunnel).

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

NO_CONTACT = -1.0e30  # a constraint v_n >= NO_CONTACT never acts


class WallScratch(NamedTuple):
    """Per-particle wall contact state of a substep (simulator._ContactArrays holds it).

    target (cap, M): minimum relative normal velocity per wall, or NO_CONTACT; lam (cap, M)
    [m/s]: accumulated normal velocity change; ft (cap, M, 3) [m/s, world]: accumulated
    velocity change by friction; fr (cap, M, 3) [rad/s, world]: accumulated spin change by
    rolling resistance; near (cap,) uint8: within the skin of some wall; clear (cap,) [m]: a
    lower bound of each particle's clearance (see wall_contacts). A resting contact keeps lam,
    ft and fr from the substep before (warm starting).
    """

    target: np.ndarray
    lam: np.ndarray
    ft: np.ndarray
    fr: np.ndarray
    near: np.ndarray
    clear: np.ndarray


class WallParams(NamedTuple):
    """The scalars of a wall contact pass: gz [m/s^2] (world-z gravity), restitution,
    friction, v_rest [m/s] (approach speeds below it do not bounce), skin [m] (gap below which
    a slow contact becomes speculative), h [s] (substep)."""

    gz: float
    restitution: float
    friction: float
    v_rest: float
    skin: float
    h: float


# A solid sphere's r^2 / I times its mass (balls.SPIN): a friction impulse at the surface
# changes the contact point's velocity by (1 + SPIN) times the centre's.
SPIN = 2.5


@nb.njit(cache=True, error_model='numpy', inline='always')
def wall_velocity(x0, x1, x2, tank_pos, tank_vel, omega):
    """Velocity of the tank's rigid body at world point x [m/s]."""
    rx = x0 - tank_pos[0]
    ry = x1 - tank_pos[1]
    rz = x2 - tank_pos[2]
    return (tank_vel[0] + omega[1] * rz - omega[2] * ry,
            tank_vel[1] + omega[2] * rx - omega[0] * rz,
            tank_vel[2] + omega[0] * ry - omega[1] * rx)


@nb.njit(cache=True, error_model='numpy', inline='always')
def _clearance(pos, i, r, normals, offsets):
    """min over the walls of (signed distance - r) of sphere i [m]; < 0 means penetration.
    min(a_k) - r is min(a_k - r) exactly (subtraction is monotone): one subtraction and, in
    the callers, one compare instead of M. NaN propagates."""
    best = np.inf
    for k in range(normals.shape[0]):
        best = min(normals[k, 0] * pos[i, 0] + normals[k, 1] * pos[i, 1]
                   + normals[k, 2] * pos[i, 2] - offsets[k], best)
    return best - r


@nb.njit(cache=True, parallel=True, error_model='numpy')
def wall_contacts(pos, vel, omega, radius, n, tank, params, scratch, reach):
    """Impacts, projections and the wall constraints of one substep.

    Args:
        pos (cap, 3) [m, world], vel (cap, 3) [m/s, world], omega (cap, 3) [rad/s, world],
            radius (cap,) [m]: state, updated.
        n: live particles.
        tank: tank.TankWalls (world-frame planes and the tank's rigid motion).
        params: WallParams (gz for the in-substep impact time, restitution e, friction mu,
            v_rest, skin, substep h).
        scratch: WallScratch, written here:
            target (cap, M) out: minimum relative normal velocity per wall, or NO_CONTACT.
            lam, ft, fr out: kept for a resting contact that was one in the substep before
                (warm starting), zeroed for the others.
            near (cap,) uint8 out: 1 if the particle is within the skin of some wall; the
                rows of target and lam are only written (and only meaningful) for those.
            clear (cap,) in/out [m]: in, a lower bound of each particle's clearance (min over
                the walls of signed distance - radius) before this substep's drift, as
                clamp_inside records it, -inf where unknown; out, a lower bound of it now,
                -inf for the ``near`` particles (this pass moves them), for clamp_inside.
        reach [m]: a bound of how far any wall moved toward a point inside the tank since
            ``clear`` was taken, plus gravity's h^2 / 2 in the drift (inf: do not use clear).
    """
    normals = tank.normals
    offsets = tank.offsets
    tank_pos = tank.position
    tank_vel = tank.velocity
    tank_omega = tank.omega
    gz = params.gz
    e = params.restitution
    mu = params.friction
    v_rest = params.v_rest
    skin = params.skin
    h = params.h
    target = scratch.target
    lam = scratch.lam
    ft = scratch.ft
    fr = scratch.fr
    near = scratch.near
    clear = scratch.clear
    m = normals.shape[0]
    for i in nb.prange(n):
        # Most particles are far from every wall. One that was clear of them by more than it
        # and the walls can have moved since is far without a plane test (the drift moved it
        # by at most |v|_1 h): exact, the test would say the same.
        drift = (abs(vel[i, 0]) + abs(vel[i, 1]) + abs(vel[i, 2])) * h + reach
        if clear[i] - drift >= skin:
            near[i] = 0
            clear[i] -= drift
            continue
        r = radius[i]
        # Test the others first, write nothing for the far ones.
        c = _clearance(pos, i, r, normals, offsets)
        far = c >= skin
        was_near = near[i] != 0  # then target holds the last substep's contacts
        near[i] = 0 if far else 1
        if far:
            clear[i] = c
            continue
        clear[i] = -np.inf
        for k in range(m):
            warm = was_near and target[i, k] != NO_CONTACT
            nx = normals[k, 0]
            ny = normals[k, 1]
            nz = normals[k, 2]
            s = nx * pos[i, 0] + ny * pos[i, 1] + nz * pos[i, 2] - offsets[k] - r
            if s >= skin:
                target[i, k] = NO_CONTACT
                lam[i, k] = 0.0
                for c3 in range(3):
                    ft[i, k, c3] = 0.0
                    fr[i, k, c3] = 0.0
                continue
            wx, wy, wz = wall_velocity(pos[i, 0], pos[i, 1], pos[i, 2], tank_pos, tank_vel,
                                       tank_omega)
            rvx = vel[i, 0] - wx
            rvy = vel[i, 1] - wy
            rvz = vel[i, 2] - wz
            vn = rvx * nx + rvy * ny + rvz * nz
            if s < 0.0 and vn < -v_rest:
                # Impact inside the substep. Step back to the moment of contact (tau before
                # the end, constant-velocity estimate), bounce with -e, and fly the rest of the
                # substep under the normal part of gravity a: exact bounce heights to O(h^2).
                a = gz * nz
                tau = min(s / vn, h)
                vn_c = vn - a * tau
                vn_new = -e * vn_c + a * tau
                s_new = -e * vn_c * tau + 0.5 * a * tau * tau
                if s_new < 0.0:
                    s_new = 0.0
                shift = s_new - s
                pos[i, 0] += shift * nx
                pos[i, 1] += shift * ny
                pos[i, 2] += shift * nz
                # Coulomb friction on the contact point's slip (spin included): it ends
                # (the ball leaves rolling) or is cut by mu times the normal change.
                tx, ty, tz = _wall_slip((rvx, rvy, rvz), vn, omega, i, r, (nx, ny, nz),
                                        tank_omega)
                vt = np.sqrt(tx * tx + ty * ty + tz * tz)
                f = 0.0
                if vt > 0.0:
                    f = min(vt / (1.0 + SPIN), mu * (1.0 + e) * (-vn_c)) / vt
                vel[i, 0] = wx + rvx - vn * nx + vn_new * nx
                vel[i, 1] = wy + rvy - vn * ny + vn_new * ny
                vel[i, 2] = wz + rvz - vn * nz + vn_new * nz
                _wall_push(vel, omega, i, r, (nx, ny, nz), (-f * tx, -f * ty, -f * tz))
                target[i, k] = 0.0  # bounced; the sweeps only keep it out of the wall
                warm = False
            elif s < 0.0:
                # Resting: the sweeps stop it (v_n >= 0), and the contact's push moves it back
                # out by the depth the drift sank it (integrate.constraint_drift); what is left
                # the projection and clamp_inside remove.
                target[i, k] = 0.0
            elif vn >= -v_rest:
                target[i, k] = -s / h
            else:
                target[i, k] = NO_CONTACT
            if not warm:
                lam[i, k] = 0.0
                for c3 in range(3):
                    ft[i, k, c3] = 0.0
                    fr[i, k, c3] = 0.0


@nb.njit(cache=True, error_model='numpy', inline='always')
def _wall_slip(rv, vn, omega, i, r, n, tank_omega):
    """Tangential slip of ball i against the wall at its contact point x - r n [m/s]: the
    relative velocity of the centres (rv, a 3-tuple; its normal part vn) less r (w - W) x n,
    W the tank's angular velocity."""
    rvx, rvy, rvz = rv
    nx, ny, nz = n
    ox = omega[i, 0] - tank_omega[0]
    oy = omega[i, 1] - tank_omega[1]
    oz = omega[i, 2] - tank_omega[2]
    return (rvx - vn * nx - r * (oy * nz - oz * ny), rvy - vn * ny - r * (oz * nx - ox * nz),
            rvz - vn * nz - r * (ox * ny - oy * nx))


@nb.njit(cache=True, error_model='numpy', inline='always')
def _wall_push(vel, omega, i, r, n, d):
    """A tangential velocity change d of ball i's centre by a force at its contact point
    x - r n: it turns the ball by -(SPIN / r) n x d (n, d 3-tuples)."""
    nx, ny, nz = n
    dx, dy, dz = d
    vel[i, 0] += dx
    vel[i, 1] += dy
    vel[i, 2] += dz
    g = SPIN / r
    omega[i, 0] -= g * (ny * dz - nz * dy)
    omega[i, 1] -= g * (nz * dx - nx * dz)
    omega[i, 2] -= g * (nx * dy - ny * dx)


@nb.njit(cache=True, error_model='numpy', inline='always')
def warm_wall_particle(i, vel, omega, radius, normals, scratch):
    """Apply what particle i's wall contacts pushed with in the substep before (warm start:
    lam n + ft on the centre, ft's turn and fr on the spin)."""
    target = scratch.target
    lam = scratch.lam
    ft = scratch.ft
    fr = scratch.fr
    r = radius[i]
    for k in range(normals.shape[0]):
        if target[i, k] == NO_CONTACT:
            continue
        nx = normals[k, 0]
        ny = normals[k, 1]
        nz = normals[k, 2]
        # the friction part in today's tangent plane (the tank may have turned)
        fx = ft[i, k, 0]
        fy = ft[i, k, 1]
        fz = ft[i, k, 2]
        fn = fx * nx + fy * ny + fz * nz
        fx -= fn * nx
        fy -= fn * ny
        fz -= fn * nz
        ft[i, k, 0] = fx
        ft[i, k, 1] = fy
        ft[i, k, 2] = fz
        lk = lam[i, k]
        vel[i, 0] += lk * nx
        vel[i, 1] += lk * ny
        vel[i, 2] += lk * nz
        _wall_push(vel, omega, i, r, (nx, ny, nz), (fx, fy, fz))
        omega[i, 0] += fr[i, k, 0]
        omega[i, 1] += fr[i, k, 1]
        omega[i, 2] += fr[i, k, 2]


@nb.njit(cache=True, error_model='numpy', inline='always')
def solve_wall_normal(i, pos, vel, tank, scratch):
    """One Gauss-Seidel update of particle i's wall constraints ``v_rel . n >= target``: the
    accumulated normal change ``lam`` stays >= 0 (a wall only pushes). tank: TankWalls."""
    normals = tank.normals
    tank_pos = tank.position
    tank_vel = tank.velocity
    tank_omega = tank.omega
    target = scratch.target
    lam = scratch.lam
    for k in range(normals.shape[0]):
        t = target[i, k]
        if t == NO_CONTACT:
            continue
        nx = normals[k, 0]
        ny = normals[k, 1]
        nz = normals[k, 2]
        wx, wy, wz = wall_velocity(pos[i, 0], pos[i, 1], pos[i, 2], tank_pos, tank_vel,
                                   tank_omega)
        vn = (vel[i, 0] - wx) * nx + (vel[i, 1] - wy) * ny + (vel[i, 2] - wz) * nz
        old = lam[i, k]
        new_lam = max(old + (t - vn), 0.0)
        lam[i, k] = new_lam
        dl = new_lam - old
        vel[i, 0] += dl * nx
        vel[i, 1] += dl * ny
        vel[i, 2] += dl * nz


@nb.njit(cache=True, error_model='numpy', inline='always')
def solve_wall_friction(i, pos, vel, omega, radius, tank, mu, mu_r, scratch):
    """One Gauss-Seidel update of particle i's wall friction and rolling resistance: the
    friction change, on the slip at the contact point, stays within mu lam (Coulomb's cone);
    rolling resistance, on the spin relative to the tank, within 5/2 mu_r lam / r (a torque
    mu_r r N on a solid sphere). tank: TankWalls."""
    normals = tank.normals
    tank_pos = tank.position
    tank_vel = tank.velocity
    tank_omega = tank.omega
    target = scratch.target
    lam = scratch.lam
    ft = scratch.ft
    fr = scratch.fr
    r = radius[i]
    for k in range(normals.shape[0]):
        lk = lam[i, k]
        if target[i, k] == NO_CONTACT or (lk == 0.0 and ft[i, k, 0] == 0.0
                                          and ft[i, k, 1] == 0.0 and ft[i, k, 2] == 0.0
                                          and fr[i, k, 0] == 0.0 and fr[i, k, 1] == 0.0
                                          and fr[i, k, 2] == 0.0):
            continue  # no contact, or one not pressing and holding nothing
        nx = normals[k, 0]
        ny = normals[k, 1]
        nz = normals[k, 2]
        wx, wy, wz = wall_velocity(pos[i, 0], pos[i, 1], pos[i, 2], tank_pos, tank_vel,
                                   tank_omega)
        rvx = vel[i, 0] - wx
        rvy = vel[i, 1] - wy
        rvz = vel[i, 2] - wz
        vn = rvx * nx + rvy * ny + rvz * nz
        tx, ty, tz = _wall_slip((rvx, rvy, rvz), vn, omega, i, r, (nx, ny, nz), tank_omega)
        ox = ft[i, k, 0]
        oy = ft[i, k, 1]
        oz = ft[i, k, 2]
        k1 = 1.0 / (1.0 + SPIN)
        fx, fy, fz = clamp3(ox - tx * k1, oy - ty * k1, oz - tz * k1, mu * lk)
        ft[i, k, 0] = fx
        ft[i, k, 1] = fy
        ft[i, k, 2] = fz
        _wall_push(vel, omega, i, r, (nx, ny, nz), (fx - ox, fy - oy, fz - oz))
        if mu_r > 0.0:
            ax = fr[i, k, 0]
            ay = fr[i, k, 1]
            az = fr[i, k, 2]
            bx, by, bz = clamp3(ax - (omega[i, 0] - tank_omega[0]),
                                 ay - (omega[i, 1] - tank_omega[1]),
                                 az - (omega[i, 2] - tank_omega[2]),
                                 SPIN * mu_r * lk / r)
            fr[i, k, 0] = bx
            fr[i, k, 1] = by
            fr[i, k, 2] = bz
            omega[i, 0] += bx - ax
            omega[i, 1] += by - ay
            omega[i, 2] += bz - az


@nb.njit(cache=True, error_model='numpy', inline='always')
def clamp3(x, y, z, limit):
    """(x, y, z) scaled down to length at most ``limit`` (>= 0): an accumulated friction
    impulse kept inside its cone."""
    s2 = x * x + y * y + z * z
    if s2 > limit * limit:
        f = limit / np.sqrt(s2)
        return x * f, y * f, z * f
    return x, y, z


@nb.njit(cache=True, parallel=True, error_model='numpy')
def solve_walls(pos, vel, omega, radius, n, tank, mu, mu_r, scratch):
    """One sweep of every particle's wall constraints (independent per particle: parallel);
    particles not ``near`` a wall (see wall_contacts) have none. tank: TankWalls; mu:
    friction; mu_r: rolling resistance; scratch: WallScratch from wall_contacts (target, lam,
    ft, fr updated; near read)."""
    normals = tank.normals
    near = scratch.near
    for i in nb.prange(n):
        if near[i]:
            warm_wall_particle(i, vel, omega, radius, normals, scratch)
            solve_wall_normal(i, pos, vel, tank, scratch)
            solve_wall_friction(i, pos, vel, omega, radius, tank, mu, mu_r, scratch)


@nb.njit(cache=True, error_model='numpy', inline='always')
def project_wall_particle(i, pos, radius, normals, offsets):
    """Move sphere i inside every wall (one sweep; exact for a box)."""
    r = radius[i]
    for k in range(normals.shape[0]):
        s = (normals[k, 0] * pos[i, 0] + normals[k, 1] * pos[i, 1]
             + normals[k, 2] * pos[i, 2] - offsets[k] - r)
        if s < 0.0:
            pos[i, 0] -= s * normals[k, 0]
            pos[i, 1] -= s * normals[k, 1]
            pos[i, 2] -= s * normals[k, 2]


@nb.njit(cache=True, parallel=True, error_model='numpy')
def project_walls(pos, radius, n, normals, offsets):
    """Move every sphere to be inside every wall (one sweep; exact for a box)."""
    for i in nb.prange(n):
        project_wall_particle(i, pos, radius, normals, offsets)


@nb.njit(cache=True, parallel=True, error_model='numpy')
def clamp_inside(pos, vel, radius, n, tank, sweeps, clear, moved):
    """Final containment: project into every wall and drop any velocity into a touched wall.

    Alternating projections onto the planes (``sweeps`` rounds; one is exact for a box), then
    relative normal velocity into a wall the sphere touches is removed, so the next drift does
    not start by leaving. tank: TankWalls.

    clear (cap,) in/out [m], or a 0-length array for none: in, a lower bound of each
    particle's clearance (min over the walls of signed distance - radius) from wall_contacts;
    out, a lower bound of it now where the particle is inside, -inf where it was moved (the
    next substep's wall_contacts skips the plane tests of the particles far inside).
    moved [m]: a bound of how far any particle moved since wall_contacts (the contact
    passes); a particle clear by more than that is inside without a plane test.
    """
    normals = tank.normals
    offsets = tank.offsets
    tank_pos = tank.position
    tank_vel = tank.velocity
    omega = tank.omega
    m = normals.shape[0]
    record = clear.shape[0] > 0
    for i in nb.prange(n):
        if record and clear[i] - moved >= 0.0:
            clear[i] -= moved  # inside every wall (most particles): exact, as the test says
            continue
        r = radius[i]
        c = _clearance(pos, i, r, normals, offsets)
        if c >= 0.0:  # inside every wall (most particles): nothing to do
            if record:
                clear[i] = c
            continue
        if record:
            clear[i] = -np.inf
        for _ in range(sweeps):
            pushed = False
            for k in range(m):
                s = (normals[k, 0] * pos[i, 0] + normals[k, 1] * pos[i, 1]
                     + normals[k, 2] * pos[i, 2] - offsets[k] - r)
                if s < 0.0:
                    pushed = True
                    pos[i, 0] -= s * normals[k, 0]
                    pos[i, 1] -= s * normals[k, 1]
                    pos[i, 2] -= s * normals[k, 2]
                    wx, wy, wz = wall_velocity(pos[i, 0], pos[i, 1], pos[i, 2], tank_pos,
                                               tank_vel, omega)
                    vn = ((vel[i, 0] - wx) * normals[k, 0] + (vel[i, 1] - wy) * normals[k, 1]
                          + (vel[i, 2] - wz) * normals[k, 2])
                    if vn < 0.0:
                        vel[i, 0] -= vn * normals[k, 0]
                        vel[i, 1] -= vn * normals[k, 1]
                        vel[i, 2] -= vn * normals[k, 2]
            if not pushed:
                break


@nb.njit(cache=True, parallel=True, error_model='numpy')
def wall_clearance(pos, radius, n, normals, offsets, out):
    """out[i] = min over walls of (signed distance - radius) [m]; < 0 means penetration."""
    m = normals.shape[0]
    for i in nb.prange(n):
        best = np.inf
        for k in range(m):
            s = (normals[k, 0] * pos[i, 0] + normals[k, 1] * pos[i, 1]
                 + normals[k, 2] * pos[i, 2] - offsets[k] - radius[i])
            if s < best:
                best = s
        out[i] = best


@nb.njit(cache=True, error_model='numpy')
def touching(target, near, n, out):
    """Indices of the first n particles with any wall contact (near, and some target !=
    NO_CONTACT) into out[:k]; returns k. Ascending (deterministic)."""
    k = 0
    for i in range(n):
        if near[i] == 0:
            continue
        for w in range(target.shape[1]):
            if target[i, w] != NO_CONTACT:
                out[k] = i
                k += 1
                break
    return k
