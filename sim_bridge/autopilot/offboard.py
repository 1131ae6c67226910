"""Offboard control: SET_ATTITUDE_TARGET in, the offboard-loss failsafe when it stops.

:class:`OffboardInput` validates each setpoint (:mod:`.setpoints`), counts it,
keeps the stream's liveness and, in OFFBOARD and armed, hands it to the world
at once. :class:`OffboardLossFailsafe` holds or lands when the last setpoint is
older than ``COM_OF_LOSS_T`` (``COM_OBL_RC_ACT``), as PX4 does.
"""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from groundstation.core.local_frame import IDENTITY, LocalFrame
from sim_bridge.autopilot.counters import AutopilotCounters
from sim_bridge.autopilot.flight import OwnFlight
from sim_bridge.autopilot.messages import MessageWriter
from sim_bridge.autopilot.modes import ModeMachine
from sim_bridge.autopilot.params import ParamTable
from sim_bridge.autopilot.setpoints import SetpointStream, Verdict, check_attitude_target
from twinlift.px4 import FlightMode, OffboardLossAction

__all__ = ["OffboardInput", "OffboardLossFailsafe"]


class OffboardInput:
    """Receives SET_ATTITUDE_TARGET for one vehicle.

    Parameters
    ----------
    stream
        Liveness of the setpoint stream (updated here).
    modes
        Armed and in OFFBOARD: setpoints are flown.
    flight
        Sends them to the world.
    counters
        ``setpoints_*`` are counted here.
    """

    def __init__(
        self,
        stream: SetpointStream,
        modes: ModeMachine,
        flight: OwnFlight,
        counters: AutopilotCounters,
        frame: LocalFrame = IDENTITY,
    ) -> None:
        self._frame = frame
        self._stream = stream
        self._modes = modes
        self._flight = flight
        self._counters = counters

    def receive(self, msg: Any, t: float) -> bool:
        """Take a SET_ATTITUDE_TARGET received at sim time ``t``; True if it is flown now."""
        c = self._counters
        check = check_attitude_target(msg.type_mask, msg.q, msg.thrust)
        if check.verdict == Verdict.REJECTED:
            c.setpoints_rejected += 1
            return False
        if check.verdict == Verdict.NO_THRUST:
            c.setpoints_no_thrust += 1
            return False
        if check.verdict == Verdict.CLAMPED:
            c.setpoints_clamped += 1
        else:
            c.setpoints_accepted += 1
        assert check.q_enu_flu is not None and check.thrust is not None
        # The setpoint is in the vehicle's local frame; the physics flies the world's.
        q_world = self._frame.attitude_to_world(check.q_enu_flu)
        self._stream.push(t, q_world, check.thrust)
        if self._modes.armed and self._modes.mode == FlightMode.OFFBOARD:
            self._flight.set_command(q_world, check.thrust)
            return True
        return False


class OffboardLossFailsafe:
    """PX4's offboard-loss failsafe (``COM_OF_LOSS_T``, ``COM_OBL_RC_ACT``).

    Parameters
    ----------
    stream
        The setpoint stream whose age is watched.
    modes
        Switched to HOLD (actions 0 position and 5 hold) or LAND (4).
    params
        The timeout and the action.
    writer
        Sends the STATUSTEXT.
    counters
        ``failsafes`` is counted here.
    """

    def __init__(
        self,
        stream: SetpointStream,
        modes: ModeMachine,
        params: ParamTable,
        writer: MessageWriter,
        counters: AutopilotCounters,
        frame: LocalFrame = IDENTITY,
    ) -> None:
        self._frame = frame
        self._stream = stream
        self._modes = modes
        self._params = params
        self._writer = writer
        self._counters = counters

    # Both run on most physics steps: the conditions are written out, armed first.

    def deadline(self) -> float:
        """Sim time at which the failsafe fires unless a setpoint arrives (inf: not watching)."""
        modes, last = self._modes, self._stream.last_time
        if modes.armed and modes.mode == FlightMode.OFFBOARD and last is not None:
            return last + self._params["COM_OF_LOSS_T"]
        return math.inf

    def check(self, t: float) -> None:
        """Fire if the last setpoint is older than ``COM_OF_LOSS_T`` at sim time ``t``."""
        modes = self._modes
        if (
            modes.armed
            and modes.mode == FlightMode.OFFBOARD
            and self._stream.age(t) > self._params["COM_OF_LOSS_T"]
        ):
            self._fire(t)

    def _fire(self, t: float) -> None:
        self._counters.failsafes += 1
        action = int(self._params["COM_OBL_RC_ACT"])
        self._writer.status_text(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe: offboard signal lost")
        if action == OffboardLossAction.LAND:
            self._modes.enter_failsafe(FlightMode.LAND, t, reason="Failsafe action: landing")
        else:
            self._modes.enter_failsafe(
                FlightMode.HOLD, t, reason="Failsafe action: holding position"
            )
