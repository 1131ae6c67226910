"""COMMAND_LONG and COMMAND_INT: each command checked, acked to its sender, then done.

PX4's result codes: ACCEPTED, DENIED (with a STATUSTEXT saying why where PX4
says one) and UNSUPPORTED for anything not listed in the README. The ack goes
out before the command's effects (a mode change's HEARTBEAT, an answer to
REQUEST_MESSAGE), as PX4 sends them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.autopilot.counters import AutopilotCounters
from sim_bridge.autopilot.flight import OwnFlight
from sim_bridge.autopilot.messages import MessageWriter
from sim_bridge.autopilot.modes import ModeMachine
from sim_bridge.autopilot.params import ParamTable
from sim_bridge.autopilot.setpoints import SetpointStream
from sim_bridge.autopilot.streams import StreamSchedule
from twinlift.px4 import FlightMode

__all__ = ["FLOWN_MODES", "FORCE_MAGIC", "ON_REQUEST", "CommandHandler"]

FORCE_MAGIC = 21196  # param2 of ARM_DISARM that skips the checks (PX4, MAVLink spec)
#: The modes DO_SET_MODE may select.
FLOWN_MODES = frozenset(
    {FlightMode.HOLD, FlightMode.POSCTL, FlightMode.TAKEOFF, FlightMode.LAND, FlightMode.OFFBOARD}
)
#: Messages sent only when asked for (REQUEST_MESSAGE), besides the streams.
ON_REQUEST = frozenset(
    {mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, mavlink.MAVLINK_MSG_ID_HOME_POSITION}
)
_MIN_TAKEOFF_M = 0.3  # a takeoff target must be this far above home

Params = tuple[float, ...]  #: the command's seven parameters
Outcome = tuple[int, Callable[[], None] | None]  #: MAV_RESULT and what to do after the ack


def _msgid(x: float) -> int:
    return int(x) if math.isfinite(x) else -1


class CommandHandler:
    """Handles one vehicle's commands.

    Parameters
    ----------
    modes
        Arming and modes.
    flight
        The takeoff altitude is set here.
    stream
        Offboard needs a live stream.
    schedule
        SET/GET_MESSAGE_INTERVAL.
    params
        ``COM_OF_LOSS_T``, ``MIS_TAKEOFF_ALT``.
    writer
        Acks, STATUSTEXT, MESSAGE_INTERVAL, AUTOPILOT_VERSION.
    counters
        ``commands_*`` are counted here.
    origin_alt_m
        AMSL altitude of the local origin (NAV_TAKEOFF's param7 is AMSL).
    send_message
        ``send_message(msgid, t)`` sends a requested message.
    """

    def __init__(
        self,
        modes: ModeMachine,
        flight: OwnFlight,
        stream: SetpointStream,
        schedule: StreamSchedule,
        params: ParamTable,
        writer: MessageWriter,
        counters: AutopilotCounters,
        origin_alt_m: float,
        send_message: Callable[[int, float], None],
    ) -> None:
        self._modes = modes
        self._flight = flight
        self._stream = stream
        self._schedule = schedule
        self._params = params
        self._writer = writer
        self._counters = counters
        self._origin_alt_m = origin_alt_m
        self._send_message = send_message
        self._handlers: dict[int, Callable[[Params, float], Outcome]] = {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
            mavlink.MAV_CMD_DO_SET_MODE: self._set_mode,
            mavlink.MAV_CMD_NAV_TAKEOFF: self._takeoff,
            mavlink.MAV_CMD_NAV_LAND: self._land,
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._set_interval,
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: self._get_interval,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._capabilities,
        }

    def handle(self, command: int, p: Params, msg: Any, t: float) -> None:
        """Handle ``command`` with parameters ``p`` from ``msg``, received at sim time ``t``."""
        handler = self._handlers.get(command)
        if handler is None:
            self._ack(command, mavlink.MAV_RESULT_UNSUPPORTED, msg)
            return
        result, after = handler(p, t)
        self._ack(command, result, msg)
        if after is not None:
            after()

    def _ack(self, command: int, result: int, msg: Any) -> None:
        c = self._counters
        if result == mavlink.MAV_RESULT_ACCEPTED:
            c.commands_accepted += 1
        elif result == mavlink.MAV_RESULT_UNSUPPORTED:
            c.commands_unsupported += 1
        else:
            c.commands_denied += 1
        self._writer.command_ack(command, result, msg.get_srcSystem(), msg.get_srcComponent())

    def _deny(self, severity: int, text: str) -> Outcome:
        self._writer.status_text(severity, text)
        return mavlink.MAV_RESULT_DENIED, None

    def _offboard_live(self, t: float) -> bool:
        return self._stream.is_live(t, self._params["COM_OF_LOSS_T"])

    def _arm_disarm(self, p: Params, t: float) -> Outcome:
        modes = self._modes
        force = int(round(p[1])) == FORCE_MAGIC if math.isfinite(p[1]) else False
        if p[0] == 1.0:
            if modes.armed:
                return mavlink.MAV_RESULT_ACCEPTED, None
            reason = None if force else modes.arming_check(t)
            if reason:
                return self._deny(mavlink.MAV_SEVERITY_CRITICAL, f"Arming denied: {reason}")
            return mavlink.MAV_RESULT_ACCEPTED, lambda: modes.arm(t)
        if p[0] == 0.0:
            if not modes.armed:
                return mavlink.MAV_RESULT_ACCEPTED, None
            if not modes.landed and not force:
                return self._deny(mavlink.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return mavlink.MAV_RESULT_ACCEPTED, lambda: modes.disarm(t, "by external command")
        return mavlink.MAV_RESULT_DENIED, None

    def _set_mode(self, p: Params, t: float) -> Outcome:
        if not all(math.isfinite(x) for x in p[:3]):
            return mavlink.MAV_RESULT_DENIED, None
        if not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mavlink.MAV_RESULT_DENIED, None
        mode = FlightMode.from_main_sub(int(p[1]), int(p[2]))
        if mode not in FLOWN_MODES:
            return self._deny(mavlink.MAV_SEVERITY_WARNING, "Mode not available in the emulator")
        if mode == FlightMode.OFFBOARD and not self._offboard_live(t):
            return self._deny(
                mavlink.MAV_SEVERITY_CRITICAL, "Switching to Offboard is currently not available"
            )
        if mode == FlightMode.TAKEOFF:
            return self._takeoff((math.nan,) * 7, t)
        return mavlink.MAV_RESULT_ACCEPTED, lambda: self._modes.enter(mode, t)

    def _takeoff(self, p: Params, t: float) -> Outcome:
        modes = self._modes
        if not modes.armed:
            return self._deny(mavlink.MAV_SEVERITY_CRITICAL, "Takeoff denied: disarmed")
        if math.isfinite(p[6]):
            # param7 is AMSL as on PX4; the local origin (ENU z = 0) sits at origin_alt_m.
            target_z = float(p[6]) - self._origin_alt_m
        else:
            target_z = float(modes.home[2] + self._params["MIS_TAKEOFF_ALT"])
        if target_z < modes.home[2] + _MIN_TAKEOFF_M:
            return self._deny(
                mavlink.MAV_SEVERITY_CRITICAL,
                f"Takeoff denied: altitude {p[6]:.2f} m AMSL below home + 0.3 m",
            )

        def go() -> None:
            modes.enter(FlightMode.TAKEOFF, t)
            self._flight.takeoff_z = target_z

        return mavlink.MAV_RESULT_ACCEPTED, go

    def _land(self, p: Params, t: float) -> Outcome:
        if not self._modes.armed:
            return mavlink.MAV_RESULT_DENIED, None
        return mavlink.MAV_RESULT_ACCEPTED, lambda: self._modes.enter(FlightMode.LAND, t)

    def _request_message(self, p: Params, t: float) -> Outcome:
        msgid = _msgid(p[0])
        if msgid in ON_REQUEST or self._schedule.name_of(msgid) is not None:
            return mavlink.MAV_RESULT_ACCEPTED, lambda: self._send_message(msgid, t)
        return mavlink.MAV_RESULT_DENIED, None

    def _capabilities(self, p: Params, t: float) -> Outcome:
        return mavlink.MAV_RESULT_ACCEPTED, self._writer.autopilot_version

    def _set_interval(self, p: Params, t: float) -> Outcome:
        name = self._schedule.name_of(_msgid(p[0]))
        if name is None or not math.isfinite(p[1]):
            return mavlink.MAV_RESULT_DENIED, None
        if not self._schedule.set_interval(name, p[1], t):
            return mavlink.MAV_RESULT_DENIED, None
        return mavlink.MAV_RESULT_ACCEPTED, None

    def _get_interval(self, p: Params, t: float) -> Outcome:
        msgid = _msgid(p[0])
        name = self._schedule.name_of(msgid)
        if name is None:
            return mavlink.MAV_RESULT_DENIED, None
        us = self._schedule.interval_us(name)
        return mavlink.MAV_RESULT_ACCEPTED, lambda: self._writer.message_interval(msgid, us)
