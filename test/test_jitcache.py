"""The first-start notice (jitcache.py): it names what will compile, and stays quiet when the
kernels are cached."""

from __future__ import annotations

from water_tank_sim import jitcache
from water_tank_sim.config import make_config
from water_tank_sim.simulator import Simulator


def test_no_notice_once_a_scene_has_run() -> None:
    sim = Simulator(make_config({'scene': 'cube_drop', 'block': (2.0, 2.0, 2.0)}))
    sim.run(0.1)
    assert jitcache.cold_kernels(sim.components) == []
    assert jitcache.cold_notice(sim.components) is None


def test_every_probe_names_a_cached_kernel() -> None:
    """Each probe resolves to a Numba dispatcher with an on-disk cache (True or False, never
    None): a renamed or moved kernel would silence the notice."""
    for comp, (kernels, _) in jitcache.PROBES.items():
        for module, name in kernels:
            assert jitcache._is_cached(module, name) is not None, (comp, module, name)


def test_notice_names_the_cold_components_and_a_time(monkeypatch) -> None:
    monkeypatch.setattr(jitcache, '_is_cached',
                        lambda module, name: not module.startswith('fluids.'))
    text = jitcache.cold_notice(('gravity', 'walls', 'tank_motion', 'flip'))
    assert text is not None and 'flip' in text and 'first start only' in text
    assert '~60 s' in text and 'walls' not in text  # a water model runs its own walls


def test_a_probe_that_cannot_tell_is_not_cold(monkeypatch) -> None:
    monkeypatch.setattr(jitcache, 'PROBES', {'contacts': ((('balls', 'no_such_kernel'),), 1.0)})
    assert jitcache.cold_notice(('contacts',)) is None
