"""Particle fluid models; a scene names one of FLUID_MODELS among its components.

A fluid model class takes a FluidContext (context.py) and provides substep(dt), reset(),
metrics() -> dict, min_substeps(tick_dt) -> int, and per-particle colors(mode) -> (n, 3) uint8 /
color_values(mode) -> (n,) in [0, 1] for the node's clouds (mode 'depth' or 'speed', default
cfg.fluid_color). The water scenes live in water_tank_sim/scenes/water.py.
"""

from __future__ import annotations

from typing import Any

__all__ = ['FLUID_MODELS', 'Clavet', 'FluidModel', 'PBF']

_LAZY = {'FLUID_MODELS': 'models', 'Clavet': 'clavet', 'PBF': 'pbf', 'FluidModel': 'base'}


def __getattr__(name: str) -> Any:
    """The models' names, imported on first use: a scene or a config check (which import
    fluids.measures) then does not compile or load any fluid kernel."""
    if name in _LAZY:
        import importlib
        return getattr(importlib.import_module(f'.{_LAZY[name]}', __name__), name)
    msg = f'module {__name__!r} has no attribute {name!r}'
    raise AttributeError(msg)
