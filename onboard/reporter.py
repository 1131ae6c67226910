"""What the router tells: log lines, STATUSTEXT and NAMED_VALUE_INT, recent events.

:class:`Reporter` is the one way out for the router's events (a watchdog trip,
a link that went down): each goes to the log, to every ground station as
STATUSTEXT (``onboard: ...``), into the ring of recent events of the JSON status,
and to the listeners (the MQTT status output). The periodic counters go to the
ground stations as NAMED_VALUE_INT. In the ground role the one who hears the
router is MAVSDK, on its local side.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Callable, Iterable
from typing import Any

from pymavlink.dialects.v20 import all as mavlink

from onboard.messages import STATUSTEXT_LEN, statustext_messages

__all__ = ["Event", "Reporter"]

log = logging.getLogger("onboard.router")

#: ``{"t": seconds since start, "severity": MAV_SEVERITY, "text": ...}``
Event = dict[str, Any]

_KEPT_EVENTS = 20


def _log_level(severity: int) -> int:
    # MAV_SEVERITY: 0-3 emergency..error, 4 warning, 5-7 notice..debug
    if severity <= 3:
        return logging.ERROR
    return logging.WARNING if severity <= 4 else logging.INFO


class Reporter:
    """Reports events and counters to the log, the ground stations and listeners.

    Parameters
    ----------
    encode
        Encodes one of the router's own messages for the side that hears the router
        (:meth:`OwnFrames.to_network` in the vehicle role: the ground stations;
        :meth:`OwnFrames.to_local` in the ground role: MAVSDK).
    send
        Sends one frame there.
    clock
        Monotonic clock in seconds; event times count from :meth:`start`.
    """

    def __init__(
        self,
        encode: Callable[[Any], bytes],
        send: Callable[[bytes], object],
        clock: Callable[[], float],
    ) -> None:
        self._encode = encode
        self._send = send
        self._clock = clock
        self.started_at = clock()
        self._events: deque[Event] = deque(maxlen=_KEPT_EVENTS)
        self._listeners: list[Callable[[Event], None]] = []
        self._text_id = 0

    def start(self) -> None:
        """Count event times and the uptime from now."""
        self.started_at = self._clock()

    def uptime_s(self) -> float:
        """Seconds since :meth:`start`."""
        return self._clock() - self.started_at

    def add_listener(self, callback: Callable[[Event], None]) -> None:
        """Call ``callback(event)`` for every reported event (status outputs)."""
        self._listeners.append(callback)

    def events(self) -> list[Event]:
        """The most recent events, oldest first."""
        return list(self._events)

    def report(self, severity: int, text: str) -> None:
        """Log ``text``, send it as STATUSTEXT to every ground station, tell listeners."""
        log.log(_log_level(severity), "%s", text)
        event: Event = {"t": round(self.uptime_s(), 3), "severity": severity, "text": text}
        self._events.append(event)
        self.announce(severity, text)
        for listener in self._listeners:
            try:
                listener(event)
            except Exception:  # a broken status output must not stop the router
                log.exception("status listener failed")

    def announce(self, severity: int, text: str) -> None:
        """Send ``text`` as STATUSTEXT only: a reminder, not an event (the ring keeps events)."""
        for msg in self._statustext(severity, f"onboard: {text}"):
            self._send(self._encode(msg))

    def _statustext(self, severity: int, text: str) -> list[Any]:
        data = text.encode("utf-8", "replace")
        if len(data) > STATUSTEXT_LEN:
            self._text_id = self._text_id % 0xFFFF + 1  # a new id per chunked text
        return statustext_messages(severity, data, self._text_id)

    def send_named_values(self, values: Iterable[tuple[str, int]]) -> None:
        """Send NAMED_VALUE_INT ``(name, value)`` pairs to every ground station."""
        boot_ms = int(self.uptime_s() * 1000) & 0xFFFFFFFF
        for name, value in values:
            msg = mavlink.MAVLink_named_value_int_message(
                boot_ms, name.encode(), int(value) & 0x7FFFFFFF
            )
            self._send(self._encode(msg))
