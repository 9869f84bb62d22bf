"""Ball contact model: restitution, Coulomb friction and overlap projection between spheres."""

# Method (sequential impulses with split position correction, cf. Catto 2005 / Erleben 2004):
# 1. ``pair_contacts`` classifies each candidate pair (from the octree, with a skin) after the
#    substep's drift: an *impact* (overlapping and approaching faster than the resting
#    threshold) is resolved at once as a binary collision (-e v_n, friction) and pushed apart
#    by e times the overlap, which together reproduce an exact constant-velocity impact inside
#    the substep; impacts are applied pair by pair, so none can add energy (restitution as a
#    solver target would pump energy through stacks); every contact then enters the sweeps as
#    non-penetration only: a resting overlap gets v_n >= 0; a slow pair within the skin gets the
#    speculative v_n >= -gap/h (if its gap could close within the substep at its approach speed
#    plus a margin); a fast pair that is not yet touching gets no constraint (it will overlap
#    next substep and be an impact, so its bounce keeps its energy). ``project_contacts`` runs
#    over every candidate, so a pair that is no constraint still cannot stay overlapped.
# 2. ``solve_contacts`` runs Gauss-Seidel sweeps over the pairs with accumulated, clamped impulses
#    (lambda >= 0): equal and opposite impulses, so momentum is conserved to round-off in every
#    pair; friction is limited by mu times the normal impulse of the sweep.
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
from .walls import project_wall_particle, solve_wall_particle

# Fused multiply-adds only (no reassociation, no NaN/inf assumptions): shorter dependency
# chains in the serial sweeps; results stay deterministic on a machine.
FMA = {'contract'}


class Spheres(NamedTuple):
    """The particle arrays the contact kernels read and update (the state or its working
    copies): pos, vel (cap, 3) [m, m/s, world]; radius, inv_mass (cap,) [m, 1/kg]."""

    pos: np.ndarray
    vel: np.ndarray
    radius: np.ndarray
    inv_mass: np.ndarray


class Contacts(NamedTuple):
    """The contacts of a substep (pair_contacts writes rows [0, m)): ci, cj (P,) int64
    particle indices; normal (P, 3): unit normal i -> j; target (P,) [m/s]: minimum relative
    normal velocity (v_j - v_i) . n; lam (P,) [m/s]: accumulated impulses."""

    ci: np.ndarray
    cj: np.ndarray
    normal: np.ndarray
    target: np.ndarray
    lam: np.ndarray


class ContactParams(NamedTuple):
    """The scalars of pair_contacts: restitution e, friction mu, v_rest [m/s] (resting
    threshold), skin [m], h [s] (substep), v_spec [m/s] (speculative margin, see there)."""

    restitution: float
    friction: float
    v_rest: float
    skin: float
    h: float
    v_spec: float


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


@nb.njit(cache=True, error_model='numpy', fastmath=FMA)
def pair_contacts(spheres, pi, pj, params, contacts):
    """Classify candidate pairs after the drift, apply impact shifts, compact the contacts.

    Candidates may come from a neighbour list built earlier with a larger search radius
    (reused across substeps); only pairs that are a contact now are kept.

    Args:
        spheres: Spheres (pos updated by impact shifts, vel by impacts).
        pi, pj (P,) int64: candidate pairs, i < j, in a deterministic order.
        params: ContactParams (e, mu, v_rest, skin, h, v_spec). A slow pair within the skin
            is a speculative contact only if it could close its gap within the substep at its
            approach speed plus v_spec (a resting pile's side neighbours, 4 % apart, are not:
            ~80 % of its contacts, never active).
        contacts: Contacts, out: ci, cj in candidate order, normal, target, lam zeroed.

    Returns:
        (m, shifted): the number of contacts m (rows [0, m) of the outputs are valid), and the
        largest distance an impact moved a particle [m] (0 without impacts).
    """
    pos = spheres.pos
    vel = spheres.vel
    radius = spheres.radius
    inv_mass = spheres.inv_mass
    e = params.restitution
    mu = params.friction
    v_rest = params.v_rest
    skin = params.skin
    h = params.h
    v_spec = params.v_spec
    ci = contacts.ci
    cj = contacts.cj
    normal = contacts.normal
    target = contacts.target
    lam = contacts.lam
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
        # The tests below are written as one compare each (max/min compile to selects, and
        # a - b < 0 is exactly a < b): "overlapping" alone is a coin flip in a landing
        # block, and LLVM tests it first if it is a branch of its own (a mispredict each).
        if max(gap, vn + v_rest) < 0.0:
            # Impact: a binary collision with the current velocities (Poisson/Newton for one
            # pair, e <= 1), applied pair by pair, so no impact can add energy; afterwards the
            # pair is only a non-penetration constraint for the solver sweeps.
            wi = inv_mass[i]
            wj = inv_mass[j]
            wsum = wi + wj
            jn = -(1.0 + e) * vn / wsum
            tx = vel[j, 0] - vel[i, 0] - vn * nx
            ty = vel[j, 1] - vel[i, 1] - vn * ny
            tz = vel[j, 2] - vel[i, 2] - vn * nz
            vt = np.sqrt(tx * tx + ty * ty + tz * tz)
            jt = 0.0
            if vt > 0.0 and mu > 0.0:
                jt = min(vt / wsum, mu * jn) / vt
            vel[i, 0] += wi * (-jn * nx + jt * tx)
            vel[i, 1] += wi * (-jn * ny + jt * ty)
            vel[i, 2] += wi * (-jn * nz + jt * tz)
            vel[j, 0] += wj * (jn * nx - jt * tx)
            vel[j, 1] += wj * (jn * ny - jt * ty)
            vel[j, 2] += wj * (jn * nz - jt * tz)
            t = 0.0
            if e > 0.0:
                # Separate by e times the overlap too: with the bounce this is the exact
                # constant-velocity impact inside the substep.
                shift = -gap * e / wsum
                a = shift * wi
                b = shift * wj
                shifted = max(shifted, a, b)
                pos[i, 0] -= a * nx
                pos[i, 1] -= a * ny
                pos[i, 2] -= a * nz
                pos[j, 0] += b * nx
                pos[j, 1] += b * ny
                pos[j, 2] += b * nz
        else:
            # Not an impact: a resting overlap (gap < 0, so vn >= -v_rest here) is kept with
            # t = 0; a slow pair within the skin is kept with t = -gap / h if it can close
            # its gap within the substep unless the sweeps add > v_spec; a fast pair not yet
            # touching is dropped (next substep's impact keeps its energy).
            if min(vn + v_rest, max((v_spec - vn) * h, 0.0) - gap) < 0.0:
                continue
            t = min(0.0, -gap / h)
        ci[m] = i
        cj[m] = j
        normal[m, 0] = nx
        normal[m, 1] = ny
        normal[m, 2] = nz
        target[m] = t
        lam[m] = 0.0
        m += 1
    return m, shifted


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
def _solve_pair(p, vel, inv_mass, ci, cj, mu, normal, target, lam, shock):
    i = np.uint64(ci[p])  # unsigned: no negative-index wraparound test on every access
    j = np.uint64(cj[p])
    wi = inv_mass[i]
    wj = inv_mass[j]
    if shock:
        wi, wj = _shock_weights(normal[p, 2], wi, wj)
    inv_wsum = 1.0 / (wi + wj)  # one divide, ahead of the chain through vel
    nx = normal[p, 0]
    ny = normal[p, 1]
    nz = normal[p, 2]
    rvx = vel[j, 0] - vel[i, 0]
    rvy = vel[j, 1] - vel[i, 1]
    rvz = vel[j, 2] - vel[i, 2]
    vn = rvx * nx + rvy * ny + rvz * nz
    new_lam = max(lam[p] + (target[p] - vn) * inv_wsum, 0.0)
    dl = new_lam - lam[p]
    lam[p] = new_lam
    if dl == 0.0:
        return
    vel[i, 0] -= dl * wi * nx
    vel[i, 1] -= dl * wi * ny
    vel[i, 2] -= dl * wi * nz
    vel[j, 0] += dl * wj * nx
    vel[j, 1] += dl * wj * ny
    vel[j, 2] += dl * wj * nz
    if dl > 0.0 and mu > 0.0:
        tx = rvx - vn * nx
        ty = rvy - vn * ny
        tz = rvz - vn * nz
        vt2 = tx * tx + ty * ty + tz * tz
        if vt2 > 0.0:
            # min(vt / wsum, mu dl) / vt, with one divide
            jt = min(inv_wsum, mu * dl / np.sqrt(vt2))
            vel[i, 0] += jt * wi * tx
            vel[i, 1] += jt * wi * ty
            vel[i, 2] += jt * wi * tz
            vel[j, 0] -= jt * wj * tx
            vel[j, 1] -= jt * wj * ty
            vel[j, 2] -= jt * wj * tz


@nb.njit(cache=True, error_model='numpy', fastmath=FMA)
def solve_contacts(iterations, m, spheres, mu, contacts, wall_particles, tank, wall, shock):
    """Gauss-Seidel sweeps over the m pair contacts, then the wall contacts, ``iterations`` x.

    spheres: Spheres (vel updated); contacts: Contacts from pair_contacts (lam updated);
    wall_particles: the particles with a wall contact; tank: tank.TankWalls; wall:
    walls.WallScratch (target read, lam updated); mu: friction.

    Serial in contact order (deterministic). Pair impulses are equal and opposite, so
    momentum is conserved to round-off; walls see the pile's pushes within the same sweep,
    which is what holds a stack up. With ``shock`` (gravity on) one more sweep follows with
    shock propagation: it only acts on contacts still pressing together, i.e. a stack resting
    on the floor, whose lower particles the floor supports anyway.
    """
    pos = spheres.pos
    vel = spheres.vel
    inv_mass = spheres.inv_mass
    ci = contacts.ci
    cj = contacts.cj
    normal = contacts.normal
    target = contacts.target
    lam = contacts.lam
    wall_normals = tank.normals
    tank_pos = tank.position
    tank_vel = tank.velocity
    omega = tank.omega
    wall_target = wall.target
    wall_lam = wall.lam
    for it in range(iterations + (1 if shock else 0)):
        sh = it == iterations
        # Walls first, then pairs from the bottom up (candidates are sorted by height): one
        # sweep carries the floor's support up a whole stack instead of one layer.
        for q in range(wall_particles.shape[0]):
            solve_wall_particle(wall_particles[q], pos, vel, wall_normals, tank_pos, tank_vel,
                                omega, mu, wall_target, wall_lam)
        for p in range(m):
            _solve_pair(p, vel, inv_mass, ci, cj, mu, normal, target, lam, sh)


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
