"""Tests of the FLIP/APIC water model (fluids/flip.py): sloshing, still water, volume, bits."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from water_tank_sim.config import make_config
from water_tank_sim.fluids import flip, sloshing, transfers
from water_tank_sim.simulator import Simulator

# The coarse sloshing case of test_sloshing (1,024 particles, 3 s ring-down), where pbf damps
# at ~0.17 (its test is an expected failure there).
COARSE = {'radius': 0.03125, 'duration': 3.0, 'tilt_time': 0.2}
SMALL = {'tank_size': (0.4, 0.4, 0.4), 'radius': 0.02, 'fluid_depth': 0.2, 'tilt_time': 1000.0}


def test_flip_sloshing_period_and_damping():
    """flip, coarse: first-mode period within 6 % of linear theory, damping ratio below 0.05
    (pbf: ~0.17 on the same case)."""
    out = sloshing.sloshing('flip', **COARSE)
    assert out['particles'] == 1024 and out['depth_m'] == pytest.approx(0.25)
    assert out['fit_quality'] > 0.8, out
    assert abs(out['period_error']) < 0.06, out
    assert out['damping_ratio'] < 0.05, out


def test_flip_still_water_stays_still_and_keeps_its_volume():
    """Still water (small cube, 500 particles) after 4 s: kinetic energy below 1e-4 m g H
    (the pbf limit of test_fluids), the mean height within 0.5 mm, cells at rest density."""
    sim = Simulator(scene='tilt', **SMALL)
    n = sim.state.n
    z0 = float(sim.state.pos[:n, 2].mean())
    sim.run(4.0)
    limit = 1e-4 * float(sim.state.mass[:n].sum()) * sim.cfg.gravity * 0.4
    assert sim.state.kinetic_energy() < limit
    assert abs(float(sim.state.pos[:n, 2].mean()) - z0) < 5e-4
    assert sim.fluid.last_error[0] < 0.01  # mean excess density of the fluid cells
    assert sim.metrics()['fluid_model'] == 'flip'


def test_flip_tilt_ends_level():
    """The tilt scene (small cube, 20 deg): the surface ends level in the world within 1 deg."""
    sim = Simulator(scene='tilt', **{**SMALL, 'tilt_time': 0.2, 'tilt_angle': 20.0})
    sim.run(4.0)
    assert sim.metrics()['surface_tilt_deg'] < 1.0


def test_flip_same_bits_on_one_and_two_threads():
    """The same run gives the same positions and velocities bit for bit on 1 and 2 threads."""
    out = []
    for threads in (1, 2):
        sim = Simulator(scene='tilt', **{**SMALL, 'tilt_time': 0.1})
        sim.threads = threads
        sim.run(0.5)
        out.append(sim.state.copy_arrays())
    for key in ('pos', 'vel'):
        assert np.array_equal(out[0][key], out[1][key]), key


def test_flip_affine_part_turns_with_the_tank():
    """The affine matrices live in tank axes: when the tank turns from R1 to R2 each C is
    turned so that its world-frame matrix R C R^T is unchanged; a tank that has not turned
    leaves them bit for bit."""
    from water_tank_sim.quaternion import quat_from_axis_angle, quat_to_matrix

    sim = Simulator(scene='tilt', **SMALL)
    fl = sim.fluid
    n = sim.state.n
    rng = np.random.default_rng(3)
    c = rng.normal(size=(n, 3, 3))
    r1 = quat_to_matrix(quat_from_axis_angle([0.3, -0.5, 1.0], 0.7))
    r2 = quat_to_matrix(quat_from_axis_angle([1.0, 0.2, 0.1], -1.1))
    fl.cmat[:n] = c
    origin = np.zeros(3)
    fl.to_grid_frame(r1, origin, n)  # the first pose: nothing to turn from
    assert np.array_equal(fl.cmat[:n], c)
    fl.to_grid_frame(r1, origin, n)
    assert np.array_equal(fl.cmat[:n], c)
    fl.to_grid_frame(r2, origin, n)
    world_before = r1 @ c @ r1.T
    world_after = r2 @ fl.cmat[:n] @ r2.T
    assert np.allclose(world_after, world_before, rtol=0, atol=1e-12)
    assert not np.allclose(fl.cmat[:n], c)
    st = sim.state
    st.vel[:n] = rng.normal(size=(n, 3))
    p = np.array([transfers.grid_point(st.pos, q, r2, origin) for q in range(n)])
    u = np.array([transfers.grid_vector(st.vel, q, r2) for q in range(n)])
    assert np.allclose(p, (st.pos[:n] - origin) @ r2, rtol=0, atol=1e-12)
    assert np.allclose(u, st.vel[:n] @ r2, rtol=0, atol=1e-12)


def test_flip_level_set_is_the_distance_to_a_flat_surface():
    """density_level_set inverts the hat's integral: a half-filled centre is on the surface,
    a quarter of a cell below it has dens 1 - (3/4)^2 / 2; beyond one cell +-h."""
    h = 0.1
    dens = np.array([[[0.5, 1.0 - 0.75 ** 2 / 2, 0.25 ** 2 / 2, 0.0, 1.2]]])
    phi = np.empty_like(dens)
    out = np.empty_like(dens)
    flip.density_level_set(dens * 8.0, 8.0, h, out, phi)
    assert np.allclose(out, dens)
    assert np.allclose(phi[0, 0], [0.0, -0.25 * h, 0.75 * h, h, -h])


def test_flip_refuses_a_tank_that_is_not_a_box():
    """The grid's faces are the walls: another tank is refused with what to use instead."""
    from water_tank_sim.errors import ConfigError
    from water_tank_sim.tank import Tank

    normals = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1],
                        [1, 1, 0]], dtype=np.float64)
    tank = Tank(normals, -np.array([0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.6]))
    with pytest.raises(ConfigError, match='box tank'):
        flip.box_of(tank)


def test_flip_first_mode_alone_rings_with_little_damping():
    """The first mode alone (mode_sloshing, 1,024 particles): damping ratio below 0.02 and
    the period within 4 % of linear theory (pbf on the same case at 2,000: 0.16, -12 %)."""
    out = sloshing.mode_sloshing('flip', radius=0.03125, duration=3.0)
    assert out['fit_quality'] > 0.99, out
    assert abs(out['period_error']) < 0.04, out
    assert out['damping_ratio'] < 0.02, out


def test_flip_first_mode_at_the_scene_default_meets_the_targets():
    """The slosh scene's default (16,000 particles, its still surface on a cell face): the
    first mode's period within 2 % of linear theory and its damping ratio below 0.02 (issue
    17's targets at ~16k). With the surface in the middle of a cell (fluid_depth 0.275 at this
    radius) the period is 2.2 % long and this fails."""
    out = sloshing.mode_sloshing('flip', radius=make_config({'scene': 'slosh'}).radius,
                                 duration=3.0)
    assert out['particles'] == 16000, out
    assert abs(out['period_error']) < 0.02 and out['damping_ratio'] < 0.02, out


def test_flip_droplets_above_still_water_fall():
    """Drops at rest 0.12-0.16 m (3-4 cells of 0.04 m) above still water, one under the lid,
    fall to within a cell of it in 0.5 s (free fall from 0.16 m takes 0.18 s): their faces
    keep P2G plus gravity, not the still water's or the wall's extension. (Within a cell of
    the surface they take the water's extension.)"""
    sim = Simulator(scene='tilt', tank_size=(0.4, 0.4, 0.4), radius=0.01, fluid_depth=0.2,
                    tilt_time=1000.0)
    n0 = sim.state.n
    top = float(sim.state.pos[:n0, 2].max())
    drops = np.array([[0.0, 0.0, 0.14], [0.05, 0.05, 0.14], [-0.05, 0.1, 0.16],
                      [0.1, -0.1, 0.12]])
    sim.spawn(drops, np.zeros((4, 3)))
    for _ in range(30):
        sim.step()
    assert sim.state.pos[n0:n0 + 4, 2].max() < top + 0.05
    assert np.abs(sim.state.vel[:sim.state.n]).max() < 3.0


def test_flip_face_region_covers_what_g2p_can_read():
    """The face passes' region is the particles' cells plus 4 at the default CFL number 2,
    wider above it (the RK2 midpoint reaches ceil(cfl / 2) cells), the whole grid without a
    CFL limit."""
    sim = Simulator(scene='dam_break')
    sim.run(0.05)
    fl = sim.fluid
    box = fl.bins.box.copy()
    dims = fl.grid.dims
    for cfl, margin in ((2.0, 4), (5.0, 6)):
        sim.set_live(dataclasses.replace(sim.cfg, flip_cfl=cfl))
        region = fl.region_box()
        assert np.array_equal(region[1], np.minimum(box[1] + margin, dims - 1)), cfl
        assert np.array_equal(region[0], np.maximum(box[0] - margin, 0)), cfl
    sim.set_live(dataclasses.replace(sim.cfg, flip_cfl=0.0))
    region = fl.region_box()
    assert np.array_equal(region[0], [0, 0, 0]) and np.array_equal(region[1], dims - 1)
