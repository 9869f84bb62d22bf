"""Tests of the tank's pose target: bounded speed and acceleration, arrival, command priority."""

from __future__ import annotations

import math

import numpy as np
import pytest

from water_tank_sim.config import make_config
from water_tank_sim.errors import InputError
from water_tank_sim.quaternion import quat_conj, quat_from_axis_angle, quat_mul, quat_to_axis_angle
from water_tank_sim.simulator import Simulator
from water_tank_sim.tank import Tank, TankDriver

IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])
TOL = 1e-12  # round-off allowance on the speed and acceleration bounds


def _sim(**values) -> Simulator:
    """cube_drop with 8 balls (the tank's contents do not drive the tank)."""
    values.setdefault('scene', 'cube_drop')
    values.setdefault('block', (2, 2, 2))
    return Simulator(make_config(values))


def _profile_time(dist: float, v_max: float, a_max: float) -> float:
    """Duration [s] of the continuous trapezoid (or triangle) profile over ``dist``."""
    if dist >= v_max * v_max / a_max:
        return dist / v_max + v_max / a_max
    return 2.0 * math.sqrt(dist / a_max)


def _rotvec(q_from: np.ndarray, q_to: np.ndarray) -> np.ndarray:
    """Rotation vector [rad, world] of q_to * conj(q_from)."""
    angle, axis = quat_to_axis_angle(quat_mul(q_to, quat_conj(q_from)))
    return axis * angle


def _drive(sim: Simulator, max_ticks: int = 2000) -> list[dict]:
    """Step until the pose target is done; per tick the pose before/after and the velocities."""
    ticks = []
    while sim.driver.pose is not None:
        assert len(ticks) < max_ticks, 'the pose target was never reached'
        pos0, q0 = sim.tank.position.copy(), sim.tank.orientation.copy()
        sim.step()
        ticks.append({'pos0': pos0, 'q0': q0, 'pos': sim.tank.position.copy(),
                      'q': sim.tank.orientation.copy(), 'vel': sim.tank.velocity.copy(),
                      'omega': sim.tank.omega.copy(), 'clamped': sim.last_drive.travel_clamped})
    return ticks


@pytest.mark.parametrize('v_max', [2.0, 0.2])  # acceleration-limited triangle, trapezoid
def test_linear_move_is_bounded_and_arrives(v_max):
    """0.3 m along x: arrives exactly, |v| <= v_max, |dv| <= a dt, no overshoot, on time."""
    sim = _sim(max_linear_speed=v_max)
    a_max, dt, dist = sim.cfg.max_linear_accel, sim.dt, 0.3
    target = np.array([dist, 0.0, 0.0])
    sim.driver.set_target_pose(target, IDENTITY, sim.cfg.max_travel)
    ticks = _drive(sim)
    assert np.array_equal(sim.tank.position, target)
    assert np.array_equal(sim.tank.velocity, np.zeros(3))
    prev = np.zeros(3)
    for t in ticks:
        assert np.linalg.norm(t['vel']) <= v_max + TOL
        assert np.linalg.norm(t['vel'] - prev) <= a_max * dt + TOL
        assert t['pos'][0] <= dist + TOL  # never past the target
        assert np.all(t['pos'][1:] == 0.0) and np.array_equal(t['q'], IDENTITY)
        assert not t['clamped']
        prev = t['vel']
    # The walls move at their real velocity: each tick's displacement is v dt, except the
    # final snap, which is sub-nanometre.
    steps = [np.linalg.norm(t['pos'] - t['pos0'] - t['vel'] * dt) for t in ticks]
    assert max(steps[:-1]) <= TOL and steps[-1] <= 1e-9
    arrived = next(k for k, t in enumerate(ticks, 1) if np.linalg.norm(t['pos'] - target) <= 1e-9)
    assert abs(arrived * dt - _profile_time(dist, v_max, a_max)) <= 2 * dt
    assert len(ticks) - arrived <= 1  # the snap follows the arrival at once


@pytest.mark.parametrize('w_max', [2.0, 0.5])  # acceleration-limited triangle, trapezoid
def test_attitude_move_is_bounded_and_arrives(w_max):
    """30 deg about a tilted axis: exact arrival, |omega| and its change bounded, no overshoot."""
    sim = _sim(max_angular_speed=w_max)
    a_max, dt, angle = sim.cfg.max_angular_accel, sim.dt, math.radians(30.0)
    axis = np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)
    target = quat_from_axis_angle(axis, angle)
    sim.driver.set_target_pose(np.zeros(3), target, sim.cfg.max_travel)
    ticks = _drive(sim)
    assert np.array_equal(sim.tank.orientation, target)
    assert np.array_equal(sim.tank.omega, np.zeros(3))
    prev = np.zeros(3)
    for t in ticks:
        assert np.linalg.norm(t['omega']) <= w_max + TOL
        assert np.linalg.norm(t['omega'] - prev) <= a_max * dt + TOL
        left = _rotvec(t['q'], target)
        assert left @ axis >= -TOL  # never turned past the target
        assert np.linalg.norm(left - (left @ axis) * axis) <= 1e-12  # about the one axis
        assert np.array_equal(t['pos'], np.zeros(3))
        prev = t['omega']
    # Each tick turns by omega dt (the final snap by less than a nanoradian).
    turns = [np.linalg.norm(_rotvec(t['q0'], t['q']) - t['omega'] * dt) for t in ticks]
    assert max(turns[:-1]) <= 1e-12 and turns[-1] <= 1e-9
    arrived = next(k for k, t in enumerate(ticks, 1)
                   if np.linalg.norm(_rotvec(t['q'], target)) <= 1e-9)
    assert abs(arrived * dt - _profile_time(angle, w_max, a_max)) <= 2 * dt


def test_combined_move_reaches_both():
    """Position and attitude together: both reached exactly, each within its own bounds."""
    sim = _sim()
    cfg, dt = sim.cfg, sim.dt
    target_p = np.array([0.1, -0.2, 0.15])
    target_q = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), math.radians(-40.0))
    sim.driver.set_target_pose(target_p, target_q, cfg.max_travel)
    ticks = _drive(sim)
    assert np.array_equal(sim.tank.position, target_p)
    assert np.array_equal(sim.tank.orientation, target_q)
    prev_v, prev_w = np.zeros(3), np.zeros(3)
    for t in ticks:
        assert np.linalg.norm(t['vel'] - prev_v) <= cfg.max_linear_accel * dt + TOL
        assert np.linalg.norm(t['omega'] - prev_w) <= cfg.max_angular_accel * dt + TOL
        assert np.linalg.norm(t['vel']) <= cfg.max_linear_speed + TOL
        assert np.linalg.norm(t['omega']) <= cfg.max_angular_speed + TOL
        assert (target_p - t['pos']) @ target_p >= -TOL
        prev_v, prev_w = t['vel'], t['omega']
    assert sim.metrics(overlap=False)['contained']


def test_target_on_the_travel_bound_is_not_clamped():
    """A target exactly max_travel from home, off-axis: reached, travel clamp never reported."""
    sim = _sim(block=(0, 0, 0))
    target = sim.cfg.max_travel * np.array([1.0, -2.0, 2.0]) / 3.0
    sim.driver.set_target_pose(target, IDENTITY, sim.cfg.max_travel)
    ticks = _drive(sim)
    assert not any(t['clamped'] for t in ticks)
    assert np.array_equal(sim.tank.position, target)


def test_cmd_vel_cancels_pose_target():
    """A cmd_vel after a pose target: the target is dropped and cmd_vel drives, as ever."""
    sim = _sim(block=(0, 0, 0))
    sim.driver.set_target_pose(np.array([0.3, 0.0, 0.0]), IDENTITY, sim.cfg.max_travel)
    for _ in range(5):
        sim.step()
    sim.driver.set_cmd_vel(np.array([0.0, 0.1, 0.0]), np.zeros(3), sim.time)
    assert sim.driver.pose is None
    sim.step()
    assert np.array_equal(sim.tank.velocity, np.array([0.0, 0.1, 0.0]))
    assert np.array_equal(sim.tank.omega, np.zeros(3))


def test_orientation_target_cancels_pose_target():
    """An attitude target after a pose target replaces it: the tank slews as today, stops moving."""
    sim = _sim(block=(0, 0, 0))
    sim.driver.set_target_pose(np.array([0.3, 0.0, 0.0]), IDENTITY, sim.cfg.max_travel)
    for _ in range(5):
        sim.step()
    q = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), 0.2)
    sim.driver.set_target_orientation(q)
    assert sim.driver.pose is None
    sim.step()
    assert np.array_equal(sim.tank.velocity, np.zeros(3))
    assert np.linalg.norm(sim.tank.omega) == pytest.approx(sim.cfg.max_angular_speed)


def test_pose_target_cancels_cmd_vel_and_orientation_target():
    """A pose target drops the cmd_vel (both parts) and the attitude target, then is reached
    from the velocity the tank had, without a velocity jump."""
    sim = _sim(block=(0, 0, 0))
    dt, cfg = sim.dt, sim.cfg
    sim.driver.set_target_orientation(quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), 0.5))
    sim.driver.set_cmd_vel(np.array([0.2, 0.0, 0.0]), np.zeros(3), sim.time)
    for _ in range(6):
        sim.step()
    v0, w0 = sim.tank.velocity.copy(), sim.tank.omega.copy()
    assert np.any(v0) and np.any(w0)
    target_p = np.array([-0.1, 0.05, 0.0])
    sim.driver.set_target_pose(target_p, IDENTITY, cfg.max_travel)
    assert sim.driver.target is None and sim.driver.cmd_time is None
    assert not np.any(sim.driver.cmd_vel) and not np.any(sim.driver.cmd_omega)
    ticks = _drive(sim)
    prev_v, prev_w = v0, w0
    for t in ticks:
        assert np.linalg.norm(t['vel'] - prev_v) <= cfg.max_linear_accel * dt + TOL
        assert np.linalg.norm(t['omega'] - prev_w) <= cfg.max_angular_accel * dt + TOL
        prev_v, prev_w = t['vel'], t['omega']
    assert np.array_equal(sim.tank.position, target_p)
    assert np.array_equal(sim.tank.orientation, IDENTITY)
    for _ in range(int(2 * cfg.cmd_timeout * cfg.rate_hz)):  # the old cmd_vel stays gone
        sim.step()
        assert not sim.last_drive.cmd_timed_out
    assert np.array_equal(sim.tank.position, target_p)


@pytest.mark.parametrize('position, q, reason', [
    ((math.nan, 0.0, 0.0), IDENTITY, 'position must be 3 finite numbers'),
    ((0.0, math.inf, 0.0), IDENTITY, 'position must be 3 finite numbers'),
    ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), 'zero norm'),
    ((0.0, 0.0, 0.0), (0.0, math.nan, 0.0, 1.0), 'orientation must be 4 finite numbers'),
    ((0.4, 0.3, 0.0), IDENTITY, r'0\.5 m from the tank home .*beyond max_travel = 0\.45 m'),
])
def test_refusals(position, q, reason):
    """Non-finite position, zero or non-finite quaternion, beyond max_travel: refused, why."""
    sim = _sim(block=(0, 0, 0), max_travel=0.45)
    sim.driver.set_cmd_vel(np.array([0.1, 0.0, 0.0]), np.zeros(3), sim.time)
    with pytest.raises(InputError, match=reason):
        sim.driver.set_target_pose(np.array(position), np.array(q), sim.cfg.max_travel)
    assert sim.driver.pose is None
    assert np.array_equal(sim.driver.cmd_vel, np.array([0.1, 0.0, 0.0]))  # untouched


@pytest.mark.parametrize('q', [(0.0, 0.0, 2.0, 2.0), (0.0, 0.0, 1e300, 1e300)])
def test_non_unit_quaternion_is_normalised(q):
    """A non-unit target quaternion (also one whose squares overflow) is normalised."""
    sim = _sim(block=(0, 0, 0))
    sim.driver.set_target_pose(np.zeros(3), np.array(q), sim.cfg.max_travel)
    np.testing.assert_allclose(sim.driver.pose.orientation, [0.0, 0.0, math.sqrt(0.5),
                                                             math.sqrt(0.5)], rtol=1e-15)


def test_pose_motion_is_deterministic():
    """Two runs of the same combined move give identical bits, tank and balls."""
    def run() -> tuple[np.ndarray, ...]:
        sim = _sim()
        q = quat_from_axis_angle(np.array([1.0, 2.0, 3.0]), 0.7)
        sim.driver.set_target_pose(np.array([0.2, 0.1, -0.1]), q, sim.cfg.max_travel)
        trace = []
        for _ in range(40):
            sim.step()
            trace.append(np.concatenate([sim.tank.position, sim.tank.orientation,
                                         sim.tank.velocity, sim.tank.omega]))
        return np.array(trace), sim.state.pos[:sim.state.n].copy()

    a, b = run(), run()
    assert a[0].tobytes() == b[0].tobytes()
    assert a[1].tobytes() == b[1].tobytes()


def test_parked_on_the_travel_bound_reports_no_clamp() -> None:
    """A tank driven onto max_travel in 50 directions and then stopped reports no travel clamp
    while parked (round-off of the bound is not a clamp)."""
    for trial in range(50):
        rng = np.random.default_rng(trial)
        tank = Tank.box((1.0, 1.0, 1.0))
        drv = TankDriver(tank)
        v = rng.normal(size=3)
        drv.set_cmd_vel(v * 0.7 / np.linalg.norm(v), np.zeros(3), 0.0)
        dt, t = 1.0 / 60.0, 0.0
        for k in range(240):
            if k == 120:
                drv.set_cmd_vel(np.zeros(3), np.zeros(3), t)
            status = drv.update(t, dt, 2.0, 2.0, 100.0, 0.5)
            for _ in range(8):
                tank.advance(dt / 8)
            t += dt
            if k > 150:
                assert not status.travel_clamped, (trial, k)
                assert not np.any(tank.velocity)
