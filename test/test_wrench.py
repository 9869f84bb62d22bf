"""The contents' wrench on the tank (wrench.py) and the wave gauges (gauges.py), headless.

References: still water and a pile at rest weigh M g; at rest about the tank centre the torque
is r_com x F; over any run the impulse the walls gave is the momentum change minus M g t; a
first sloshing mode (Lamb, Hydrodynamics, art. 257: eta = a cos(k x), k = pi / L, x from the
-x wall, omega^2 = g k tanh(k h)) moves the centre of mass by X = 2 a L / (pi^2 h) and pushes
the tank with F_x = M omega^2 X = 2 rho W g L a tanh(k h) / pi (docs/physics.md, "Wrench").
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from water_tank_sim.config import make_config
from water_tank_sim.errors import ConfigError
from water_tank_sim.fluids.sloshing import (excite_first_mode, fit_damped_cosine,
                                            slosh_config, water_depth)
from water_tank_sim.simulator import Simulator

G = 9.81
FAR = 3600.0  # a tilt_time that never comes


def make(values: dict) -> Simulator:
    sim = Simulator(make_config(values))
    sim.measure_wrench = True
    return sim


def weight(sim: Simulator) -> float:
    st = sim.state
    return float(st.mass[:st.n].sum()) * sim.cfg.gravity


def com_tank(sim: Simulator) -> np.ndarray:
    st = sim.state
    m = st.mass[:st.n]
    return sim.tank.to_tank(((m @ st.pos[:st.n]) / m.sum())[None])[0]


def test_still_water_weighs_mg() -> None:
    """Level still flip water (the default slosh scene): F = (0, 0, -M g) within 0.5 % every
    tick, torque ~ 0."""
    sim = make({'scene': 'slosh', 'tilt_time': FAR})
    mg = weight(sim)
    for _ in range(30):
        sim.step()
        f, tau = sim.wrench
        assert abs(f[2] / -mg - 1.0) < 0.005
        assert np.hypot(f[0], f[1]) < 0.005 * mg
        assert np.linalg.norm(tau) < 1e-4 * mg * 0.5


@pytest.mark.parametrize('scene', ['tilt_pbf', 'tilt_clavet'])
def test_still_water_weighs_mg_on_average(scene: str) -> None:
    """pbf's and clavet's still water jitters (its particles' velocity noise), so a tick's
    force does too (within 2 %); over a second the mean is M g within 0.5 %."""
    sim = make({'scene': scene, 'tilt_time': FAR})
    mg = weight(sim)
    sim.run(0.5)
    forces = []
    for _ in range(60):
        sim.step()
        forces.append(sim.wrench.force)
    forces = np.array(forces)
    assert np.all(np.abs(forces[:, 2] / -mg - 1.0) < 0.02)
    mean = forces.mean(axis=0)
    assert np.linalg.norm(mean - [0.0, 0.0, -mg]) < 0.005 * mg


def test_no_wrench_unless_asked() -> None:
    sim = Simulator(make_config({'scene': 'slosh', 'tilt_time': FAR}))
    sim.step()
    assert sim.wrench is None


def test_tilted_water_at_rest() -> None:
    """Water tilted slowly to 30 deg and left to settle: F = M g along gravity in tank axes and
    torque = r_com x F about the tank centre, within 1 % (clavet: it settles within seconds;
    flip keeps sloshing far longer, see test_torque_balance_while_sloshing)."""
    sim = make({'scene': 'tilt_clavet', 'tilt_time': 0.2, 'max_angular_speed': 0.1})
    mg = weight(sim)
    forces, torques, coms = [], [], []
    for _ in range(int(7.0 * 60)):
        sim.step()
        if sim.time > 5.6:
            forces.append(sim.wrench.force)
            torques.append(sim.wrench.torque)
            coms.append(com_tank(sim))
    f, tau, c = (np.mean(a, axis=0) for a in (forces, torques, coms))
    g_tank = sim.tank.rotation().T @ np.array([0.0, 0.0, -1.0])
    assert np.linalg.norm(f / mg - g_tank) < 0.01
    expect = np.cross(c, f)
    assert np.linalg.norm(tau - expect) < 0.01 * np.linalg.norm(expect)


def test_torque_balance_while_sloshing() -> None:
    """flip water tilting and sloshing: the torque is the weight's moment minus the rate of the
    contents' angular momentum about the tank centre (measured here from the particles)."""
    sim = make({'scene': 'tilt', 'tilt_time': 0.2, 'radius': 0.025})
    st = sim.state
    n = st.n
    m = st.mass[:n]

    def angular() -> np.ndarray:
        return (m[:, None] * np.cross(st.pos[:n] - sim.tank.position, st.vel[:n])).sum(axis=0)

    l0 = angular()
    errs, scale = [], weight(sim) * 0.1
    for _ in range(120):
        sim.step()
        l1 = angular()
        rot = sim.tank.rotation()
        s = (m[:, None] * (st.pos[:n] - sim.tank.position)).sum(axis=0)
        expect = (np.cross(s, [0.0, 0.0, -G]) - (l1 - l0) * sim.cfg.rate_hz) @ rot
        errs.append(np.linalg.norm(sim.wrench.torque - expect))
        l0 = l1
    # the tick's mean against a difference over the tick: equal up to the turn within a tick
    assert np.max(errs) < 0.05 * scale


@pytest.mark.parametrize('scene,values', [
    ('dam_break', {}),
    ('slosh', {'radius': 0.025, 'tilt_time': 0.1}),
])
def test_momentum_balance(scene: str, values: dict) -> None:
    """The integral of -F dt (world axes) equals the contents' momentum change minus M g t,
    within 2 % of M g t; horizontally within 2 % of the largest horizontal momentum."""
    sim = make({'scene': scene, **values})
    st = sim.state
    n = st.n
    m = st.mass[:n]
    p0 = m @ st.vel[:n]
    impulse = np.zeros(3)
    peak = 0.0
    for _ in range(60):
        sim.step()
        # the tick's mean force, back in world axes at the tick's end pose
        impulse -= sim.tank.rotation() @ sim.wrench.force * sim.cfg.dt
        peak = max(peak, float(np.hypot(*(m @ st.vel[:n])[:2])))
    t = sim.time
    mg_t = weight(sim) * t
    expect = m @ st.vel[:n] - p0 - np.array([0.0, 0.0, -mg_t])
    assert abs(impulse[2] - expect[2]) < 0.02 * mg_t
    assert np.hypot(*(impulse - expect)[:2]) < 0.02 * max(peak, 1e-9) + 1e-6 * mg_t


@pytest.fixture(scope='module')
def first_mode() -> dict:
    """flip's slosh scene ringing in its first mode (amplitude 1 cm), 4 s, wall gauges."""
    values = slosh_config('flip', 0.0125, gauges=[-0.5, 0.0, 0.5, 0.0])
    values['tilt_time'] = FAR
    sim = make(values)
    omega = excite_first_mode(sim, 0.01)
    t, x, fx, eta = [], [], [], []
    for _ in range(240):
        sim.step()
        t.append(sim.time)
        x.append(com_tank(sim)[0])
        fx.append(sim.wrench.force[0])
        h = sim.gauge_heights()
        eta.append((h[0] - h[1]) / 2.0)
    t = np.array(t)
    return {'sim': sim, 'omega': omega, 'depth': water_depth(sim),
            'x': fit_damped_cosine(t, np.array(x), omega),
            'f': fit_damped_cosine(t, np.array(fx), omega),
            'eta': fit_damped_cosine(t, np.array(eta), omega)}


def test_slosh_force_matches_linear_theory(first_mode: dict) -> None:
    """The horizontal force oscillates at the first-mode period (within 2 %) with the
    amplitude linear theory gives for the wave amplitude the wall gauges measure (10 %)."""
    sim, d = first_mode['sim'], first_mode['depth']
    f, eta = first_mode['f'], first_mode['eta']
    assert abs(f['period_s'] / (2 * math.pi / first_mode['omega']) - 1.0) < 0.02
    length, width = sim.cfg.tank_size[0], sim.cfg.tank_size[1]
    a = abs(eta['amplitude'])
    theory = (2.0 * sim.fluid.rho0 * width * sim.cfg.gravity * length * a
              * math.tanh(math.pi * d / length) / math.pi)
    assert abs(abs(f['amplitude']) / theory - 1.0) < 0.10


def test_wall_gauges_match_linear_theory(first_mode: dict) -> None:
    """The wall gauges' elevation amplitude is pi^2 h X / (2 L) for the measured centre-of-mass
    amplitude X, within 10 %, at the first-mode period."""
    sim, d = first_mode['sim'], first_mode['depth']
    eta, x = first_mode['eta'], first_mode['x']
    assert abs(eta['period_s'] / (2 * math.pi / first_mode['omega']) - 1.0) < 0.02
    theory = math.pi ** 2 * d * abs(x['amplitude']) / (2.0 * sim.cfg.tank_size[0])
    assert abs(abs(eta['amplitude']) / theory - 1.0) < 0.10


def test_still_water_gauges_read_the_depth() -> None:
    """At the default resolution every gauge, at the walls, in a corner and inside, reads the
    still depth within 1 cm (level and after the tank moved sideways and stopped)."""
    pts = [0.0, 0.0, 0.5, 0.0, -0.5, 0.5, 0.3, -0.2, 0.49, -0.49]
    sim = make({'scene': 'slosh', 'tilt_time': FAR, 'gauges': pts})
    d = water_depth(sim)
    sim.run(0.2)
    h = sim.gauge_heights()
    assert h.shape == (5,)
    assert np.all(np.abs(h - d) < 0.01)


def test_gauges_refused_in_ball_scenes() -> None:
    with pytest.raises(ConfigError, match='balls, not water'):
        make_config({'scene': 'cube_drop', 'gauges': [0.0, 0.0]})
    with pytest.raises(ConfigError, match='outside the tank floor'):
        make_config({'scene': 'slosh', 'gauges': [0.6, 0.0]})
    with pytest.raises(ConfigError, match='pairs'):
        make_config({'scene': 'slosh', 'gauges': [0.1, 0.0, 0.2]})


@pytest.mark.parametrize('sleep', [True, False])
def test_ball_pile_weighs_mg(sleep: bool) -> None:
    """A pile of balls at rest (asleep, or awake with sleep off): F = M g within 0.5 % and the
    torque is r_com x F (1 %)."""
    values = {'scene': 'cube_drop'}
    if not sleep:
        values['sleep_speed'] = 0.0
    sim = make(values)
    sim.run(4.0)
    assert sim.asleep is sleep
    mg = weight(sim)
    f, tau = sim.wrench
    assert np.linalg.norm(f - [0.0, 0.0, -mg]) < 0.005 * mg
    expect = np.cross(com_tank(sim), f)
    assert np.linalg.norm(tau - expect) < 0.01 * np.linalg.norm(expect) + 1e-6 * mg


def test_wall_gauges_read_no_low_after_sloshing() -> None:
    """After the slosh scene's tilt and level, flip's particles pack a few per cent looser in
    the layers next to the walls; the gauges read the surface, not the volume: over 10-12 s
    the mean of the two wall gauges is the mean of gauges inside within 1 cm (the
    antisymmetric modes cancel in both means)."""
    xs = (-0.5, -0.25, 0.25, 0.5)
    sim = make({'scene': 'slosh', 'gauges': [v for x in xs for v in (x, 0.0)]})
    sim.measure_wrench = False
    heights = []
    for _ in range(12 * 60):
        sim.step()
        if sim.time > 10.0:
            heights.append(sim.gauge_heights())
    h = np.mean(heights, axis=0)
    assert abs((h[0] + h[3]) / 2.0 - (h[1] + h[2]) / 2.0) < 0.01
    assert abs((h[1] + h[2]) / 2.0 - water_depth(sim)) < 0.01
