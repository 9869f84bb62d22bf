"""TickStats: ticks, slow ticks and the timer slots skipped, with and without work to blame."""

from __future__ import annotations

from water_tank_sim.tickstats import TickStats

P = 10  # period [ns]


def test_on_time_ticks_skip_nothing():
    """Ticks at every slot, each shorter than a period: nothing slow, nothing skipped."""
    s = TickStats(P)
    for k in range(5):
        s.begin(k * P + 1, (k + 1) * P)
        s.finish(k * P + 4)
    assert s.values() == {'ticks': 5, 'slow_ticks': 0, 'skipped_ticks': 0,
                          'skipped_ticks_unexplained': 0}


def test_a_long_tick_explains_the_slots_it_spans():
    """A tick of 2.5 periods: the tick due at 10 runs late, the one due at 20 never runs, and
    the long tick's work explains it."""
    s = TickStats(P)
    s.begin(0, 10)
    s.finish(25)  # slots 10 and 20 pass while it runs
    s.begin(25, 30)  # the tick due at 10, late by 15: rcl moves on to 30 (20 is skipped)
    s.finish(27)
    assert s.values() == {'ticks': 2, 'slow_ticks': 1, 'skipped_ticks': 1,
                          'skipped_ticks_unexplained': 0}


def test_a_late_start_after_an_idle_gap_is_unexplained():
    """A short tick, then the next starts 2.5 periods late: the slots skipped are not load."""
    s = TickStats(P)
    s.begin(0, 10)
    s.finish(2)
    s.begin(35, 40)  # due at 10: slots 20 and 30 skipped with no tick running
    s.finish(37)
    assert s.values() == {'ticks': 2, 'slow_ticks': 0, 'skipped_ticks': 2,
                          'skipped_ticks_unexplained': 2}


def test_a_cancelled_timer_counts_the_tick_only():
    """No next call time (cancelled): the tick counts, nothing is compared."""
    s = TickStats(P)
    s.begin(0, None)
    s.finish(3)
    s.begin(50, 60)
    s.finish(51)
    assert s.values()['ticks'] == 2 and s.values()['skipped_ticks'] == 0
