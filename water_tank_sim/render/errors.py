"""Errors of the renderer."""

from __future__ import annotations

from ..errors import SimError


class RenderError(SimError):
    """A picture cannot be made: say why and what to do (bad option, empty bag, bad output)."""


__all__ = ['RenderError']
