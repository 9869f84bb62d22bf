"""Cloud columns in one pass over the particles: speed and the colour it maps to, and the
water's depth below its column's top (the depth colour)."""

from __future__ import annotations

import numba as nb
import numpy as np

MAX_DEPTH_BINS = 4096  # bins per axis of column_depths at most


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
    every tick. A non-finite position gets NaN and takes no bin; bins are widened so that no
    axis has more than MAX_DEPTH_BINS (a stray particle far away cannot make the table
    huge)."""
    n = pos.shape[0]
    x0 = np.inf
    y0 = np.inf
    x1 = -np.inf
    y1 = -np.inf
    for i in range(n):
        if np.isfinite(pos[i, 0]) and np.isfinite(pos[i, 1]) and np.isfinite(pos[i, 2]):
            x0 = min(x0, pos[i, 0])
            y0 = min(y0, pos[i, 1])
            x1 = max(x1, pos[i, 0])
            y1 = max(y1, pos[i, 1])
    if x0 > x1:  # no finite position
        out[:n] = np.nan
        return
    cell = max(cell, (x1 - x0) / (MAX_DEPTH_BINS - 1), (y1 - y0) / (MAX_DEPTH_BINS - 1))
    ni = np.int64(np.floor((x1 - x0) / cell)) + 1
    nj = np.int64(np.floor((y1 - y0) / cell)) + 1
    top = np.full(ni * nj, -np.inf)
    key = np.empty(n, np.int64)
    for i in range(n):
        if not (np.isfinite(pos[i, 0]) and np.isfinite(pos[i, 1]) and np.isfinite(pos[i, 2])):
            key[i] = -1
            continue
        bi = min(np.int64(np.floor((pos[i, 0] - x0) / cell)), ni - 1)
        bj = min(np.int64(np.floor((pos[i, 1] - y0) / cell)), nj - 1)
        k = bi * nj + bj
        key[i] = k
        top[k] = max(top[k], pos[i, 2])
    for i in range(n):
        out[i] = top[key[i]] - pos[i, 2] if key[i] >= 0 else np.nan


@nb.njit(cache=True, inline='always')
def _map_segment(x, nodes):
    """(j, exact) of x in a piecewise-linear colour map, as np.interp finds it: the segment
    nodes[j] <= x < nodes[j + 1] (nodes increasing), exact at a node; at or below the first
    node (and NaN) the first node, at or beyond the last the last node (exact: its value)."""
    m = nodes.shape[0]
    if not x > nodes[0]:
        return 0, True
    if x >= nodes[m - 1]:
        return m - 1, True
    j = 0
    while nodes[j + 1] <= x:
        j += 1
    return j, nodes[j] == x


@nb.njit(cache=True, inline='always')
def _map_channel(x, j, exact, nodes, values, slopes, c):
    """Channel c of the colour map at x in segment j (from _map_segment), rounded to uint8."""
    r = values[j, c] if exact else slopes[j, c] * (x - nodes[j]) + values[j, c]
    return np.uint8(np.rint(r))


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
    for i in range(vals.shape[0]):
        x = vals[i]
        j, exact = _map_segment(x, nodes)
        for c in range(3):
            out[i, c] = _map_channel(x, j, exact, nodes, values, slopes, c)


@nb.njit(cache=True, error_model='numpy', parallel=True)
def depth_cloud(pos, vel, cell, cmap, f32, u32, speed_col):
    """The water's cloud records, depth-coloured, written in one go: x, y, z, the packed
    colour of the depth below the particle's column top and optionally |v|.

    The numbers are those of the separate passes (colours via column_depths, the depth over
    the largest depth and map_colors; speed via outputs.speeds; the columns cast to float32
    and packed by msg_adapters), so the message bytes are the same. Three passes over the
    particles and no per-particle temporaries: at 100k every fresh megabyte is page faults.

    Args:
        pos (n, 3) [m, world]; vel (n, 3) [m/s, world]; cell [m] > 0: the (x, y) bin edge
            of the column tops (measures.SURFACE_CELL spacings).
        cmap: (nodes (m,), values (m, 3), slopes (m - 1, 3)) of the depth colour map, whose
            argument is depth over the largest depth, in [0, 1].
        f32 (n, k) float32 and u32 (n, k) uint32: views of the same records (k 4-byte words
            a point): words 0..2 get x, y, z [m] as float32, word 3 the colour 0x00RRGGBB,
            word speed_col (if >= 0) |v| [m/s] as float32.

    Returns:
        1 if x, y, z (and the speed) of every point are finite (PointCloud2.is_dense), 0 if
        not, -1 (nothing written) when a position is not finite: the bins are undefined
        then, the caller takes the separate passes.
    """
    n = pos.shape[0]
    x0 = pos[0, 0]
    y0 = pos[0, 1]
    x1 = x0
    y1 = y0
    for i in range(n):
        if not (np.isfinite(pos[i, 0]) and np.isfinite(pos[i, 1]) and np.isfinite(pos[i, 2])):
            return -1
        x0 = min(x0, pos[i, 0])
        y0 = min(y0, pos[i, 1])
        x1 = max(x1, pos[i, 0])
        y1 = max(y1, pos[i, 1])
    # column_depths' bin counts: floor((x - x0) / cell) never decreases with x, so its
    # largest value is the one at the largest x.
    ni = np.int64(np.floor((x1 - x0) / cell)) + 1
    nj = np.int64(np.floor((y1 - y0) / cell)) + 1
    top = np.full(ni * nj, -np.inf)
    bottom = np.full(ni * nj, np.inf)
    for i in range(n):
        k = (np.int64(np.floor((pos[i, 0] - x0) / cell)) * nj
             + np.int64(np.floor((pos[i, 1] - y0) / cell)))
        top[k] = max(top[k], pos[i, 2])
        bottom[k] = min(bottom[k], pos[i, 2])
    # The largest depth top[k] - z over the particles: a rounded difference never grows
    # with z, so each bin's largest is at its lowest particle (no per-particle depths kept).
    deepest = 0.0
    for k in range(ni * nj):
        if top[k] > -np.inf:
            deepest = max(deepest, top[k] - bottom[k])
    nodes, values, slopes = cmap
    bad = 0
    # Every record on its own: the threads split the particles, the bytes stay the same.
    for i in nb.prange(n):
        nonfinite = 0
        for c in range(3):
            x = np.float32(pos[i, c])
            f32[i, c] = x
            nonfinite += not np.isfinite(x)  # a float64 beyond float32's range
        k = (np.int64(np.floor((pos[i, 0] - x0) / cell)) * nj
             + np.int64(np.floor((pos[i, 1] - y0) / cell)))
        # depth over the largest depth: color_values' normalisation (all 0 in one layer)
        v = (top[k] - pos[i, 2]) / deepest if deepest > 0.0 else 0.0
        j, exact = _map_segment(v, nodes)
        rgb = np.uint32(0)
        for c in range(3):  # 0x00RRGGBB, msg_adapters.pack_rgb's packing
            rgb = (rgb << np.uint32(8)) | np.uint32(
                _map_channel(v, j, exact, nodes, values, slopes, c))
        u32[i, 3] = rgb
        if speed_col >= 0:
            # (vx^2 + vz^2) + vy^2: the order of np.einsum('ij,ij->i') (outputs.speeds), whose
            # SIMD reduction adds lane 2 to lane 0 first; the float32 speed keeps its bits.
            s = np.float32(np.sqrt((vel[i, 0] * vel[i, 0] + vel[i, 2] * vel[i, 2])
                                   + vel[i, 1] * vel[i, 1]))
            f32[i, speed_col] = s
            nonfinite += not np.isfinite(s)
        bad += nonfinite
    return 1 if bad == 0 else 0


def map_slopes(nodes: np.ndarray, values: np.ndarray) -> np.ndarray:
    """(m - 1, 3) slopes of the colour map's segments, as np.interp computes them."""
    return (values[1:] - values[:-1]) / (nodes[1:] - nodes[:-1])[:, None]
