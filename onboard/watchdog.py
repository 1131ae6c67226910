"""Offboard setpoint watchdog: a pure state machine (no I/O, no clock).

The router feeds it what it sees on the wire, with a monotonic ``now`` in
seconds, and carries out the actions it queues.

States
------
``IDLE``
    The flight controller is not in OFFBOARD. Setpoints pass (PX4 needs a
    stream *before* it accepts OFFBOARD).
``WATCHING``
    The flight controller is in OFFBOARD. The watchdog trips when no
    *changed* setpoint arrived for ``setpoint_timeout_s`` (a stream that
    stopped, or one frozen by a library re-sending its last setpoint on a
    timer), or when the controlling ground station's heartbeat is older than
    ``heartbeat_timeout_s``.
``TRIPPED``
    The failsafe (hold or land) has been commanded and is re-sent every
    ``retry_interval_s`` until the heartbeat shows that the vehicle left
    OFFBOARD. Setpoints are withheld.
``LOCKED``
    The vehicle left OFFBOARD after a trip. Setpoints stay withheld until a
    ground station has started a fresh stream (``fresh_setpoints`` changed
    setpoints in a row, each within the timeout of the previous one) and asks
    for OFFBOARD again; the router then primes the flight controller with the
    newest setpoint and forwards the request (take-over).

Authentication
--------------
The router tells the watchdog whether each input was *authenticated* (its
MAVLink 2 signature checked out). A take-over needs an authenticated stream
and an authenticated request, both from the system id that asks: a router
running ``--insecure`` can therefore never be taken over after a trip. An
authenticated, *changed* setpoint also counts as its station's heartbeat while
watching: the 100 Hz signed stream is a stronger sign of life than MAVSDK's 1 Hz
heartbeat (which MAVSDK's own thread sends even when the application is dead),
and at 20 % loss two heartbeats in a row are lost 4 % of the time. A take-over
still needs a real HEARTBEAT from the requester.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Iterable
from dataclasses import dataclass
from enum import Enum
from typing import Any

from twinlift.px4 import FlightMode, describe_custom_mode, is_offboard


class WatchdogState(Enum):
    """See the module docstring."""

    IDLE = "idle"
    WATCHING = "watching"
    TRIPPED = "tripped"
    LOCKED = "locked"


class Failsafe(Enum):
    """What the router commands when the watchdog trips."""

    HOLD = "hold"
    LAND = "land"

    @property
    def mode(self) -> FlightMode:
        """The PX4 mode commanded with DO_SET_MODE: AUTO.LOITER (HOLD) or AUTO.LAND."""
        return FlightMode.HOLD if self is Failsafe.HOLD else FlightMode.LAND


class ModeRequestDecision(Enum):
    """Fate of a ground station's request for OFFBOARD."""

    FORWARD = "forward"
    #: Forward the newest setpoint first, then the request (take-over).
    FORWARD_PRIMED = "forward_primed"
    REFUSE = "refuse"


@dataclass(frozen=True, slots=True)
class WatchdogConfig:
    """Watchdog parameters (validated by :mod:`onboard.config`)."""

    enabled: bool = True
    setpoint_timeout_s: float = 0.3
    heartbeat_timeout_s: float = 2.5
    failsafe: Failsafe = Failsafe.HOLD
    retry_interval_s: float = 0.2
    fresh_setpoints: int = 3


@dataclass(slots=True)
class _SourceStream:
    """One setpoint stream: one (sysid, compid, msgid) of a ground station."""

    sysid: int = 0
    key: Hashable = None
    changed_t: float = -math.inf
    fresh_run: int = 0
    #: Every setpoint of the current fresh run was authenticated (signed and verified).
    authenticated: bool = False


@dataclass(frozen=True, slots=True)
class CommandFailsafe:
    """Send DO_SET_MODE ``mode`` to the flight controller (try number ``attempt``)."""

    mode: FlightMode
    attempt: int

    @property
    def main(self) -> int:
        """PX4 main mode (DO_SET_MODE param2)."""
        return self.mode.main

    @property
    def sub(self) -> int:
        """PX4 sub-mode (DO_SET_MODE param3)."""
        return self.mode.sub


@dataclass(frozen=True, slots=True)
class Report:
    """Tell the log, the ground stations (STATUSTEXT) and the status output."""

    severity: int  # MAV_SEVERITY: 2 critical, 4 warning, 6 info
    text: str


Action = CommandFailsafe | Report

SEVERITY_CRITICAL = 2
SEVERITY_WARNING = 4
SEVERITY_INFO = 6


def _freeze(value: object) -> Hashable:
    # NaN != NaN would make a NaN setpoint look "changed" forever.
    if isinstance(value, float):
        return "nan" if math.isnan(value) else value
    if isinstance(value, list | tuple):
        return tuple(_freeze(v) for v in value)
    if isinstance(value, Hashable):
        return value
    return repr(value)  # a dict or similar: compared by its text


def setpoint_key(fields: Iterable[tuple[str, Any]]) -> Hashable:
    """Content of a setpoint without its timestamp, for change detection.

    Parameters
    ----------
    fields
        ``(name, value)`` pairs of the message; ``time_boot_ms`` is ignored.
    """
    return tuple((name, _freeze(v)) for name, v in fields if name != "time_boot_ms")


class SetpointWatchdog:
    """The watchdog of one vehicle; see the module docstring.

    Parameters
    ----------
    config
        Timeouts, failsafe and take-over rule.
    now
        Start time. With it, a stream or heartbeat not seen *yet* counts as
        seen at ``now``: a router restarted in flight gives the running ground
        station one timeout to show up instead of tripping at once. Without
        it, nothing seen is infinitely old.
    """

    def __init__(self, config: WatchdogConfig, now: float | None = None) -> None:
        self.config = config
        self.state = WatchdogState.IDLE
        self.fc_custom_mode: int | None = None
        self.trips = 0
        self.last_trip_reason = ""
        self._actions: list[Action] = []
        # Keyed by (sysid, compid, msgid): two frozen streams alternating
        # (attitude and position targets, or two components) must not look changed.
        self._streams: dict[tuple[int, int, int], _SourceStream] = {}
        self._start_t = -math.inf if now is None else now
        # The start grace counts from the first move to WATCHING, not from
        # construction: PX4's 1 Hz heartbeat may show OFFBOARD only later.
        self._grace_pending = now is not None
        self.last_trip_t = -math.inf
        #: When the signal of the last trip was last good: the last changed
        #: setpoint (frozen), the last setpoint (silent) or heartbeat (lost).
        self.trip_reference_t = -math.inf
        self._problem_ref_t = -math.inf
        self._last_setpoint_t = self._start_t
        self._last_changed_t = self._start_t
        self._controller_sysid: int | None = None
        self._gcs_heartbeat_t: dict[int, float] = {}
        # Last authenticated changed setpoint per station: alive while watching.
        self._signed_change_t: dict[int, float] = {}
        self._attempt = 0
        self._next_retry_t = math.inf

    # -- inputs -------------------------------------------------------------

    @property
    def fc_offboard(self) -> bool:
        """Whether the last flight-controller heartbeat said OFFBOARD."""
        return self.fc_custom_mode is not None and is_offboard(self.fc_custom_mode)

    def on_fc_heartbeat(self, now: float, custom_mode: int) -> None:
        """The flight controller's HEARTBEAT (its PX4 ``custom_mode``)."""
        was = self.fc_custom_mode
        self.fc_custom_mode = custom_mode
        if not self.config.enabled:
            return
        offboard = is_offboard(custom_mode)
        if self.state is WatchdogState.IDLE and offboard:
            self.state = WatchdogState.WATCHING
            if self._grace_pending:
                self._grace_pending = False
                if not self._streams:  # no setpoint seen yet: counts as seen now
                    self._last_setpoint_t = self._last_changed_t = now
                self._start_t = now  # heartbeats not seen yet: seen now
            self.poll(now)
        elif self.state is WatchdogState.WATCHING and not offboard:
            self.state = WatchdogState.IDLE
        elif self.state is WatchdogState.TRIPPED and not offboard:
            self.state = WatchdogState.LOCKED
            self._next_retry_t = math.inf
            self._report(
                SEVERITY_WARNING,
                f"failsafe confirmed: {describe_custom_mode(custom_mode)}; setpoints locked",
            )
        elif self.state is WatchdogState.LOCKED and offboard and was != custom_mode:
            # OFFBOARD entered behind our back (RC switch, unseen request).
            if self._fresh(now, self._controller_sysid):
                self.state = WatchdogState.WATCHING
                self._report(SEVERITY_INFO, "offboard re-entered with a fresh stream")
            else:
                self._trip(
                    now, "offboard re-entered without a fresh setpoint stream", self._last_changed_t
                )

    def on_gcs_heartbeat(self, now: float, sysid: int) -> None:
        """A HEARTBEAT from a ground station (MAV_TYPE_GCS) ``sysid``."""
        self._gcs_heartbeat_t[sysid] = now

    def on_setpoint(
        self,
        now: float,
        sysid: int,
        key: Hashable,
        compid: int = 0,
        msgid: int = 0,
        *,
        authenticated: bool = False,
    ) -> bool:
        """A setpoint from ground station ``sysid`` (component ``compid``) to this vehicle.

        Change detection is per stream (sysid, compid, msgid), so a frozen one
        interleaved with a live one is still seen as frozen, and two frozen
        ones alternating are not seen as changing. The stream as a whole is
        live only if some single stream changed within the timeout.

        Parameters
        ----------
        authenticated
            Whether its signature checked out: only an authenticated stream can
            take over after a trip, and only an authenticated change counts as
            the station's heartbeat.

        Returns
        -------
        bool
            Whether the router may forward it to the flight controller.
        """
        timeout = self.config.setpoint_timeout_s
        self._last_setpoint_t = now
        sid = (sysid, compid, msgid)
        stream = self._streams.get(sid)
        if stream is None:
            stream = self._streams[sid] = _SourceStream(sysid)
        if not authenticated:
            stream.authenticated = False  # one unsigned setpoint taints the run
        if key != stream.key:
            if now - stream.changed_t <= timeout and stream.fresh_run:
                stream.fresh_run += 1
            else:
                stream.fresh_run = 1
                stream.authenticated = authenticated
            stream.key = key
            stream.changed_t = now
            self._last_changed_t = now
            self._controller_sysid = sysid
            if authenticated:
                self._signed_change_t[sysid] = now
        if not self.config.enabled or self.state is WatchdogState.IDLE:
            return True
        if self.state is WatchdogState.WATCHING:
            # A stale repeat from one station while another keeps the vehicle alive.
            return now - stream.changed_t <= timeout
        return False

    def on_offboard_request(
        self, now: float, sysid: int, *, authenticated: bool = False
    ) -> ModeRequestDecision:
        """A ground station asks the flight controller for OFFBOARD.

        After a trip only an authenticated request, backed by the requester's own
        fresh authenticated stream and live heartbeat, takes over.
        """
        if not self.config.enabled or self.state in (WatchdogState.IDLE, WatchdogState.WATCHING):
            return ModeRequestDecision.FORWARD
        if self.state is WatchdogState.TRIPPED:
            self._report(SEVERITY_WARNING, "offboard refused: failsafe not yet confirmed")
            return ModeRequestDecision.REFUSE
        if not authenticated:
            self._report(
                SEVERITY_WARNING,
                f"offboard refused: a take-over needs signed MAVLink (request from sysid {sysid})",
            )
            return ModeRequestDecision.REFUSE
        problem = self._stream_problem(now, sysid)
        if problem:
            self._report(SEVERITY_WARNING, f"offboard refused: {problem}")
            return ModeRequestDecision.REFUSE
        self.state = WatchdogState.IDLE
        self._report(SEVERITY_INFO, f"take-over by sysid {sysid}: setpoints unlocked")
        return ModeRequestDecision.FORWARD_PRIMED

    def on_failsafe_ack(self, now: float, accepted: bool, result: int) -> None:
        """COMMAND_ACK of our DO_SET_MODE (the heartbeat still has the last word)."""
        if self.state is WatchdogState.TRIPPED and not accepted:
            self._report(SEVERITY_CRITICAL, f"failsafe command rejected (result {result})")

    def poll(self, now: float) -> None:
        """Check the deadlines; call often (the router does every few ms)."""
        if not self.config.enabled:
            return
        if self.state is WatchdogState.WATCHING:
            problem = self._stream_problem(now)
            if problem:
                self._trip(now, problem, self._problem_ref_t)
        elif self.state is WatchdogState.TRIPPED and now >= self._next_retry_t:
            self._command(now)

    def next_deadline(self) -> float:
        """When :meth:`poll` next has something to check (``inf``: nothing pending).

        Only new setpoints and heartbeats move it later; state changes may move
        it earlier, so callers re-read it after every input.
        """
        if not self.config.enabled:
            return math.inf
        if self.state is WatchdogState.WATCHING:
            timeout = self.config.setpoint_timeout_s
            hb = self._controller_heartbeat_t()
            return min(
                self._last_setpoint_t + timeout,
                self._last_changed_t + timeout,
                hb + self.config.heartbeat_timeout_s,
            )
        if self.state is WatchdogState.TRIPPED:
            return self._next_retry_t
        return math.inf

    def drain(self) -> list[Action]:
        """Actions queued since the last call, oldest first."""
        actions, self._actions = self._actions, []
        return actions

    # -- internals ----------------------------------------------------------

    def _newest_stream(self, sysid: int | None) -> _SourceStream | None:
        """The stream of ground station ``sysid`` that changed last."""
        if sysid is None:
            return None
        mine = [s for s in self._streams.values() if s.sysid == sysid]
        return max(mine, key=lambda s: s.changed_t, default=None)

    def _fresh(self, now: float, sysid: int | None) -> bool:
        stream = self._newest_stream(sysid)
        return (
            stream is not None
            and stream.authenticated
            and stream.fresh_run >= self.config.fresh_setpoints
            and now - stream.changed_t <= self.config.setpoint_timeout_s
        )

    def _stream_problem(self, now: float, requester: int | None = None) -> str:
        """What is wrong with the stream (empty: nothing).

        While watching: the stream as a whole and the controlling station's
        heartbeat. For a take-over request: the ``requester``'s own stream.
        """
        timeout = self.config.setpoint_timeout_s
        self._problem_ref_t = -math.inf
        sysid: int | None
        if requester is not None:
            stream = self._newest_stream(requester)
            if stream is None or now - self._last_setpoint_t > timeout:
                return f"setpoint stream silent for more than {timeout:.3g} s"
            if now - stream.changed_t > timeout:
                return f"setpoint stream frozen (unchanged) for more than {timeout:.3g} s"
            if not stream.authenticated:
                return "setpoint stream not signed: a take-over needs a signed stream"
            if not self._fresh(now, requester):
                n = self.config.fresh_setpoints
                return f"no fresh setpoint stream ({n} changed in a row)"
            sysid = requester
            hb = self._gcs_heartbeat_t.get(requester, self._start_t)
        else:
            if now - self._last_setpoint_t > timeout:
                self._problem_ref_t = self._last_setpoint_t
                return f"setpoint stream silent for more than {timeout:.3g} s"
            if now - self._last_changed_t > timeout:
                self._problem_ref_t = self._last_changed_t
                return f"setpoint stream frozen (unchanged) for more than {timeout:.3g} s"
            sysid = self._controller_sysid
            hb = self._controller_heartbeat_t()
        if now - hb > self.config.heartbeat_timeout_s:
            self._problem_ref_t = hb
            return (
                f"ground station (sysid {sysid}) heartbeat lost "
                f"for more than {self.config.heartbeat_timeout_s:.3g} s"
            )
        return ""

    def _controller_heartbeat_t(self) -> float:
        # While watching, a signed change is as good as a heartbeat (module docstring);
        # a take-over still wants a real heartbeat from the requester.
        sysid = self._controller_sysid
        if sysid is None:
            return max(self._gcs_heartbeat_t.values(), default=self._start_t)
        return max(
            self._gcs_heartbeat_t.get(sysid, self._start_t),
            self._signed_change_t.get(sysid, -math.inf),
        )

    def _trip(self, now: float, reason: str, reference_t: float) -> None:
        self.state = WatchdogState.TRIPPED
        self.trips += 1
        self.last_trip_reason = reason
        self.last_trip_t = now
        self.trip_reference_t = reference_t
        # A take-over needs a stream that starts after the trip.
        for stream in self._streams.values():
            stream.fresh_run = 0
        self._attempt = 0
        self._report(
            SEVERITY_CRITICAL, f"watchdog: {reason}; commanding {self.config.failsafe.value}"
        )
        self._command(now)

    def _command(self, now: float) -> None:
        self._attempt += 1
        self._actions.append(CommandFailsafe(self.config.failsafe.mode, self._attempt))
        self._next_retry_t = now + self.config.retry_interval_s
        if self._attempt % 10 == 0:
            self._report(SEVERITY_CRITICAL, f"failsafe not confirmed after {self._attempt} tries")

    def _report(self, severity: int, text: str) -> None:
        self._actions.append(Report(severity, text))
