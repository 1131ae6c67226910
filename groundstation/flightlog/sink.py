"""The seam between whoever produces log messages and whatever writes them.

A :class:`LogSink` takes messages (``record``), mission events (``event``) and
is closed once; it keeps its own count of messages it accepted but could not
write (``dropped``) and says when it stopped writing (``error``). The flight
app only ever talks to a sink, so the writer behind it may be the in-process
:class:`~groundstation.flightlog.recorder.FlightRecorder` (today) or a client of
a recorder in another process, with the same guarantees.

Log times are nanoseconds on a :class:`LogClock`: wall-clock time at the start of
the log plus monotonic time since, so they never jump during a flight. The
producer stamps each message from the sink's clock (a sample's receive time on
:func:`time.monotonic` maps to its log time with :meth:`LogClock.log_time_ns`);
the writer never re-stamps.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

from groundstation.flightlog import schema as logschema

__all__ = ["LiveTap", "LogClock", "LogSink", "NullSink"]


@dataclass(frozen=True)
class LogClock:
    """Log time: wall-clock ns at ``wall0_ns`` plus monotonic time since ``mono0_ns``.

    Attributes
    ----------
    wall0_ns
        ``time.time_ns()`` at the start of the log (the ``start_time_ns`` metadata).
    mono0_ns
        ``time.monotonic_ns()`` at the same instant.
    """

    wall0_ns: int
    mono0_ns: int

    @classmethod
    def start(cls) -> LogClock:
        """A clock whose zero offset is now."""
        return cls(time.time_ns(), time.monotonic_ns())

    def now_ns(self) -> int:
        """Current log time (never jumps: wall-clock changes after the start do not count)."""
        return self.wall0_ns + (time.monotonic_ns() - self.mono0_ns)

    def log_time_ns(self, monotonic_s: float) -> int:
        """Log time of an instant given on :func:`time.monotonic` (a sample's receive time)."""
        return self.wall0_ns + (int(monotonic_s * 1e9) - self.mono0_ns)


class LogSink(Protocol):
    """Where a flight's log messages go (see the module docstring)."""

    @property
    def clock(self) -> LogClock:
        """The clock log times are on (valid once the sink is open)."""
        ...

    @property
    def dropped(self) -> int:
        """Messages accepted but not written (queue full, closed, failed writer)."""
        ...

    @property
    def error(self) -> BaseException | None:
        """Why the sink stopped writing (a failing disk, a dead writer), None while it writes."""
        ...

    def record(self, topic: str, log_time_ns: int | None, message: Mapping[str, Any]) -> None:
        """Take one message of channel ``topic`` at ``log_time_ns`` (None: now).

        Never waits for the disk. Raises for a message that can never be written
        (unknown topic, not encodable); counts in :attr:`dropped` what it could not write.
        """
        ...

    def event(self, event: str, log_time_ns: int | None = None, **fields: Any) -> None:
        """A ``/mission/event`` message ``{"event": event, **fields}``."""
        ...

    def close(self, reason: str = "normal") -> None:
        """Write everything taken, then end the log (idempotent)."""
        ...


class LiveTap(Protocol):
    """Where the log writer also sends every message it writes (a live Foxglove server).

    Called from the writer's thread, never from the control tick: ``advertise`` once per
    channel when the log opens, ``publish`` for every message written.
    """

    def advertise(
        self,
        topic: str,
        schema_name: str,
        schema_encoding: str,
        schema_data: bytes,
        message_encoding: str,
    ) -> None:
        """Make ``topic`` known (its schema and encoding)."""
        ...

    def publish(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """Send one message, encoded as the channel says."""
        ...


class NullSink:
    """A sink that writes nothing (flights without a log: tests of the flight app)."""

    def __init__(self) -> None:
        self._clock = LogClock.start()
        self.closed = False

    @property
    def clock(self) -> LogClock:
        return self._clock

    @property
    def dropped(self) -> int:
        return 0

    @property
    def error(self) -> BaseException | None:
        return None

    def record(self, topic: str, log_time_ns: int | None, message: Mapping[str, Any]) -> None:
        return None

    def event(self, event: str, log_time_ns: int | None = None, **fields: Any) -> None:
        self.record(logschema.MISSION_EVENT_TOPIC, log_time_ns, {"event": event, **fields})

    def close(self, reason: str = "normal") -> None:
        self.closed = True
