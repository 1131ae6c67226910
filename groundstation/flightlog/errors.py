"""Errors of the flight log: writing, reading and replaying MCAP files.

All derive from :class:`groundstation.errors.GroundStationError` (and so from
:class:`twinlift.errors.TwinLiftError`).
"""

from __future__ import annotations

from groundstation.errors import GroundStationError

__all__ = [
    "RecorderError",
    "UnknownTopicError",
    "MessageValidationError",
    "LogReadError",
    "NotMcapError",
    "ReplayError",
]


class RecorderError(GroundStationError):
    """Base class of the recorder's errors."""


class UnknownTopicError(RecorderError, KeyError):
    """``record`` on a topic that is not a channel of this recorder."""

    def __str__(self) -> str:  # KeyError would quote the whole message
        return str(self.args[0])


class MessageValidationError(RecorderError, ValueError):
    """A message that does not fit its channel's schema (or cannot be encoded as JSON).

    Attributes
    ----------
    topic
        The channel.
    field
        Path of the offending field (``setpoints[0].thrust_normalised``), ``""``
        for the message as a whole.
    """

    def __init__(self, topic: str, field_path: str, message: str) -> None:
        self.topic = topic
        self.field = field_path
        where = f"field {field_path!r}" if field_path else "message"
        super().__init__(f"{topic}: {where}: {message}")


class LogReadError(GroundStationError):
    """A flight log that cannot be read."""


class NotMcapError(LogReadError, ValueError):
    """A file that is not an MCAP file at all."""


class ReplayError(GroundStationError, ValueError):
    """A log that is readable but does not hold what Table I needs."""
