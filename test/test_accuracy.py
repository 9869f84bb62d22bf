"""Tests of the accuracy benchmark: a tiny sweep yields a sane report; the Pareto marking."""

from __future__ import annotations

import csv
import math

import pytest

from benchmarks import accuracy
from water_tank_sim.fluids import pbf

# A tiny plan: two settings per model (the reference first), a few ticks each. No timing is
# asserted: the machine is shared.
TINY = accuracy.Plan({
    'balls': (accuracy.Setting('balls', 'reference', 4, 4),
              accuracy.Setting('balls', 'grid', 1, 2),
              accuracy.Setting('balls', 'cfl_off', 1, 2, cfl=0.0)),
    'pbf': (accuracy.Setting('pbf', 'reference', 2, 2),
            accuracy.Setting('pbf', 'grid', 1, 1)),
    'clavet': (accuracy.Setting('clavet', 'reference', 2 * accuracy.clavet_floor(), None),
               accuracy.Setting('clavet', 'grid', accuracy.clavet_floor(), None)),
    'flip': (accuracy.Setting('flip', 'reference', 4, None),
             accuracy.Setting('flip', 'cfl_off', 1, None, cfl=0.0)),
}, balls_duration=0.1, dam_duration=0.1, settle_duration=0.05, rest_duration=0.05, name='tiny')


@pytest.fixture(scope='module')
def report(tmp_path_factory):
    """The tiny sweep and the files written from it."""
    rows = accuracy.run(TINY, echo=lambda _: None)
    out = tmp_path_factory.mktemp('accuracy')
    paths = accuracy.write_report(rows, TINY, out, 1.0, 'water-tank bench accuracy --tiny')
    return rows, paths


def test_pareto_front_of_known_points():
    """Dominated points are not marked; ties in one coordinate are broken by the other."""
    pts = [(1.0, 1.0), (2.0, 0.5), (3.0, 0.6), (0.5, 2.0), (2.0, 0.7), (4.0, 0.1)]
    assert accuracy.pareto(pts) == [True, True, False, True, False, True]
    assert accuracy.pareto([(1.0, 1.0), (1.0, 1.0)]) == [True, True]  # equal: neither dominates


def test_pareto_in_three_dimensions():
    """(cost, error, error): a point better in one error but worse in the other stays."""
    pts = [(1.0, 0.1, 0.1), (0.5, 0.05, 0.2), (2.0, 0.2, 0.2), (1.0, 0.1, 0.1)]
    assert accuracy.pareto(pts) == [True, True, False, True]


def test_pareto_ignores_non_finite_points():
    """A NaN or infinite error is never Pareto-best and dominates nothing."""
    assert accuracy.pareto([(1.0, math.nan), (2.0, 1.0), (0.5, math.inf)]) == [False, True, False]


def test_tiny_sweep_measures_are_finite_and_sane(report):
    """Every row ran finite and contained; analytic ball errors are at round-off or small."""
    rows, _ = report
    assert [r.setting.model for r in rows] == (['balls'] * 3 + ['pbf'] * 2 + ['clavet'] * 2
                                               + ['flip'] * 2)
    for r in rows:
        assert r.ok, r.setting
        assert r.wall_s > 0 and r.steps >= r.ticks > 0
        assert all(math.isfinite(v) for v in r.errors.values()), (r.setting, r.errors)
        assert math.isfinite(r.primary)
    for r in rows[:3]:
        assert r.errors['freefall_err_m'] < 1e-12           # exact ballistic flight
        assert r.errors['pair_momentum_err_rel'] < 1e-12    # equal and opposite impulses
        assert r.errors['pair_energy_err_rel'] < 1e-9       # e = 1
        assert r.errors['apex_err_rel'] < 0.02              # e^2 per bounce (test_simulator)
    for r in rows[3:]:
        assert 0.0 <= r.errors['rest_density_error_mean'] < 0.1
        assert r.errors['dam_err_rel'] >= 0.0
    # cfl 0: exactly the substeps asked for, every tick (a fluid's CFL rule is fluid_cfl)
    for r in (rows[2], rows[8]):
        assert r.setting.series == 'cfl_off' and r.steps == r.ticks * r.setting.substeps
    # a reference compared with itself has no error
    for i in (0, 3, 5, 7):
        assert rows[i].errors['com_err_m'] == 0.0


def test_pareto_marking_per_model(report):
    """Each model has a Pareto-best row; a reference is left out where an error it is ranked by
    is measured against it (0 by definition: the balls' COM, the fluids' dam_break)."""
    rows, _ = report
    for model in accuracy.MODELS:
        assert any(r.pareto for r in rows if r.setting.model == model)
    for i in (0, 3, 5, 7):
        assert not accuracy.ranked(rows[i]) and not rows[i].pareto


def test_pbf_gate_column_is_relaxed():
    """The dam column every pbf setting starts from carries no compression (a finer setting
    would release it within its first substep, at a speed ~ 1 / dt)."""
    plan = accuracy.Plan({}, settle_duration=0.2)
    col = accuracy.gate_column('pbf', plan)
    sim = accuracy._dam_sim(accuracy.Setting('pbf', 'grid', 4, 4), col)
    rho, _ = sim.fluid.measure_density()
    assert rho.max() / sim.fluid.rho0 - 1 < 2 * pbf.REST_TOL


def test_report_files(report):
    """CSV (one row per setting, every column), Markdown tables and the PNG are written."""
    rows, paths = report
    with paths['csv'].open() as f:
        table = list(csv.DictReader(f))
    assert len(table) == len(rows)
    assert {'model', 'setting', 'wall_s_per_sim_s', 'steps', 'pareto', 'primary_error',
            'gas_energy_drift_rel', 'dam_err_rel'} <= set(table[0])
    assert all(float(t['wall_s_per_sim_s']) > 0 for t in table)
    assert sum(int(t['pareto']) for t in table) == sum(r.pareto for r in rows)
    md = paths['md'].read_text()
    for model in accuracy.MODELS:
        assert f'## {model}' in md
    assert 'water-tank bench accuracy --tiny' in md and '| setting |' in md
    if 'png' in paths:  # Pillow installed
        assert paths['png'].read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_main_writes_the_report(tmp_path, monkeypatch):
    """`main(['--quick', '--out', DIR])` runs the quick plan and writes the three files."""
    small = accuracy.Plan({'balls': TINY.settings['balls'][:2]}, balls_duration=0.05,
                          name='quick')
    monkeypatch.setattr(accuracy, 'quick_plan', lambda: small)
    assert accuracy.main(['--quick', '--out', str(tmp_path)]) == 0
    assert (tmp_path / 'accuracy.csv').exists() and (tmp_path / 'accuracy.md').exists()


@pytest.mark.parametrize('model', accuracy.FLUIDS)
def test_cfl_off_is_off_for_fluids(model):
    """A fluid's cfl_off setting takes exactly its substeps however fast the water moves (the
    fluids' CFL rule is fluid_cfl, not the balls' cfl); its grid setting adds substeps."""
    fast = {}
    for series, cfl in (('cfl_off', 0.0), ('grid', accuracy.SPEC_BY_NAME['cfl'].default)):
        s = accuracy.Setting(model, series, 1, 2 if model == 'pbf' else None, cfl=cfl)
        sim = accuracy._sim(accuracy.SCENE[model], s, **accuracy.DAM)
        sim.state.vel[:sim.state.n] = (50.0, 0.0, 0.0)
        fast[series] = sim.substeps_for_tick()
    assert fast['cfl_off'] == max(1, accuracy.clavet_floor() if model == 'clavet' else 1)
    assert fast['grid'] > fast['cfl_off']
