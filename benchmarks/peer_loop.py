"""The tick loop every dam-break peer runs in its subprocess (numpy and json only: it runs in
the peers' own interpreters)."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np


def run_ticks(tick: Callable[[], None], positions: Callable[[], np.ndarray],
              case: dict[str, Any], cap_s: float, t_start: float) -> dict[str, Any]:
    """Run ``tick`` (one 1/60 s tick, synchronised) case['end_ticks'] times: ticks before
    case['t0_ticks'] untimed (compile, release), the rest timed one by one, stopping after the
    first timed tick that brings the window's wall time past ``cap_s`` [s].

    Args:
        tick: advances the peer one tick and returns when its work is done.
        positions: the particle centres (n, 3) [m, from the tank's low corner].
        case: the mpm_peers case (t0_ticks, end_ticks, rate_hz).
        cap_s: wall seconds the timed window may take (inf: no cap).
        t_start: perf_counter() when the child started (setup_s counts from there).

    Returns:
        snaps (ticks + 1, n, 3) float32 (t = 0 first), tick_wall_s (timed ticks) [s],
        setup_s (start to the window) [s], ticks (timed), sim_s, wall_s.
    """
    snaps = [np.asarray(positions(), dtype=np.float32)]
    walls: list[float] = []
    setup = math.nan
    for k in range(case['end_ticks']):
        if k == case['t0_ticks']:
            setup = time.perf_counter() - t_start
        t = time.perf_counter()
        tick()
        if k >= case['t0_ticks']:
            walls.append(time.perf_counter() - t)
        snaps.append(np.asarray(positions(), dtype=np.float32))
        if sum(walls) > cap_s:
            break
    return {'snaps': np.stack(snaps), 'tick_wall_s': walls, 'setup_s': setup,
            'ticks': len(walls), 'sim_s': len(walls) / case['rate_hz'], 'wall_s': sum(walls)}


def write(job: dict[str, Any], run: dict[str, Any], extra: dict[str, Any]) -> None:
    """Save run_ticks' snapshots to job['snapshots'] and the rest with ``extra`` (version,
    steps, dt_mean_s) as JSON to job['result']."""
    np.save(job['snapshots'], run.pop('snaps'))
    Path(job['result']).write_text(json.dumps({**run, **extra}))
