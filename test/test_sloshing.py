"""The sloshing case: linear theory, the damped-cosine fit, a short coarse run of each model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from water_tank_sim.errors import ConfigError
from water_tank_sim.fluids import sloshing
from water_tank_sim.simulator import Simulator

# The coarse run: 1 m cube, 0.25 m deep, r = 1/32 m (4 layers, 1,024 particles), 3 s of
# ring-down after the tilt at 0.2 s. Targets at this resolution (issue 17: <= 0.05 at ~2k).
COARSE = {'radius': 0.03125, 'duration': 3.0, 'tilt_time': 0.2}
PERIOD_TOL = 0.05
DAMPING_MAX = 0.1


def test_first_mode_period_of_the_1m_tank():
    """omega^2 = g k tanh(k h), k = pi / L: 1.398 s for L = 1 m, h = 0.25 m; deep water limit."""
    assert sloshing.first_mode_period(1.0, 0.25, 9.81) == pytest.approx(1.3976, abs=5e-4)
    deep = 2 * math.pi / math.sqrt(9.81 * math.pi)  # tanh -> 1
    assert sloshing.first_mode_period(1.0, 50.0, 9.81) == pytest.approx(deep, rel=1e-9)


def test_fit_recovers_a_damped_cosine():
    """A noisy damped cosine of known period and damping ratio is recovered."""
    t = np.arange(0.0, 4.0, 1 / 60)
    zeta, w0 = 0.03, 2 * math.pi / 1.4
    wd = w0 * math.sqrt(1 - zeta ** 2)
    x = 0.02 * np.exp(-zeta * w0 * t) * np.cos(wd * t + 0.7) + 0.001
    x += np.random.default_rng(0).normal(0.0, 5e-4, len(t))
    fit = sloshing.fit_damped_cosine(t + 1.0, x, omega_guess=4.0)
    assert fit['period_s'] == pytest.approx(2 * math.pi / wd, rel=2e-3)
    assert fit['damping_ratio'] == pytest.approx(zeta, abs=3e-3)
    assert fit['amplitude'] == pytest.approx(0.02, rel=0.03)
    assert fit['fit_quality'] > 0.95


def test_fit_refuses_a_flat_signal():
    """Nothing to fit: the error says so."""
    with pytest.raises(ValueError, match='varying signal'):
        sloshing.fit_damped_cosine(np.arange(20.0), np.zeros(20), 4.0)


def test_seed_average_reports_mean_and_scatter():
    """Runs that differ in the seed: the mean of each measure, its sample scatter and range."""
    runs = [{'damping_ratio': z, 'period_error': p, 'fit_quality': 0.9, 'wall_s': 1.0,
             'steps': 10, 'particles': 1024, 'note': 'x'}
            for z, p in ((0.10, 0.01), (0.14, 0.03), (0.12, 0.02))]
    out = sloshing.seed_average(runs, [0, 1, 2])
    assert out['damping_ratio'] == pytest.approx(0.12)
    assert out['damping_ratio_std'] == pytest.approx(0.02)
    assert (out['damping_ratio_min'], out['damping_ratio_max']) == (0.10, 0.14)
    assert out['period_error_std'] == pytest.approx(0.01)
    assert out['wall_s'] == 3.0 and out['steps'] == 30 and out['particles'] == 1024
    assert out['seeds'] == [0, 1, 2] and out['runs'] is runs and 'note' not in out


def test_seeds_change_the_spawn_and_must_not_be_empty():
    """seeds=[] is refused with the reason; two seeds give two different lattices' runs."""
    with pytest.raises(ConfigError, match='at least one seed'):
        sloshing.sloshing('pbf', seeds=[])
    a, b = (Simulator(scene='slosh', radius=0.05, seed=s).state.pos[:400].copy()
            for s in (0, 1))
    assert not np.array_equal(a, b)


def test_slosh_scene_tilts_about_y_and_levels():
    """The scene commands tilt_angle about tank y through the orientation input, then level."""
    sim = Simulator(scene='slosh', radius=0.05, tilt_time=0.1)
    tilted = 0.0
    for _ in range(int(0.6 * sim.cfg.rate_hz)):
        sim.step()
        r = sim.tank.rotation()
        tilted = max(tilted, math.degrees(math.atan2(r[0, 2], r[2, 2])))
        assert abs(r[1, 2]) < 1e-12  # no roll about x
    assert tilted == pytest.approx(sim.cfg.tilt_angle, abs=1e-6)
    assert np.allclose(sim.tank.rotation(), np.eye(3), atol=1e-12)  # level again
    assert 'com_x_m' in sim.fluid.metrics()


def _check(out: dict) -> None:
    assert out['particles'] == 1024 and out['depth_m'] == pytest.approx(0.25)
    assert out['fit_quality'] > 0.8, out  # the signal is one damped mode
    assert abs(out['period_error']) < PERIOD_TOL, out
    assert out['damping_ratio'] < DAMPING_MAX, out


@pytest.mark.xfail(strict=True, reason='issue 17: PBF damps at ~0.17 at 1k (decisions, round 2)')
def test_pbf_sloshing_period_and_damping():
    """pbf, coarse: first-mode period within 5 % of linear theory, damping ratio below 0.1."""
    _check(sloshing.sloshing('pbf', **COARSE))


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason='issue 17: clavet damps at ~0.3 at 1k (decisions)')
def test_clavet_sloshing_period_and_damping():
    """clavet, coarse (slow: ~3x pbf's substeps): period within 5 %, damping below 0.1."""
    _check(sloshing.sloshing('clavet', **COARSE))
