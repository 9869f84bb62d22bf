"""Balls as solid spheres: rolling and sliding on an incline, spin at impacts, angular momentum,
free flight, and a dropped block that collapses as real balls do."""

from __future__ import annotations

import numpy as np
import pytest

from water_tank_sim.config import make_config
from water_tank_sim.quaternion import quat_from_axis_angle
from water_tank_sim.simulator import Simulator

G = 9.81
FLOOR = -0.5  # the default 1 m tank's floor [m, tank frame]


def _empty(**values) -> Simulator:
    values.setdefault('scene', 'cube_drop')
    values.setdefault('block', (0, 0, 0))
    values.setdefault('sleep_speed', 0.0)
    values.setdefault('rolling_friction', 0.0)  # the ideal sphere of the formulas
    return Simulator(make_config(values))


def _incline(theta_deg: float, **values) -> tuple[Simulator, np.ndarray]:
    """One ball resting on the floor of a tank held at theta about tank x; its rotation."""
    sim = _empty(**values)
    sim.tank.orientation = quat_from_axis_angle([1.0, 0.0, 0.0], np.radians(theta_deg))
    sim.tank.update_world_planes()
    sim.spawn(np.array([[0.0, 0.3, FLOOR + sim.cfg.radius]]))
    return sim, sim.tank.rotation()


def _downhill_accel(theta_deg: float, **values) -> tuple[float, float, Simulator]:
    """(acceleration along the floor [m/s^2], spin-up rate [rad/s^2], sim) of a ball on the
    incline, measured between 0.1 s and 0.4 s (tank axes: downhill is -y)."""
    sim, rot = _incline(theta_deg, **values)
    sim.run(0.1)
    v0, w0, t0 = sim.state.vel[0] @ rot, sim.state.omega[0] @ rot, sim.time
    sim.run(0.3)
    dt = sim.time - t0
    a = (sim.state.vel[0] @ rot - v0) / dt
    alpha = (sim.state.omega[0] @ rot - w0) / dt
    assert abs(a[0]) < 1e-12 and abs(a[2]) < 1e-9  # along the slope, on the floor
    return -a[1], alpha[0], sim


def test_a_ball_rolls_down_an_incline_at_five_sevenths_g_sin_theta():
    """mu = 0.5 on 20 deg (>= (2/7) tan theta): a = (5/7) g sin theta = 2.40 m/s^2 within
    0.1 %, and it rolls without slipping (omega r = v)."""
    th = np.radians(20.0)
    a, alpha, sim = _downhill_accel(20.0, friction=0.5)
    assert a == pytest.approx(5.0 / 7.0 * G * np.sin(th), rel=1e-3)
    r = sim.cfg.radius
    v = np.linalg.norm(sim.state.vel[0])
    assert np.linalg.norm(sim.state.omega[0]) * r == pytest.approx(v, rel=1e-3)
    assert alpha * r == pytest.approx(a, rel=1e-3)


def test_a_ball_slides_when_friction_is_below_two_sevenths_tan_theta():
    """mu = 0.05 on 20 deg (< (2/7) tan theta = 0.104): Coulomb sliding, a = g (sin - mu cos),
    while friction spins it up at (5/2) mu g cos theta / r."""
    th = np.radians(20.0)
    mu = 0.05
    a, alpha, sim = _downhill_accel(20.0, friction=mu)
    assert a == pytest.approx(G * (np.sin(th) - mu * np.cos(th)), rel=1e-3)
    assert alpha == pytest.approx(2.5 * mu * G * np.cos(th) / sim.cfg.radius, rel=1e-3)


def test_rolling_resistance_slows_rolling_as_its_torque_says():
    """mu_r = 0.02: a = (5/7) g (sin theta - mu_r cos theta), within 0.2 %."""
    th = np.radians(20.0)
    a, _, _ = _downhill_accel(20.0, friction=0.5, rolling_friction=0.02)
    assert a == pytest.approx(5.0 / 7.0 * G * (np.sin(th) - 0.02 * np.cos(th)), rel=2e-3)


@pytest.mark.parametrize('mu,sticks', [(0.5, True), (0.02, False)])
def test_a_spinning_ball_dropped_on_the_floor_leaves_with_coulombs_speed(mu, sticks):
    """A ball spinning at 20 rad/s about y, dropped from 0.2 m: with enough friction the
    contact point stops slipping within the impact and it leaves at (2/7) r omega0; with little
    it slides throughout and gains mu (1 + e) v_n. Measured at the top of the first bounce."""
    e, w0, h0 = 0.5, 20.0, 0.2
    sim = _empty(friction=mu, restitution=e)
    r = sim.cfg.radius
    sim.spawn(np.array([[0.0, 0.0, FLOOR + r + h0]]))
    sim.state.omega[0] = (0.0, w0, 0.0)
    rising = False
    while not (rising and sim.state.vel[0, 2] <= 0.0) and sim.time < 2.0:
        rising = rising or sim.state.vel[0, 2] > 0.0
        sim.step()
    assert rising
    vx = sim.state.vel[0, 0]
    vn = np.sqrt(2.0 * G * h0)
    expected = 2.0 / 7.0 * r * w0 if sticks else mu * (1.0 + e) * vn
    assert vx == pytest.approx(expected, rel=0.02)
    if sticks:  # rolling: the contact point's slip ended
        assert sim.state.omega[0, 1] * r == pytest.approx(vx, rel=0.02)


def test_a_ball_at_rest_does_not_bounce():
    """Below the restitution threshold a resting ball stays down: no bounce, no creep."""
    sim = _empty(restitution=0.9)
    r = sim.cfg.radius
    sim.spawn(np.array([[0.1, 0.0, FLOOR + r]]))
    sim.run(2.0)
    assert abs(sim.state.pos[0, 2] - (FLOOR + r)) < 1e-6
    assert np.abs(sim.state.vel[0]).max() < 1e-9
    np.testing.assert_allclose(sim.state.pos[0, :2], [0.1, 0.0], atol=1e-12)


def test_free_flight_keeps_its_spin_and_its_parabola():
    """In flight spin does nothing: omega constant, the centre on the exact parabola."""
    sim = _empty()
    sim.spawn(np.array([[0.0, 0.0, 0.2]]), np.array([[0.5, 0.0, 1.0]]))
    sim.state.omega[0] = (3.0, -7.0, 11.0)
    sim.run(0.25)
    t = sim.time
    np.testing.assert_allclose(sim.state.omega[0], [3.0, -7.0, 11.0], rtol=0, atol=0)
    np.testing.assert_allclose(sim.state.pos[0], [0.5 * t, 0.0, 0.2 + t - 0.5 * G * t * t],
                               atol=1e-12)


def test_an_oblique_frictional_impact_conserves_linear_and_angular_momentum():
    """No gravity, friction 0.5: the impact turns both balls; linear momentum is kept to
    round-off and the angular momentum about the origin (orbital plus (2/5) m r^2 omega) within
    1 % (the impulses keep it; the impact's separation and the projection move the centres
    along the normal, which changes the orbital part a little)."""
    sim = _empty(restitution=0.5, friction=0.5, gravity=0.0)
    sim.spawn(np.array([[-0.2, 0.0, 0.0]]), np.array([[2.0, 0.0, 0.1]]), radius=0.04)
    sim.spawn(np.array([[0.2, 0.03, 0.0]]), np.array([[-1.0, 0.0, 0.0]]), radius=0.025)
    st = sim.state

    def momenta():
        m, x, v, w, r = st.mass[:2], st.pos[:2], st.vel[:2], st.omega[:2], st.radius[:2]
        spin = (0.4 * m * r * r)[:, None] * w
        return m @ v, (m[:, None] * np.cross(x, v) + spin).sum(axis=0)

    p0, l0 = momenta()
    sim.run(10 / 60)
    p1, l1 = momenta()
    assert np.linalg.norm(st.omega[:2]) > 1.0, 'friction must have turned them'
    np.testing.assert_allclose(p1, p0, atol=1e-14)
    assert np.linalg.norm(l1 - l0) < 0.01 * np.linalg.norm(l0)


def test_a_dropped_block_collapses_instead_of_standing_as_a_cube():
    """The 10x10x10 lattice lands and gives way as balls do (they roll off one another): 3 s
    after the drop its top is below 0.40 m above the floor (standing, it is 0.51 m)."""
    sim = Simulator(scene='cube_drop')
    st = sim.state
    sim.run(3.0)
    top = float((st.pos[:st.n, 2] + st.radius[:st.n]).max()) - FLOOR
    assert top < 0.40
    assert sim.metrics()['contained']


def test_the_cloud_can_carry_each_balls_angular_speed():
    """cloud_fields 'spin': |omega| [rad/s] per ball, in id order, next to the velocity."""
    from water_tank_sim import outputs
    from water_tank_sim.node_params import parse_cloud_fields

    sim = _empty()
    sim.spawn(np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0]]))
    sim.state.omega[:2] = [[3.0, 4.0, 0.0], [0.0, 0.0, -2.0]]
    cols = outputs.particle_columns(sim, parse_cloud_fields('rgb,speed,spin'), 'auto', 2.0)
    np.testing.assert_allclose(cols['extra']['spin'], [5.0, 2.0])
