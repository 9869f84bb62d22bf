"""Vectorised scalar -> RGB colour maps from small built-in lookup tables (no matplotlib)."""
from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from .errors import InputError

__all__ = ['COLORMAPS', 'COLORMAP_LEVELS', 'ColormapName', 'colormap', 'colormap_table']

ColormapName = Literal['viridis', 'blues']


def _hex_table(*colors: str) -> np.ndarray:
    return np.array([[int(c[i:i + 2], 16) for i in (1, 3, 5)] for c in colors], dtype=np.float64)


#: Anchor colours, evenly spaced over [0, 1], linearly interpolated in between.
#: viridis: the 9-colour sampling of viridisLite / matplotlib's viridis;
#: blues: ColorBrewer "Blues" 9-class (matplotlib's ``Blues``).
COLORMAPS: dict[str, np.ndarray] = {
    'viridis': _hex_table('#440154', '#472D7B', '#3B528B', '#2C728E', '#21908C',
                          '#27AD81', '#5DC863', '#AADC32', '#FDE725'),
    'blues': _hex_table('#F7FBFF', '#DEEBF7', '#C6DBEF', '#9ECAE1', '#6BAED6',
                        '#4292C6', '#2171B5', '#08519C', '#08306B'),
}

# Each map sampled at _LEVELS + 1 evenly spaced points (a multiple of the 8 segments, so the
# anchors are exact) and rounded to uint8 once: a value then costs one rounding and a table
# lookup. Between anchors the colour is within one unit of the exact blend.
_LEVELS = 1024


def _lut(table: np.ndarray) -> np.ndarray:
    t = np.linspace(0.0, len(table) - 1, _LEVELS + 1)
    i = np.minimum(t.astype(np.intp), len(table) - 2)
    f = (t - i)[:, None]
    return np.rint(table[i] * (1.0 - f) + table[i + 1] * f).astype(np.uint8)


_LUTS = {k: _lut(v) for k, v in COLORMAPS.items()}
for _t in _LUTS.values():
    _t.flags.writeable = False
#: Quantisation of :func:`colormap`: a value's colour is ``colormap_table(name)[k]`` with
#: k = rint(clip((v - lo) / (hi - lo), 0, 1) * COLORMAP_LEVELS) (NaN: k = 0).
COLORMAP_LEVELS = _LEVELS


def colormap_table(name: ColormapName = 'viridis') -> np.ndarray:
    """The (COLORMAP_LEVELS + 1, 3) uint8 table :func:`colormap` looks colours up in
    (read-only), for callers that fuse the lookup into a pass of their own.

    Raises:
        InputError: unknown map.
    """
    table = _LUTS.get(name)
    if table is None:
        msg = f'colormap: unknown map {name!r}; use one of {sorted(COLORMAPS)}'
        raise InputError(msg)
    return table


def colormap(values: ArrayLike, lo: float, hi: float,
             name: ColormapName = 'viridis') -> np.ndarray:
    """Map scalars to colours.

    Args:
        values: (N,) scalars in any unit (e.g. speed [m/s]).
        lo: value mapped to the first colour (same unit); lower values are clipped.
        hi: value mapped to the last colour; higher values are clipped. ``hi == lo`` maps
            everything to the first colour.
        name: ``'viridis'`` (dark purple -> yellow) or ``'blues'`` (white -> dark blue).

    Returns:
        (N, 3) uint8 sRGB colours; NaN values get the first colour. The value is quantised
        to 1/1024 of [lo, hi]: the anchors are exact, colours between them within one unit of
        the linear blend.

    Raises:
        InputError: unknown map, non-finite bounds or ``hi < lo``.
    """
    table = COLORMAPS.get(name)
    if table is None:
        msg = f'colormap: unknown map {name!r}; use one of {sorted(COLORMAPS)}'
        raise InputError(msg)
    lo, hi = float(lo), float(hi)
    if not (np.isfinite(lo) and np.isfinite(hi)) or hi < lo:
        msg = f'colormap: need finite lo <= hi, got lo={lo!r} hi={hi!r}'
        raise InputError(msg)
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    span = hi - lo
    t = (v - lo) / span if span > 0 else np.zeros_like(v)
    np.clip(t, 0.0, 1.0, out=t)
    t[np.isnan(t)] = 0.0
    t *= _LEVELS
    np.rint(t, out=t)
    # One lookup in the map's rounded table (this runs at every published tick: 0.33 ms ->
    # 0.1 ms at 10k against blending the anchors per value).
    return _LUTS[name][t.astype(np.intp)]
