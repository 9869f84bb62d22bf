"""Taichi's MLS-MPM liquid (its example mpm3d.py) on our dam break: the subprocess side."""

# Method: moving least squares MPM (Hu et al. 2018, "A moving least squares material point
# method with displacement discontinuity and two-way rigid body coupling", ACM TOG 37(4)), as
# Taichi's examples/simulation/mpm3d.py writes it for a weakly compressible liquid:
#   1. P2G with quadratic B-spline weights w_ip (3 x 3 x 3 nodes), APIC momentum
#      m (v_p + C_p (x_i - x_p)) plus the MLS stress -dt V_p E (J_p - 1) D^-1 (x_i - x_p),
#      D^-1 = 4 / dx^2 (mpm3d's `stress`, `affine`)
#   2. grid: v_i = momentum / mass, v_i -= g dt (z), and the component into a wall zeroed on
#      the nodes at or beyond it (mpm3d's `bound` rule)
#   3. G2P: v_p = sum w v_i, C_p = 4 / dx^2 sum w v_i (x_i - x_p)^T, x_p += dt v_p,
#      J_p *= 1 + dt tr C_p
# What is changed for the dam break (the rest is the example's code): SI units (rho 1000
# kg/m^3, E = rho c^2 with mpm3d's c = sqrt(E / rho) = 20 m/s; p_vol cancels out of the
# update, as in mpm3d), gravity 9.81 m/s^2 along -z, a box grid with our walls on nodes
# (BOUND nodes beyond each wall), the particles clamped to the grid's stencil range (a
# particle 2 cells inside a wall would read outside the arrays; never reached: `contained`),
# and dt = DT_CFL dx / c, the Courant number of mpm3d's dt at its 32^3 and 64^3 settings,
# rounded down to a whole number of substeps per 1/60 s tick.

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

SOUND_SPEED = 20.0  # [m/s] mpm3d: E = 400, rho = 1 -> c = sqrt(E / rho)
RHO = 1000.0        # [kg/m^3]
DT_CFL = 0.256      # c dt / dx of mpm3d (dt 4e-4 at dx 1/32, 2e-4 at 1/64)
BOUND = 3           # grid nodes beyond each wall (mpm3d's bound)


def substeps_per_tick(dx: float, rate_hz: float) -> int:
    """Whole substeps per tick for dt <= DT_CFL dx / SOUND_SPEED (dx [m], rate_hz [1/s])."""
    return int(math.ceil((1.0 / rate_hz) / (DT_CFL * dx / SOUND_SPEED) - 1e-9))


def build(ti, pos: np.ndarray, tank: np.ndarray, spacing: float, dx: float, dt: float,
          gravity: float):
    """The MLS-MPM state and its substep kernel for particles ``pos`` (n, 3) [m, from the
    tank's low corner, spaced ``spacing`` m] in a box of size ``tank`` (3,) [m] on cells of
    ``dx`` [m], substeps of ``dt`` [s], ``gravity`` [m/s^2] along -z.

    Returns:
        (substep, x): the kernel (one substep of dt [s]) and the position field.
    """
    n = len(pos)
    cells = [int(round(t / dx)) for t in tank]
    dims = tuple(c + 2 * BOUND + 1 for c in cells)  # node i at (i - BOUND) dx
    p_vol = spacing ** 3  # [m^3] our lattice's volume a particle; cancels out (header)
    p_mass = RHO * p_vol
    e_mod = RHO * SOUND_SPEED ** 2  # [Pa]
    inv_dx = 1.0 / dx
    lo_clamp = -(BOUND - 1) * dx
    hi_clamp = ti.Vector([(c + BOUND - 1) * dx for c in cells])
    hi_node = ti.Vector(list(c + BOUND for c in cells))
    x = ti.Vector.field(3, float, n)
    v = ti.Vector.field(3, float, n)
    cmat = ti.Matrix.field(3, 3, float, n)
    jac = ti.field(float, n)
    grid_v = ti.Vector.field(3, float, dims)
    grid_m = ti.field(float, dims)
    x.from_numpy(pos.astype(np.float32))
    jac.fill(1.0)

    @ti.kernel
    def substep():
        for i in ti.grouped(grid_m):
            grid_v[i] = ti.zero(grid_v[i])
            grid_m[i] = 0
        for p in x:
            xp = x[p] * inv_dx + BOUND
            base = int(xp - 0.5)
            fx = xp - base
            w = [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1) ** 2, 0.5 * (fx - 0.5) ** 2]
            stress = -dt * 4 * e_mod * p_vol * (jac[p] - 1) * inv_dx ** 2
            affine = ti.Matrix.identity(float, 3) * stress + p_mass * cmat[p]
            for off in ti.static(ti.grouped(ti.ndrange(3, 3, 3))):
                dpos = (off - fx) * dx
                weight = w[off[0]][0] * w[off[1]][1] * w[off[2]][2]
                grid_v[base + off] += weight * (p_mass * v[p] + affine @ dpos)
                grid_m[base + off] += weight * p_mass
        for i in ti.grouped(grid_m):
            if grid_m[i] > 0:
                grid_v[i] /= grid_m[i]
            grid_v[i][2] -= dt * gravity
            cond = (i <= BOUND) & (grid_v[i] < 0) | (i >= hi_node) & (grid_v[i] > 0)
            grid_v[i] = ti.select(cond, 0, grid_v[i])
        for p in x:
            xp = x[p] * inv_dx + BOUND
            base = int(xp - 0.5)
            fx = xp - base
            w = [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1) ** 2, 0.5 * (fx - 0.5) ** 2]
            new_v = ti.zero(v[p])
            new_c = ti.zero(cmat[p])
            for off in ti.static(ti.grouped(ti.ndrange(3, 3, 3))):
                dpos = (off - fx) * dx
                weight = w[off[0]][0] * w[off[1]][1] * w[off[2]][2]
                g_v = grid_v[base + off]
                new_v += weight * g_v
                new_c += 4 * weight * g_v.outer_product(dpos) * inv_dx ** 2
            v[p] = new_v
            x[p] = ti.math.clamp(x[p] + dt * new_v, lo_clamp, hi_clamp)
            jac[p] *= 1 + dt * new_c.trace()
            cmat[p] = new_c

    return substep, x


def _worker(job_path: str) -> int:
    """Subprocess side: build, then peer_loop.run_ticks (compile in the untimed ticks)."""
    import taichi as ti

    from benchmarks import peer_loop

    w0 = time.perf_counter()
    job = json.loads(Path(job_path).read_text())
    case = job['case']
    ti.init(arch=ti.cpu, cpu_max_num_threads=int(job['threads']), offline_cache=True,
            log_level=ti.WARN)
    pos = np.load(case['positions'])
    dx = case['cell_m']
    sub = substeps_per_tick(dx, case['rate_hz'])
    dt = 1.0 / case['rate_hz'] / sub
    substep, x = build(ti, pos, np.asarray(case['tank']), case['spacing'], dx, dt,
                       case['gravity'])

    def tick() -> None:
        for _ in range(sub):
            substep()
        ti.sync()

    run = peer_loop.run_ticks(tick, x.to_numpy, case, job['cap_s'], w0)
    peer_loop.write(job, run, {'version': 'taichi ' + '.'.join(str(k) for k in ti.__version__),
                               'steps': run['ticks'] * sub, 'dt_mean_s': dt})
    return 0


if __name__ == '__main__':
    sys.exit(_worker(sys.argv[1]))
