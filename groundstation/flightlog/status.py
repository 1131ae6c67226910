"""How complete a flight log's record is: aborted, cut short, truncated, windows not covered.

Every output of ``groundstation replay`` (Table I, the figures, ``--json``) carries a
:class:`FlightStatus`, so a log of an aborted or truncated flight says so everywhere
and a metric whose window the record does not cover is marked, never silently
computed over less.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import tomllib

from groundstation.core.metrics import ERROR_WINDOW_S
from groundstation.flightlog import schema as logschema
from groundstation.flightlog.reader import FlightLog, iter_messages

__all__ = ["FlightStatus", "flight_status", "ERROR_WINDOW_S"]


@dataclass(frozen=True)
class FlightStatus:
    """What a log's record covers.

    Attributes
    ----------
    outcome
        From the flight's ``end`` event (``completed``, ``hover``, ``aborted``...);
        ``"unknown"`` when the log has none (the flight app never closed it).
    reason
        Why it ended so (the end event's text after the outcome).
    log_complete
        The file was closed properly.
    record_s
        Length of Table I's record (the transport, s).
    planned_s
        The mission's ``duration_s`` (None if the log does not say).
    window_covered_s
        How far into Table I's error window the record reaches: ``(6.0, 17.0)`` when
        whole, ``(6.0, 9.3)`` when cut, ``None`` when not at all.
    caveats
        One line each, for every output.
    """

    outcome: str
    reason: str
    log_complete: bool
    record_s: float
    planned_s: float | None
    window_covered_s: tuple[float, float] | None
    caveats: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """A completed flight, a whole log, the whole error window."""
        return not self.caveats

    @property
    def window_whole(self) -> bool:
        """Whether the record covers Table I's whole error window."""
        return self.window_covered_s == ERROR_WINDOW_S

    @property
    def tag(self) -> str:
        """A short mark for labels: ``""`` when :attr:`ok`, else e.g. ``"ABORTED, TRUNCATED"``."""
        tags = []
        if self.outcome not in ("completed",):
            tags.append(self.outcome.upper().replace("_", " "))
        if not self.log_complete:
            tags.append("TRUNCATED")
        if not self.window_whole:
            tags.append("PARTIAL WINDOW" if self.window_covered_s else "NO ERROR WINDOW")
        return ", ".join(tags)

    @property
    def short(self) -> str:
        """A shorter :attr:`tag` for table rows (``hover, ē none``)."""
        parts = []
        if self.outcome != "completed":
            parts.append(self.outcome)
        if not self.log_complete:
            parts.append("truncated")
        if not self.window_whole:
            parts.append("ē part" if self.window_covered_s else "ē none")
        return ", ".join(parts)

    def to_json(self) -> dict[str, Any]:
        """For ``--json``."""
        return {
            "ok": self.ok,
            "outcome": self.outcome,
            "reason": self.reason,
            "log_complete": self.log_complete,
            "record_s": self.record_s,
            "planned_s": self.planned_s,
            "error_window_s": list(ERROR_WINDOW_S),
            "error_window_covered_s": (
                list(self.window_covered_s) if self.window_covered_s else None
            ),
            "caveats": list(self.caveats),
        }


def _planned_s(log: FlightLog) -> float | None:
    try:
        mission = tomllib.loads(log.info.get("mission_toml", "")).get("mission", {})
        value = float(mission["duration_s"])
    except (tomllib.TOMLDecodeError, KeyError, TypeError, ValueError, AttributeError):
        return None
    return value if math.isfinite(value) else None


def flight_status(log: FlightLog, t0_ns: int, t_end_ns: int) -> FlightStatus:
    """The status of ``log``'s record ``[t0_ns, t_end_ns)`` (see :class:`FlightStatus`)."""
    outcome, reason = "unknown", ""
    aborts: list[str] = []
    for _t, msg in iter_messages(log, logschema.MISSION_EVENT_TOPIC):
        if msg.get("event") == "end":
            text = str(msg.get("message") or "")
            head, _, tail = text.partition(":")
            outcome, reason = (head.strip() or "unknown"), tail.strip()
        elif msg.get("event") == "abort":
            aborts.append(str(msg.get("reason") or msg.get("message") or "abort"))
    if outcome == "unknown" and aborts:
        outcome, reason = "aborted", aborts[0]
    record_s = max(0.0, (t_end_ns - t0_ns) * 1e-9)
    planned = _planned_s(log)
    lo, hi = ERROR_WINDOW_S
    covered = None if record_s < lo else (lo, min(hi, round(record_s, 2)))
    caveats = []
    if outcome == "unknown":
        caveats.append("the log has no end event: the flight app did not close it")
    elif outcome != "completed":
        caveats.append(f"flight {outcome.upper()}" + (f": {reason}" if reason else ""))
    if not log.complete:
        caveats.append(f"TRUNCATED log: {log.note or 'no summary'}")
    if planned is not None and record_s < planned - 0.5:
        caveats.append(f"transport record {record_s:.1f} s of the planned {planned:g} s")
    if covered is None:
        caveats.append(
            f"error window {lo:g}-{hi:g} s not covered (record {record_s:.1f} s): ē not measured"
        )
    elif covered != ERROR_WINDOW_S:
        caveats.append(
            f"error window {lo:g}-{hi:g} s covered only to {covered[1]:g} s: ē over part of it"
        )
    return FlightStatus(outcome, reason, log.complete, record_s, planned, covered, caveats)
