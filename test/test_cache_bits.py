"""A kernel compiled in this process and the same kernel loaded from Numba's cache give the
same bits (determinism across a cold and a warm cache: a bag recorded on one resims on the
other). Fastmath's `reassoc` breaks this: the object code Numba writes to its cache is not
the code it ran right after compiling, and reassociated sums come out in another order."""

from __future__ import annotations

import ast
import copy
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np

from water_tank_sim.config import make_config
from water_tank_sim.fluids import clavet, pbf
from water_tank_sim.simulator import Simulator

ROOT = Path(__file__).resolve().parents[1]

CALL = r'''
import hashlib, pickle, sys
from water_tank_sim.fluids import clavet
args = pickle.load(open(sys.argv[1], 'rb'))
clavet.clavet_density(*args)
print(hashlib.sha256(args[-2].tobytes() + args[-1].tobytes()).hexdigest())
'''

# pbf's pair passes (hand-written vector row sums, fluids/pairsimd.py) on the captured inputs
CALL_PBF = r'''
import hashlib, pickle, sys
from water_tank_sim.fluids import pbf
args = pickle.load(open(sys.argv[1], 'rb'))
x, n, mass, inv_mass, start, nbr, walls, par, out = args
pbf.pbf_lambda(*args)
dx = x.copy()
pbf.pbf_delta(x, n, mass, inv_mass, start, nbr, par, out, dx)
print(hashlib.sha256(out.rho.tobytes() + out.lam.tobytes() + out.pair_grad.tobytes()
                     + dx.tobytes()).hexdigest())
'''


def _fastmath_true(path: Path) -> list[str]:
    """'file:line' of every decorator in `path` that passes fastmath=True."""
    hits = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.keyword) and node.arg == 'fastmath':
            if isinstance(node.value, ast.Constant) and node.value.value is True:
                hits.append(f'{path.relative_to(ROOT)}:{node.value.lineno}')
    return hits


def test_no_kernel_reassociates():
    """fastmath=True includes `reassoc`; the kernels name their flags (kernels.PAIR_FASTMATH)."""
    files = sorted((ROOT / 'water_tank_sim').rglob('*.py')) + sorted(
        (ROOT / 'msg_adapters').rglob('*.py'))
    hits = [h for f in files for h in _fastmath_true(f)]
    assert not hits, f'fastmath=True (reassociation) in {hits}'


def test_cold_and_cached_kernel_agree(tmp_path, monkeypatch):
    """clavet_density on a dam break's first tick (particles on the walls): compiled cold into
    a fresh cache, then loaded from that cache, in two processes: the same bits."""
    seen = []
    kernel = clavet.clavet_density

    def capture(*args):
        if not seen:
            seen.append(copy.deepcopy(args))
        return kernel(*args)

    monkeypatch.setattr(clavet, 'clavet_density', capture)
    Simulator(make_config({'scene': 'dam_break_clavet'})).step()
    monkeypatch.undo()
    args = tmp_path / 'args.pkl'
    args.write_bytes(pickle.dumps(seen[0]))
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / 'cache'))
    runs = [subprocess.run([sys.executable, '-c', CALL, str(args)], env=env, cwd=ROOT,
                           capture_output=True, text=True, timeout=300) for _ in range(2)]
    for run in runs:
        assert run.returncode == 0, run.stderr[-2000:]
    assert list((tmp_path / 'cache').rglob('*.nbc')), 'the first run wrote no cache'
    cold, cached = (run.stdout.strip() for run in runs)
    assert cold == cached


def _cold_then_cached(tmp_path, call: str, args: tuple) -> tuple[str, str]:
    """``call`` on the pickled ``args`` in two processes sharing a fresh Numba cache."""
    path = tmp_path / 'args.pkl'
    path.write_bytes(pickle.dumps(args))
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / 'cache'))
    runs = [subprocess.run([sys.executable, '-c', call, str(path)], env=env, cwd=ROOT,
                           capture_output=True, text=True, timeout=300) for _ in range(2)]
    for run in runs:
        assert run.returncode == 0, run.stderr[-2000:]
    assert list((tmp_path / 'cache').rglob('*.nbc')), 'the first run wrote no cache'
    return runs[0].stdout.strip(), runs[1].stdout.strip()


def test_pbf_pair_passes_cold_and_cached_agree(tmp_path, monkeypatch):
    """pbf_lambda and pbf_delta on a dam break's first substep, compiled cold into a fresh
    cache, then loaded from it, in two processes: the same bits."""
    seen = []
    kernel = pbf.pbf_lambda

    def capture(*args):
        if not seen and args[5].dtype == np.int32:  # the substep's rows, not relax()'s
            seen.append(copy.deepcopy(args))
        return kernel(*args)

    monkeypatch.setattr(pbf, 'pbf_lambda', capture)
    Simulator(make_config({'scene': 'dam_break_pbf'})).step()
    monkeypatch.undo()
    cold, cached = _cold_then_cached(tmp_path, CALL_PBF, seen[0])
    assert cold and cold == cached
