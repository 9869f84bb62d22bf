"""The water scenes' names per fluid model: a base case name plus the model's suffix.

One table for the scene registry (scenes/water.py), the measures that run a case by model
(sloshing.py, dambreak.py) and the benchmarks. No kernels are imported here.
"""

from __future__ import annotations

# flip's scenes have no suffix (the default water model: it damps sloshing least and is the
# fastest of the three at 20k; box tanks only); pbf and clavet are the particle-only models.
MODEL_SUFFIX: dict[str, str] = {'flip': '', 'pbf': '_pbf', 'clavet': '_clavet'}


def scene_name(base: str, model: str) -> str:
    """The scene of case ``base`` (e.g. 'dam_break', 'slosh') with ``model``'s water.

    Raises:
        KeyError: a model without water scenes.
    """
    return base + MODEL_SUFFIX[model]
