"""What a vehicle's components say besides telemetry: STATUSTEXT and NAMED_VALUE_INT.

The autopilot (component 1) and the routers on the WiFi hop speak on the vehicle's
system id: the vehicle's router as component 191 (MAV_COMP_ID_ONBOARD_COMPUTER), the
ground station's signing router as 240 (MAV_COMP_ID_UDP_BRIDGE). Their STATUSTEXTs
(the autopilot's refusals and failsafes, a router's watchdog trip, its insecure
warning) go into the flight log and the live view; the routers' NAMED_VALUE_INTs
(``obr_down``, ``obr_nlost``, ``obr_sign``, ``obr_rej``...) are the uplink's health as
the vehicle's end sees it (:mod:`~groundstation.flight.link_health`).

:class:`TextAssembler` (pure) joins MAVLink 2 STATUSTEXT chunks; :class:`VehicleMessages`
subscribes through MAVSDK's ``MavlinkDirect`` (its callbacks run on MAVSDK's thread and
only append to deques, which the event loop drains).
"""

from __future__ import annotations

import collections
import contextlib
import json
import time
from dataclasses import dataclass
from typing import Any

__all__ = [
    "AUTOPILOT_COMPID",
    "VEHICLE_ROUTER_COMPID",
    "GROUND_ROUTER_COMPID",
    "StatusText",
    "NamedValue",
    "TextAssembler",
    "VehicleMessages",
    "source_name",
    "severity_name",
]

AUTOPILOT_COMPID = 1
VEHICLE_ROUTER_COMPID = 191
GROUND_ROUTER_COMPID = 240
#: STATUSTEXT's text field; a chunked text ends with a shorter chunk.
_CHUNK_LEN = 50
_SEVERITIES = ("emergency", "alert", "critical", "error", "warning", "notice", "info", "debug")


def source_name(compid: int) -> str:
    """Who component ``compid`` of a vehicle is, in words."""
    return {
        AUTOPILOT_COMPID: "autopilot",
        VEHICLE_ROUTER_COMPID: "vehicle router",
        GROUND_ROUTER_COMPID: "ground router",
    }.get(compid, f"component {compid}")


def severity_name(severity: int) -> str:
    """MAV_SEVERITY in words (``warning``...)."""
    return _SEVERITIES[severity] if 0 <= severity < len(_SEVERITIES) else str(severity)


@dataclass(frozen=True)
class StatusText:
    """One (reassembled) STATUSTEXT of a vehicle's component, with its receive time."""

    t_mono: float
    compid: int
    severity: int
    text: str

    @property
    def source(self) -> str:
        """Who said it (``autopilot``, ``vehicle router``, ``ground router``)."""
        return source_name(self.compid)


@dataclass(frozen=True)
class NamedValue:
    """One NAMED_VALUE_INT of a vehicle's component, with its receive time."""

    t_mono: float
    compid: int
    name: str
    value: int


class TextAssembler:
    """Joins STATUSTEXT chunks (MAVLink 2: same ``id``, ``chunk_seq`` 0, 1, ...), pure.

    An ``id`` of 0 is a text of its own. A chunked text ends with a chunk shorter
    than 50 characters; one that never ends is given out when the next text of
    that component starts (nothing is lost silently).
    """

    def __init__(self) -> None:
        self._parts: dict[tuple[int, int], list[str]] = {}

    def feed(self, compid: int, text_id: int, chunk_seq: int, text: str) -> list[str]:
        """The texts complete after this chunk (usually none or one)."""
        out: list[str] = []
        if text_id == 0:
            out.append(text)
            return out
        key = (compid, text_id)
        if chunk_seq == 0:
            # A new text of this component: give out whatever was left unfinished.
            for k in [k for k in self._parts if k[0] == compid]:
                out.append("".join(self._parts.pop(k)))
            self._parts[key] = []
        parts = self._parts.setdefault(key, [])
        parts.append(text)
        if len(text) < _CHUNK_LEN:
            out.append("".join(self._parts.pop(key)))
        return out


class VehicleMessages:
    """STATUSTEXT and NAMED_VALUE_INT of every component of one vehicle (MAVSDK's thread).

    Parameters
    ----------
    direct
        The vehicle's ``MavlinkDirect`` plugin (or anything with ``subscribe_message``
        and ``unsubscribe_message``).

    Attributes
    ----------
    texts
        Reassembled STATUSTEXTs not yet taken by the log pump.
    named
        NAMED_VALUE_INTs not yet taken by the link monitor.
    last_texts
        The latest few texts (the live view shows them; never drained).
    repeats
        Texts not logged again because the same component said the same within
        ``repeat_s`` (a router's periodic insecure warning).
    last_trip_text_t
        When the vehicle's router last reported its watchdog (a trip, a refusal).
    """

    def __init__(self, direct: Any, *, history: int = 1024, repeat_s: float = 30.0) -> None:
        self._direct = direct
        self.repeat_s = repeat_s
        self.repeats = 0
        self.last_trip_text_t: float | None = None
        self._said: dict[tuple[int, str], float] = {}
        self.texts: collections.deque[StatusText] = collections.deque(maxlen=history)
        self.named: collections.deque[NamedValue] = collections.deque(maxlen=history)
        self.last_texts: collections.deque[StatusText] = collections.deque(maxlen=8)
        self.bad_messages = 0
        self._assembler = TextAssembler()
        self._handles = [
            direct.subscribe_message("STATUSTEXT", self._on_text),
            direct.subscribe_message("NAMED_VALUE_INT", self._on_named),
        ]

    def _on_text(self, msg: Any, _ud: Any = None) -> None:
        try:
            f = json.loads(msg.fields_json)
            compid = int(msg.component_id)
            severity = int(f.get("severity", 6))
            texts = self._assembler.feed(
                compid, int(f.get("id", 0)), int(f.get("chunk_seq", 0)), str(f.get("text", ""))
            )
        except (ValueError, TypeError, AttributeError):
            self.bad_messages += 1
            return
        now = time.monotonic()
        for text in texts:
            st = StatusText(now, compid, severity, text.rstrip("\x00"))
            if compid == VEHICLE_ROUTER_COMPID and st.text.startswith("onboard: watchdog"):
                self.last_trip_text_t = now
            key = (compid, st.text)
            said = self._said.get(key)
            if said is not None and now - said < self.repeat_s:
                self.repeats += 1
                continue
            if len(self._said) > 256:
                self._said.clear()
            self._said[key] = now
            self.texts.append(st)
            self.last_texts.append(st)

    def _on_named(self, msg: Any, _ud: Any = None) -> None:
        try:
            f = json.loads(msg.fields_json)
            value = NamedValue(
                time.monotonic(),
                int(msg.component_id),
                str(f.get("name", "")).rstrip("\x00"),
                int(f.get("value", 0)),
            )
        except (ValueError, TypeError, AttributeError):
            self.bad_messages += 1
            return
        self.named.append(value)

    def close(self) -> None:
        """Unsubscribe (best effort)."""
        for handle in self._handles:
            with contextlib.suppress(Exception):  # best effort on the way out
                self._direct.unsubscribe_message(handle)
        self._handles.clear()
