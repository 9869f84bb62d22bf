"""Soaks: the simulator headless (spawns and tilts, every tick contained and finite, memory
not growing), and the node as a process under combined load (nothing lost)."""

from __future__ import annotations

import pytest

from benchmarks import soak


def test_short_soak_keeps_everything_inside():
    """6 s simulated with a spawn every 2 s and a tilt every second."""
    r = soak.soak(duration=6.0, spawn_every=2.0, tilt_every=1.0, echo=lambda s: None)
    assert r['escaped_ticks'] == 0 and r['nonfinite_ticks'] == 0
    assert r['spawned'] > 0 and r['particles'] > 1000
    assert r['rss_end_mb'] < 1.2 * r['rss_start_mb']


def test_counter_rows_check_sent_against_applied_and_rejected():
    """Each kind adds up only if sent = applied + rejected and the refusals are as predicted;
    a step is applied, refused or cancelled."""
    from benchmarks.node_soak import counter_rows

    sent = {'spawn': 10, 'spawn_block': 4, 'step': 6, 'pause': 2}
    node = {'applied_spawn': 10, 'rejected_spawn': 2, 'applied_spawn_block': 2,
            'applied_step': 3, 'rejected_step_not_paused': 1, 'rejected_step_cancelled': 2,
            'applied_pause': 2}
    rows = {r['kind']: r for r in counter_rows(sent, {'rejected_step_not_paused': 1}, node)}
    assert not rows['spawn']['ok'] and not rows['spawn_block']['ok']  # refusals counted apart
    assert rows['step']['ok'] and rows['step']['cancelled'] == 2 and rows['pause']['ok']


# The node's memory may grow by less than this over the last 48 s of a 60 s soak [MB]: the
# recording, the Foxglove client's backlog and the allocator move it by a few MB, while keeping
# one particle cloud a tick (1,024 points x 20 bytes at 60 Hz) would add about 59 MB.
NODE_RSS_GROWTH_MB = 16.0


@pytest.mark.soak
def test_node_soak_60s(domain, tmp_path):
    """The node as a process, recording and serving one Foxglove client, under 60 s of the fuzz
    inputs and service bursts: every counter adds up, the node lives to the end and stops
    cleanly, the bag resims bit-identically, memory stays flat."""
    from benchmarks import node_soak, soak_report

    r = node_soak.node_soak(60.0, domain=domain, workdir=str(tmp_path), echo=lambda s: None)
    print('\n' + soak_report.text(r))
    bad = [c for c in r['counters'] if not c['ok']]
    assert not bad and r['drained'] and not r['strangers'], (bad, r['strangers'])
    assert r['alive_to_end'] and r['exit_code'] == 0
    assert r['resim']['ok'] and r['resim']['complete'] and r['resim']['skipped'] == 0
    assert r['rss']['growth_mb'] < NODE_RSS_GROWTH_MB, r['rss']
    assert r['foxglove']['counts']['particles'] > 0 and not r['foxglove']['error']
    assert r['foxglove']['last_diagnostics_match']
    t = r['ticks']
    # The node's own tick accounting covers the wall clock (a slot or two at either end).
    assert abs(t['unaccounted_slots']) < 5, t
