"""The performance benchmark runs in quick mode and its pair sets agree (no timed assertions)."""

from __future__ import annotations

import math

import pytest

from benchmarks import peers, perf
from water_tank_sim.config import make_config
from water_tank_sim.simulator import Simulator


def test_quick_perf_bench_runs_and_pairs_agree(tmp_path, capsys):
    """`bench perf --quick`: octree == cKDTree == brute force; tables and CSVs are written."""
    assert perf.main(['--quick', '--no-startup', '--out', str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert 'pair sets identical: True' in out
    for name in ('search.csv', 'steps.csv', 'node.csv', 'water.csv', 'perf.md'):
        assert (tmp_path / name).stat().st_size > 0
    steps = (tmp_path / 'steps.csv').read_text()
    assert 'balls' in steps and 'pbf' in steps and 'clavet' in steps
    assert 'SPlisHSPlasH rows skipped: --quick' in (tmp_path / 'perf.md').read_text()


def test_water_rows_at_a_tiny_size():
    """The 60 Hz rows: tilt still and sloshing, dam break; scene models, targets beside."""
    rows = perf.bench_water(600, [600], ticks=1, repeat=1, still_s=0.0, slosh_s=0.1)
    assert [(r['scene'], r['state'], r['model']) for r in rows] == [
        ('tilt', 'still', 'pbf'), ('tilt', 'sloshing', 'pbf'),
        ('tilt', 'still', 'flip'), ('tilt', 'sloshing', 'flip'),
        ('dam_break', 'released', 'pbf'), ('dam_break', 'released', 'flip')]
    for r in rows:
        assert 300 <= r['n'] <= 1200
        assert r['rtf_60hz'] > 0 and math.isfinite(r['rtf_60hz'])
        assert r['model'] in perf.water_models()
    assert all('target' not in r for r in rows)  # the targets are at 16k and up
    assert ('flip', 'tilt', 'sloshing', 128_000) in perf.WATER_TARGETS
    assert all(r['bits_1_2'] is True for r in rows if r['model'] == 'flip')


def test_peer_rows_say_why_when_splishsplash_cannot_run(monkeypatch):
    """Without pysplishsplash the peer rows carry the install hint instead of numbers."""
    monkeypatch.setattr(peers, 'unavailable', lambda: f'{peers.PACKAGE} not installed: x')
    rows = perf.bench_peers([600], {600: 1}, threads=(1,))
    theirs = [r for r in rows if r['who'] == 'SPlisHSPlasH']
    assert {r['method'] for r in theirs} == set(peers.METHODS)
    assert all('not installed' in r['note'] and 'sim_per_wall' not in r for r in theirs)
    assert all(r['over_PBF'] == 'n/a' for r in rows if r['who'] == 'ours')


@pytest.mark.skipif(peers.unavailable() is not None,
                    reason=str(peers.unavailable()))
def test_splishsplash_runs_our_dam_break_lattice(tmp_path):
    """The peer runs our dam break: the same particle count, inside its box, time advancing."""
    sim = Simulator(make_config({'scene': 'dam_break', 'radius': 0.025}))
    case = peers.dam_case(sim, 0.01, 0.02, str(tmp_path))
    assert case['n'] == sim.state.n
    for method in peers.METHODS:
        out = peers.run(case, method, threads=1, timeout=300)
        assert 'error' not in out, out
        assert out['n'] == sim.state.n
        assert out['contained'] == 1.0
        assert out['steps'] >= 1 and out['sim_s'] > 0.0 and out['sim_per_wall'] > 0.0
