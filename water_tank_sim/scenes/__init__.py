"""Declarative scenes: which components run, default overrides, and how a scene is populated.

Importing this package registers every scene (ball scenes, then water scenes) in SCENES and
their overrides in config.SCENE_DEFAULTS; neither loads a fluid model's kernels.
"""

from __future__ import annotations

from . import balls, water
from .base import COMPONENTS, SCENES, Scene, register

__all__ = ['COMPONENTS', 'SCENES', 'Scene', 'balls', 'register', 'water']
