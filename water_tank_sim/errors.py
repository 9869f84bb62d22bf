"""The package's one error hierarchy: every error water_tank_sim raises is a SimError.

    SimError
      ConfigError (also ValueError)      a configuration key or value was refused
      InputError (also msg_adapters.InputError, a ValueError)   an input was refused
      bags.errors.BagError               RecordError, RepairError, ResimError
      render.errors.RenderError

InputError is one family with the message adapters' InputError (an unusable message value):
``except msg_adapters.InputError`` catches both, ``except SimError`` only the simulator's.
"""

from __future__ import annotations

from msg_adapters.errors import InputError as AdapterInputError

__all__ = ['ConfigError', 'InputError', 'SimError']


class SimError(Exception):
    """Base class of the errors of water_tank_sim."""


class ConfigError(SimError, ValueError):
    """A configuration key or value was refused; the message names the key and the range."""


class InputError(SimError, AdapterInputError):
    """An input (spawn, tank command) was refused; the message says why."""
