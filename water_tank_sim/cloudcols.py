"""Cloud columns in one pass over the particles: speed and the colour it maps to, and the
water's depth below its column's top (the depth colour)."""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, error_model='numpy')
def speed_colors(vel, n, lo, span, levels, table, speed, rgb):
    """|v| and its packed colour for the first n particles.

    The colour is msg_adapters.colormap's, computed the same way: row
    k = rint(clip((|v| - lo) / span, 0, 1) * levels) of ``table`` (NaN: row 0; span <= 0:
    row 0), packed 0x00RRGGBB as msg_adapters.pack_rgb does. One pass instead of numpy's ten
    (the cloud is built at every published tick: 2.2 -> ~0.3 ms at 100k).

    Args:
        vel (cap, 3) [m/s]; n; lo [m/s], span [m/s]: the map's range; levels: its steps;
        table (levels + 1, 3) uint8: msg_adapters.colormap_table.
        speed (n,) float32 out [m/s]; rgb (n,) uint32 out.
    """
    for i in range(n):
        s = np.sqrt(vel[i, 0] * vel[i, 0] + vel[i, 1] * vel[i, 1] + vel[i, 2] * vel[i, 2])
        speed[i] = s
        t = (s - lo) / span if span > 0.0 else 0.0
        if not t >= 0.0:  # below the range, or NaN
            t = 0.0
        elif t > 1.0:
            t = 1.0
        k = int(np.rint(t * levels))
        rgb[i] = ((np.uint32(table[k, 0]) << np.uint32(16))
                  | (np.uint32(table[k, 1]) << np.uint32(8)) | np.uint32(table[k, 2]))


@nb.njit(cache=True)
def column_depths(pos, cell, out):
    """Depth [m] of each world position (n, 3) below the highest particle of its (x, y) bin
    of edge ``cell`` [m] (the bins of fluids.measures._column_tops), written to out (n,).
    One pass finds each bin's top, one subtracts: the node colours every particle by it
    every tick."""
    n = pos.shape[0]
    x0 = pos[0, 0]
    y0 = pos[0, 1]
    for i in range(n):
        x0 = min(x0, pos[i, 0])
        y0 = min(y0, pos[i, 1])
    ni = 0
    nj = 0
    for i in range(n):
        ni = max(ni, np.int64(np.floor((pos[i, 0] - x0) / cell)) + 1)
        nj = max(nj, np.int64(np.floor((pos[i, 1] - y0) / cell)) + 1)
    top = np.full(ni * nj, -np.inf)
    key = np.empty(n, np.int64)
    for i in range(n):
        k = (np.int64(np.floor((pos[i, 0] - x0) / cell)) * nj
             + np.int64(np.floor((pos[i, 1] - y0) / cell)))
        key[i] = k
        top[k] = max(top[k], pos[i, 2])
    for i in range(n):
        out[i] = top[key[i]] - pos[i, 2]


@nb.njit(cache=True)
def map_colors(vals, nodes, values, slopes, out):
    """RGB of a piecewise-linear colour map, rounded: the same numbers as
    np.rint(np.interp(vals, nodes, values[:, c])) for each channel c, in one pass instead of
    three interpolations and a rounding (~1 ms of an 18.5k cloud, built every tick). Step for
    step numpy's interpolation: the segment nodes[j] <= v < nodes[j + 1], a node's own value
    at a node, the end values beyond the ends, slopes from map_slopes.

    Args: vals (n,) in [0, 1] (NaN: the first colour); nodes (m,) increasing; values (m, 3);
    slopes (m - 1, 3); out (n, 3) uint8.
    """
    m = nodes.shape[0]
    first = nodes[0]
    last = nodes[m - 1]
    for i in range(vals.shape[0]):
        x = vals[i]
        if not x > first:  # at or below the first node, or NaN: the first colour
            j = 0
            exact = True
        elif x >= last:
            j = m - 1
            exact = True
        else:
            j = 0
            while nodes[j + 1] <= x:
                j += 1
            exact = nodes[j] == x
        for c in range(3):
            if exact:
                r = values[j, c]
            else:
                r = slopes[j, c] * (x - nodes[j]) + values[j, c]
            out[i, c] = np.uint8(np.rint(r))


def map_slopes(nodes: np.ndarray, values: np.ndarray) -> np.ndarray:
    """(m - 1, 3) slopes of the colour map's segments, as np.interp computes them."""
    return (values[1:] - values[:-1]) / (nodes[1:] - nodes[:-1])[:, None]
