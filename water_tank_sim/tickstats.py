"""Counts of the node's timer ticks: run, slower than the period, and periods the timer skipped."""

# rcl's timer keeps its phase: a call that comes more than a period late moves the next call
# time on by every period already past, so those slots never run (the sim clock falls behind the
# wall clock by one dt each). The timer's next call time after each call is therefore enough to
# count the skipped slots exactly; comparing each skipped slot with the end of the tick before
# says whether the node's own work was still running then (load) or the tick was late for
# another reason (the executor running other callbacks, the process not scheduled).

from __future__ import annotations


class TickStats:
    """Tick counts since the node started (or since the period changed).

    Args:
        period_ns: the timer period [ns].

    Attributes:
        ticks: timer callbacks run.
        slow_ticks: ticks whose own work (inputs, step, publishing) took longer than a period.
        skipped: timer slots that never ran because the tick for them started more than a
            period late.
        skipped_unexplained: of those, slots at which the previous tick had already finished
            (no tick work explains them).
    """

    def __init__(self, period_ns: int) -> None:
        self.period_ns = int(period_ns)
        self.ticks = 0
        self.slow_ticks = 0
        self.skipped = 0
        self.skipped_unexplained = 0
        self._slot_ns: int | None = None  # when the current tick was due [ns, timer clock]
        self._start_ns = 0
        self._end_ns: int | None = None   # when the previous tick's work ended

    def begin(self, now_ns: int, next_call_ns: int | None) -> None:
        """A tick starts at `now_ns`; the timer will next call at `next_call_ns` (both on the
        timer's clock, read at the start of the callback, after rcl has moved it on)."""
        if next_call_ns is None:  # a cancelled timer: nothing to compare with
            self._slot_ns = None
            return
        p = self.period_ns
        if self._slot_ns is not None:
            # This tick was due at _slot_ns; rcl moved the next call on by 1 + skipped periods.
            skipped = max(0, round((next_call_ns - self._slot_ns) / p) - 1)
            busy = 0
            if self._end_ns is not None and self._end_ns > self._slot_ns:
                busy = -(-(self._end_ns - self._slot_ns) // p) - 1  # slots before the end
            self.skipped += skipped
            self.skipped_unexplained += skipped - min(skipped, busy)
        self._slot_ns = next_call_ns  # when the next tick is due
        self._start_ns = now_ns

    def finish(self, now_ns: int) -> None:
        """The tick's work ended at `now_ns` [ns, the timer's clock]."""
        self.ticks += 1
        if now_ns - self._start_ns > self.period_ns:
            self.slow_ticks += 1
        self._end_ns = now_ns

    def values(self) -> dict[str, int]:
        """Diagnostics values: ticks, slow_ticks, skipped_ticks, skipped_ticks_unexplained."""
        return {'ticks': self.ticks, 'slow_ticks': self.slow_ticks,
                'skipped_ticks': self.skipped,
                'skipped_ticks_unexplained': self.skipped_unexplained}


__all__ = ['TickStats']
