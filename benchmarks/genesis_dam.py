"""Genesis's SPH and MPM liquids (gs.materials.SPH.Liquid, MPM.Liquid) on our dam break:
the subprocess side."""

# Both as Genesis's own tutorials set them up (examples/tutorials/sph_liquid.py and the MPM
# liquid of its "beyond rigid bodies" guide), with their material defaults, on the CPU backend
# (gs.init(backend=gs.cpu); its Quadrants threads from QD_NUM_THREADS), 32-bit floats:
#   SPH  WCSPH (its default pressure solver), stiffness 50 kPa, exponent 7 (c ~ 19 m/s),
#        viscosity 0.005, surface tension 0.01; particle_size = our spacing d (its support
#        radius 2 d = our h); its walls clamp the particle centres into a box, here ours
#        shrunk by 0.99 r (our walls keep the centres r off); substep SPH_DT_PER_D d, the ratio of
#        the tutorial (4e-4 s at particle_size 0.01 m).
#   MPM  its liquid (E 1 MPa, nu 0.2: lambda 0.28 MPa, c ~ 17 m/s; not viscous), cells of our
#        flip cell size (grid_density = 1 / cell), particle_size d; its grid boundary (the
#        velocity into a wall zeroed on the nodes at or beyond it) sits 3 cells inside its
#        bounds, so the bounds are our box grown by 3 cells; substep MPM_DT_PER_DX dx, the
#        tutorial's ratio (4e-4 s at grid_density 64).
# The column is its 'regular' sampler on the column box of our lattice: the same centres as
# ours (without our 0.02 r spawn jitter).

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

SPH_DT_PER_D = 4e-4 / 0.01       # [s/m] substep over particle size, Genesis's SPH tutorial
MPM_DT_PER_DX = 4e-4 * 64        # [s/m] substep over cell size, its MPM liquid tutorial
MPM_PAD_CELLS = 3                # its MPM boundary_padding, in cells
# [r] its SPH walls this far inside ours: a centre exactly on its bound counts as outside in
# float32 (it refuses to build), so a hair less than our r
SPH_WALL_R = 0.99


def substeps_per_tick(method: str, spacing: float, cell: float, rate_hz: float) -> int:
    """Whole substeps per tick for the tutorial's dt per size (spacing, cell [m])."""
    dt = SPH_DT_PER_D * spacing if method == 'SPH' else MPM_DT_PER_DX * cell
    return int(math.ceil((1.0 / rate_hz) / dt - 1e-9))


def build(gs, case: dict, method: str, sub: int):
    """The Genesis scene of ``case`` (tank corner at the origin, z up) and its liquid entity."""
    tank = np.asarray(case['tank'])
    d = case['spacing']
    column = np.asarray(case['counts']) * d
    sim = gs.options.SimOptions(dt=1.0 / case['rate_hz'], substeps=sub,
                                gravity=(0.0, 0.0, -case['gravity']))
    box = gs.morphs.Box(pos=tuple(column / 2), size=tuple(column))
    if method == 'SPH':
        r = SPH_WALL_R * case['radius']
        scene = gs.Scene(sim_options=sim, show_viewer=False,
                         sph_options=gs.options.SPHOptions(
                             lower_bound=(r, r, r), upper_bound=tuple(tank - r),
                             particle_size=d))
        material = gs.materials.SPH.Liquid(sampler='regular')
    else:
        pad = MPM_PAD_CELLS * case['cell_m']
        scene = gs.Scene(sim_options=sim, show_viewer=False,
                         mpm_options=gs.options.MPMOptions(
                             lower_bound=(-pad, -pad, -pad), upper_bound=tuple(tank + pad),
                             grid_density=1.0 / case['cell_m'], particle_size=d))
        material = gs.materials.MPM.Liquid(sampler='regular')
    liquid = scene.add_entity(material=material, morph=box)
    scene.build()
    return scene, liquid


def _worker(job_path: str) -> int:
    """Subprocess side: build, then peer_loop.run_ticks (compile in the untimed ticks)."""
    import genesis as gs
    import quadrants

    from benchmarks import peer_loop

    w0 = time.perf_counter()
    job = json.loads(Path(job_path).read_text())
    case, method = job['case'], job['method']
    gs.init(backend=gs.cpu, precision='32', logging_level='warning')
    sub = substeps_per_tick(method, case['spacing'], case['cell_m'], case['rate_hz'])
    scene, liquid = build(gs, case, method, sub)

    def tick() -> None:
        scene.step()
        quadrants.sync()

    def positions() -> np.ndarray:
        return liquid.get_particles_pos().detach().cpu().numpy().reshape(-1, 3)

    run = peer_loop.run_ticks(tick, positions, case, job['cap_s'], w0)
    peer_loop.write(job, run, {'version': f'genesis {gs.__version__}',
                               'steps': run['ticks'] * sub,
                               'dt_mean_s': 1.0 / case['rate_hz'] / sub})
    return 0


if __name__ == '__main__':
    sys.exit(_worker(sys.argv[1]))
