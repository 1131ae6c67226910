"""Exceptions of the emulator, one hierarchy under :class:`SimBridgeError` (a ``TwinLiftError``)."""

from __future__ import annotations

from twinlift.errors import ConfigError, TwinLiftError

__all__ = ["SimBridgeError", "EmulatorConfigError", "ParamError", "LinkError", "ImuPortError"]


class SimBridgeError(TwinLiftError):
    """Base class of every error the emulator raises on purpose."""


class EmulatorConfigError(SimBridgeError, ConfigError):
    """A wrong ``[emulator]`` table or command-line value; ``key`` names the dotted key."""


class ParamError(SimBridgeError, ValueError):
    """An unknown parameter name or a value outside the parameter's range."""


class LinkError(SimBridgeError, OSError):
    """A MAVLink UDP link that cannot be opened (address in use, bad address)."""


class ImuPortError(SimBridgeError, OSError):
    """The emulated IMU's pseudo-terminal or its symlink cannot be created."""
