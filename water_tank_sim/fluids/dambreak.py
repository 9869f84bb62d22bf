"""The dam break against experiment: Martin & Moyce (1952), a column a wide and 2a high."""

# The experiment (data/martin_moyce_1952.csv, its header cites the source): a water column of
# width a and height 2a (n^2 = 2) released at t = 0 against one wall of a channel. Published:
# the surge front Z = x / a against T = t sqrt(2 g / a) (15 points, Z 1.11-4.11) and the
# residual column height at the wall H = h / (2 a) against T' = t sqrt(g / a) (17 points,
# H 0.94-0.06). The scene `dam_break` builds the same column over the full width of a box
# tank; front and height are the medians over strips across the width
# (measures.dam_break_extents).
#
# Errors. The run's Z(T) and H(T') are interpolated linearly at each published time the run
# covers. Front: the relative error Z_run / Z_i - 1 at point i (Z >= 1.11, well conditioned).
# Height: the difference H_run - H_i, a fraction of the initial height 2a (a relative error
# would blow up as the column drains to H = 0.06, one particle layer at the resolutions offered).
# *_exp_err is the largest |error| over the points, *_rms the RMS and *_bias the mean signed
# error (> 0: the front ahead, the column too tall).

from __future__ import annotations

import csv
import functools
import io
import math
import time
from importlib import resources
from typing import TYPE_CHECKING, Any

import numpy as np

from ..scenes.water import dam_measures
from .names import MODEL_SUFFIX, scene_name

if TYPE_CHECKING:
    from ..simulator import Simulator

DATA = 'martin_moyce_1952.csv'
# The published ranges in normalised time: the front to T = 3.33, the height to T' = 7.40.
FRONT_T_END = 3.33
HEIGHT_T_END = 7.40


@functools.lru_cache(maxsize=1)
def experiment() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The published points: {'front': (T, Z), 'height': (T', H)} (see the data file)."""
    text = resources.files(__package__).joinpath('data', DATA).read_text()
    rows = csv.DictReader(io.StringIO(''.join(line for line in text.splitlines(True)
                                              if not line.startswith('#'))))
    out: dict[str, list[tuple[float, float]]] = {'front': [], 'height': []}
    for row in rows:
        out[row['quantity']].append((float(row['T']), float(row['value'])))
    return {k: (np.array([p[0] for p in v]), np.array([p[1] for p in v]))
            for k, v in out.items()}


def duration_for(a: float, gravity: float) -> float:
    """Sim time [s] that covers the published range of both the front and the height."""
    return max(HEIGHT_T_END * math.sqrt(a / gravity),
               FRONT_T_END * math.sqrt(a / (2 * gravity)))


def _at(t_run: np.ndarray, v_run: np.ndarray, t_exp: np.ndarray) -> np.ndarray:
    """The run interpolated at the published times it covers."""
    return np.interp(t_exp[t_exp <= t_run[-1] + 1e-9], t_run, v_run)


def _summary(err: np.ndarray) -> tuple[float, float, float]:
    if len(err) == 0:
        return math.nan, math.nan, math.nan
    return (float(np.abs(err).max()), float(np.sqrt(np.mean(err * err))), float(err.mean()))


def compare(t: np.ndarray, front: np.ndarray, height: np.ndarray, a: float, gravity: float
            ) -> dict[str, float]:
    """Errors of a dam-break run against Martin & Moyce (see the module header).

    Args:
        t (n,) [s] from the release, increasing; front (n,) [m from the back wall]; height (n,)
            [m above the floor]; a: column width [m]; gravity [m/s^2].

    Returns:
        front_exp_err, front_exp_rms, front_exp_bias (relative), front_points; height_exp_err,
        height_exp_rms, height_exp_bias (in units of 2a), height_points; dam_exp_err =
        sqrt((front_exp_err^2 + height_exp_err^2) / 2).
    """
    t = np.concatenate([[0.0], np.asarray(t, dtype=np.float64)])
    z = np.concatenate([[1.0], np.asarray(front) / a])
    hh = np.concatenate([[1.0], np.asarray(height) / (2 * a)])
    exp = experiment()
    t_f, z_f = exp['front']
    t_h, h_h = exp['height']
    zr = _at(t * math.sqrt(2 * gravity / a), z, t_f)
    hr = _at(t * math.sqrt(gravity / a), hh, t_h)
    ef = zr / z_f[:len(zr)] - 1.0
    eh = hr - h_h[:len(hr)]
    f_max, f_rms, f_bias = _summary(ef)
    h_max, h_rms, h_bias = _summary(eh)
    return {
        'front_exp_err': f_max, 'front_exp_rms': f_rms, 'front_exp_bias': f_bias,
        'front_points': len(ef),
        'height_exp_err': h_max, 'height_exp_rms': h_rms, 'height_exp_bias': h_bias,
        'height_points': len(eh),
        'dam_exp_err': math.sqrt(0.5 * (f_max * f_max + h_max * h_max)),
    }


def record(sim: Simulator, duration: float) -> dict[str, Any]:
    """Run ``duration`` [s] (whole ticks, rounded up), recording after every tick t [s], front
    and height [m] (medians over strips) and the side strips' column height [m]; wall_s, the
    wall time in Simulator.step() [s], and steps, the substeps run."""
    ticks = math.ceil(duration * sim.cfg.rate_hz - 1e-9)
    out: dict[str, Any] = {k: np.empty(ticks) for k in ('t', 'front', 'height', 'height_side')}
    out.update(wall_s=0.0, steps=0)
    for k in range(ticks):
        w0 = time.perf_counter()
        sim.step()
        out['wall_s'] += time.perf_counter() - w0
        out['steps'] += sim.last_substeps
        m = dam_measures(sim.fluid)
        out['t'][k] = sim.time
        out['front'][k] = m['front_position_m']
        out['height'][k] = m['column_height_m']
        out['height_side'][k] = m['column_height_side_m']
    return out


def dam_break(model: str = 'pbf', radius: float | None = None, duration: float | None = None,
              **overrides: Any) -> dict[str, Any]:
    """Run scene dam_break (flip), dam_break_pbf or dam_break_clavet from its lattice and
    compare it with Martin & Moyce.

    Args:
        model: 'pbf' or 'clavet'; radius [m] (None: the scene's); duration [s] (None: the
            published range, duration_for); overrides: further configuration keys
            (tank_size, dam_width, substeps, ...).

    Returns:
        compare()'s errors, plus side_excess (largest (side strips - median) column height
        over 2a while the column stands, above 0.2 of 2a: water clinging to the side walls),
        particles, wall_s (time in Simulator.step(), s), sim_s and steps (substeps run).

    Raises:
        ConfigError: an unknown model (make_config) or a column the scene cannot build.
    """
    from ..config import make_config
    from ..simulator import Simulator

    scene = scene_name('dam_break', model) if model in MODEL_SUFFIX else model
    values = {'scene': scene, **overrides}
    if radius is not None:
        values['radius'] = radius
    sim = Simulator(make_config(values))
    a, g = sim.cfg.dam_width, sim.cfg.gravity
    if duration is None:
        duration = duration_for(a, g)
    rec = record(sim, duration)
    out: dict[str, Any] = compare(rec['t'], rec['front'], rec['height'], a, g)
    standing = rec['height'] >= 0.2 * 2 * a
    excess = (rec['height_side'] - rec['height'])[standing]
    out.update(side_excess=float(excess.max() / (2 * a)) if len(excess) else math.nan,
               particles=int(sim.state.n), wall_s=rec['wall_s'], sim_s=float(sim.time),
               steps=rec['steps'])
    return out
