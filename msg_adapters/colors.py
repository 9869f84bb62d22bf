"""Vectorised scalar -> RGB colour maps from small built-in lookup tables (no matplotlib)."""
from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from .errors import InputError

__all__ = ['COLORMAPS', 'ColormapName', 'colormap']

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
_SLOPES = {k: np.diff(v, axis=0) for k, v in COLORMAPS.items()}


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
        (N, 3) uint8 sRGB colours; NaN values get the first colour.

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
    t *= len(table) - 1
    i = t.astype(np.intp)
    np.minimum(i, len(table) - 2, out=i)
    t -= i  # the fraction within segment i
    # The segment's start plus its slope times the fraction: the same colours as blending
    # its two ends, in two thirds of the (N, 3) temporaries (this ran at every published tick).
    rgb = _SLOPES[name][i]
    rgb *= t[:, None]
    rgb += table[i]
    np.rint(rgb, out=rgb)
    return rgb.astype(np.uint8)
