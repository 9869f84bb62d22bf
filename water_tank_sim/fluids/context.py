"""What a fluid model may see of the simulator: its particles, its tank, its config, a timer."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..config import Config
    from ..state import ParticleState
    from ..tank import Tank
    from ..timing import StageTimer


@dataclass
class FluidContext:
    """The narrow view a FluidModel gets instead of the whole Simulator.

    Attributes:
        state: the particles (world frame), shared with the simulator.
        tank: the tank and its pose, shared with the simulator.
        cfg: the current configuration (the simulator replaces it on a live change).
        timer: the simulator's stage timer (``with ctx.timer('stage'):``).
        gravity_on: whether the scene declares the 'gravity' component.
    """

    state: ParticleState
    tank: Tank
    cfg: Config
    timer: StageTimer
    gravity_on: bool = True

    def gz(self) -> float:
        """Gravity along world z [m/s^2]: -cfg.gravity, or 0 without the 'gravity' component."""
        return -self.cfg.gravity if self.gravity_on else 0.0
