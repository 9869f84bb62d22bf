"""The slosh_damper example's control law on the slosh scene, headless: first-mode damping."""

# Why: the example node water_tank_sim.slosh_damper is tuned here without DDS, with the law it
# runs (slosh_damper.ModeDamper) on the simulator the node steps.
#
# The case: scene `slosh` (flip, 16,000 particles, 60 Hz) with gauges at
# sloshing.first_mode_gauges(1 m) (the walls first: the damper's default gauges 0 and 1).
# Excitation 'pulse' (default): the scene's tilt is off and the tank moves along x at --speed
# for sloshing.pulse_ticks (half a first-mode period), which rings the first mode and hardly
# the third; the fit starts at the tick after the pulse. Excitation 'move' (RECIPE's): the
# tilt is off and one tank/pose_cmd moves the tank MOVE_DISTANCE along x at max_linear_accel
# MOVE_ACCEL, a bang-bang move of one first-mode period (its two halves each last about one
# third-mode period); the fit starts when the tank is there. Excitation 'tilt': the scene's
# own tilt-and-level pulse, the damper on from t = 0 and the fit from the level instant
# (sloshing.analyse's start). The damper's command answers the gauges of the tick before
# (--delay 1), as the node and the damper over DDS do at best.
# Measures, each fitted by sloshing.fit_damped_cosine over --duration s: `first_mode` the
# first mode's amplitude from the four gauges (sloshing.first_mode_amplitude: no third or
# fifth mode), `walls` the wall difference q the damper feeds on (every odd mode), `com` the
# water's centre of mass x in the tank frame. The primary measure is first_mode: the wall
# difference and the COM mix in the third mode, which the tilt excites more than the first
# (a fit of one mode then locks on the third), and they follow the tank's acceleration as the
# first mode does. Also: the largest distance of the tank from home [m] and the wall
# difference's standard deviation over the first and the last second of the fit window.
#
# Usage: .venv/bin/python -m benchmarks.slosh_damper [--gain 0 1] [--delay 1] [--washout 4]
#            [--excite pulse|move|tilt] [--duration 4.5] [--speed 0.07] [--json]

from __future__ import annotations

import argparse
import json
import math
from typing import Any

import numpy as np

from water_tank_sim.config import make_config
from water_tank_sim.fluids import sloshing
from water_tank_sim.fluids.measures import tank_com
from water_tank_sim.simulator import Simulator
from water_tank_sim.slosh_damper import ModeDamper

TANK_LENGTH = 1.0  # [m] the slosh scene's cube
PULSE_SPEED = 0.07  # [m/s] a first-mode amplitude of ~2.6 cm (10 % of the depth)
MOVE_DISTANCE, MOVE_ACCEL = 0.08, 0.16  # [m], [m/s^2]: 2 sqrt(d / a) = 1.41 s, ~2.6 cm too


def ring_down(gain: float, delay: int = 1, washout: float = 4.0, duration: float = 4.5,
              excite: str = 'pulse', speed: float = PULSE_SPEED,
              max_speed: float = 0.25) -> dict[str, Any]:
    """One run: excite, then damp with ``gain`` [1/s] (0: no damper) and fit.

    Args:
        gain, washout [s], max_speed [m/s]: the damper's parameters (ModeDamper).
        delay: ticks between the gauges and the command that answers them (>= 1).
        duration: the fit window [s of sim time]; excite: 'pulse', 'move' or 'tilt' (module
            header);
        speed: the pulse's tank speed [m/s].

    Returns:
        gain, first_mode / walls / com (each: damping_ratio, period_s, amplitude,
        fit_quality), travel_m, walls_std_first_s and walls_std_last_s [m].
    """
    values: dict[str, Any] = {'scene': 'slosh',
                              'gauges': list(sloshing.first_mode_gauges(TANK_LENGTH))}
    if excite != 'tilt':
        values['tilt_time'] = 3600.0
    if excite == 'move':
        values['max_linear_accel'] = MOVE_ACCEL
    sim = Simulator(make_config(values))
    cfg = sim.cfg
    depth = sloshing.water_depth(sim)
    omega = sloshing.first_mode_omega(TANK_LENGTH, depth, cfg.gravity)
    pulse = sloshing.pulse_ticks(TANK_LENGTH, depth, cfg.gravity, cfg.rate_hz)
    if excite == 'move':
        sim.driver.set_target_pose(np.array([MOVE_DISTANCE, 0.0, 0.0]),
                                   np.array([0.0, 0.0, 0.0, 1.0]), cfg.max_travel)
    start = None if excite != 'tilt' else int(round(
        (cfg.tilt_time + sloshing.SLOSH_HOLD + sloshing.SETTLE_AFTER_LEVEL) * cfg.rate_hz))
    window = int(round(duration * cfg.rate_hz))
    law = ModeDamper(gain, max_speed, washout)
    queue = [0.0] * (delay - 1)
    rec = {'t': [], 'first_mode': [], 'walls': [], 'com': [], 'x': []}
    zero = np.zeros(3)
    k = 0
    while start is None or k < start + window:
        if start is None:  # exciting
            if excite == 'pulse' and k < pulse:
                sim.driver.set_cmd_vel(np.array([speed, 0.0, 0.0]), zero, sim.time)
            elif excite == 'pulse' or sim.driver.pose is None:
                sim.driver.set_cmd_vel(zero, zero, sim.time)
                start = k
        sim.step()
        h = sim.gauge_heights()
        q = float(h[1] - h[0])
        if gain > 0.0 and start is not None:
            queue.append(law.command(q, 1.0 / cfg.rate_hz))
            sim.driver.set_cmd_vel(np.array([queue.pop(0), 0.0, 0.0]), zero, sim.time)
        rec['t'].append(sim.time)
        rec['first_mode'].append(float(sloshing.first_mode_amplitude(h)))
        rec['walls'].append(q)
        rec['com'].append(float(tank_com(sim)[0]))
        rec['x'].append(float(np.linalg.norm(sim.tank.position - sim.driver.home)))
        k += 1
    t = np.array(rec['t'][start:])
    out: dict[str, Any] = {'gain': gain, 'excite': excite, 'delay': delay,
                           'washout': washout}
    for key in ('first_mode', 'walls', 'com'):
        fit = sloshing.fit_damped_cosine(t, np.array(rec[key][start:]), omega)
        out[key] = {m: fit[m] for m in ('damping_ratio', 'period_s', 'amplitude',
                                        'fit_quality')}
    walls = np.array(rec['walls'][start:])
    per_s = int(round(cfg.rate_hz))
    out.update(travel_m=max(rec['x']), walls_std_first_s=float(walls[:per_s].std()),
               walls_std_last_s=float(walls[-per_s:].std()),
               period_theory_s=2 * math.pi / omega)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--gain', type=float, nargs='+', default=[0.0, 1.0],
                    help='damper gains K [1/s] (0: no damper)')
    ap.add_argument('--delay', type=int, default=1, help='command delay [ticks], >= 1')
    ap.add_argument('--washout', type=float, default=4.0, help="damper's washout [s]")
    ap.add_argument('--excite', choices=('pulse', 'move', 'tilt'), default='pulse')
    ap.add_argument('--duration', type=float, default=4.5, help='fit window [s]')
    ap.add_argument('--speed', type=float, default=PULSE_SPEED, help='pulse speed [m/s]')
    ap.add_argument('--json', action='store_true', help='one JSON object per run')
    args = ap.parse_args(argv)
    for gain in args.gain:
        r = ring_down(gain, max(1, args.delay), args.washout, args.duration, args.excite,
                      args.speed)
        if args.json:
            print(json.dumps(r))
            continue
        fits = '  '.join(f"{k} zeta {r[k]['damping_ratio']:.4f} T {r[k]['period_s']:.3f} s "
                         f"R2 {r[k]['fit_quality']:.3f}" for k in ('first_mode', 'walls', 'com'))
        print(f"K {gain:g} ({args.excite}): {fits}  travel {r['travel_m']:.3f} m  walls std "
              f"{r['walls_std_first_s'] * 1e3:.1f} -> {r['walls_std_last_s'] * 1e3:.1f} mm",
              flush=True)


if __name__ == '__main__':
    main()
