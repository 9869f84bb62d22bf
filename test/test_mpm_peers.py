"""The particle-grid peers' driver: rows say why a peer cannot run; ours is measured as theirs."""

from __future__ import annotations

import importlib.util
import math
import sys

import pytest

from benchmarks import mpm_peers
from water_tank_sim.config import make_config
from water_tank_sim.simulator import Simulator


def test_rows_say_why_when_a_peer_cannot_run(monkeypatch, tmp_path):
    """Without the peers' packages their rows carry the reason; ours runs and is measured."""
    monkeypatch.setattr(mpm_peers, 'unavailable', lambda name, python: f'{name}: not importable')
    rows = mpm_peers.bench([1536], threads=(1,), workdir=str(tmp_path))
    theirs = [r for r in rows if r['who'] not in ('ours', 'Mantaflow')]
    assert [r['method'] for r in theirs] == [p.method for p in mpm_peers.PEERS.values()]
    assert all('not importable' in r['note'] and 'sim_per_wall' not in r for r in theirs)
    ours = [r for r in rows if r['who'] == 'ours']
    assert len(ours) == len(mpm_peers.PEERS)
    for r in ours:
        assert r['n'] == 1536 and r['contained'] == 1.0 and 'target' not in r
        assert r['ticks'] == mpm_peers.END_TICKS - mpm_peers.T0_TICKS
        assert r['sim_per_wall'] > 0 and abs(r['front_err']) < 0.5
        assert math.isfinite(r['front_exp_err']) and math.isfinite(r['height_exp_err'])
    assert rows[-1]['who'] == 'Mantaflow' and 'setConst' in rows[-1]['note']


def test_reason_is_the_error_line():
    """A child's stderr gives its exception line, without terminal colours."""
    err = ('Traceback (most recent call last):\n  File "x.py", line 1\n'
           'genesis.GenesisException: Entity has particles outside solver boundary.\n\n'
           'Current boundary:\nlower : 0\n\x1b[0m\n')
    assert mpm_peers.reason(err) == ('genesis.GenesisException: Entity has particles outside '
                                     'solver boundary.')
    assert mpm_peers.reason('\x1b[31mSegmentation fault\x1b[0m\n') == 'Segmentation fault'
    assert mpm_peers.reason('') == '(no output)'


@pytest.mark.skipif(importlib.util.find_spec('taichi') is None,
                    reason="taichi not installed (pip install taichi or -e '.[peers]')")
def test_taichi_mpm_runs_our_lattice(tmp_path):
    """Taichi's MLS-MPM takes our centres and keeps them in our tank; the cap stops it."""
    sim = Simulator(make_config({'scene': 'dam_break', 'radius': 0.0125}))
    case = mpm_peers.dam_case(sim, str(tmp_path))
    out = mpm_peers.run_peer('taichi_mpm', case, 1, sys.executable, cap_s=0.0, timeout=300)
    assert 'error' not in out, out
    assert out['ticks'] == 1 and out['steps'] >= 1 and out['sim_per_wall'] > 0
    assert out['contained'] == 1.0
