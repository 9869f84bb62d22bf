"""What a scene is (components, default overrides, how it starts) and the scene registry."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from ..config import SCENE_DEFAULTS, WATER_SCENES

if TYPE_CHECKING:
    from ..simulator import Simulator

# The components a scene may declare. What a scene does not declare is not allocated, not built
# and not run (e.g. without 'contacts' the octree is never built).
COMPONENTS = {
    'gravity': 'uniform gravity along world -z',
    'walls': 'the convex tank walls (impacts, friction, containment)',
    'contacts': 'ball-ball contacts (octree neighbour search, restitution, friction)',
    'emitter': 'one particle every emit_interval from emit_position',
    'tank_motion': 'the tank moves (tank/orientation, tank/cmd_vel)',
    'pbf': 'water: Position Based Fluids (Macklin & Mueller 2013), density constraints',
    'clavet': 'water: double density relaxation (Clavet, Beaudoin & Poulin 2005)',
    'flip': 'water: FLIP/APIC, particles and a MAC-grid pressure projection (Jiang et al. 2015)',
}

FLUID_COMPONENTS = {'pbf', 'clavet', 'flip'}  # the water models: a scene has at most one


@dataclass(frozen=True)
class Scene:
    """A scene: its components, its default overrides and how it starts.

    Attributes:
        name: the scene key.
        description: one line for `water-tank scenes`.
        components: the pipeline stages it needs, in COMPONENTS.
        overrides: configuration defaults of this scene (on top of config.SPECS).
        populate: fills a fresh simulator at t = 0.
        on_tick: scene events, called at the start of every tick (before the tank driver), e.g.
            a command at a scene-defined time or an emitter; None for most scenes.
    """

    name: str
    description: str
    components: tuple[str, ...]
    overrides: dict[str, Any] = field(default_factory=dict)
    populate: Callable[[Simulator], None] | None = None
    on_tick: Callable[[Simulator], None] | None = None


SCENES: dict[str, Scene] = {}


def register(scene: Scene) -> Scene:
    """Add a scene to the registry and its overrides to config.SCENE_DEFAULTS."""
    unknown = set(scene.components) - set(COMPONENTS)
    if unknown:
        msg = f'scene {scene.name}: unknown components {sorted(unknown)}'
        raise ValueError(msg)
    SCENES[scene.name] = scene
    SCENE_DEFAULTS[scene.name] = scene.overrides
    if set(scene.components) & FLUID_COMPONENTS:
        WATER_SCENES.add(scene.name)
    return scene
