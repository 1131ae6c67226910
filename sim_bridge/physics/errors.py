"""Exceptions raised by the physics world."""

from __future__ import annotations

from sim_bridge.errors import SimBridgeError
from twinlift.errors import ConfigError

__all__ = [
    "PhysicsError",
    "WorldConfigError",
    "WorldStateError",
    "WorldDivergedError",
    "SwingAngleUndefinedError",
]


class PhysicsError(SimBridgeError):
    """Base class of every error the physics world raises."""


class WorldConfigError(PhysicsError, ConfigError):
    """A world configuration value is missing, of the wrong type or out of range.

    ``key`` is the dotted key of the offending value, e.g. ``world.cargo.mass``.
    """


class WorldStateError(PhysicsError, ValueError):
    """A state or command handed to the world is malformed (shape, NaN, index, geometry)."""


class WorldDivergedError(PhysicsError):
    """The simulated state stopped being finite (a bug or absurd inputs)."""


class SwingAngleUndefinedError(PhysicsError):
    """The swing angle is undefined: one vehicle straight above the other or cargo on the axis."""
