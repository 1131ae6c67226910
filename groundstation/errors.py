"""Exceptions of the ground station, one hierarchy under :class:`GroundStationError`.

:class:`GroundStationError` derives from :class:`twinlift.errors.TwinLiftError`, the root
of every TwinLift package; a wrong value in a mission is a :class:`MissionError`, which is
also a :class:`twinlift.errors.ConfigError` naming the dotted key.
"""

from __future__ import annotations

from twinlift.errors import ConfigError, TwinLiftError

__all__ = [
    "TwinLiftError",
    "GroundStationError",
    "ModelSingularityError",
    "MissionError",
    "ControllerError",
]


class GroundStationError(TwinLiftError):
    """Base class of every error the ground station raises on purpose."""


class ModelSingularityError(GroundStationError, ValueError):
    """A configuration where the paper's model breaks down (d_p -> 0, L -> 0, unreachable)."""


class MissionError(GroundStationError, ConfigError):
    """A mission file that is wrong; ``key`` names the dotted key at fault."""


class ControllerError(GroundStationError):
    """A controller that cannot produce an output (unknown name, bad gains, bad input)."""
