"""Piles come to rest: after the drop and after each tilt, within 5 s, and stay there."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from water_tank_sim.quaternion import quat_from_axis_angle
from water_tank_sim.simulator import Simulator

DIAGONAL = np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)
# (axis, angle) of each tilt, from the level tank: 30 deg about x, 45 deg about a diagonal, and
# 90 deg onto a wall.
TILTS = [((1.0, 0.0, 0.0), 30.0), (tuple(DIAGONAL), 45.0), ((1.0, 0.0, 0.0), 90.0)]


def _speeds(sim: Simulator) -> tuple[float, float]:
    v = np.linalg.norm(sim.state.vel[:sim.state.n], axis=1)
    return float(np.percentile(v, 90)), float(v.max())


def _com(sim: Simulator) -> np.ndarray:
    st = sim.state
    return (st.mass[:st.n] @ st.pos[:st.n]) / st.mass[:st.n].sum()


def _rests(sim: Simulator, hold: float) -> None:
    """5 s after the last command: p90 speed <= 1 mm/s, max <= 1 cm/s; so for ``hold`` s more,
    checked every second, with the centre of mass moving less than 1 mm."""
    sim.run(5.0)
    com0 = _com(sim)
    for _ in range(int(hold)):
        p90, vmax = _speeds(sim)
        assert p90 <= 1e-3 and vmax <= 1e-2, (sim.time, p90, vmax)
        sim.run(1.0)
    assert np.linalg.norm(_com(sim) - com0) < 1e-3
    m = sim.metrics()
    assert m['contained'] and m['max_overlap'] < 0.02 * sim.cfg.radius


def _tilt(sim: Simulator, axis, deg: float) -> None:
    sim.driver.set_target_orientation(quat_from_axis_angle(np.array(axis), np.radians(deg)))


@pytest.fixture(scope='module')
def level_pile() -> Simulator:
    """1,000 balls (the default scene, sleep on) dropped, checked at rest for 60 s."""
    sim = Simulator(scene='cube_drop')
    _rests(sim, 60.0)
    assert sim.asleep
    return sim


@pytest.mark.parametrize('tilt', [
    pytest.param(TILTS[0], id='30deg-x'),
    pytest.param(TILTS[1], id='45deg-diagonal'),
    pytest.param(TILTS[2], id='90deg-wall'),
])
def test_a_thousand_balls_rest_after_each_tilt(level_pile, tilt):
    """From the level pile at rest: each tilt, then the same criteria for 60 s."""
    axis, deg = tilt
    sim = copy.deepcopy(level_pile)
    _tilt(sim, axis, deg)
    sim.run(deg / np.degrees(sim.cfg.max_angular_speed) + 0.1)  # the slew, then still
    assert not np.any(sim.tank.omega)
    _rests(sim, 60.0)
    assert sim.asleep


def test_the_pile_rests_by_its_contacts_alone():
    """With sleep off, the solver itself brings the drop and a 30 deg tilt to rest (what
    sleeping then freezes is already still)."""
    sim = Simulator(scene='cube_drop', sleep_speed=0.0)
    _rests(sim, 3.0)
    _tilt(sim, *TILTS[0])
    sim.run(0.4)
    _rests(sim, 3.0)
    assert not sim.asleep


def test_a_sleeping_pile_wakes_when_the_tank_moves_or_a_ball_comes():
    """Asleep, the pile flows when the tank tilts, and a spawned block lands on it."""
    sim = Simulator(scene='cube_drop', block=(6, 6, 6))
    sim.run(5.0)
    assert sim.asleep and sim.metrics(overlap=False)['asleep']  # diagnostics say so too
    c0 = sim.tank.to_tank(_com(sim)[None])[0]
    _tilt(sim, (1.0, 0.0, 0.0), 45.0)
    sim.run(1.5)
    assert np.linalg.norm(sim.tank.to_tank(_com(sim)[None])[0] - c0) > 0.05
    sim.run(5.0)
    assert sim.asleep
    n = sim.state.n
    assert sim.spawn_block().added == n
    sim.step()
    assert not sim.asleep and sim.state.n == 2 * n
    sim.run(6.0)
    assert sim.asleep


@pytest.mark.slow
def test_eight_thousand_balls_rest_after_the_drop_and_a_tilt():
    """8,000 balls (20x20x20, r = 12.5 mm): the drop and the 30 deg tilt, the same criteria
    for 60 s."""
    sim = Simulator(scene='cube_drop', block=(20, 20, 20), radius=0.0125)
    _rests(sim, 60.0)
    _tilt(sim, *TILTS[0])
    sim.run(0.4)
    _rests(sim, 60.0)
