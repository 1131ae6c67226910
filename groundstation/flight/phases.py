"""The words of a flight: its phases, the kinds of mission event, how it ended.

All are ``str`` enums whose values are what the flight log, the live view and
``--json`` have always said (``"transport"``, ``"preflight_failed"``...), so a
member can go straight into a message. :class:`FlightState` is what the parts of
one flight (preflight, sequencer, log pump, live view) share.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from groundstation.flight.config import AbortAction, PolicyAction

__all__ = ["Phase", "EventKind", "Outcome", "FlightState", "StopFlight"]


class Phase(StrEnum):
    """A phase of the flight, in the order they are flown (``idle`` before the first)."""

    IDLE = "idle"
    PREFLIGHT = "preflight"
    ARM = "arm"
    TAKEOFF = "takeoff"
    OFFBOARD = "offboard"
    #: Time zero of Table I (``groundstation.flightlog.schema.TRANSPORT_PHASE``).
    TRANSPORT = "transport"
    HOVER = "hover"
    LAND = "land"
    DISARM = "disarm"
    HOLD = "hold"
    #: An interrupted flight ending in ``policy.abort_action``.
    ABORT = "abort"
    #: An interrupted flight ending in the autopilots' hold (the policy's ``hover``).
    HOVER_HOLD = "hover_hold"
    #: Both vehicles hold through a lost link, to carry on once it is back (``resume``).
    RECOVER = "recover"


class EventKind(StrEnum):
    """The ``event`` field of a ``/mission/event`` message."""

    PHASE = "phase"
    WAYPOINT = "waypoint"
    INFO = "info"
    WARNING = "warning"
    FAULT = "fault"
    POLICY = "policy"
    ABORT = "abort"
    END = "end"


class Outcome(StrEnum):
    """How a flight ended."""

    COMPLETED = "completed"
    #: The policy degraded the flight to the autopilots' hold (or a vehicle left offboard).
    HOVER = "hover"
    #: Operator stop, fault, breached limit or the policy's abort.
    ABORTED = "aborted"
    #: A preflight check failed, or a link never came up: nothing was armed.
    PREFLIGHT_FAILED = "preflight_failed"
    #: ``--preflight-only``: every check passed; nothing was armed.
    PREFLIGHT_PASSED = "preflight_passed"


@dataclass
class FlightState:
    """What the parts of one flight share: the phase so far and whether to stop."""

    phase: Phase = Phase.IDLE
    phases: list[Phase] = field(default_factory=list)
    #: Why the operator (a signal) or a supervisor asked to end the flight, None if not.
    stop_requested: str | None = None

    def request_stop(self, reason: str) -> None:
        """Ask the flight to end safely (the first reason wins)."""
        if not self.stop_requested:
            self.stop_requested = reason


class StopFlight(Exception):  # noqa: N818 - control flow, not an error
    """End the flying phases now: an operator stop, a fault or the policy.

    Attributes
    ----------
    kind
        ``abort`` (ends in ``action``), ``hover`` (ends in the autopilots' hold) or
        ``resume`` (the sequencer holds, then resumes: :mod:`~.recovery`).
    action
        What both vehicles are commanded to.
    reason
        Why, for the log and the flight's result.
    """

    def __init__(self, kind: PolicyAction, action: AbortAction, reason: str) -> None:
        super().__init__(reason)
        self.kind = kind
        self.action = action
        self.reason = reason
