"""The package's errors: one base class, one subclass per kind of failure.

Each keeps the builtin it always derived from (ValueError for bad values, RuntimeError for a failed start-up), so
``except ValueError`` in callers still holds. Catch :class:`CtsRosError` for "anything this package refused".
"""
from __future__ import annotations


class CtsRosError(Exception):
    """Base of every error this package raises on purpose; the message is one line saying why."""


class ConfigError(CtsRosError, ValueError):
    """A bad parameter value; the message names the parameter."""


class InputError(CtsRosError, ValueError):
    """A rejected message (joint state, obstacles, goal); the message is the reason."""


class ScenarioError(CtsRosError, ValueError):
    """A scenario that cannot be used."""


class ProtocolError(CtsRosError, ValueError):
    """A CAN frame that does not decode as the Barrett puck protocol says."""


class ConfigureError(CtsRosError, RuntimeError):
    """The WAM driver's start-up failed (missing puck, wrong firmware, wrong groups ...)."""
