"""The autopilot's mode and arming state machine, with its land detector.

:class:`ModeMachine` owns the flight mode, arming, the failsafe flag and home.
Entering a mode tells the ground station at once (HEARTBEAT) and sets up what
flies it: the position controller's hold point for the autopilot's own modes,
the last offboard setpoint for OFFBOARD. Arming runs PX4-like preflight checks;
after landing (LAND) or without a takeoff after arming the vehicle disarms by
itself (``COM_DISARM_LAND``, ``COM_DISARM_PRFLT``).
"""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.autopilot.counters import AutopilotCounters
from sim_bridge.autopilot.flight import HOLD_MODES, OWN_MODES, OwnFlight
from sim_bridge.autopilot.messages import MessageWriter
from sim_bridge.autopilot.nav import Navigation
from sim_bridge.autopilot.params import ParamTable
from sim_bridge.autopilot.setpoints import SetpointStream
from sim_bridge.physics.state import Vec
from twinlift.px4 import FlightMode

__all__ = ["LandDetector", "ModeMachine"]

_LAND_DETECT_S = 0.2  # ground contact this long means landed


class LandDetector:
    """Landed after ground contact of at least 0.2 s (PX4's land detector, simplified).

    Parameters
    ----------
    on_ground, t
        Ground contact now, at sim time ``t``: a start on the ground is landed.
    """

    def __init__(self, on_ground: bool, t: float) -> None:
        self.landed = on_ground
        self._ground_since: float | None = t if on_ground else None
        #: Sim time of touch-down (``None`` in the air).
        self.landed_since: float | None = t if on_ground else None

    def update(self, t: float, on_ground: bool) -> bool:
        """Ground contact at sim time ``t``; True when a landed vehicle has just lifted off."""
        if not on_ground:
            self._ground_since = None
            if self.landed:
                self.landed = False
                self.landed_since = None
                return True
            return False
        if self._ground_since is None:
            self._ground_since = t
        if not self.landed and t - self._ground_since >= _LAND_DETECT_S:
            self.landed = True
            self.landed_since = t
        return False


class ModeMachine:
    """Flight mode, arming, failsafe flag, home and the land detector of one autopilot.

    Parameters
    ----------
    writer
        Sends HEARTBEAT, STATUSTEXT and HOME_POSITION.
    flight
        The position-controlled flight (reset on mode changes, motors off on disarm).
    nav
        The estimate (hold point, home) and the attitude.
    stream
        The offboard setpoint stream (OFFBOARD flies its last setpoint at once).
    params
        ``COM_OF_LOSS_T``, ``COM_DISARM_LAND``, ``COM_DISARM_PRFLT``.
    counters
        ``auto_disarms`` is counted here.
    armed
        Start armed (a hover start) or disarmed (on the ground).
    t
        Sim time now.
    """

    def __init__(
        self,
        writer: MessageWriter,
        flight: OwnFlight,
        nav: Navigation,
        stream: SetpointStream,
        params: ParamTable,
        counters: AutopilotCounters,
        *,
        armed: bool,
        t: float,
    ) -> None:
        self._writer = writer
        self._flight = flight
        self._nav = nav
        self._stream = stream
        self._params = params
        self._counters = counters
        self.mode = FlightMode.HOLD
        self.armed = armed
        #: The offboard-loss failsafe has acted (HEARTBEAT shows MAV_STATE_CRITICAL).
        self.failsafe_active = False
        state = nav.state
        on_ground = bool(state.on_ground)
        self._land = LandDetector(on_ground, t)
        self._armed_since = t
        self._took_off = not on_ground
        home = np.asarray(state.position, dtype=float).copy()
        if not on_ground:
            home[2] = 0.0  # a hover start: home on the ground below
        self.home: Vec = home

    @property
    def landed(self) -> bool:
        """The land detector's verdict."""
        return self._land.landed

    def heartbeat(self) -> None:
        """HEARTBEAT with the mode and arming now."""
        self._writer.heartbeat(self.mode, self.armed, self.failsafe_active)

    def enter(self, mode: FlightMode, t: float, *, reason: str = "") -> None:
        """Switch to ``mode`` at sim time ``t`` (re-entering TAKEOFF restarts it)."""
        previous = self.mode
        self.mode = mode
        if mode in OWN_MODES and (mode != previous or mode == FlightMode.TAKEOFF):
            self._flight.hold_here(self._nav.estimate()[0], self._nav.state.attitude, self.landed)
        if mode == FlightMode.OFFBOARD:
            self.failsafe_active = False
            last = self._stream.last_q_enu_flu
            if self.armed and last is not None:
                self._flight.set_command(last, self._stream.last_thrust)
        if mode != previous:
            self.heartbeat()  # tell the ground station now, not at the next 1 Hz tick
            if reason:
                self._writer.status_text(mavlink.MAV_SEVERITY_INFO, reason)

    def enter_failsafe(self, mode: FlightMode, t: float, *, reason: str) -> None:
        """Switch to ``mode`` as a failsafe action (shown as critical until OFFBOARD again)."""
        self.failsafe_active = True
        self.enter(mode, t, reason=reason)

    def arm(self, t: float) -> None:
        """Arm at sim time ``t``; on the ground home moves to where the vehicle is."""
        self.armed = True
        self._armed_since = t
        self._took_off = not self.landed
        if self.landed:
            self.home = self._nav.estimate()[0].copy()
            self._writer.home_position(t, self.home)
        if self.mode != FlightMode.OFFBOARD:
            self.enter(self.mode, t)
        self.heartbeat()
        self._writer.status_text(mavlink.MAV_SEVERITY_INFO, "Armed by external command")

    def disarm(self, t: float, why: str) -> None:
        """Disarm (motors off) at sim time ``t``; ``why`` completes "Disarmed ..."."""
        self.armed = False
        self._flight.motors_off(self._nav.state.attitude)
        self._flight.controller.reset()
        self.heartbeat()
        self._writer.status_text(mavlink.MAV_SEVERITY_INFO, f"Disarmed {why}")

    def arming_check(self, t: float) -> str | None:
        """PX4-like preflight checks at sim time ``t``; the reason arming is refused, or None."""
        if not self._nav.valid(t):
            return "no valid position estimate"
        if not self.landed:
            return "vehicle not landed"
        if self.mode == FlightMode.LAND:
            return "flight mode LAND not suitable"
        if self.mode == FlightMode.OFFBOARD and not self._stream.is_live(
            t, self._params["COM_OF_LOSS_T"]
        ):
            return "offboard signal not available"
        return None

    def landed_state(self) -> int:
        """EXTENDED_SYS_STATE's ``MAV_LANDED_STATE_*``."""
        if self.landed:
            return int(mavlink.MAV_LANDED_STATE_ON_GROUND)
        if self.mode == FlightMode.TAKEOFF:
            return int(mavlink.MAV_LANDED_STATE_TAKEOFF)
        if self.mode == FlightMode.LAND:
            return int(mavlink.MAV_LANDED_STATE_LANDING)
        return int(mavlink.MAV_LANDED_STATE_IN_AIR)

    def ground_contact(self, t: float, on_ground: bool) -> None:
        """Feed the land detector at sim time ``t``."""
        if self._land.update(t, on_ground):
            self._took_off = True

    def auto_disarm(self, t: float) -> None:
        """Disarm after landing in LAND, or when armed on the ground without taking off."""
        since = self._land.landed_since
        if not self.landed or since is None:
            return
        delay_land = self._params["COM_DISARM_LAND"]
        delay_preflight = self._params["COM_DISARM_PRFLT"]
        if self.mode == FlightMode.LAND and delay_land >= 0 and t - since >= delay_land:
            self._counters.auto_disarms += 1
            self.disarm(t, "after landing")
            self.enter(FlightMode.HOLD, t)
        elif (
            not self._took_off
            and delay_preflight >= 0
            and self.mode in HOLD_MODES
            and t - max(self._armed_since, since) >= delay_preflight
        ):
            self._counters.auto_disarms += 1
            self.disarm(t, "no takeoff after arming")
