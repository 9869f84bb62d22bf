"""A short soak: spawns and tilts, every tick contained and finite, memory not growing."""

from __future__ import annotations

from benchmarks import soak


def test_short_soak_keeps_everything_inside():
    """6 s simulated with a spawn every 2 s and a tilt every second."""
    r = soak.soak(duration=6.0, spawn_every=2.0, tilt_every=1.0, echo=lambda s: None)
    assert r['escaped_ticks'] == 0 and r['nonfinite_ticks'] == 0
    assert r['spawned'] > 0 and r['particles'] > 1000
    assert r['rss_end_mb'] < 1.2 * r['rss_start_mb']
