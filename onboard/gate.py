"""The offboard watchdog on the wire: what the router lets through, and the failsafe.

:class:`OffboardGate` sits in the router's forwarding path. It shows the
:class:`~onboard.watchdog.SetpointWatchdog` what crosses the links (the
autopilot's HEARTBEAT, the ground stations' setpoints, heartbeats and OFFBOARD
requests), withholds what the watchdog refuses, primes a take-over with the
newest setpoint, and carries out the watchdog's actions: the failsafe
DO_SET_MODE to the flight controller and the reports. One timer at the
watchdog's next deadline (plus a slow safety poll) makes it trip on time
without a fast poll loop.

:class:`Vehicle` is what the router learns about the vehicle from its first
autopilot HEARTBEAT.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import all as mavlink

from onboard.framing import Frame
from onboard.messages import (
    ARMED_FLAG,
    COMMAND_ACK,
    CUSTOM_MODE_FLAG,
    DO_SET_MODE,
    HEARTBEAT,
    SETPOINT_IDS,
    OwnFrames,
    is_offboard_request,
    setpoint_content,
    setpoint_target,
)
from onboard.watchdog import (
    CommandFailsafe,
    ModeRequestDecision,
    Report,
    SetpointWatchdog,
    WatchdogConfig,
    WatchdogState,
)
from twinlift.px4 import describe_custom_mode

__all__ = ["OffboardGate", "Vehicle"]

log = logging.getLogger(__name__)

# Fire the watchdog timer just after a deadline: poll() trips on "older than".
_TIMER_SLACK_S = 0.001
_SAFETY_POLL_S = 0.5  # in case a deadline was missed (clock jump, bug): poll anyway

#: ``report(severity, text)``: where the gate's messages go.
ReportCallback = Callable[[int, str], None]


class Vehicle:
    """The vehicle behind the flight-controller link, learned from its HEARTBEATs.

    Parameters
    ----------
    sysid
        The configured system id; 0 learns it from the first autopilot HEARTBEAT.

    Attributes
    ----------
    sysid : int
        The vehicle's system id (0 until learned).
    autopilot : tuple of int or None
        ``(sysid, compid)`` of the autopilot. Only its heartbeats count: a camera or
        gimbal on the same sysid must not move the watchdog.
    base_mode : int
        ``base_mode`` of its last HEARTBEAT (the armed flag goes into the failsafe).
    """

    def __init__(self, sysid: int = 0) -> None:
        self.sysid = sysid
        self.autopilot: tuple[int, int] | None = None
        self.base_mode = 0

    def is_autopilot(self, msg: Any, sysid: int, compid: int) -> bool:
        """Whether a HEARTBEAT from ``(sysid, compid)`` is the autopilot's (learning it)."""
        if msg.type == mavlink.MAV_TYPE_GCS or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
            return False  # another companion or a GCS behind the FC link, not the autopilot
        if self.autopilot is None:
            if self.sysid == 0:
                self.sysid = sysid
            if sysid != self.sysid:
                return False
            self.autopilot = (sysid, compid)
            log.info("vehicle sysid %d, autopilot component %d", sysid, compid)
        if (sysid, compid) != self.autopilot:
            return False
        self.base_mode = msg.base_mode
        return True


class OffboardGate:
    """The watchdog's view of the links and its hands on them.

    Parameters
    ----------
    config
        The watchdog's settings.
    vehicle
        The vehicle as the router knows it.
    own
        Encoder of the router's own frames (its sysid follows the vehicle's).
    send_fc
        Sends bytes to the flight controller; ``False`` if they could not go out.
    report
        Where reports go (log, ground stations, status listeners).
    clock
        Monotonic clock in seconds.
    """

    def __init__(
        self,
        config: WatchdogConfig,
        vehicle: Vehicle,
        own: OwnFrames,
        *,
        send_fc: Callable[[bytes], bool],
        report: ReportCallback,
        clock: Callable[[], float],
    ) -> None:
        self.watchdog = SetpointWatchdog(config, now=clock())
        self.vehicle = vehicle
        #: Seconds from the last good signal to the failsafe command sent, last trip.
        self.last_trip_latency_s: float | None = None
        self._own = own
        self._send_fc = send_fc
        self._report = report
        self._clock = clock
        self._latest_setpoint: dict[int, bytes] = {}  # per ground-station sysid
        self._loop: asyncio.AbstractEventLoop | None = None
        self._safety: asyncio.Task[None] | None = None
        self._timer: asyncio.TimerHandle | None = None
        self._timer_deadline = math.inf

    # -- what crosses the links (runs in the socket / serial callbacks) ------------

    def from_fc(self, now: float, frame: Frame) -> bool:
        """A decoded frame from the flight controller; ``False``: not for the ground stations.

        The autopilot's HEARTBEAT moves the watchdog; the COMMAND_ACK of the
        router's own failsafe command is the router's, not the ground stations'.
        """
        msg = frame.msg
        if msg is None:  # validated only: nothing the gate reads
            return True
        mid = frame.msgid
        if mid == HEARTBEAT:
            self._fc_heartbeat(now, msg, frame.sysid, frame.compid)
        elif (
            mid == COMMAND_ACK
            and msg.command == DO_SET_MODE
            and msg.target_component == self._own.compid
            and msg.target_system in (0, self._own.sysid)
        ):
            accepted = msg.result == mavlink.MAV_RESULT_ACCEPTED
            self.watchdog.on_failsafe_ack(now, accepted, msg.result)
            return False
        return True

    def _fc_heartbeat(self, now: float, msg: Any, sysid: int, compid: int) -> None:
        vehicle = self.vehicle
        if not vehicle.is_autopilot(msg, sysid, compid):
            return
        self._own.sysid = vehicle.sysid
        old = self.watchdog.fc_custom_mode
        self.watchdog.on_fc_heartbeat(now, msg.custom_mode)
        if old != msg.custom_mode:
            log.info("flight controller mode %s", describe_custom_mode(msg.custom_mode))

    def from_gcs(
        self, now: float, frame: Frame, out: list[bytes], *, authenticated: bool = False
    ) -> bool:
        """A frame from a ground station: add to ``out`` what goes to the FC for it.

        That is the frame itself, preceded by the station's newest setpoint for an
        OFFBOARD request that takes over after a trip (PX4 accepts OFFBOARD only with
        a current setpoint). ``False``: the watchdog withholds it. ``authenticated``:
        its signature checked out (a take-over needs that).
        """
        raw = frame.raw
        mid = frame.msgid
        watchdog = self.watchdog
        if mid in SETPOINT_IDS:
            vehicle = self.vehicle.sysid
            if vehicle == 0 or setpoint_target(frame) in (0, vehicle):
                self._latest_setpoint[frame.sysid] = raw
                content = setpoint_content(frame)
                if not watchdog.on_setpoint(
                    now, frame.sysid, content, frame.compid, mid, authenticated=authenticated
                ):
                    return False
            out.append(raw)
            return True
        msg = frame.msg
        if msg is None:
            out.append(raw)
            return True
        if mid == HEARTBEAT:
            if msg.type == mavlink.MAV_TYPE_GCS:
                watchdog.on_gcs_heartbeat(now, frame.sysid)
        elif is_offboard_request(msg):
            decision = watchdog.on_offboard_request(now, frame.sysid, authenticated=authenticated)
            if decision is ModeRequestDecision.REFUSE:
                return False
            primer = self._latest_setpoint.get(frame.sysid)
            if decision is ModeRequestDecision.FORWARD_PRIMED and primer:
                out.append(primer)
        out.append(raw)
        return True

    # -- the watchdog's actions -------------------------------------------------------

    def flush(self) -> None:
        """Carry out what the watchdog queued, then re-arm the deadline timer."""
        for action in self.watchdog.drain():
            if isinstance(action, CommandFailsafe):
                self._send_failsafe(action)
            elif isinstance(action, Report):
                self._report(action.severity, action.text)
        self._arm_timer()

    def poll(self) -> None:
        """Check the watchdog's deadlines now and act (what the deadline timer does)."""
        self.watchdog.poll(self._clock())
        self.flush()

    def _send_failsafe(self, action: CommandFailsafe) -> None:
        vehicle = self.vehicle
        base_mode = CUSTOM_MODE_FLAG | (vehicle.base_mode & ARMED_FLAG)
        msg = mavlink.MAVLink_command_long_message(
            vehicle.sysid or 1,
            vehicle.autopilot[1] if vehicle.autopilot else 1,  # MAV_COMP_ID_AUTOPILOT1
            DO_SET_MODE,
            min(action.attempt - 1, 255),
            float(base_mode),
            float(action.main),
            float(action.sub),
            0.0,
            0.0,
            0.0,
            0.0,
        )
        sent = self._send_fc(self._own.to_local(msg))
        if action.attempt == 1:
            # Measured here, at the send: from the last good signal (the last
            # changed setpoint, for a freeze) to the failsafe command on the wire.
            self.last_trip_latency_s = self._clock() - self.watchdog.trip_reference_t
        if action.attempt == 1 or action.attempt % 10 == 0:
            if sent:
                log.warning(
                    "failsafe DO_SET_MODE %s (%d.%d) sent (try %d)",
                    action.mode.name,
                    action.main,
                    action.sub,
                    action.attempt,
                )
            else:
                log.error("failsafe command try %d not sent: FC link down", action.attempt)

    # -- timers -------------------------------------------------------------------------

    def start(self) -> None:
        """Start the deadline timer and the safety poll (in the running event loop)."""
        self._loop = asyncio.get_running_loop()
        self._safety = self._loop.create_task(self._safety_poll(), name="onboard-watchdog")
        self._arm_timer()

    async def stop(self) -> None:
        """Stop the timer and the safety poll."""
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        self._timer_deadline = math.inf
        task, self._safety, self._loop = self._safety, None, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

    def _arm_timer(self) -> None:
        # One timer at the watchdog's next deadline instead of a fast poll loop:
        # with a healthy 100 Hz stream it fires about once per timeout.
        loop = self._loop
        deadline = self.watchdog.next_deadline()
        if loop is None or deadline >= self._timer_deadline:
            return
        if self._timer is not None:
            self._timer.cancel()
        delay = max(0.0, deadline - self._clock()) + _TIMER_SLACK_S
        self._timer = loop.call_at(loop.time() + delay, self._on_timer)
        self._timer_deadline = deadline

    def _on_timer(self) -> None:
        self._timer = None
        self._timer_deadline = math.inf
        self.poll()

    async def _safety_poll(self) -> None:
        while True:
            await asyncio.sleep(_SAFETY_POLL_S)
            self.poll()

    # -- reporting ------------------------------------------------------------------------

    def mode_name(self) -> str:
        """The flight controller's mode as last seen (``?`` before its first heartbeat)."""
        mode = self.watchdog.fc_custom_mode
        return "?" if mode is None else describe_custom_mode(mode)

    def summary(self) -> str:
        """One line for the log."""
        wd = self.watchdog
        return f"fc {self.mode_name()}, watchdog {wd.state.value} ({wd.trips} trips)"

    def state_index(self) -> int:
        """The watchdog state as a number (NAMED_VALUE_INT ``obr_wdg``)."""
        return list(WatchdogState).index(self.watchdog.state)

    def status(self) -> dict[str, Any]:
        """JSON-ready snapshot of the watchdog (the ``watchdog`` part of the router status)."""
        wd = self.watchdog
        latency = self.last_trip_latency_s
        return {
            "enabled": wd.config.enabled,
            "state": wd.state.value,
            "fc_mode": None if wd.fc_custom_mode is None else self.mode_name(),
            "trips": wd.trips,
            "last_trip_reason": wd.last_trip_reason,
            # seconds from the last good signal to the failsafe command sent
            "last_trip_latency_s": (
                None if latency is None or not math.isfinite(latency) else round(latency, 6)
            ),
            "failsafe": wd.config.failsafe.value,
            "setpoint_timeout_s": wd.config.setpoint_timeout_s,
            "heartbeat_timeout_s": wd.config.heartbeat_timeout_s,
        }
