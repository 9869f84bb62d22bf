"""Whether a scene's Numba kernels are in the on-disk cache, and warming it (`make setup`).

Numba compiles a kernel at its first call and, with cache=True, keeps the machine code in
`__pycache__` beside the source; a cached kernel loads in milliseconds, a cold one takes
seconds (flip's dozens of kernels about a minute on this 2-core machine). `cold_notice` tells
the node and the CLI to say so before the first tick, once; `warm` runs the default scenes
for a few ticks headless (the node's message building included) so that a fresh clone's first
start finds them compiled.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

# Per component: a few kernels its first tick compiles (module, name), and the first-start
# compile time measured on this machine for all of that component's kernels [s].
PROBES: dict[str, tuple[tuple[tuple[str, str], ...], float]] = {
    'contacts': ((('balls', 'solve_contacts'), ('balls', 'pair_contacts'),
                  ('balls', 'height_order')), 30.0),
    'walls': ((('walls', 'wall_contacts'),), 5.0),
    'flip': ((('fluids.transfers', 'p2g_slabs'), ('fluids.transfers', 'g2p_advect'),
              ('fluids.pressure', 'pcg')), 60.0),
    'pbf': ((('fluids.pbf', 'pbf_lambda'), ('fluids.pbf', 'pbf_delta')), 35.0),
    'clavet': ((('fluids.clavet', 'clavet_density'), ('fluids.clavet', 'clavet_relax')), 25.0),
}
# What `make setup` compiles: the default ball scene and the default water model's scenes,
# with the outputs the node builds (cloud, markers, wrench, gauges).
WARM_SCENES = (('cube_drop', {}), ('tilt', {'gauges': [-0.5, 0.0, 0.5, 0.0]}),
               ('dam_break', {}))


def _is_cached(module: str, name: str) -> bool | None:
    """True if Numba's cache holds a compiled version of this kernel for today's source,
    False if not, None if it cannot tell (not a cached dispatcher, or Numba changed)."""
    import importlib

    try:
        mod = importlib.import_module(f'water_tank_sim.{module}')
        cache = getattr(mod, name)._cache
        return bool(cache._cache_file._load_index())  # empty if missing or the source changed
    except Exception:  # noqa: BLE001 - a probe only: never stop a start over it
        return None


def cold_kernels(components: tuple[str, ...] | list[str]) -> list[tuple[str, float]]:
    """(component, estimated seconds) of the components whose kernels must be compiled now."""
    out = []
    fluid = any(c in ('flip', 'pbf', 'clavet') for c in components)
    for comp in components:
        if fluid and comp in ('walls', 'contacts'):  # a water model runs its own walls
            continue
        probe = PROBES.get(comp)
        if probe is None:
            continue
        kernels, seconds = probe
        if any(_is_cached(m, k) is False for m, k in kernels):
            out.append((comp, seconds))
    return out


def cold_notice(components: tuple[str, ...] | list[str]) -> str | None:
    """A one-line message for a start that compiles kernels, or None when they are cached."""
    cold = cold_kernels(components)
    if not cold:
        return None
    total = sum(s for _, s in cold)
    what = ', '.join(c for c, _ in cold)
    return (f'compiling the {what} kernels (first start only, ~{total:.0f} s on 2 cores; '
            f'they are cached for later starts)')


def warm(echo=print) -> float:
    """Run each of WARM_SCENES for a few ticks headless, recording a bag (so the node's
    messages are built too); returns the wall time [s]."""
    from .bags.record import HeadlessRecorder
    from .config import make_config
    from .simulator import Simulator

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for scene, values in WARM_SCENES:
            t1 = time.perf_counter()
            sim = Simulator(make_config({'scene': scene, **values}))
            rec = HeadlessRecorder(sim, Path(tmp) / scene, threaded=False)
            try:
                for _ in range(3):
                    sim.step()
                    rec.after_tick()
                sim.metrics()  # what `water-tank run` reports at its end
            finally:
                rec.close()
            echo(f'warm: {scene} compiled in {time.perf_counter() - t1:.0f} s')
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    """`python -m water_tank_sim.jitcache`: compile and cache the default scenes' kernels."""
    p = argparse.ArgumentParser(prog='python -m water_tank_sim.jitcache', description=__doc__)
    p.parse_args(argv)
    total = warm(lambda text: print(text, file=sys.stderr))
    print(f'warm: the default scenes\' kernels are cached ({total:.0f} s)', file=sys.stderr)
    return 0


__all__ = ['PROBES', 'WARM_SCENES', 'cold_kernels', 'cold_notice', 'main', 'warm']


if __name__ == '__main__':
    sys.exit(main())
