"""The dam break against Martin & Moyce (1952): the data, the comparison, the strip medians."""

from __future__ import annotations

import math

import numpy as np
import pytest

from water_tank_sim.fluids import dambreak, measures

# The test size of test_fluids: a = 0.12 m in a 0.6 x 0.12 x 0.3 m tank; r = 0.01 m (432
# particles) for a short run.
DAM = {'tank_size': (0.6, 0.12, 0.3), 'dam_width': 0.12}


def test_experiment_data_is_the_published_table():
    """15 front and 17 height points, monotone, in the published ranges."""
    exp = dambreak.experiment()
    t_f, z = exp['front']
    t_h, h = exp['height']
    assert len(t_f) == 15 and len(t_h) == 17
    assert (z[0], z[-1], t_f[-1]) == (1.11, 4.11, dambreak.FRONT_T_END)
    assert (h[0], h[-1], t_h[-1]) == (0.94, 0.06, dambreak.HEIGHT_T_END)
    assert np.all(np.diff(t_f) > 0) and np.all(np.diff(z) > 0)
    assert np.all(np.diff(t_h) > 0) and np.all(np.diff(h) < 0)


def test_compare_is_zero_on_the_experiment_and_sees_an_offset():
    """A run that follows the published curves has no error; one 10 % ahead has 10 %."""
    a, g = 0.1, 9.81
    exp = dambreak.experiment()
    t_f, _ = exp['front']
    t_h, _ = exp['height']
    # a fine time axis through the published times (interpolating there is then exact)
    t = np.unique(np.concatenate([np.linspace(1e-3, dambreak.duration_for(a, g), 400),
                                  t_f / math.sqrt(2 * g / a), t_h / math.sqrt(g / a)]))
    front = a * np.interp(t * math.sqrt(2 * g / a), *exp['front'])
    height = 2 * a * np.interp(t * math.sqrt(g / a), *exp['height'])
    err = dambreak.compare(t, front, height, a, g)
    assert err['front_exp_err'] < 1e-9 and err['height_exp_err'] < 1e-9
    assert err['front_points'] == 15 and err['height_points'] == 17
    err = dambreak.compare(t, 1.1 * front, height + 0.05 * 2 * a, a, g)
    assert err['front_exp_err'] == pytest.approx(0.1) and err['front_exp_bias'] > 0
    assert err['height_exp_err'] == pytest.approx(0.05)
    # a run shorter than the published range is compared where it covers it
    half = t <= t[-1] / 2
    assert dambreak.compare(t[half], front[half], height[half], a, g)['height_points'] < 17


def test_column_height_is_a_median_over_strips():
    """One particle stuck high in a corner moves its strip, not the column height; the side
    strips report it."""
    d = 0.01
    lo, hi = np.array([-0.3, -0.06, -0.15]), np.array([0.3, 0.06, 0.15])
    ax = [lo[0] + d / 2 + d * np.arange(10), lo[1] + d / 2 + d * np.arange(12),
          lo[2] + d / 2 + d * np.arange(5)]
    pts = np.stack(np.meshgrid(*ax, indexing='ij'), axis=-1).reshape(-1, 3)  # 0.1 x 0.05 high
    corner = np.array([[lo[0] + d / 2, lo[1] + d / 2, lo[2] + 0.2 - d / 2]])
    spray = np.array([[lo[0] + 0.4, 0.0, lo[2] + d / 2]])
    m = measures.dam_break_extents(np.vstack([pts, corner, spray]), lo, hi, d)
    assert m['column_height_m'] == pytest.approx(0.05)
    assert m['front_position_m'] == pytest.approx(0.1)
    assert m['column_height_max_m'] == pytest.approx(0.2)    # what the highest particle says
    assert m['front_position_max_m'] == pytest.approx(0.4 + d / 2)
    assert m['column_height_side_m'] == pytest.approx((0.2 + 0.05) / 2)


def test_pbf_dam_break_against_martin_moyce():
    """pbf, r = 0.01 m (432 particles), the whole published range: the front within 15 % and
    the column height within 0.2 of 2a (today: 11 % and 0.15; issue 17 targets 8 % and
    0.1), no water left clinging to the side walls."""
    out = dambreak.dam_break('pbf', 0.01, **DAM)
    assert out['particles'] == 432
    assert out['front_points'] == 15 and out['height_points'] == 17
    assert out['front_exp_err'] < 0.15, out
    assert out['height_exp_err'] < 0.2, out
    assert out['side_excess'] < 0.1, out


@pytest.mark.xfail(strict=True, reason='issue 17, not met: every model\'s front runs ahead of '
                   'the experiment (the resolution report\'s targets)')
def test_pbf_dam_break_meets_the_issue_targets():
    """pbf, r = 0.0075 m (1,024 particles): front within 8 % of the experiment over its
    published range, column height within 0.1 of 2a (today: 10.0 % and 0.115)."""
    out = dambreak.dam_break('pbf', 0.0075, **DAM)
    assert out['front_exp_err'] < 0.08, out
    assert out['height_exp_err'] < 0.1, out


def test_a_scene_that_cannot_build_its_column_refuses_with_the_reason():
    """dam_break at a small radius needs more than max_particles: it refuses to start (it
    used to truncate the a x 2a column into a low slab), naming the fix; with the capacity
    raised it builds the whole column."""
    from water_tank_sim.errors import ConfigError
    from water_tank_sim.simulator import Simulator

    with pytest.raises(ConfigError, match=r'needs 3456 particles .* raise max_particles to at '
                                          r'least 3456'):
        Simulator(scene='dam_break', radius=0.005, max_particles=3000, **DAM)
    sim = Simulator(scene='dam_break', radius=0.005, max_particles=3456, **DAM)
    m = sim.metrics()
    assert sim.state.n == 3456
    assert m['column_height_m'] == pytest.approx(2 * DAM['dam_width'], abs=1e-3)  # jitter
    assert m['front_position_m'] == pytest.approx(DAM['dam_width'], abs=1e-3)
