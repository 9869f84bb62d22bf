"""Wall time per pipeline stage: one timer, used as ``with timer('stage'):``."""

from __future__ import annotations

import time


class _Stage:
    """The context manager StageTimer returns: adds its wall time to one stage's total."""

    __slots__ = ('_t0', '_stage', '_totals')

    def __init__(self, totals: dict[str, float], stage: str) -> None:
        self._totals = totals
        self._stage = stage
        self._t0 = 0.0

    def __enter__(self) -> _Stage:
        self._t0 = time.perf_counter()
        return self

    def __exit__(self, *exc: object) -> None:
        dt = time.perf_counter() - self._t0
        self._totals[self._stage] = self._totals.get(self._stage, 0.0) + dt


class StageTimer:
    """Accumulated wall time [s] per named stage (for benchmarks and ``run --json``).

    Usage: ``with timer('neighbours'): ...``; ``timer.totals`` maps stage -> seconds.
    Timing never changes what a stage computes.
    """

    def __init__(self) -> None:
        self.totals: dict[str, float] = {}

    def __call__(self, stage: str) -> _Stage:
        return _Stage(self.totals, stage)

    def clear(self) -> None:
        """Forget every total (a reset)."""
        self.totals.clear()
