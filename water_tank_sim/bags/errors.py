"""Errors of the bag tools (record, replay, re-simulate, inspect, repair)."""

from __future__ import annotations

from ..errors import SimError


class BagError(SimError):
    """A bag cannot be written, read or used; the message says why and what to do."""


class RecordError(BagError):
    """Recording cannot start (existing path, unwritable directory, full disk)."""


class RepairError(BagError):
    """A bag directory cannot be repaired."""


class ResimError(BagError):
    """A bag cannot be re-simulated (no recorded configuration, unknown events)."""


__all__ = ['BagError', 'RecordError', 'RepairError', 'ResimError']
