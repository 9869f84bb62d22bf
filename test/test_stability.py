"""A quick subset of the stability benchmark: each case finite, contained, bounded, recovered."""

from __future__ import annotations

import dataclasses

import pytest

from benchmarks import stability
from water_tank_sim.config import make_config
from water_tank_sim.errors import ConfigError
from water_tank_sim.simulator import Simulator

CASES = {c.name: c for c in stability.CASES}
SHORT = {  # seconds simulated here (the benchmark runs them longer)
    'elastic_60s': 3.0,
    'gravity_100g': 1.0,
    'zero_g_overlap': 1.0,
    'spin_shake': 0.5,
    'giant_particles': 1.0,
    'tiny_particles': 0.5,
    'spawn_every_tick': 0.3,
    'pbf_largest_dt': 3.0,
    'slosh_60s': 2.0,  # the tilt, the level and 1.15 s of ring-down
}


@pytest.mark.parametrize('name', sorted(SHORT))
def test_case_is_stable(name):
    """The case stays finite and contained after every tick, bounded, and recovers."""
    case = dataclasses.replace(CASES[name], quick_duration=SHORT[name],
                               settle=min(CASES[name].settle, 0.5))
    r = stability.run_case(case, quick=True)
    assert r.finite and r.contained, r
    assert r.bounded, f'energy {r.energy_ratio:.3f} x its bound'
    assert r.final_overlap < stability.RECOVERED_OVERLAP, r
    assert r.passed


def test_unstable_fluid_setting_is_refused():
    """Clavet at 100x stiffness with the default max_substeps is refused with the reason."""
    with pytest.raises(ConfigError, match='needs .* substeps per tick'):
        Simulator(make_config({'scene': 'dam_break_clavet', 'fluid_stiffness': 100.0}))


def test_bench_cli_exits_nonzero_on_failure(monkeypatch, capsys):
    """The benchmark's exit code reports a failing case."""
    bad = stability.Result('x', 'forced failure', contained=False)
    monkeypatch.setattr(stability, 'run', lambda **kw: [bad])
    assert stability.main(['--quick']) == 1
    assert 'stability: 0 of 1 cases pass (failed: x)' in capsys.readouterr().out
