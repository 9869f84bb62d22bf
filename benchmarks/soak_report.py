"""The node soak's report: the printed tables and the section of docs/reliability.md."""

from __future__ import annotations

import datetime
import re
import textwrap
from pathlib import Path
from typing import Any

SECTION = '## Soak under combined load'
# A run passes when its memory grows by less than this from the baseline to the end [%].
RSS_GROWTH_LIMIT_PCT = 10.0

MEANING = {
    'load': 'the fuzz suite\'s generated inputs (test/fuzzgen.py), valid and hostile mixed, '
            'round robin over the five input topics, and a service burst every few seconds',
    'counters': 'for every kind, sent = applied + rejected, and rejected = what the node\'s '
                'own checks predict (table below)',
    'memory': 'VmRSS of the node process, sampled every 10 s; growth from the first sample '
              'after min(60 s, 20 % of the run) to the end',
    'cpu': 'CPU time of the node process per wall second; the 1-minute load average of the '
           'machine (2 cores), whose other processes compete with the node',
    'ticks': 'timer callbacks run, of the wall time x 60 Hz slots; a skipped slot is one rcl\'s '
             'timer passed over because its tick started more than a period late; unexplained: '
             'no tick was running at that slot (not the node\'s own work)',
    'sim': 'sim time advanced (steps x 1/60 s, across resets) per wall second; ticks that did '
           'not step were paused',
    'rtf': 'the node\'s real_time_factor (sim over wall time of its last second of ticks) at '
           'each diagnostics message while running',
    'step': 'the node\'s step_ms (one tick\'s simulation step) at each diagnostics message; the '
            'period is 16.7 ms',
    'particles': 'particles in the tank at each diagnostics message (a reset restarts with '
                 'one block, spawns fill to the capacity)',
    'foxglove': 'what the Foxglove client (test/foxclient.py) received while the load ran; the '
                'last diagnostics it got carry the same counters as the last over DDS',
    'recording': 'the bag the node recorded: messages, size, outputs dropped by its writer',
    'resim': 'water-tank resim of the bag: every recorded cloud compared byte for byte',
    'shutdown': 'the node alive through the drain, then SIGINT',
}


def _n(v: Any) -> str:
    return f'{v:,}' if isinstance(v, int) else str(v)


def passed(r: dict[str, Any]) -> bool:
    """Counters add up, the bag resims, the node lived and stopped cleanly, memory flat."""
    return bool(r['counters_ok'] and r.get('drained') and not r.get('strangers')
                and r['resim']['ok']
                and r.get('alive_to_end')
                and r.get('exit_code') == 0
                and r['rss']['growth_pct'] < RSS_GROWTH_LIMIT_PCT)


def summary_rows(r: dict[str, Any]) -> list[tuple[str, str, str]]:
    """(measure, value, meaning) rows."""
    sent, t, rss, fx = r['sent'], r['ticks'], r['rss'], r['foxglove']
    topics = sum(sent.get(k, 0) for k in ('orientation', 'cmd_vel', 'pose_cmd', 'spawn',
                                           'spawn_cloud'))
    calls = sum(sent.get(k, 0) for k in ('reset', 'pause', 'step', 'spawn_block'))
    rtf, step, parts = t['rtf'], t['step_ms'], t['particles']
    ok_rows = [c for c in r['counters'] if c['ok']]
    res, rec = r['resim'], r['record']
    return [
        ('load', f"{_n(topics)} messages and {_n(calls)} service calls in "
                 f"{r['load_wall_s']:.0f} s ({r['rate']:g} messages/s, a burst every "
                 f"{r['burst_every_s']:g} s)", MEANING['load']),
        ('counters', f"{len(ok_rows)} of {len(r['counters'])} add up"
                     + ('' if r.get('drained') else '; the node never counted every input')
                     + (f"; other processes used the node's inputs: {r['strangers']}"
                        if r.get('strangers') else ''),
         MEANING['counters']),
        ('node memory', f"{rss['base_mb']:.1f} MB at {rss['base_at_s']:.0f} s -> "
                        f"{rss['end_mb']:.1f} MB at the end ({rss['growth_mb']:+.1f} MB, "
                        f"{rss['growth_pct']:+.1f} %); max {rss['max_mb']:.1f} MB",
         MEANING['memory']),
        ('node CPU', f"{rss['cpu_cores']:.2f} cores (machine load average "
                     f"{r['loadavg_start'][0]:.2f} at the start, {r['loadavg_end'][0]:.2f} at "
                     f"the end)", MEANING['cpu']),
        ('timer ticks', f"{_n(t['ticks'])} of {t['slots']:,.0f} slots ran; "
                        f"{_n(t['skipped_ticks'])} skipped ({_n(t['skipped_unexplained'])} "
                        f"unexplained); {_n(t['slow_ticks'])} ticks slower than the period",
         MEANING['ticks']),
        ('sim time / wall time', f"{t['sim_per_wall']:.3f} ({_n(t['paused_ticks'])} ticks "
                                 f"paused)", MEANING['sim']),
        ('real-time factor', f"min {rtf.get('min', float('nan')):.2f}, p1 "
                             f"{rtf.get('p1', float('nan')):.2f}, p5 "
                             f"{rtf.get('p5', float('nan')):.2f}, median "
                             f"{rtf.get('p50', float('nan')):.2f}; {t['rtf_below_0_9']} of "
                             f"{t['rtf_samples']} samples below 0.9", MEANING['rtf']),
        ('step time', f"median {step.get('p50', 0):.2f} ms, p95 {step.get('p95', 0):.2f}, "
                      f"p99 {step.get('p99', 0):.2f}, max {step.get('max', 0):.2f}",
         MEANING['step']),
        ('particles', f"min {parts.get('min', 0):.0f}, median {parts.get('p50', 0):.0f}, max "
                      f"{parts.get('max', 0):.0f}", MEANING['particles']),
        ('Foxglove client', f"{_n(fx['counts']['particles'])} clouds "
                            f"({fx['rate_particles']:.1f}/s), "
                            f"{_n(fx['counts']['diagnostics'])} diagnostics; longest gap "
                            f"between clouds {fx['max_gap_s']['particles']:.2f} s; same "
                            f"counters: {_yes(fx['last_diagnostics_match'])}"
                            + (f"; error {fx['error']}" if fx['error'] else ''),
         MEANING['foxglove']),
        ('recording', f"{_n(rec.get('messages', 0))} messages, {r['bag_mb']:.0f} MB, "
                      f"{_n(rec.get('dropped', 0))} dropped, writer queue max "
                      f"{_n(rec.get('queued_max', 0))}", MEANING['recording']),
        ('resim', f"{'bit-identical' if res['ok'] else 'MISMATCH'}: {_n(res['compared'])} "
                  f"clouds compared, {_n(res['mismatches'])} differ, {_n(res['skipped'])} "
                  f"skipped; {_n(res['steps'])} steps, {_n(res['events'])} events "
                  f"({res['wall_s']:.0f} s)", MEANING['resim']),
        ('shutdown', f"alive to the end: {_yes(r.get('alive_to_end'))}; exit code "
                     f"{r.get('exit_code')}", MEANING['shutdown']),
    ]


def _yes(v: Any) -> str:
    return {True: 'yes', False: 'NO', None: 'n/a'}.get(v, str(v))


def counter_table(r: dict[str, Any]) -> str:
    """Markdown: kind, sent, applied, rejected, rejected as predicted, adds up."""
    lines = ['| kind | sent | applied | rejected | predicted | adds up |',
             '|---|---:|---:|---:|---:|---|']
    for c in r['counters']:
        cells = ['' if v is None else _n(v) for v in (
            c['kind'], c['sent'], c['applied'], c['rejected'], c['expected_rejected'])]
        if 'cancelled' in c:  # step: refused (predicted from the replies) + cancelled
            cells[3] = f"{_n(c['rejected'])} = {_n(c['not_paused'])} + {_n(c['cancelled'])}"
            cells[4] = f"{_n(c['expected_rejected'])} + cancelled"
        lines.append('| ' + ' | '.join(cells) + f" | {'yes' if c['ok'] else 'NO'} |")
    return '\n'.join(lines)


def summary_table(r: dict[str, Any], meaning: bool = False) -> str:
    """Markdown: measure, value (and what it means)."""
    if meaning:
        head = ['| measure | value | meaning |', '|---|---|---|']
        rows = [f'| {m} | {v} | {w} |' for m, v, w in summary_rows(r)]
    else:
        head = ['| measure | value |', '|---|---|']
        rows = [f'| {m} | {v} |' for m, v, _ in summary_rows(r)]
    return '\n'.join(head + rows)


def text(r: dict[str, Any]) -> str:
    """The terminal report."""
    verdict = 'PASS' if passed(r) else 'FAIL'
    return (f'{summary_table(r)}\n\n{counter_table(r)}\n\nnode soak: {verdict}')


IDENTITIES = """\
How the counters are defined (diagnostics keys; each message or request counts once):

- orientation, cmd_vel, pose_cmd, spawn, spawn_cloud: `applied_<kind>` when it took effect at a
  tick, `rejected_<kind>` when refused (NaN/inf, zero quaternion, bad cloud layout, a pose
  command in another frame or beyond max_travel). Predicted: the soak runs the node's checks
  (msg_adapters) on every message it sends.
- reset, pause: always applied (`applied_reset`, `applied_pause`).
- step: `applied_step` when a paused tick ran it, `rejected_step_not_paused` when refused (the
  last pause reply said running), `rejected_step_cancelled` when accepted but the simulation was
  unpaused before a tick ran it. Predicted: the refusals, from the replies.
- spawn_block: `applied_spawn_block`, or `rejected_spawn_block` when refused for lack of room
  (predicted from the replies).
- cmd_vel_clamped (0-2 per applied Twist: angular and linear limits) and spawn_speed_clamped
  (per spawned point faster than 1000 m/s) are outcomes of applied inputs, predicted exactly;
  rejected_parameter must stay 0 (no parameter is set); spawn_dropped counts spawns (Point,
  cloud, block, late block sites) that dropped particles for capacity, not predicted.

The first runs found two gaps, closed since: spawn_block's refusals were counted in the spawn
topic's `rejected_spawn` (spawn_block had no rejected counter), and steps still waiting when the
simulation was unpaused were dropped uncounted (docs/decisions.md, "Node soak").
"""


def doc_section(r: dict[str, Any], command: str) -> str:
    """The docs/reliability.md section of a run."""
    date = datetime.date.today().isoformat()
    intro = textwrap.fill(
        f"`{command}` ({date}; {r['duration_s']:g} s of load on 2 cores): the node as a process "
        f"in a namespace of its own ({_params(r)}), recording, serving Foxglove to one client, "
        f"and an rclpy client sending the load. At the end the inputs stop, the node drains, "
        f"its last diagnostics are read, SIGINT stops it and the bag is re-simulated. "
        f"Verdict: {'PASS' if passed(r) else 'FAIL'}.", width=96, break_on_hyphens=False)
    return (f"{SECTION}\n\n{intro}\n\n{summary_table(r, meaning=True)}\n\n"
            f"{counter_table(r)}\n\n{IDENTITIES}")


def _params(r: dict[str, Any]) -> str:
    return ', '.join(f'{k}={v}' for k, v in r['node_params'].items())


def write_doc(r: dict[str, Any], path: Path, command: str) -> None:
    """Replace (or append) the section in `path`, keeping everything else."""
    old = path.read_text() if path.exists() else ''
    section = doc_section(r, command).rstrip() + '\n'
    pattern = re.compile(rf'^{re.escape(SECTION)}\n.*?(?=^## |\Z)', re.S | re.M)
    if pattern.search(old):
        new = pattern.sub(lambda _: section + '\n', old, count=1).rstrip() + '\n'
    else:
        new = old.rstrip() + '\n\n' + section
    path.write_text(new)


__all__ = ['RSS_GROWTH_LIMIT_PCT', 'counter_table', 'doc_section', 'passed', 'summary_table',
           'text', 'write_doc']
