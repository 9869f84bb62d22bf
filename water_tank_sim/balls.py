"""Ball contact model: restitution, Coulomb friction with spin, rolling resistance and overlap
projection between solid spheres."""

# Method (sequential impulses with warm starting and split position correction, cf. Catto 2005
# and Box2D's solver; Erleben 2004):
# 1. ``pair_contacts`` classifies each candidate pair (from the octree, with a skin) after the
#    substep's drift: an *impact* (overlapping and approaching faster than the resting
#    threshold) is resolved at once as a binary collision (-e v_n, Coulomb friction at the
#    contact point, spin included) and pushed apart by e times the overlap, which together
#    reproduce an exact constant-velocity impact inside the substep; impacts are applied pair
#    by pair, so none can add energy; every contact then enters the sweeps: a resting overlap
#    gets v_n >= 0; a slow pair within the skin gets the speculative v_n >= -gap/h (if its gap
#    could close within the substep at its approach speed plus a margin); a fast pair that is
#    not yet touching gets no constraint (it will overlap next substep and be an impact, so its
#    bounce keeps its energy). A contact that was one in the substep before starts from the
#    impulses it ended with there (warm starting, ``Accumulated``): a resting pile's contacts
#    then hold their load from the first sweep, and the sweeps only correct what changed.
# 2. ``solve_contacts`` applies the warm start, then runs Gauss-Seidel sweeps over the wall and
#    pair contacts with accumulated, clamped impulses: the normal impulse lambda >= 0; the
#    friction impulse, a vector in the tangent plane acting on the relative velocity at the
#    contact point (v_j - v_i - (r_j w_j + r_i w_i) x n), clamped to |f| <= mu lambda
#    (Coulomb's cone), with the effective mass of two solid spheres (inertia (2/5) m r^2: the
#    tangential response is 7/2 of the normal one); the rolling resistance, an angular impulse
#    on the relative spin w_j - w_i, clamped to mu_r r_eff lambda (Ai et al. 2011, model A).
#    Impulses are equal and opposite, so linear momentum is conserved to round-off in every
#    pair, and angular momentum about the contact point too.
# 3. ``project_contacts`` removes the remaining overlap by mass-weighted position moves that leave
#    velocities alone (split impulse): overlaps are corrected without injecting kinetic energy,
#    and the centre of mass does not move.
# Resting piles are held by the velocity constraints (no gravity switching), so they flow the
# moment the tank tilts. Pairs are visited in the octree's sorted (i, j) order: deterministic.

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from .cellgrid import counting_sort
from .walls import (clamp3, project_wall_particle, solve_wall_friction, solve_wall_normal,
                    warm_wall_particle)

# Fused multiply-adds only (no reassociation, no NaN/inf assumptions): shorter dependency
# chains in the serial sweeps; results stay deterministic on a machine.
FMA = {'contract'}
# A solid sphere's r^2 / I times its mass: 1 / (2/5). An impulse P at the surface changes the
# contact point's tangential velocity by (1 + SPIN) P / m.
SPIN = 2.5
# A slow pair closer than this fraction of the skin counts as touching (Box2D's linear slop):
# the sweeps stop it there instead of letting it close the last gap at gap / h, which a
# jammed ball in a corner turned into a velocity of mm/s that the projection took back
# every substep (it never moved and kept the pile awake).
SLOP = 0.01


class Spheres(NamedTuple):
    """The particle arrays the contact kernels read and update (the state or its working
    copies): pos, vel, omega (cap, 3) [m, m/s, rad/s, world]; radius, inv_mass (cap,)
    [m, 1/kg]."""

    pos: np.ndarray
    vel: np.ndarray
    omega: np.ndarray
    radius: np.ndarray
    inv_mass: np.ndarray


class Contacts(NamedTuple):
    """The contacts of a substep (pair_contacts writes rows [0, m)): ci, cj (P,) int64
    particle indices; normal (P, 3): unit normal i -> j; target (P,) [m/s]: minimum relative
    normal velocity (v_j - v_i) . n; lam (P,) [N s]: accumulated normal impulse on j; ft (P, 3)
    [N s, world]: accumulated friction impulse on j; fr (P, 3) [N m s, world]: accumulated
    rolling-resistance angular impulse on j; cp (P,) int64: the contact's candidate row;
    mass (P, 8): the pair's response constants, written once a substep so that the sweeps
    divide nothing: 1 / (w_i + w_j), the friction row's 1 / ((1 + SPIN)(w_i + w_j)), the
    rolling row's 1 / (1/I_i + 1/I_j), its limit mu_r r_eff per unit normal impulse, and the
    spin gains (_gains) g_i, g_j, q_i, q_j."""

    ci: np.ndarray
    cj: np.ndarray
    normal: np.ndarray
    target: np.ndarray
    lam: np.ndarray
    ft: np.ndarray
    fr: np.ndarray
    cp: np.ndarray
    mass: np.ndarray


class Accumulated(NamedTuple):
    """What each candidate pair's contact ended its last substep with (warm starting): lam
    (P,), ft (P, 3), fr (P, 3) as in Contacts; stamp (P,) int64: the substep that wrote them
    (only the substep right after it reads them)."""

    lam: np.ndarray
    ft: np.ndarray
    fr: np.ndarray
    stamp: np.ndarray


class SolveParams(NamedTuple):
    """The scalars of solve_contacts: iterations (sweeps), friction mu, rolling mu_r, stamp
    (this substep's number, written with the impulses), shock (one more sweep of the normal
    rows with shock propagation: gravity on)."""

    iterations: int
    friction: float
    rolling: float
    stamp: int
    shock: bool


class ContactParams(NamedTuple):
    """The scalars of pair_contacts: restitution e, friction mu, rolling mu_r (rolling
    resistance: torque mu_r r_eff N), v_rest [m/s] (resting threshold), skin [m], h [s]
    (substep), v_spec [m/s] (speculative margin, see there), stamp: this substep's number."""

    restitution: float
    friction: float
    rolling: float
    v_rest: float
    skin: float
    h: float
    v_spec: float
    stamp: int


@nb.njit(cache=True, error_model='numpy', inline='always')
def _pair_normal(pos, i, j):
    """Unit normal from i to j and the distance; a fixed direction for coincident centres."""
    dx = pos[j, 0] - pos[i, 0]
    dy = pos[j, 1] - pos[i, 1]
    dz = pos[j, 2] - pos[i, 2]
    d = np.sqrt(dx * dx + dy * dy + dz * dz)
    if d > 1e-12:
        return dx / d, dy / d, dz / d, d
    # Coincident: any fixed direction separates them; this one is not axis-aligned, so a pile
    # of coincident spawns does not line up on a wall normal.
    return 0.8017837257372732, 0.5345224838248488, 0.2672612419124244, d


@nb.njit(cache=True, error_model='numpy', inline='always')
def _dist2(pos, i, j):
    dx = pos[j, 0] - pos[i, 0]
    dy = pos[j, 1] - pos[i, 1]
    dz = pos[j, 2] - pos[i, 2]
    return dx * dx + dy * dy + dz * dz


@nb.njit(cache=True, error_model='numpy', inline='always')
def _slip(vel, omega, radius, i, j, nx, ny, nz):
    """Tangential relative velocity of j against i at their contact point [m/s, world]:
    (v_j - v_i - (r_j w_j + r_i w_i) x n) without its normal part, and v_n."""
    ri = radius[i]
    rj = radius[j]
    rvx = vel[j, 0] - vel[i, 0]
    rvy = vel[j, 1] - vel[i, 1]
    rvz = vel[j, 2] - vel[i, 2]
    vn = rvx * nx + rvy * ny + rvz * nz
    sx = rj * omega[j, 0] + ri * omega[i, 0]
    sy = rj * omega[j, 1] + ri * omega[i, 1]
    sz = rj * omega[j, 2] + ri * omega[i, 2]
    return (rvx - vn * nx - (sy * nz - sz * ny), rvy - vn * ny - (sz * nx - sx * nz),
            rvz - vn * nz - (sx * ny - sy * nx), vn)


@nb.njit(cache=True, error_model='numpy', inline='always')
def _gains(spheres, i, j):
    """(g_i, g_j, q_i, q_j): a solid sphere's spin change per unit moment of a surface
    impulse, 1 / (I r) = SPIN w / r, and per unit angular impulse, 1 / I = SPIN w / r^2."""
    gi = SPIN * spheres.inv_mass[i] / spheres.radius[i]
    gj = SPIN * spheres.inv_mass[j] / spheres.radius[j]
    return gi, gj, gi / spheres.radius[i], gj / spheres.radius[j]


@nb.njit(cache=True, error_model='numpy', inline='always')
def _apply(spheres, i, j, n, jn, p, m, g):
    """Apply the impulse jn n + p on j and its opposite on i (n the unit normal i -> j, p in
    the tangent plane, at the contact point: it turns both), and the angular impulse m on j,
    -m on i (n, p, m 3-tuples, world frame); g: the pair's _gains."""
    vel = spheres.vel
    omega = spheres.omega
    nx, ny, nz = n
    px, py, pz = p
    mx, my, mz = m
    wi = spheres.inv_mass[i]
    wj = spheres.inv_mass[j]
    ix = jn * nx + px
    iy = jn * ny + py
    iz = jn * nz + pz
    vel[i, 0] -= wi * ix
    vel[i, 1] -= wi * iy
    vel[i, 2] -= wi * iz
    vel[j, 0] += wj * ix
    vel[j, 1] += wj * iy
    vel[j, 2] += wj * iz
    # n x p: both balls turn the same way (r_i n x (-p) on i, -r_j n x p on j)
    cx = ny * pz - nz * py
    cy = nz * px - nx * pz
    cz = nx * py - ny * px
    gi, gj, qi, qj = g
    omega[i, 0] -= gi * cx + qi * mx
    omega[i, 1] -= gi * cy + qi * my
    omega[i, 2] -= gi * cz + qi * mz
    omega[j, 0] += qj * mx - gj * cx
    omega[j, 1] += qj * my - gj * cy
    omega[j, 2] += qj * mz - gj * cz


@nb.njit(cache=True, error_model='numpy', fastmath=FMA)
def pair_contacts(spheres, pi, pj, params, contacts, acc):
    """Classify candidate pairs after the drift, apply impacts, compact the contacts.

    Candidates may come from a neighbour list built earlier with a larger search radius
    (reused across substeps); only pairs that are a contact now are kept.

    Args:
        spheres: Spheres (pos updated by impact shifts, vel and omega by impacts).
        pi, pj (P,) int64: candidate pairs, i < j, in a deterministic order.
        params: ContactParams (e, mu, mu_r, v_rest, skin, h, v_spec, stamp). A slow pair
            within the skin is a speculative contact only if it could close its gap within
            the substep at its approach speed plus v_spec (a resting pile's side neighbours,
            4 % apart, are not: ~80 % of its contacts, never active).
        contacts: Contacts, out: ci, cj in candidate order, normal, target, cp; lam, ft, fr
            from ``acc`` where the candidate was a resting contact in the substep before
            (stamp - 1), zero otherwise (new contacts and impacts).
        acc: Accumulated, read (written back by solve_contacts).

    Returns:
        (m, shifted): the number of contacts m (rows [0, m) of the outputs are valid), and the
        largest distance an impact moved a particle [m] (0 without impacts).
    """
    pos = spheres.pos
    vel = spheres.vel
    omega = spheres.omega
    radius = spheres.radius
    inv_mass = spheres.inv_mass
    e = params.restitution
    mu = params.friction
    mu_r = params.rolling
    v_rest = params.v_rest
    skin = params.skin
    h = params.h
    v_spec = params.v_spec
    prev = params.stamp - 1
    ci = contacts.ci
    cj = contacts.cj
    normal = contacts.normal
    target = contacts.target
    lam = contacts.lam
    ft = contacts.ft
    fr = contacts.fr
    cp = contacts.cp
    m = 0
    shifted = 0.0
    for p in range(pi.shape[0]):
        i = np.uint64(pi[p])  # unsigned: no negative-index wraparound test on every access
        j = np.uint64(pj[p])
        rr = radius[i] + radius[j]
        rs = rr + skin
        d2 = _dist2(pos, i, j)
        if d2 >= rs * rs:
            continue  # beyond the skin: no root, no divide
        # Nor for a pair that cannot be a contact at any approach speed: (v_spec - vn) h
        # is below (v_spec + |dv|_1) h, so a gap beyond that is neither a contact nor an
        # impact (the side neighbours of a resting lattice: most candidates of a pile).
        dv1 = (abs(vel[j, 0] - vel[i, 0]) + abs(vel[j, 1] - vel[i, 1])
               + abs(vel[j, 2] - vel[i, 2]))
        rc = rr + (v_spec + dv1) * h
        if d2 > rc * rc:
            continue
        nx, ny, nz, d = _pair_normal(pos, i, j)
        gap = d - radius[i] - radius[j]
        if gap >= skin:
            continue
        vn = ((vel[j, 0] - vel[i, 0]) * nx + (vel[j, 1] - vel[i, 1]) * ny
              + (vel[j, 2] - vel[i, 2]) * nz)
        warm = False
        # The tests below are written as one compare each (max/min compile to selects, and
        # a - b < 0 is exactly a < b): "overlapping" alone is a coin flip in a landing
        # block, and LLVM tests it first if it is a branch of its own (a mispredict each).
        if max(gap, vn + v_rest) < 0.0:
            # Impact: a binary collision with the current velocities (Poisson/Newton for one
            # pair, e <= 1), applied pair by pair, so no impact can add energy; afterwards the
            # pair is only a non-penetration constraint for the solver sweeps.
            wsum = inv_mass[i] + inv_mass[j]
            jn = -(1.0 + e) * vn / wsum
            tx, ty, tz, _ = _slip(vel, omega, radius, i, j, nx, ny, nz)
            vt = np.sqrt(tx * tx + ty * ty + tz * tz)
            jt = 0.0
            if vt > 0.0 and mu > 0.0:
                # Stick (the contact points' slip ends) or slide (Coulomb: mu jn)
                jt = min(vt / ((1.0 + SPIN) * wsum), mu * jn) / vt
            _apply(spheres, i, j, (nx, ny, nz), jn, (-jt * tx, -jt * ty, -jt * tz),
                   (0.0, 0.0, 0.0), _gains(spheres, i, j))
            t = 0.0
            if e > 0.0:
                # Separate by e times the overlap too: with the bounce this is the exact
                # constant-velocity impact inside the substep.
                shift = -gap * e / wsum
                a = shift * inv_mass[i]
                b = shift * inv_mass[j]
                shifted = max(shifted, a, b)
                pos[i, 0] -= a * nx
                pos[i, 1] -= a * ny
                pos[i, 2] -= a * nz
                pos[j, 0] += b * nx
                pos[j, 1] += b * ny
                pos[j, 2] += b * nz
        else:
            # Not an impact: a resting overlap (gap < 0, so vn >= -v_rest here) is kept with
            # t = 0; a slow pair within the skin is kept with t = -(gap - slop) / h if it can
            # close its gap within the substep unless the sweeps add > v_spec; a fast pair
            # not yet touching is dropped (next substep's impact keeps its energy).
            if min(vn + v_rest, max((v_spec - vn) * h, 0.0) - gap) < 0.0:
                continue
            t = min(0.0, (SLOP * skin - gap) / h)
            warm = acc.stamp[p] == prev
        ci[m] = i
        cj[m] = j
        normal[m, 0] = nx
        normal[m, 1] = ny
        normal[m, 2] = nz
        target[m] = t
        cp[m] = p
        wi = inv_mass[i]
        wj = inv_mass[j]
        ri = radius[i]
        rj = radius[j]
        k = contacts.mass
        k[m, 0] = 1.0 / (wi + wj)
        k[m, 1] = k[m, 0] * (1.0 / (1.0 + SPIN))
        gi, gj, qi, qj = _gains(spheres, i, j)
        k[m, 2] = 1.0 / (qi + qj)
        k[m, 3] = mu_r * ri * rj / (ri + rj)
        k[m, 4] = gi
        k[m, 5] = gj
        k[m, 6] = qi
        k[m, 7] = qj
        if warm:
            lam[m] = acc.lam[p]
            # the friction impulse in today's tangent plane (the normal has turned a little)
            fx = acc.ft[p, 0]
            fy = acc.ft[p, 1]
            fz = acc.ft[p, 2]
            fn = fx * nx + fy * ny + fz * nz
            ft[m, 0] = fx - fn * nx
            ft[m, 1] = fy - fn * ny
            ft[m, 2] = fz - fn * nz
            fr[m, 0] = acc.fr[p, 0]
            fr[m, 1] = acc.fr[p, 1]
            fr[m, 2] = acc.fr[p, 2]
        else:
            lam[m] = 0.0
            ft[m, 0] = ft[m, 1] = ft[m, 2] = 0.0
            fr[m, 0] = fr[m, 1] = fr[m, 2] = 0.0
        m += 1
    return m, shifted


@nb.njit(cache=True, error_model='numpy')
def carry_accumulated(old_pi, old_pj, old, stamp, new_pi, new_pj, new, n):
    """Copy the impulses of last substep's contacts (``old`` rows stamped ``stamp``) to the
    same pairs of a new candidate list (new_pi < new_pj), so that a neighbour rebuild does not
    cold-start a resting pile (every contact losing its load at once jolts the whole pile by
    g h). old, new: Accumulated; n: particles.

    old_pi, old_pj may be renumbered rows (a re-order), so a pair may come as i > j: its
    normal then points the other way and the impulses on "j" change sign (lam does not).
    The old contacts are bucketed by their lower particle (a counting sort), and each new
    pair looks among its lower particle's few: O(pairs).

    Returns:
        How many contacts were carried over.
    """
    old_stamp, old_lam, old_ft, old_fr = old.stamp, old.lam, old.ft, old.fr
    new_stamp, new_lam, new_ft, new_fr = new.stamp, new.lam, new.ft, new.fr
    start = np.zeros(n + 1, np.int64)
    for q in range(old_pi.shape[0]):
        if old_stamp[q] == stamp:
            start[min(old_pi[q], old_pj[q]) + 1] += 1
    for i in range(n):
        start[i + 1] += start[i]
    fill = start[:-1].copy()
    rows = np.empty(start[n], np.int64)
    other = np.empty(start[n], np.int64)  # each bucket's higher particles, side by side
    for q in range(old_pi.shape[0]):
        if old_stamp[q] == stamp:
            a = min(old_pi[q], old_pj[q])
            rows[fill[a]] = q
            other[fill[a]] = max(old_pi[q], old_pj[q])
            fill[a] += 1
    carried = 0
    for p in range(new_pi.shape[0]):
        a = new_pi[p]
        b = new_pj[p]
        for r in range(start[a], start[a + 1]):
            if other[r] != b:
                continue
            q = rows[r]
            sign = -1.0 if old_pi[q] > old_pj[q] else 1.0
            new_lam[p] = old_lam[q]
            for c in range(3):
                new_ft[p, c] = sign * old_ft[q, c]
                new_fr[p, c] = sign * old_fr[q, c]
            new_stamp[p] = stamp
            carried += 1
            break
    return carried


@nb.njit(cache=True, error_model='numpy', inline='always')
def _shock_weights(nz, wi, wj):
    """Inverse masses for a shock-propagation sweep: the lower particle of a pair that is
    stacked along gravity (|n_z| > 0.5) is held fixed, so the sweep carries support up a
    stack in one pass (Guendelman et al. 2003); side-by-side pairs keep their masses."""
    if nz > 0.5:
        return 0.0, wj
    if nz < -0.5:
        return wi, 0.0
    return wi, wj


@nb.njit(cache=True, error_model='numpy', inline='always')
def _normal_sweep(m, spheres, contacts, shock):
    """One Gauss-Seidel sweep of the m contacts' normal impulses (accumulated, lambda >= 0);
    with ``shock`` the lower particle of each stacked pair is held fixed (_shock_weights).
    The arrays are read from the bundles once, before the loop: read per contact, the
    friction sweep ran 7x slower."""
    vel = spheres.vel
    inv_mass = spheres.inv_mass
    ci = contacts.ci
    cj = contacts.cj
    normal = contacts.normal
    target = contacts.target
    lam = contacts.lam
    k = contacts.mass
    for p in range(m):
        i = np.uint64(ci[p])  # unsigned: no negative-index wraparound test per access
        j = np.uint64(cj[p])
        wi = inv_mass[i]
        wj = inv_mass[j]
        nx = normal[p, 0]
        ny = normal[p, 1]
        nz = normal[p, 2]
        kn = k[p, 0]
        if shock:
            wi, wj = _shock_weights(nz, wi, wj)
            kn = 1.0 / (wi + wj)
        vn = ((vel[j, 0] - vel[i, 0]) * nx + (vel[j, 1] - vel[i, 1]) * ny
              + (vel[j, 2] - vel[i, 2]) * nz)
        old = lam[p]
        new_lam = max(old + (target[p] - vn) * kn, 0.0)
        lam[p] = new_lam
        dl = new_lam - old
        vel[i, 0] -= dl * wi * nx
        vel[i, 1] -= dl * wi * ny
        vel[i, 2] -= dl * wi * nz
        vel[j, 0] += dl * wj * nx
        vel[j, 1] += dl * wj * ny
        vel[j, 2] += dl * wj * nz


@nb.njit(cache=True, error_model='numpy', inline='always')
def _friction_sweep(m, spheres, contacts, mu, mu_r):
    """One Gauss-Seidel sweep of the m contacts' friction (the impulse that ends the slip at
    the contact point, within Coulomb's cone mu lambda) and rolling resistance (the angular
    impulse that ends the relative spin, within mu_r r_eff lambda), both accumulated."""
    vel = spheres.vel
    omega = spheres.omega
    radius = spheres.radius
    ci = contacts.ci
    cj = contacts.cj
    normal = contacts.normal
    k = contacts.mass
    lamv = contacts.lam
    ft = contacts.ft
    fr = contacts.fr
    for p in range(m):
        lam = lamv[p]
        if lam == 0.0 and ft[p, 0] == 0.0 and ft[p, 1] == 0.0 and ft[p, 2] == 0.0 and (
                fr[p, 0] == 0.0 and fr[p, 1] == 0.0 and fr[p, 2] == 0.0):
            continue  # not pressing and holding nothing: the cone is a point, nothing changes
        i = np.uint64(ci[p])
        j = np.uint64(cj[p])
        nx = normal[p, 0]
        ny = normal[p, 1]
        nz = normal[p, 2]
        tx, ty, tz, _ = _slip(vel, omega, radius, i, j, nx, ny, nz)
        kt = k[p, 1]
        ox = ft[p, 0]
        oy = ft[p, 1]
        oz = ft[p, 2]
        fx, fy, fz = clamp3(ox - tx * kt, oy - ty * kt, oz - tz * kt, mu * lam)
        ft[p, 0] = fx
        ft[p, 1] = fy
        ft[p, 2] = fz
        mx = 0.0
        my = 0.0
        mz = 0.0
        if mu_r > 0.0:
            kr = k[p, 2]
            ax = fr[p, 0]
            ay = fr[p, 1]
            az = fr[p, 2]
            bx, by, bz = clamp3(ax - (omega[j, 0] - omega[i, 0]) * kr,
                                 ay - (omega[j, 1] - omega[i, 1]) * kr,
                                 az - (omega[j, 2] - omega[i, 2]) * kr, k[p, 3] * lam)
            fr[p, 0] = bx
            fr[p, 1] = by
            fr[p, 2] = bz
            mx = bx - ax
            my = by - ay
            mz = bz - az
        _apply(spheres, i, j, (nx, ny, nz), 0.0, (fx - ox, fy - oy, fz - oz), (mx, my, mz),
               (k[p, 4], k[p, 5], k[p, 6], k[p, 7]))


@nb.njit(cache=True, error_model='numpy', fastmath=FMA)
def solve_contacts(m, spheres, params, contacts, acc, wall_particles, tank, wall):
    """Warm start, then Gauss-Seidel sweeps over the wall and the m pair contacts.

    spheres: Spheres (vel, omega updated); params: SolveParams; contacts: Contacts from
    pair_contacts (lam, ft, fr updated); acc: Accumulated, written for the next substep (rows
    cp, with params.stamp); wall_particles: the particles with a wall contact; tank:
    tank.TankWalls; wall: walls.WallScratch (target read, lam, ft, fr updated).

    Serial in contact order (deterministic). Pair impulses are equal and opposite, so
    momentum is conserved to round-off; walls see the pile's pushes within the same sweep,
    which is what holds a stack up.
    """
    pos = spheres.pos
    vel = spheres.vel
    omega = spheres.omega
    radius = spheres.radius
    ci = contacts.ci
    cj = contacts.cj
    normal = contacts.normal
    lam = contacts.lam
    ft = contacts.ft
    fr = contacts.fr
    mu = params.friction
    mu_r = params.rolling
    # Warm start: what each contact pushed with in the substep before.
    for q in range(wall_particles.shape[0]):
        warm_wall_particle(wall_particles[q], vel, omega, radius, tank.normals, wall)
    for p in range(m):
        i = np.uint64(ci[p])
        j = np.uint64(cj[p])
        k = contacts.mass
        _apply(spheres, i, j, (normal[p, 0], normal[p, 1], normal[p, 2]), lam[p],
               (ft[p, 0], ft[p, 1], ft[p, 2]), (fr[p, 0], fr[p, 1], fr[p, 2]),
               (k[p, 4], k[p, 5], k[p, 6], k[p, 7]))
    for _ in range(params.iterations):
        # Every normal row, then every friction row: friction then only sees the slip that is
        # left once nothing moves into anything (a ball pushed by gravity against a neighbour
        # on the floor is stopped by the neighbour, not spun up by the floor first). Walls
        # first, then pairs from the bottom up (candidates are sorted by height): one sweep
        # carries the floor's support up a whole stack instead of one layer.
        for q in range(wall_particles.shape[0]):
            solve_wall_normal(wall_particles[q], pos, vel, tank, wall)
        _normal_sweep(m, spheres, contacts, False)
        for q in range(wall_particles.shape[0]):
            solve_wall_friction(wall_particles[q], pos, vel, omega, radius, tank, mu, mu_r,
                                wall)
        _friction_sweep(m, spheres, contacts, mu, mu_r)
    if params.shock:
        # One more sweep of the normal rows with shock propagation: it only acts on contacts
        # still pressing together, i.e. a stack resting on the floor, whose lower particles the
        # floor supports anyway; a landing stack is held up in one bottom-up pass instead of
        # being compressed layer by layer (the projection would need O(layers^2) sweeps).
        _normal_sweep(m, spheres, contacts, True)
    # The walls' normal rows have the last word: a ball wedged between a wall and the pile
    # leaves the sweeps with no velocity into the wall.
    for q in range(wall_particles.shape[0]):
        solve_wall_normal(wall_particles[q], pos, vel, tank, wall)
    for p in range(m):
        c = contacts.cp[p]
        acc.lam[c] = lam[p]
        acc.ft[c, 0] = ft[p, 0]
        acc.ft[c, 1] = ft[p, 1]
        acc.ft[c, 2] = ft[p, 2]
        acc.fr[c, 0] = fr[p, 0]
        acc.fr[c, 1] = fr[p, 1]
        acc.fr[c, 2] = fr[p, 2]
        acc.stamp[c] = params.stamp


@nb.njit(cache=True, error_model='numpy', fastmath=FMA)
def project_contacts(iterations, m, spheres, ci, cj, wall_particles, tank, tol, shock):
    """Remove the contacts' overlap by mass-weighted position moves (split impulse).

    Velocities are untouched (no kinetic energy injected); mass weighting keeps the centre of
    mass fixed. Walls are projected before each sweep, pairs follow bottom-up; stops once the
    largest overlap seen in a sweep is below ``tol`` [m]. With ``shock`` (gravity on) the first
    sweep holds the lower particle of each stacked pair fixed (shock propagation, as in
    solve_contacts): a stack that sank by g h^2 / 2 in the drift is lifted off the floor in one
    bottom-up pass, where mass-weighted Gauss-Seidel needs O(layers^2) sweeps (a 27-layer pile
    never met the tolerance in 64). spheres: Spheres (pos updated); ci, cj: the m pairs;
    tank: tank.TankWalls.

    Returns:
        (sweeps, moved): the sweeps done, and a bound of how far any particle moved per pair it
        is in [m]: the sum over the sweeps of the largest overlap corrected (a move is at most
        the pair's overlap).
    """
    pos = spheres.pos
    radius = spheres.radius
    inv_mass = spheres.inv_mass
    wall_normals = tank.normals
    wall_offsets = tank.offsets
    moved = 0.0
    for it in range(iterations):
        sh = shock and it == 0
        for q in range(wall_particles.shape[0]):
            project_wall_particle(wall_particles[q], pos, radius, wall_normals, wall_offsets)
        worst = 0.0
        for p in range(m):
            i = np.uint64(ci[p])  # unsigned: no negative-index wraparound test per access
            j = np.uint64(cj[p])
            rr = radius[i] + radius[j]
            if _dist2(pos, i, j) >= rr * rr:
                continue  # apart (most candidates): no root, no divide
            nx, ny, nz, d = _pair_normal(pos, i, j)
            overlap = rr - d  # >= 0: sqrt is monotone and correctly rounded
            worst = max(worst, overlap)
            wi = inv_mass[i]
            wj = inv_mass[j]
            if sh:
                wi, wj = _shock_weights(nz, wi, wj)
            c = overlap / (wi + wj)
            pos[i, 0] -= c * wi * nx
            pos[i, 1] -= c * wi * ny
            pos[i, 2] -= c * wi * nz
            pos[j, 0] += c * wj * nx
            pos[j, 1] += c * wj * ny
            pos[j, 2] += c * wj * nz
        moved += worst
        if worst < tol:
            return it + 1, moved
    return iterations, moved


@nb.njit(cache=True, error_model='numpy')
def max_overlap(pos, radius, pi, pj):
    """Largest overlap r_i + r_j - |x_i - x_j| over the pairs, or 0 [m]."""
    worst = 0.0
    for p in range(pi.shape[0]):
        i = pi[p]
        j = pj[p]
        dx = pos[j, 0] - pos[i, 0]
        dy = pos[j, 1] - pos[i, 1]
        dz = pos[j, 2] - pos[i, 2]
        ov = radius[i] + radius[j] - np.sqrt(dx * dx + dy * dy + dz * dz)
        if ov > worst:
            worst = ov
    return worst


@nb.njit(cache=True, error_model='numpy')
def height_order(pos, pi, pj, layer):
    """Permutation of the pairs bottom-up: by floor(min(z_i, z_j) / layer) [m], and within a
    layer the side-by-side pairs before the stacked ones (|dz| > |d| / 2); stable (ties keep
    their order), i.e. a counting sort over (layer, kind) instead of a full float sort.

    The kind key is for speed: a stacked pair in a pile presses (an active contact), a side
    pair mostly does not, so grouping them keeps the sweeps' branches predictable. Solving a
    layer's side pairs before the pairs that carry it up keeps the sweep bottom-up.
    """
    m = pi.shape[0]
    order = np.empty(m, np.int64)
    if m == 0:
        return order
    zlo = np.inf
    zhi = -np.inf
    zs = np.empty(m)
    kind = np.empty(m, np.int64)
    for p in range(m):
        i = np.uint64(pi[p])
        j = np.uint64(pj[p])
        zi = pos[i, 2]
        zj = pos[j, 2]
        z = min(zi, zj)
        zs[p] = z
        zlo = min(zlo, z)
        zhi = max(zhi, z)
        dz2 = 4.0 * (zj - zi) ** 2
        kind[p] = 1 if dz2 > _dist2(pos, i, j) else 0
    nb_ = int((zhi - zlo) / layer) + 1
    if not nb_ <= 4 * m + 16:  # degenerate layer size: one layer
        nb_ = 1
    inv = 1.0 / layer if nb_ > 1 else 0.0
    bucket = kind  # reused: the (layer, kind) bucket of each pair
    for p in range(m):
        bucket[p] = 2 * min(int((zs[p] - zlo) * inv), nb_ - 1) + kind[p]
    counting_sort(bucket, 2 * nb_, np.empty(2 * nb_ + 2, np.int64), order)
    return order
