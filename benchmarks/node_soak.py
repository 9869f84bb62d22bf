"""Node soak (`water-tank bench soak --node`): the node as a process under combined load; nothing
lost, nothing growing."""

# Started together: the node (cube_drop, recording to a fresh bag, a Foxglove server), a Foxglove
# client subscribed to particles and diagnostics (test/foxclient.py, read on its own thread), and
# an rclpy client sending the fuzz suite's inputs at a steady rate with service bursts
# (soak_load.py). At the end the inputs stop, the node drains, its last diagnostics are read and
# it is stopped with SIGINT; then the bag is re-simulated. Measured: the node's resident memory
# (/proc/PID/status, every rss_every s), its timer ticks (the diagnostics' ticks, slow_ticks,
# skipped_ticks, skipped_ticks_unexplained), the real-time factor and step times it reports,
# what the Foxglove client received, and for every input kind sent = applied + rejected.

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import struct
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

# Every DDS participant stays on this machine; rclpy checks message fields. Set before rclpy.
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_PYTHON_CHECK_FIELDS', '1')

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / 'test') not in sys.path:  # fuzzgen, foxclient, rosfixtures: the suite's helpers
    sys.path.insert(0, str(ROOT / 'test'))

from benchmarks.soak_load import SERVICE_KINDS, TOPIC_KINDS, InputLoad, Limits  # noqa: E402

DOC = ROOT / 'docs' / 'reliability.md'
RATE_HZ = 60.0  # the node's default tick rate (config.SPECS rate_hz), not changed by the soak
# cube_drop with blocks of 8 x 8 x 8 balls and room for two, the tank's speed limits at 1 m/s
# and 1 rad/s: the node keeps about real time while the load shakes the tank at those limits,
# so a tick it misses stands out; spawns beyond the capacity are dropped (and counted).
BLOCK = [8.0, 8.0, 8.0]
MAX_PARTICLES = 1024
SPEED_LIMITS = {'max_linear_speed': 1.0, 'max_angular_speed': 1.0}
# The node's namespace: a test suite on the same domain calls the root `pause`, `step`... of
# every node there (a service client's request reaches every server), and publishes diagnostics
# of its own nodes; a namespace of this process keeps both out of the soak's counts.
NAMESPACE = f'/node_soak_{os.getpid()}'


def proc_sample(pid: int) -> tuple[float, float]:
    """(resident memory [MB], CPU time used so far [s]) of process `pid`."""
    with open(f'/proc/{pid}/status') as f:
        rss_kb = next(int(line.split()[1]) for line in f if line.startswith('VmRSS:'))
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')
    return rss_kb / 1024.0, cpu


class FoxWatch:
    """A Foxglove client subscribed to `topics`, read on its own thread: counts, bytes and the
    longest gap between two messages per topic, and the last diagnostics payload (CDR)."""

    def __init__(self, port: int, ns: str = '', topics: tuple[str, ...] = ('particles',
                 'diagnostics'), timeout: float = 90.0) -> None:
        from foxclient import FoxClient

        self.fox = FoxClient(port, timeout=timeout, max_queue=None)
        names = {t: f'{ns}/{t}' for t in topics}
        self.fox.wait(lambda: all(n in self.fox.channels for n in names.values()), timeout,
                      'advertise')
        self._topic: dict[int, str] = {}
        for t, name in names.items():
            self.fox.subscribe(name)
            self._topic[self.fox._subs[name]] = t
        self.count = dict.fromkeys(topics, 0)
        self.bytes = dict.fromkeys(topics, 0)
        self.max_gap = dict.fromkeys(topics, 0.0)
        self.statuses: list[str] = []
        self.last_diagnostics = b''
        self.error = ''
        self._last: dict[str, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='foxwatch', daemon=True)
        self._thread.start()

    def _run(self) -> None:
        ws = self.fox.ws
        while not self._stop.is_set():
            try:
                m = ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            except Exception as exc:  # noqa: BLE001 - a closed connection ends the watch
                if not self._stop.is_set():
                    self.error = f'{type(exc).__name__}: {exc}'
                return
            now = time.monotonic()
            if isinstance(m, str):
                j = json.loads(m)
                if j.get('op') == 'status':
                    self.statuses.append(str(j.get('message', '')))
                continue
            if m[0] != 1:
                continue
            topic = self._topic.get(struct.unpack_from('<I', m, 1)[0])
            if topic is None:
                continue
            self.count[topic] += 1
            self.bytes[topic] += len(m) - 13
            if topic in self._last:
                self.max_gap[topic] = max(self.max_gap[topic], now - self._last[topic])
            self._last[topic] = now
            if topic == 'diagnostics':
                self.last_diagnostics = m[13:]

    def reset_counts(self) -> None:
        """Count from now on (the load starts)."""
        for t in self.count:
            self.count[t], self.bytes[t], self.max_gap[t] = 0, 0, 0.0
        self._last.clear()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.fox.close()


def _diag_dict(values: dict[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in values.items():
        try:
            out[k] = int(v)
        except ValueError:
            try:
                out[k] = float(v)
            except ValueError:
                out[k] = v
    return out


def _percentiles(values: list[float]) -> dict[str, float]:
    import numpy as np
    if not values:
        return {}
    a = np.asarray(values, dtype=float)
    keys = {'min': 0, 'p1': 1, 'p5': 5, 'p50': 50, 'p95': 95, 'p99': 99, 'max': 100}
    return {k: float(np.percentile(a, q)) for k, q in keys.items()}


def counter_rows(sent: dict[str, int], expected: dict[str, int],
                 node: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per input kind: sent, applied, rejected (the node's counters), rejected as
    predicted, and whether sent = applied + rejected and rejected = predicted; then the clamp
    counters (predicted exactly), rejected_parameter (nothing sent: 0) and spawn_dropped (an
    outcome of applied spawns, not predicted)."""
    rows = []
    for kind in (*TOPIC_KINDS, *SERVICE_KINDS):
        applied = int(node.get(f'applied_{kind}', 0))
        if kind == 'step':
            parts = ('step_not_paused', 'step_cancelled')
            rejected = sum(int(node.get(f'rejected_{p}', 0)) for p in parts)
            want = expected.get('rejected_step_not_paused', 0)
            got = int(node.get('rejected_step_not_paused', 0))
        elif kind in ('reset', 'pause'):
            rejected, want, got = 0, 0, 0
        else:
            rejected = int(node.get(f'rejected_{kind}', 0))
            want, got = expected.get(f'rejected_{kind}', 0), rejected
        rows.append({'kind': kind, 'sent': sent.get(kind, 0), 'applied': applied,
                     'rejected': rejected, 'expected_rejected': want,
                     'ok': sent.get(kind, 0) == applied + rejected and got == want})
        if kind == 'step':
            rows[-1]['not_paused'] = got
            rows[-1]['cancelled'] = rejected - got
    for key in ('cmd_vel_clamped', 'spawn_speed_clamped', 'parameter'):
        got = int(node.get(f'rejected_{key}', 0))
        want = expected.get(key, 0)
        rows.append({'kind': key, 'sent': None, 'applied': None, 'rejected': got,
                     'expected_rejected': want, 'ok': got == want})
    rows.append({'kind': 'spawn_dropped', 'sent': None, 'applied': None,
                 'rejected': int(node.get('rejected_spawn_dropped', 0)),
                 'expected_rejected': None, 'ok': True})
    return rows


def _drained(sent: dict[str, int], node: dict[str, Any]) -> bool:
    """The node has counted every input sent (applied or rejected)."""
    rows = counter_rows(sent, {}, node)
    return all(r['applied'] + r['rejected'] >= r['sent'] for r in rows if r['sent'] is not None)


class _Diagnostics:
    """The node's diagnostics over DDS: (receive time [s, monotonic], header stamp [s], values)."""

    def __init__(self, node: Any, topic: str) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        self.samples: list[tuple[float, float, dict[str, Any]]] = []
        self.topic = topic
        self.node = node
        node.create_subscription(DiagnosticArray, topic, self._on, 100)

    def _on(self, msg: Any) -> None:
        st = msg.status[0]
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        self.samples.append((time.monotonic(), stamp,
                             _diag_dict({kv.key: kv.value for kv in st.values})))

    def last(self) -> dict[str, Any]:
        return self.samples[-1][2] if self.samples else {}

    def publishers(self) -> int:
        return self.node.count_publishers(self.topic)


def _tick_figures(samples: list[tuple[float, float, dict[str, Any]]]) -> dict[str, Any]:
    """Timer ticks and sim time against wall time between the first and the last sample."""
    (_, s0, d0), (_, s1, d1) = samples[0], samples[-1]
    wall = s1 - s0
    diff = {k: d1.get(k, 0) - d0.get(k, 0) for k in (
        'ticks', 'slow_ticks', 'skipped_ticks', 'skipped_ticks_unexplained', 'record_steps')}
    slots = wall * RATE_HZ
    running = [d for _, _, d in samples if d.get('paused') == 'false']
    rtf = [d['real_time_factor'] for d in running
           if isinstance(d.get('real_time_factor'), float)
           and math.isfinite(d['real_time_factor'])]
    return {
        'wall_s': wall, 'slots': slots, 'ticks': diff['ticks'],
        'slow_ticks': diff['slow_ticks'], 'skipped_ticks': diff['skipped_ticks'],
        'skipped_unexplained': diff['skipped_ticks_unexplained'],
        'unaccounted_slots': slots - diff['ticks'] - diff['skipped_ticks'],
        'steps': diff['record_steps'], 'paused_ticks': diff['ticks'] - diff['record_steps'],
        'sim_per_wall': diff['record_steps'] / RATE_HZ / wall if wall > 0 else math.nan,
        'rtf': _percentiles(rtf), 'rtf_below_0_9': sum(r < 0.9 for r in rtf),
        'rtf_samples': len(rtf),
        'step_ms': _percentiles([d['step_ms'] for d in running
                                 if isinstance(d.get('step_ms'), (int, float))]),
        'particles': _percentiles([d['particles'] for _, _, d in samples])}


def _rss_figures(rss: list[tuple[float, float, float]], duration: float) -> dict[str, Any]:
    """Growth from the first sample after min(60 s, 20 % of the run) to the last one."""
    start_at = min(60.0, 0.2 * duration)
    base = next((r for r in rss if r[0] >= start_at), rss[-1])
    end = rss[-1]
    cpu = (end[2] - rss[0][2]) / (end[0] - rss[0][0]) if end[0] > rss[0][0] else math.nan
    return {'samples': len(rss), 'first_mb': rss[0][1], 'base_at_s': base[0],
            'base_mb': base[1], 'end_mb': end[1], 'max_mb': max(r[1] for r in rss),
            'growth_mb': end[1] - base[1], 'growth_pct': 100.0 * (end[1] - base[1]) / base[1],
            'cpu_cores': cpu, 'series': [(round(t, 1), round(m, 2)) for t, m, _ in rss]}


def _start(domain: int, work: Path, port: int, params: dict[str, Any], echo: Any) -> Any:
    from rosfixtures import NodeProcess
    params = dict(params, record=str(work / 'bag'), foxglove_port=port)
    echo(f'node soak: starting the node in {NAMESPACE} on domain {domain} (bag '
         f'{work / "bag"}, Foxglove port {port})')
    return NodeProcess(domain, params, namespace=NAMESPACE, log_path=work / 'node.log')


def _strangers(seen: dict[str, int], load: InputLoad, diags: _Diagnostics) -> dict[str, int]:
    """Add to `seen` (the most at any sample) other publishers and clients of the node's
    inputs and other publishers of its diagnostics; returns `seen`."""
    now = load.strangers()
    extra = diags.publishers() - 1
    if extra:
        now[diags.topic] = extra
    for k, v in now.items():
        seen[k] = max(seen.get(k, 0), v)
    return seen


def _wait(ros: Any, cond: Any, timeout: float, what: str, proc: Any) -> None:
    end = time.monotonic() + timeout
    while not cond():
        if not proc.alive():
            msg = f'the node exited (code {proc.proc.returncode}) while waiting for {what}'
            raise RuntimeError(msg)
        if time.monotonic() > end:
            msg = f'timed out after {timeout:g} s waiting for {what}'
            raise TimeoutError(msg)
        ros.spin(0.05)


def _counts(d: dict[str, Any]) -> tuple[Any, ...]:
    return tuple(v for k, v in sorted(d.items()) if k.startswith(('applied_', 'rejected_')))


def _wait_drained(ros: Any, sent: dict[str, int], diags: _Diagnostics, proc: Any,
                  still: float = 3.0, timeout: float = 60.0) -> bool:
    """Wait until the node has counted every input sent (True), or until its counters have
    not changed for `still` seconds without adding up (False: a finding, reported)."""
    end = time.monotonic() + timeout
    last, since = None, time.monotonic()
    while time.monotonic() < end and proc.alive():
        d = diags.last()
        if _drained(sent, d):
            return True
        if _counts(d) != last:
            last, since = _counts(d), time.monotonic()
        elif time.monotonic() - since > still:
            return False
        ros.spin(0.05)
    return False


def node_soak(duration: float = 600.0, rate: float = 25.0, burst_every: float = 5.0,
              domain: int = 90, workdir: str | None = None, max_particles: int = MAX_PARTICLES,
              status_period: float = 0.25, rss_every: float = 10.0, keep_bag: bool = False,
              echo: Any = print) -> dict:
    """Run the node soak for `duration` wall seconds of load; returns its measures.

    Args:
        duration: seconds of load [s, wall].
        rate: input messages per second over the five topics [1/s].
        burst_every: seconds between service bursts [s].
        domain: ROS_DOMAIN_ID of the node and the client (nothing else may run a node there).
        workdir: where the bag, the node's log and result.json (the returned measures) go
            (default: a new temporary directory).
        max_particles: the node's capacity.
        status_period: the node's diagnostics period [s].
        rss_every: seconds between two samples of the node's memory [s].
        keep_bag: keep the bag after the resim (it is removed otherwise).
        echo: progress lines.
    """
    from foxclient import free_port
    from rosfixtures import RosClient

    from benchmarks.soak_load import fuzz_pools
    from water_tank_sim.bags.resim import resim

    work = Path(workdir) if workdir else Path(tempfile.mkdtemp(prefix='node_soak_'))
    work.mkdir(parents=True, exist_ok=True)
    pools = fuzz_pools(500)
    port = free_port()
    params = {'scene': 'cube_drop', 'block': BLOCK, 'max_particles': max_particles,
              **SPEED_LIMITS, 'status_period': status_period}
    proc = _start(domain, work, port, params, echo)
    ros = RosClient(domain, 'soak_client')
    fox = None
    out: dict[str, Any] = {'duration_s': duration, 'rate': rate, 'burst_every_s': burst_every,
                           'node_params': params,
                           'workdir': str(work)}
    try:
        diags = _Diagnostics(ros.node, f'{NAMESPACE}/diagnostics')
        load = InputLoad(ros.node, pools, rate, burst_every, Limits(**SPEED_LIMITS), NAMESPACE)
        _wait(ros, lambda: diags.samples and load.ready(), 120, 'the node, its inputs and '
              'services', proc)
        fox = FoxWatch(port, NAMESPACE)
        ros.spin(1.0)
        echo(f'node soak: load for {duration:g} s ({rate:g} messages/s, a service burst every '
             f'{burst_every:g} s)')
        rss: list[tuple[float, float, float]] = []
        strangers: dict[str, int] = {}
        t0 = time.monotonic()
        out['loadavg_start'] = os.getloadavg()
        first_diag = len(diags.samples)
        fox.reset_counts()
        load.start(t0)
        next_rss, next_echo, end = t0, t0 + 60.0, t0 + duration
        while (now := time.monotonic()) < end and proc.alive():
            if now >= next_rss:
                rss.append((now - t0, *proc_sample(proc.proc.pid)))
                next_rss += rss_every
                _strangers(strangers, load, diags)
            if now >= next_echo:
                d = diags.last()
                echo(f'node soak: {now - t0:.0f} s, sent {sum(load.sent.values())}, particles '
                     f'{d.get("particles")}, rtf {d.get("real_time_factor")}, rss '
                     f'{rss[-1][1]:.1f} MB')
                next_echo += 60.0
            due = load.pump(now)
            ros.executor.spin_once(timeout_sec=max(0.0, min(due, next_rss) - time.monotonic()))
        out['alive_during_load'] = proc.alive()
        out['loadavg_end'] = os.getloadavg()
        load_wall = time.monotonic() - t0
        load.finish(ros.spin)
        sent = dict(load.sent)
        out['drained'] = _wait_drained(ros, sent, diags, proc)
        n = len(diags.samples)
        _wait(ros, lambda: len(diags.samples) > n + 1, 10, 'two more diagnostics', proc)
        final = diags.last()
        rss.append((time.monotonic() - t0, *proc_sample(proc.proc.pid)))
        out['alive_to_end'] = proc.alive()
        out['strangers'] = _strangers(strangers, load, diags)
        fox_last = fox.last_diagnostics
        fox.close()
        fox_stats = {'counts': fox.count, 'bytes': fox.bytes, 'max_gap_s': fox.max_gap,
                     'statuses': fox.statuses[-5:], 'error': fox.error,
                     'rate_particles': fox.count['particles'] / load_wall}
        fox = None
        fox_stats['last_diagnostics_match'] = _same_counters(fox_last, final)
        out['exit_code'] = proc.stop(signal.SIGINT, timeout=120.0)
        out.update(sent=sent, expected=dict(load.expected), replies=dict(load.replies),
                   load_wall_s=load_wall, node_final=final, foxglove=fox_stats,
                   counters=counter_rows(sent, dict(load.expected), final),
                   ticks=_tick_figures(diags.samples[first_diag:]),
                   rss=_rss_figures(rss, duration),
                   record={k[len('record_'):]: v for k, v in final.items()
                           if k.startswith('record_')})
    finally:
        if fox is not None:
            fox.close()
        ros.close()
        if proc.alive():
            proc.stop(signal.SIGINT, timeout=120.0)
    out['counters_ok'] = all(r['ok'] for r in out['counters'])
    echo('node soak: re-simulating the bag')
    t = time.monotonic()
    report = resim(work / 'bag')
    out['resim'] = {'ok': report.ok, 'complete': report.complete, 'steps': report.steps,
                    'events': report.events, 'compared': report.compared,
                    'matched': report.matched, 'mismatches': report.mismatch_count,
                    'skipped': report.skipped, 'wall_s': time.monotonic() - t}
    out['bag_mb'] = sum(f.stat().st_size for f in (work / 'bag').rglob('*')) / 2**20
    if not keep_bag:
        shutil.rmtree(work / 'bag', ignore_errors=True)
    (work / 'result.json').write_text(json.dumps(out, indent=1, default=str))
    return out


def _same_counters(payload: bytes, final: dict[str, Any]) -> bool | None:
    """Do the last diagnostics the Foxglove client got carry the final applied_* and
    rejected_* counts (None: it got none)?"""
    if not payload:
        return None
    import msg_adapters as ma
    ts = ma.rosbags_types().typestore
    msg = ts.deserialize_cdr(payload, 'diagnostic_msgs/msg/DiagnosticArray')
    got = _diag_dict({kv.key: kv.value for kv in msg.status[0].values})
    keys = [k for k in final if k.startswith(('applied_', 'rejected_'))]
    return all(got.get(k) == final[k] for k in keys)


def main(argv: list[str] | None = None) -> int:
    """`water-tank bench soak --node [--duration S] [--json]`: exit 1 unless every counter
    adds up, the bag resims bit-identically, the node lived and stopped cleanly and its memory
    stayed flat. A run of 600 s or more writes its section of docs/reliability.md."""
    from benchmarks import soak_report

    p = argparse.ArgumentParser(prog='water-tank bench soak --node', description=__doc__)
    p.add_argument('--duration', type=float, default=600.0, help='seconds of load (wall)')
    p.add_argument('--rate', type=float, default=25.0, help='input messages per second')
    p.add_argument('--max-particles', type=int, default=MAX_PARTICLES,
                   help=f'the node\'s capacity (default {MAX_PARTICLES})')
    p.add_argument('--burst-every', type=float, default=5.0, metavar='S',
                   help='seconds between service bursts')
    p.add_argument('--domain', type=int, default=int(os.environ.get('ROS_DOMAIN_ID', 90)),
                   help='ROS_DOMAIN_ID of the node and the client (default $ROS_DOMAIN_ID, '
                   'else 90); no other node may run there')
    p.add_argument('--workdir', help='bag and node log here (default: a temporary directory)')
    p.add_argument('--keep-bag', action='store_true', help='keep the bag after the resim')
    p.add_argument('--json', action='store_true', help='print the measures as JSON')
    p.add_argument('--doc', type=Path, default=None,
                   help=f'write the section to this file (default: {DOC.relative_to(ROOT)} '
                   'for runs of 600 s or more)')
    p.add_argument('--no-doc', action='store_true', help='never write the docs')
    args = p.parse_args(argv)
    r = node_soak(args.duration, args.rate, args.burst_every, args.domain, args.workdir,
                  args.max_particles, keep_bag=args.keep_bag,
                  echo=lambda s: print(s, file=sys.stderr, flush=True))
    print(json.dumps(r, indent=1, default=str) if args.json else soak_report.text(r))
    doc = args.doc or (DOC if args.duration >= 600 else None)
    if doc is not None and not args.no_doc:
        command = f'water-tank bench soak --node --duration {args.duration:g}'
        soak_report.write_doc(r, doc, command)
        print(f'node soak: wrote the section of {doc}', file=sys.stderr)
    return 0 if soak_report.passed(r) else 1


__all__ = ['FoxWatch', 'counter_rows', 'main', 'node_soak', 'proc_sample']
