"""The sloshing case: first-mode period and damping ratio of still water in a box tank."""

# The case (scene `slosh`): still water of depth h in the 1 m cube; at tilt_time the tank is
# commanded to tilt_angle about tank y through the orientation input (the tilt scene's input)
# and back to level SLOSH_HOLD seconds later. Level again, the water rings down in its first
# sloshing mode along x. The measure is the water's centre of mass x(t) [m, tank frame] from
# the moment the tank is level (plus SETTLE_AFTER_LEVEL, the slew back), fitted by least
# squares with a damped cosine
#     x(t) = A exp(-zeta omega0 t) cos(omega_d t + phi) + c,   omega_d = omega0 sqrt(1 - zeta^2)
# whose damped period 2 pi / omega_d is compared with linear wave theory for the first mode of
# a rectangular tank of length L and depth h (Lamb, Hydrodynamics, art. 257):
#     omega^2 = g k tanh(k h),   k = pi / L          (1.398 s for L = 1 m, h = 0.25 m).
# The centre of mass moves only with the odd modes, the first dominating (the third has 1/9 of
# its x moment for the same surface amplitude), so the fit of one mode is a fair model. h is
# the depth of the water as built (volume / floor area), which the lattice makes a whole
# number of spacings.
#
# The damping ratio zeta is the decay per radian of the fitted mode: real water in a 1 m tank
# has zeta well under 0.01 (boundary layers); what a particle model shows above that is its
# numerical dissipation.

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import ConfigError
from ..scenes.water import SLOSH_HOLD
from .measures import tank_com
from .names import MODEL_SUFFIX, scene_name

if TYPE_CHECKING:
    from ..simulator import Simulator

# [s] after the level command before the fit window opens (the 2 rad/s slew back of a few
# degrees takes a few ticks; the fit needs the tank at rest).
SETTLE_AFTER_LEVEL = 0.1
ZETA_GUESSES = (0.01, 0.05, 0.2, 0.5)  # starting points of the fit (the best residual wins)
SCATTER_KEYS = ('damping_ratio', 'period_error', 'fit_quality')  # seed_average's spread


def first_mode_omega(length: float, depth: float, gravity: float) -> float:
    """Angular frequency [rad/s] of the first sloshing mode by linear wave theory.

    Args:
        length: tank length L along the sloshing direction [m]; depth: still water depth h
            [m]; gravity: g [m/s^2].
    """
    k = math.pi / length
    return math.sqrt(gravity * k * math.tanh(k * depth))


def first_mode_period(length: float, depth: float, gravity: float) -> float:
    """Period [s] of the first sloshing mode, 2 pi / omega (1.398 s for 1 m, 0.25 m, 9.81)."""
    return 2.0 * math.pi / first_mode_omega(length, depth, gravity)


def _damped_cosine(t: np.ndarray, amp: float, zeta: float, omega0: float, phase: float,
                   offset: float) -> np.ndarray:
    wd = omega0 * math.sqrt(max(1.0 - zeta * zeta, 1e-12))
    return amp * np.exp(-zeta * omega0 * t) * np.cos(wd * t + phase) + offset


def fit_damped_cosine(t: np.ndarray, x: np.ndarray, omega_guess: float) -> dict[str, float]:
    """Least-squares fit of x(t) = A exp(-zeta w0 t) cos(w_d t + phi) + c.

    Args:
        t (n,) [s], from the start of the free ring-down (t[0] is taken as 0); x (n,) the
            signal [any unit]; omega_guess: a starting angular frequency [rad/s].

    Returns:
        amplitude, damping_ratio (zeta), omega0 [rad/s] (undamped), omega_d [rad/s],
        period_s (damped, 2 pi / omega_d), phase [rad], offset, rms_residual (same unit as x)
        and fit_quality (1 - residual variance / signal variance).

    Raises:
        ValueError: fewer than 8 samples or a flat signal (nothing to fit).
    """
    from scipy.optimize import curve_fit  # scipy: requirements.txt (measures, not the core)

    t = np.asarray(t, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    if len(t) < 8 or not np.ptp(x) > 0.0:
        msg = f'damped cosine fit: needs >= 8 samples of a varying signal, got {len(t)}'
        raise ValueError(msg)
    t = t - t[0]
    c0 = float(x.mean())
    a0 = float(np.abs(x - c0).max())
    phase0 = 0.0 if x[0] >= c0 else math.pi
    lower = [-np.inf, 0.0, 0.2 * omega_guess, -4 * math.pi, -np.inf]
    upper = [np.inf, 0.99, 5.0 * omega_guess, 4 * math.pi, np.inf]
    best: tuple[float, np.ndarray] | None = None
    for zeta0 in ZETA_GUESSES:
        p0 = [a0, zeta0, omega_guess, phase0, c0]
        try:
            popt, _ = curve_fit(_damped_cosine, t, x, p0=p0, bounds=(lower, upper),
                                maxfev=20000)
        except RuntimeError:  # no convergence from this start
            continue
        res = float(np.mean((_damped_cosine(t, *popt) - x) ** 2))
        if best is None or res < best[0]:
            best = (res, popt)
    if best is None:
        msg = 'damped cosine fit did not converge from any starting point'
        raise ValueError(msg)
    res, (amp, zeta, omega0, phase, offset) = best
    if amp < 0:  # the same curve with a positive amplitude
        amp, phase = -amp, phase + math.pi
    phase = math.remainder(phase, 2 * math.pi)
    wd = omega0 * math.sqrt(max(1.0 - zeta * zeta, 1e-12))
    var = float(np.var(x))
    return {'amplitude': float(amp), 'damping_ratio': float(zeta), 'omega0': float(omega0),
            'omega_d': float(wd), 'period_s': float(2 * math.pi / wd), 'phase': float(phase),
            'offset': float(offset), 'rms_residual': math.sqrt(res),
            'fit_quality': 1.0 - res / var if var > 0 else 0.0}


def water_depth(sim: Simulator) -> float:
    """Still water depth as built: volume / floor area [m] (volume = mass / rho0)."""
    lo, hi = sim.tank.vertices.min(axis=0), sim.tank.vertices.max(axis=0)
    volume = float(sim.state.mass[: sim.state.n].sum() / sim.fluid.rho0)
    return volume / float((hi[0] - lo[0]) * (hi[1] - lo[1]))


def slosh_config(model: str = 'pbf', radius: float = 0.025, **overrides: Any) -> dict[str, Any]:
    """The configuration values of a sloshing run (scene `slosh`, `slosh_pbf` or
    `slosh_clavet`)."""
    if model not in MODEL_SUFFIX:
        msg = f"sloshing: model {model!r} is unknown; expected 'pbf', 'clavet' or 'flip'"
        raise ConfigError(msg)
    return {'scene': scene_name('slosh', model), 'radius': radius, **overrides}


def record(sim: Simulator, duration: float) -> dict[str, Any]:
    """Run ``sim`` for ``duration`` [s] of sim time, sampling the COM every tick.

    Returns:
        t (ticks,) [s] and com (ticks, 3) [m, tank frame], after each tick; wall_s, the wall
        time spent in Simulator.step() [s]; steps, the substeps run.
    """
    ticks = int(round(duration * sim.cfg.rate_hz))
    out: dict[str, Any] = {'t': np.empty(ticks), 'com': np.empty((ticks, 3)), 'wall_s': 0.0,
                           'steps': 0}
    for k in range(ticks):
        w0 = time.perf_counter()
        sim.step()
        out['wall_s'] += time.perf_counter() - w0
        out['steps'] += sim.last_substeps
        out['t'][k] = sim.time
        out['com'][k] = tank_com(sim)
    return out


def analyse(sim: Simulator, t: np.ndarray, com: np.ndarray) -> dict[str, Any]:
    """The sloshing measures of a recorded run (see the module header).

    Args:
        sim: the simulator that ran (its config and water); t (n,) [s]; com (n, 3) [m, tank].

    Returns:
        period_s (damped, fitted), period_theory_s, period_error (period_s / theory - 1),
        damping_ratio, amplitude_m, natural_period_s (2 pi / omega0 fitted), depth_m (as
        built), fit_quality, fit_start_s, particles.
    """
    cfg = sim.cfg
    lo, hi = sim.tank.vertices.min(axis=0), sim.tank.vertices.max(axis=0)
    length = float(hi[0] - lo[0])
    depth = water_depth(sim)
    omega = first_mode_omega(length, depth, cfg.gravity)
    start = cfg.tilt_time + SLOSH_HOLD + SETTLE_AFTER_LEVEL
    keep = t >= start - 1e-9
    if keep.sum() < 8:
        msg = (f'sloshing: the run ends at {t[-1] if len(t) else 0.0:.2f} s, before the fit '
               f'window opens at {start:.2f} s; run longer')
        raise ValueError(msg)
    fit = fit_damped_cosine(t[keep], com[keep, 0], omega)
    theory = 2 * math.pi / omega
    return {
        'period_s': fit['period_s'],
        'period_theory_s': theory,
        'period_error': fit['period_s'] / theory - 1.0,
        'damping_ratio': fit['damping_ratio'],
        'amplitude_m': fit['amplitude'],
        'natural_period_s': 2 * math.pi / fit['omega0'],
        'depth_m': depth,
        'fit_quality': fit['fit_quality'],
        'fit_start_s': start,
        'particles': int(sim.state.n),
    }


def sloshing(model: str = 'pbf', radius: float = 0.025, duration: float = 6.0,
             seeds: int | Sequence[int] | None = None, **overrides: Any) -> dict[str, Any]:
    """Run the sloshing case and measure its first mode.

    Args:
        model: 'pbf' or 'clavet'; radius: particle radius [m] (2 r should divide the tank and
            the depth: the lattice fills whole cells); duration: sim time [s] after the fit
            window opens; seeds: None for one run at the configuration's seed, else a count
            n (seeds 0..n-1) or the spawn-jitter seeds to average over (seed_average);
            overrides: further configuration keys (substeps, tank_size, ...).

    Returns:
        analyse()'s measures, plus wall_s (time in Simulator.step(), s), sim_s, steps
        (substeps run); with seeds, seed_average()'s mean and scatter.
    """
    if seeds is not None:
        seeds = list(range(seeds)) if isinstance(seeds, int) else [int(s) for s in seeds]
        if not seeds:
            msg = 'sloshing: seeds must name at least one seed'
            raise ConfigError(msg)
        return seed_average([sloshing(model, radius, duration, seed=s, **overrides)
                             for s in seeds], seeds)
    from ..config import make_config
    from ..simulator import Simulator

    sim = Simulator(make_config(slosh_config(model, radius, **overrides)))
    total = sim.cfg.tilt_time + SLOSH_HOLD + SETTLE_AFTER_LEVEL + duration
    rec = record(sim, total)
    out = analyse(sim, rec['t'], rec['com'])
    out.update(wall_s=rec['wall_s'], sim_s=float(rec['t'][-1]), steps=rec['steps'])
    return out


def seed_average(runs: list[dict[str, Any]], seeds: list[int]) -> dict[str, Any]:
    """Mean and scatter of sloshing() runs that differ only in the spawn-jitter seed.

    Why: the fit of one run moves by a few hundredths in zeta and a few percent in period
    under changes that do not touch the physics (the jitter, a rounding), so a change of the
    method is judged on the mean over seeds against this scatter.

    Returns:
        every numeric measure of the runs as their mean (wall_s, steps: the sum); for
        damping_ratio, period_error and fit_quality also <key>_std (sample standard
        deviation, 0 for one run), <key>_min and <key>_max; seeds; runs (the single results).
    """
    out: dict[str, Any] = {}
    for key, value in runs[0].items():
        if not isinstance(value, (int, float)):
            continue
        vals = np.array([r[key] for r in runs], dtype=np.float64)
        out[key] = float(vals.sum()) if key in ('wall_s', 'steps') else float(vals.mean())
        if key in SCATTER_KEYS:
            out[key + '_std'] = float(vals.std(ddof=1)) if len(vals) > 1 else 0.0
            out[key + '_min'] = float(vals.min())
            out[key + '_max'] = float(vals.max())
    out['particles'] = int(runs[0]['particles'])
    out['seeds'] = list(seeds)
    out['runs'] = runs
    return out


def excite_first_mode(sim: Simulator, amplitude: float) -> float:
    """Give the still water of ``sim`` the first mode's linear-theory velocity at a zero
    crossing of its surface (mode_sloshing's field, surface amplitude ``amplitude`` [m] along
    tank x).

    Returns:
        the mode's angular frequency by linear theory [rad/s].
    """
    lo, hi = sim.tank.vertices.min(axis=0), sim.tank.vertices.max(axis=0)
    length = float(hi[0] - lo[0])
    depth = water_depth(sim)
    omega = first_mode_omega(length, depth, sim.cfg.gravity)
    k = math.pi / length
    st = sim.state
    n = st.n
    p = sim.tank.to_tank(st.pos[:n])
    x = p[:, 0] - lo[0]
    z = np.clip(p[:, 2] - lo[2], 0.0, depth)
    c = amplitude * sim.cfg.gravity * k / omega / math.cosh(k * depth)
    vel = np.zeros((n, 3))
    vel[:, 0] = -c * np.cosh(k * z) * np.sin(k * x)
    vel[:, 2] = c * np.sinh(k * z) * np.cos(k * x)
    st.vel[:n] = vel @ sim.tank.rotation().T
    return omega


def mode_sloshing(model: str = 'pbf', radius: float = 0.025, amplitude: float = 0.01,
                  duration: float = 4.0, **overrides: Any) -> dict[str, Any]:
    """The first mode alone: still water given the mode's linear-theory velocity at t = 0.

    Why: the tilt-and-level pulse of sloshing() excites the third mode too, and a model that
    barely damps keeps it, so the one-mode fit can lock on it. Here the flat water starts
    with the first mode's velocity at a zero crossing of its surface (Lamb, art. 257; x from
    the -x wall, z above the floor, depth h, k = pi / L):
        u = -(a g k / omega) cosh(k z) / cosh(k h) sin(k x),
        w =  (a g k / omega) sinh(k z) / cosh(k h) cos(k x)
    (a = ``amplitude`` [m], the surface amplitude it reaches), and the COM x(t) is fitted
    from the first tick as in analyse(). The tank never moves (tilt_time far away).

    Returns:
        analyse()'s measures (fit from t = 0) plus wall_s, sim_s, steps.
    """
    from ..config import make_config
    from ..simulator import Simulator

    values = slosh_config(model, radius, **overrides)
    values['tilt_time'] = 3600.0
    sim = Simulator(make_config(values))
    omega = excite_first_mode(sim, amplitude)
    depth = water_depth(sim)
    rec = record(sim, duration)
    fit = fit_damped_cosine(rec['t'], rec['com'][:, 0], omega)
    theory = 2 * math.pi / omega
    return {'period_s': fit['period_s'], 'period_theory_s': theory,
            'period_error': fit['period_s'] / theory - 1.0,
            'damping_ratio': fit['damping_ratio'], 'amplitude_m': fit['amplitude'],
            'depth_m': depth, 'fit_quality': fit['fit_quality'], 'particles': int(sim.state.n),
            'wall_s': rec['wall_s'], 'sim_s': float(rec['t'][-1]), 'steps': rec['steps']}


def first_mode_gauges(length: float) -> tuple[float, ...]:
    """Wave gauge points for first_mode_amplitude, as the `gauges` parameter takes them (flat
    x1, y1, ... [m, tank frame], y = 0): the -x and +x walls, then x = -L/4 and +L/4."""
    half = 0.5 * length
    return (-half, 0.0, half, 0.0, -0.5 * half, 0.0, 0.5 * half, 0.0)


def first_mode_amplitude(heights: np.ndarray) -> np.ndarray:
    """The first mode's surface amplitude [m] from the heights at first_mode_gauges' points.

    With the surface eta = sum_n A_n sin(n pi x / L) over the odd (antisymmetric) modes, the
    wall difference holds 2 (A1 - A3 + A5 - ...) and the quarter-point difference
    sqrt(2) (A1 + A3 - A5 - ...): their sum with weights 1 and sqrt(2) is 4 A1 with no third
    or fifth mode (the seventh passes as -A7). The symmetric modes cancel in both.

    Args:
        heights (..., 4) [m]: the gauges at the -x wall, +x wall, -L/4, +L/4.
    """
    h = np.asarray(heights, dtype=np.float64)
    return ((h[..., 1] - h[..., 0]) + math.sqrt(2.0) * (h[..., 3] - h[..., 2])) / 4.0


def pulse_ticks(length: float, depth: float, gravity: float, rate_hz: float) -> int:
    """Ticks of a tank velocity pulse along x that rings the first mode and hardly the third:
    half the first mode's period.

    Why: the pulse's start and stop are opposite kicks of the tank's acceleration; half a
    first-mode period apart they add up in the first mode, and about one third-mode period
    apart (linear theory: 0.70 and 0.66 s for the 1 m cube, 0.25 m deep) they cancel in the
    third, which the wall gauges see as much as the first.
    """
    return max(1, int(round(0.5 * first_mode_period(length, depth, gravity) * rate_hz)))
