"""Cloud columns in one pass over the particles: speed and the colour it maps to."""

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
