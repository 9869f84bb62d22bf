"""The ball scenes: rigid balls with contacts, an emitter, and non-interacting rain."""

from __future__ import annotations

from typing import TYPE_CHECKING

from .base import Scene, register

if TYPE_CHECKING:
    from ..simulator import Simulator


def _drop_block(sim: Simulator) -> None:
    sim.spawn_block()


register(Scene(
    name='cube_drop',
    description='a 10x10x10 block of balls dropped into the 1 m cube; spawn adds another block',
    components=('gravity', 'walls', 'contacts', 'tank_motion'),
    overrides={},
    populate=_drop_block,
))

register(Scene(
    name='large_emitter',
    description='large balls from a single nozzle, one every emit_interval',
    components=('gravity', 'walls', 'contacts', 'emitter', 'tank_motion'),
    overrides={'radius': 0.06, 'block': (3.0, 3.0, 3.0), 'restitution': 0.6,
               'emit_max': 150, 'emit_interval': 0.25, 'max_particles': 2000},
    populate=None,
))

register(Scene(
    name='rain',
    description='non-interacting particles bouncing off the walls (no octree is built)',
    components=('gravity', 'walls', 'tank_motion'),
    overrides={'restitution': 0.9, 'friction': 0.0},
    populate=_drop_block,
))
