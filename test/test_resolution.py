"""The resolution study of `bench accuracy`: rows, Pareto marking, defaults, report files."""

from __future__ import annotations

import csv
import math

import pytest

from benchmarks import accuracy, resolution

# A tiny study: pbf, two dam radii (the coarser one and the scene default's resolution) and two
# sloshing radii, short runs. No timing is asserted: the machine is shared.
TINY = resolution.sweep(('pbf',), (0.015, 0.0075), (1 / 16, 1 / 24), {'pbf': (None,)})


@pytest.fixture(scope='module')
def study(tmp_path_factory):
    """The tiny study and the report written from it."""
    rows = resolution.run(TINY, dam_duration=0.3, slosh_duration=1.5, echo=lambda _: None)
    out = tmp_path_factory.mktemp('resolution')
    plan = accuracy.Plan({}, name='tiny', resolution=TINY)
    paths = accuracy.write_report([], plan, out, 1.0, 'water-tank bench accuracy --tiny', rows)
    return rows, paths


def test_rows_measure_against_experiment_and_theory(study):
    """Every row ran, its particle count follows the radius, its errors are finite."""
    rows, _ = study
    assert [(r.setting.case, r.particles) for r in rows] == [
        ('dam_break', 128), ('dam_break', 1024), ('slosh', 128), ('slosh', 432)]
    for r in rows:
        assert r.wall_s > 0 and r.steps >= r.ticks > 0
        assert math.isfinite(r.primary) and r.primary >= 0
    dam = rows[1].errors
    assert 0 < dam['front_points'] <= 15 and 0 < dam['height_points'] < 17  # 0.3 s of 0.82
    assert dam['dam_exp_err'] == pytest.approx(
        math.sqrt((dam['front_exp_err'] ** 2 + dam['height_exp_err'] ** 2) / 2))
    slosh = rows[3].errors
    assert slosh['period_theory_s'] == pytest.approx(1.3976, abs=5e-4)
    # the first mode alone (mode_sloshing) is the primary; pbf damps it, as it does the pulse
    assert slosh['slosh_err'] == pytest.approx(
        math.sqrt((slosh['period_error'] ** 2 + slosh['damping_ratio'] ** 2) / 2))
    assert 0.05 < slosh['damping_ratio'] < 1 and abs(slosh['period_error']) < 0.5
    assert 0.05 < slosh['pulse_damping_ratio'] < 1 and abs(slosh['pulse_period_error']) < 0.5


def test_pareto_and_defaults(study):
    """Each case has a Pareto-best row; the dam's scene default is its a / d = 8 radius."""
    rows, _ = study
    for case in resolution.CASES:
        assert any(r.pareto for r in rows if r.setting.case == case)
    assert [r.setting.is_default() for r in rows] == [False, True, False, False]
    assert resolution.ResSetting('pbf', 'slosh', 0.025).is_default()
    assert not resolution.ResSetting('pbf', 'slosh', 0.025, 8).is_default()


def test_report_has_the_resolution_section(study):
    """accuracy.md carries the tables and the budget picks; the CSV has every row."""
    rows, paths = study
    md = paths['md'].read_text()
    assert '## Resolution: error against run time' in md
    assert '### pbf dam_break' in md and '### pbf slosh' in md
    assert '| budget [wall s per sim s] |' in md
    assert "Issue 17's targets at the scene defaults" in md
    with paths['resolution_csv'].open() as f:
        table = list(csv.DictReader(f))
    assert [int(t['particles']) for t in table] == [r.particles for r in rows]
    assert sum(int(t['pareto']) for t in table) == sum(r.pareto for r in rows)
    if 'resolution_png' in paths:  # Pillow installed
        assert paths['resolution_png'].read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_main_runs_the_resolution_study_alone(tmp_path, monkeypatch):
    """`--study resolution` runs no grid and writes resolution.csv / .md (no accuracy.*)."""
    small = accuracy.Plan({'balls': ()}, name='quick', dam_exp_duration=0.1,
                          resolution=TINY[:1])
    monkeypatch.setattr(accuracy, 'quick_plan', lambda: small)
    assert accuracy.main(['--quick', '--study', 'resolution', '--out', str(tmp_path)]) == 0
    assert (tmp_path / 'resolution.csv').exists() and not (tmp_path / 'accuracy.csv').exists()
    md = (tmp_path / 'resolution.md').read_text()
    assert md.startswith('# Resolution') and '--study resolution' in md


def test_targets_at_the_defaults_say_met_or_why_not():
    """Issue 17's limits by size, read at the scene defaults only, with the reason when not met."""
    assert resolution.target_limit('dam_break', 'front_exp_err', 1024) == 0.08
    assert resolution.target_limit('slosh', 'period_error', 2000) is None  # no target at 2k
    assert resolution.target_limit('slosh', 'damping_ratio', 2000) == 0.05
    assert resolution.target_limit('slosh', 'damping_ratio', 16000) == 0.02
    flip = resolution.ResRow(resolution.ResSetting('flip', 'slosh', 0.0125), particles=16000,
                             errors={'period_error': 0.003, 'damping_ratio': 0.001})
    pbf = resolution.ResRow(resolution.ResSetting('pbf', 'slosh', 0.025), particles=2000,
                            errors={'period_error': -0.13, 'damping_ratio': 0.156})
    other = resolution.ResRow(resolution.ResSetting('pbf', 'slosh', 1 / 32), particles=1024,
                              errors={'damping_ratio': 0.9})
    flip.pareto = True
    out = resolution.targets([flip, pbf, other])
    rows = [line for line in out.splitlines() if line.startswith('| flip') or
            line.startswith('| pbf')]
    assert len(rows) == 3  # flip period and damping, pbf damping; not the non-default row
    assert rows[0].endswith('| yes |') and rows[1].endswith('| yes |')
    assert '0.156 | 0.05 | no |' in rows[2]
    assert "Not met: pbf first-mode damping: pbf's position-level projection" in out
    assert 'Pareto-best except pbf slosh:' in out  # flip's default is on the front
