"""An emulated PX4 autopilot for one vehicle of the physics world (MAVLink via pymavlink).

It speaks what a ground station expects from PX4 SITL: heartbeat with PX4's
mode encoding, SYS_STATUS with health and prearm bits, telemetry streams at
settable rates, commands with PX4's result codes, the parameter protocol and
offboard control by SET_ATTITUDE_TARGET with PX4's offboard-loss failsafe.
Its own HOLD, TAKEOFF and LAND modes use :mod:`sim_bridge.position_control`.

Everything runs in sim time (``world.t``): the bridge calls :meth:`Autopilot.handle`
for each received message and :meth:`Autopilot.update` before every physics
step. Frames are converted only with :mod:`groundstation.core.frames`, here at the
MAVLink boundary: the world is ENU/FLU, MAVLink NED/FRD.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from groundstation.core.frames import (
    enu_to_ned,
    euler_from_quat_ned,
    flu_to_frd,
    q_enu_flu_to_ned_frd,
    quat_to_rotation,
    yaw_enu_to_ned,
)
from sim_bridge.config import TelemetryConfig
from sim_bridge.errors import ParamError
from sim_bridge.offboard import SetpointStream, Verdict, check_attitude_target
from sim_bridge.params import ParamTable, decode_param_value
from sim_bridge.position_control import PositionController, PositionGains, inverse_thrust_curve
from sim_bridge.px4 import FlightMode, OffboardLossAction, mode_from_custom
from sim_bridge.px4_params import INNER_LOOP_PARAMS, default_param_specs
from sim_bridge.sensors.vio import VioSensor

__all__ = ["Autopilot", "AutopilotCounters", "default_param_specs", "STREAMS", "FORCE_MAGIC"]

FORCE_MAGIC = 21196  # param2 of ARM_DISARM that skips the checks (PX4, MAVLink spec)
_R_EARTH = 6378137.0
# Streams this slow (<= 40 Hz) may wait for the loop's next wake-up (see Autopilot.urgent_t).
DEFERRABLE_S = 0.025
_PX4_VERSION = (1 << 24) | (16 << 16) | (0 << 8) | 255  # v1.16.0 official
_CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
)
# Sensors reported in SYS_STATUS. VIO stands in for GPS: MAVSDK derives
# "local position ok" from the GPS bit, so it is set while the estimate is valid.
_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_VISION_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)
_POSITION_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_VISION_POSITION
)

# stream name -> (message id, TelemetryConfig field)
STREAMS: dict[str, tuple[int, str]] = {
    "HEARTBEAT": (mavlink.MAVLINK_MSG_ID_HEARTBEAT, "heartbeat_hz"),
    "SYS_STATUS": (mavlink.MAVLINK_MSG_ID_SYS_STATUS, "sys_status_hz"),
    "EXTENDED_SYS_STATE": (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, "extended_sys_state_hz"),
    "ATTITUDE_QUATERNION": (mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, "attitude_quaternion_hz"),
    "LOCAL_POSITION_NED": (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, "local_position_ned_hz"),
    "ODOMETRY": (mavlink.MAVLINK_MSG_ID_ODOMETRY, "odometry_hz"),
    "ATTITUDE": (mavlink.MAVLINK_MSG_ID_ATTITUDE, "attitude_hz"),
    "GLOBAL_POSITION_INT": (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, "global_position_int_hz"),
}
_STREAM_BY_ID = {msgid: name for name, (msgid, _) in STREAMS.items()}
_ON_REQUEST = {
    mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: "AUTOPILOT_VERSION",
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: "HOME_POSITION",
}


@dataclass
class AutopilotCounters:
    """What the autopilot has received and done (for SYS_STATUS and the exit summary)."""

    messages: int = 0
    wrong_target: int = 0
    unhandled: int = 0
    setpoints_accepted: int = 0
    setpoints_clamped: int = 0
    setpoints_rejected: int = 0
    setpoints_no_thrust: int = 0
    commands_accepted: int = 0
    commands_denied: int = 0
    commands_unsupported: int = 0
    params_set: int = 0
    param_sets_refused: int = 0
    failsafes: int = 0
    auto_disarms: int = 0

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class Autopilot:
    """One emulated PX4 autopilot.

    Parameters
    ----------
    index
        Vehicle index in the world (0 or 1).
    mav
        pymavlink encoder whose ``file`` sends (the vehicle's link); its
        ``srcSystem`` is the vehicle's sysid.
    world
        The physics world (see :mod:`sim_bridge.physics`).
    params
        The parameter table (:func:`default_param_specs`).
    telemetry
        Default stream rates.
    vio
        The position/velocity estimate.
    origin
        ``(lat_deg, lon_deg, alt_m)`` of the local origin (ENU 0).
    armed
        Start armed (a hover start) or disarmed (on the ground).
    max_thrust_n
        The world's full collective thrust, to read its thrust (N) as a command.

    The ``MC_*`` parameters go to ``world.set_inner_loop_gain`` (also their
    initial values, so ``[emulator.params]`` overrides are flown); a world
    without that method makes them read-only.
    """

    def __init__(
        self,
        index: int,
        mav: mavlink.MAVLink,
        world: Any,
        params: ParamTable,
        telemetry: TelemetryConfig,
        vio: VioSensor,
        origin: tuple[float, float, float],
        *,
        armed: bool,
        max_thrust_n: float,
    ) -> None:
        self.index = index
        self.mav = mav
        self.sysid = mav.srcSystem
        self.world = world
        self.params = params
        self.vio = vio
        self.origin = origin
        self.counters = AutopilotCounters()
        self.stream = SetpointStream()
        self.armed = armed
        self.mode = FlightMode.HOLD
        self.failsafe_active = False
        self._inner_loop_setter: Callable[[int, str, int, float], None] | None = getattr(
            world, "set_inner_loop_gain", None
        )
        self._odo_cov: tuple[list[float], list[float]] | None = None
        self._intervals: dict[str, float] = {}
        self._default_intervals: dict[str, float] = {}
        self._next_due: dict[str, float] = {}
        self._next_any = -math.inf  # earliest due stream: most steps send nothing
        self._next_urgent = -math.inf  # earliest due stream that may not wait for a wake
        for name, (_, cfg_field) in STREAMS.items():
            hz = getattr(telemetry, cfg_field)
            self._default_intervals[name] = 1.0 / hz if hz > 0 else math.inf
        self._intervals = dict(self._default_intervals)
        self._gains = PositionGains()
        self._sync_gains()
        if self._inner_loop_setter is not None:
            for name, (field, axis) in INNER_LOOP_PARAMS.items():
                try:
                    self._inner_loop_setter(index, field, axis, float(params[name]))
                except ValueError as e:  # the world's WorldStateError
                    raise ParamError(f"{name} = {params[name]!r}: {e}") from e
        params.subscribe(self._on_param_changed)
        self.controller = PositionController(self._gains)
        v = world.vehicles[index]
        self._state = v
        self._hold_position = np.asarray(v.position, dtype=float).copy()
        self._yaw_sp = self._yaw_of(v.attitude)
        self._takeoff_z = 0.0
        self._last_control_t: float | None = None
        self._landed = bool(v.on_ground)
        self._ground_since: float | None = world.t if v.on_ground else None
        self._landed_since: float | None = world.t if v.on_ground else None
        self._armed_since = world.t
        self._took_off = not v.on_ground
        self._command: tuple[np.ndarray, float] | None = None
        home = np.asarray(v.position, dtype=float).copy()
        if not v.on_ground:
            home[2] = 0.0  # a hover start: home on the ground below
        self.home = home
        if armed:
            # Hover start: hold with the thrust the world hovers at (bumpless).
            s = inverse_thrust_curve(float(v.thrust) / max_thrust_n, self._gains.thrust_curve)
            self.controller.reset(v.attitude, s)
        else:
            self._set_command(np.asarray(v.attitude, dtype=float), 0.0)

    # ------------------------------------------------------------------ helpers

    @staticmethod
    def _yaw_of(q: Any) -> float:
        R = quat_to_rotation(q)
        return math.atan2(R[1, 0], R[0, 0])

    def _sync_gains(self) -> None:
        p, g = self.params, self._gains
        g.xy_p, g.z_p = p["MPC_XY_P"], p["MPC_Z_P"]
        g.xy_vel_p, g.xy_vel_i = p["MPC_XY_VEL_P_ACC"], p["MPC_XY_VEL_I_ACC"]
        g.z_vel_p, g.z_vel_i = p["MPC_Z_VEL_P_ACC"], p["MPC_Z_VEL_I_ACC"]
        g.xy_vel_max = p["MPC_XY_VEL_MAX"]
        g.z_vel_max_up, g.z_vel_max_down = p["MPC_Z_VEL_MAX_UP"], p["MPC_Z_VEL_MAX_DN"]
        g.tilt_max_deg = p["MPC_TILTMAX_AIR"]
        g.thrust_min, g.thrust_max = p["MPC_THR_MIN"], p["MPC_THR_MAX"]
        g.hover_thrust, g.thrust_curve = p["MPC_THR_HOVER"], p["THR_MDL_FAC"]

    def _on_param_changed(self, name: str, value: float | int) -> None:
        if name in INNER_LOOP_PARAMS and self._inner_loop_setter is not None:
            field, axis = INNER_LOOP_PARAMS[name]
            self._inner_loop_setter(self.index, field, axis, float(value))
        self._sync_gains()

    def _set_command(self, q: np.ndarray, thrust: float) -> None:
        self._command = (q, thrust)
        self.world.set_command(self.index, q, thrust)

    def _estimate(self) -> tuple[np.ndarray, np.ndarray]:
        est = self.vio.latest
        if est is None:
            v = self._state
            return np.asarray(v.position, dtype=float), np.asarray(v.velocity, dtype=float)
        return est.position, est.velocity

    def status_text(self, severity: int, text: str) -> None:
        """Send a STATUSTEXT (PX4 style messages: "Arming denied: ...")."""
        self.mav.statustext_send(severity, text[:50].encode())

    @property
    def position_valid(self) -> bool:
        """The estimate is fresh enough to fly on (arming check, health bits)."""
        return self.vio.valid(self.world.t)

    @property
    def landed(self) -> bool:
        """The land detector's verdict (ground contact for at least 0.2 s)."""
        return self._landed

    # ------------------------------------------------------------------ modes

    def _enter_mode(self, mode: FlightMode, t: float, *, reason: str = "") -> None:
        previous = self.mode
        self.mode = mode
        pos, _ = self._estimate()
        own = mode in (FlightMode.HOLD, FlightMode.POSITION, FlightMode.LAND, FlightMode.TAKEOFF)
        if own and (mode != previous or mode == FlightMode.TAKEOFF):
            self._hold_position = pos.copy()
            self._yaw_sp = self._yaw_of(self._state.attitude)
            # Bumpless: start from the thrust being flown (the cargo's weight included).
            if self._command is not None and not self._landed:
                self.controller.reset(self._command[0], self._command[1])
            else:
                self.controller.reset()
            self._last_control_t = None
        if mode == FlightMode.OFFBOARD:
            self.failsafe_active = False
            if self.armed and self.stream.last_q_enu_flu is not None:
                self._set_command(self.stream.last_q_enu_flu, self.stream.last_thrust)
        if mode != previous:
            self.send_heartbeat(t)  # tell the ground station now, not at the next 1 Hz tick
            if reason:
                self.status_text(mavlink.MAV_SEVERITY_INFO, reason)

    def _arm(self, t: float) -> None:
        self.armed = True
        self._armed_since = t
        self._took_off = not self._landed
        if self._landed:
            self.home = self._estimate()[0].copy()
            self._send_home(t)
        if self.mode != FlightMode.OFFBOARD:
            self._enter_mode(self.mode, t)
        self.send_heartbeat(t)
        self.status_text(mavlink.MAV_SEVERITY_INFO, "Armed by external command")

    def _disarm(self, t: float, why: str) -> None:
        self.armed = False
        v = self._state
        self._set_command(np.asarray(v.attitude, dtype=float), 0.0)
        self.controller.reset()
        self.send_heartbeat(t)
        self.status_text(mavlink.MAV_SEVERITY_INFO, f"Disarmed {why}")

    def _offboard_lost(self, t: float) -> None:
        self.counters.failsafes += 1
        self.failsafe_active = True
        action = int(self.params["COM_OBL_RC_ACT"])
        self.status_text(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe: offboard signal lost")
        if action == OffboardLossAction.LAND:
            self._enter_mode(FlightMode.LAND, t, reason="Failsafe action: landing")
        else:
            self._enter_mode(FlightMode.HOLD, t, reason="Failsafe action: holding position")

    # ------------------------------------------------------------------ per step

    def update(self, t: float, state: Any | None = None) -> None:
        """Advance the autopilot to sim time ``t`` (before the world's next step).

        ``state`` is the vehicle's ``VehicleState`` now (read from the world if omitted;
        the bridge reads both vehicles once per step).
        """
        self.tick(t)
        v = self.world.vehicles[self.index] if state is None else state
        self._state = v
        fresh = self.vio.update(t, v.position, v.velocity)
        self._update_land_detector(t, bool(v.on_ground))
        if self.armed:
            if self.mode != FlightMode.OFFBOARD and fresh:
                self._position_control(t)
            self._auto_disarm(t)
        self._telemetry(t)

    def tick(self, t: float) -> None:
        """The per-step check that needs no vehicle state: offboard-loss failsafe."""
        if (
            self.armed
            and self.mode == FlightMode.OFFBOARD
            and self.stream.age(t) > self.params["COM_OF_LOSS_T"]
        ):
            self._offboard_lost(t)

    def needs_state(self, t: float) -> bool:
        """True if :meth:`update` has work at ``t`` (a stream or the estimate is due).

        Between those instants :meth:`tick` is enough, which spares reading the
        world's state at every physics step.
        """
        return t + 1e-9 >= self._next_any or self.vio.due(t)

    @property
    def wake_t(self) -> float:
        """Sim time before which neither :meth:`update` nor :meth:`tick` has anything to do.

        The earliest of: the next telemetry message, the next VIO sample, and the
        offboard-loss deadline. The bridge skips a vehicle's step work until then.
        """
        wake = min(self._next_any, self.vio.next_due())
        if self.armed and self.mode == FlightMode.OFFBOARD and self.stream.last_time is not None:
            wake = min(wake, self.stream.last_time + self.params["COM_OF_LOSS_T"])
        return wake

    @property
    def urgent_t(self) -> float:
        """Like :attr:`wake_t`, but without the slow streams (``DEFERRABLE_S`` or longer).

        A real-time loop must wake by this sim time; a slow stream's sample may
        wait for the next wake (at most a few ms), still taken at its own sim
        time. That spares the wake-ups a 30 Hz stream off the 100 Hz grid costs.
        """
        wake = min(self._next_urgent, self.vio.next_due())
        if self.armed and self.mode == FlightMode.OFFBOARD and self.stream.last_time is not None:
            wake = min(wake, self.stream.last_time + self.params["COM_OF_LOSS_T"])
        return wake

    def _update_land_detector(self, t: float, on_ground: bool) -> None:
        if not on_ground:
            self._ground_since = None
            if self._landed:
                self._landed = False
                self._landed_since = None
                self._took_off = True
            return
        if self._ground_since is None:
            self._ground_since = t
        if not self._landed and t - self._ground_since >= 0.2:
            self._landed = True
            self._landed_since = t

    def _auto_disarm(self, t: float) -> None:
        if not self._landed or self._landed_since is None:
            return
        delay_land = self.params["COM_DISARM_LAND"]
        delay_preflight = self.params["COM_DISARM_PRFLT"]
        if (
            self.mode == FlightMode.LAND
            and delay_land >= 0
            and t - self._landed_since >= delay_land
        ):
            self.counters.auto_disarms += 1
            self._disarm(t, "after landing")
            self._enter_mode(FlightMode.HOLD, t)
        elif (
            not self._took_off
            and delay_preflight >= 0
            and self.mode in (FlightMode.HOLD, FlightMode.POSITION)
            and t - max(self._armed_since, self._landed_since) >= delay_preflight
        ):
            self.counters.auto_disarms += 1
            self._disarm(t, "no takeoff after arming")

    def _position_control(self, t: float) -> None:
        dt = 0.01 if self._last_control_t is None else min(t - self._last_control_t, 0.05)
        self._last_control_t = t
        pos, vel = self._estimate()
        v = self._state
        if self.mode in (FlightMode.HOLD, FlightMode.POSITION) and self._landed:
            # On the ground in hold: motors at idle, nothing to integrate.
            self.controller.reset()
            self._set_command(np.asarray(v.attitude, dtype=float), 0.0)
            return
        if self.mode == FlightMode.LAND:
            if self._landed:
                self._set_command(np.asarray(v.attitude, dtype=float), 0.0)
                return
            q, thrust = self.controller.step(
                dt,
                pos,
                vel,
                self._hold_position,
                self._yaw_sp,
                velocity_z_sp=-self.params["MPC_LAND_SPEED"],
            )
        elif self.mode == FlightMode.TAKEOFF:
            target = self._hold_position.copy()
            target[2] = self._takeoff_z
            q, thrust = self.controller.step(
                dt, pos, vel, target, self._yaw_sp, z_vel_max_up=self.params["MPC_TKO_SPEED"]
            )
            if pos[2] >= self._takeoff_z - 0.1:
                self._enter_mode(FlightMode.HOLD, t, reason="Takeoff detected, holding")
                self._hold_position = target
        else:
            q, thrust = self.controller.step(dt, pos, vel, self._hold_position, self._yaw_sp)
        self._set_command(q, thrust)

    # ------------------------------------------------------------------ receive

    def handle(self, msg: Any, t: float) -> bool:
        """Handle one message received at sim time ``t``; True if it set a new world command."""
        c = self.counters
        c.messages += 1
        target = getattr(msg, "target_system", None)
        if target is not None and target not in (0, self.sysid):
            c.wrong_target += 1
            return False
        target_comp = getattr(msg, "target_component", None)
        if target_comp is not None and target_comp not in (0, mavlink.MAV_COMP_ID_AUTOPILOT1):
            c.wrong_target += 1
            return False
        kind = msg.get_type()
        if kind == "SET_ATTITUDE_TARGET":
            return self._on_attitude_target(msg, t)
        if kind == "COMMAND_LONG":
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
            self._on_command(msg.command, p, msg, t)
        elif kind == "COMMAND_INT":
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
            self._on_command(msg.command, p, msg, t)
        elif kind == "PARAM_REQUEST_LIST":
            for name in self.params.names:
                self._send_param(name)
        elif kind == "PARAM_REQUEST_READ":
            self._on_param_read(msg)
        elif kind == "PARAM_SET":
            self._on_param_set(msg)
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                self.mav.timesync_send(int(t * 1e9), msg.ts1)
        elif kind == "PING":
            if msg.target_system == 0:
                self.mav.ping_send(
                    msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
                )
        elif kind == "HEARTBEAT":
            pass  # a ground station's heartbeat: nothing to do
        else:
            c.unhandled += 1
        return False

    def _on_attitude_target(self, msg: Any, t: float) -> bool:
        c = self.counters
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
        self.stream.push(t, check.q_enu_flu, check.thrust)
        if self.armed and self.mode == FlightMode.OFFBOARD:
            self._set_command(check.q_enu_flu, check.thrust)
            return True
        return False

    # ------------------------------------------------------------------ commands

    def _ack(self, command: int, result: int, msg: Any) -> None:
        c = self.counters
        if result == mavlink.MAV_RESULT_ACCEPTED:
            c.commands_accepted += 1
        elif result == mavlink.MAV_RESULT_UNSUPPORTED:
            c.commands_unsupported += 1
        else:
            c.commands_denied += 1
        self.mav.command_ack_send(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )

    def _on_command(self, command: int, p: tuple[float, ...], msg: Any, t: float) -> None:
        handler = {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm_disarm,
            mavlink.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            mavlink.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            mavlink.MAV_CMD_NAV_LAND: self._cmd_land,
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_interval,
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_interval,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_capabilities,
        }.get(command)
        if handler is None:
            self._ack(command, mavlink.MAV_RESULT_UNSUPPORTED, msg)
            return
        result, after = handler(p, t)
        self._ack(command, result, msg)
        if after is not None:
            after()

    def _cmd_arm_disarm(self, p: tuple[float, ...], t: float) -> tuple[int, Any]:
        force = int(round(p[1])) == FORCE_MAGIC if math.isfinite(p[1]) else False
        if p[0] == 1.0:
            if self.armed:
                return mavlink.MAV_RESULT_ACCEPTED, None
            reason = None if force else self.arming_check()
            if reason:
                self.status_text(mavlink.MAV_SEVERITY_CRITICAL, f"Arming denied: {reason}")
                return mavlink.MAV_RESULT_DENIED, None
            return mavlink.MAV_RESULT_ACCEPTED, lambda: self._arm(t)
        if p[0] == 0.0:
            if not self.armed:
                return mavlink.MAV_RESULT_ACCEPTED, None
            if not self._landed and not force:
                self.status_text(mavlink.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
                return mavlink.MAV_RESULT_DENIED, None
            return mavlink.MAV_RESULT_ACCEPTED, lambda: self._disarm(t, "by external command")
        return mavlink.MAV_RESULT_DENIED, None

    def arming_check(self) -> str | None:
        """PX4-like preflight checks; the reason arming is refused, or ``None``."""
        t = self.world.t
        if not self.position_valid:
            return "no valid position estimate"
        if not self._landed:
            return "vehicle not landed"
        if self.mode == FlightMode.LAND:
            return "flight mode LAND not suitable"
        if self.mode == FlightMode.OFFBOARD and not self.stream.is_live(
            t, self.params["COM_OF_LOSS_T"]
        ):
            return "offboard signal not available"
        return None

    def _cmd_set_mode(self, p: tuple[float, ...], t: float) -> tuple[int, Any]:
        if not all(math.isfinite(x) for x in p[:3]):
            return mavlink.MAV_RESULT_DENIED, None
        if not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mavlink.MAV_RESULT_DENIED, None
        mode = mode_from_custom(int(p[1]), int(p[2]))
        if mode is None:
            self.status_text(mavlink.MAV_SEVERITY_WARNING, "Mode not available in the emulator")
            return mavlink.MAV_RESULT_DENIED, None
        if mode == FlightMode.OFFBOARD and not self.stream.is_live(t, self.params["COM_OF_LOSS_T"]):
            self.status_text(
                mavlink.MAV_SEVERITY_CRITICAL, "Switching to Offboard is currently not available"
            )
            return mavlink.MAV_RESULT_DENIED, None
        if mode == FlightMode.TAKEOFF:
            return self._cmd_takeoff((math.nan,) * 7, t)
        return mavlink.MAV_RESULT_ACCEPTED, lambda: self._enter_mode(mode, t)

    def _cmd_takeoff(self, p: tuple[float, ...], t: float) -> tuple[int, Any]:
        if not self.armed:
            self.status_text(mavlink.MAV_SEVERITY_CRITICAL, "Takeoff denied: disarmed")
            return mavlink.MAV_RESULT_DENIED, None
        if math.isfinite(p[6]):
            # param7 is AMSL as on PX4; the local origin (ENU z = 0) sits at origin_alt_m.
            target_z = float(p[6]) - self.origin[2]
        else:
            target_z = float(self.home[2] + self.params["MIS_TAKEOFF_ALT"])
        if target_z < self.home[2] + 0.3:
            self.status_text(
                mavlink.MAV_SEVERITY_CRITICAL,
                f"Takeoff denied: altitude {p[6]:.2f} m AMSL below home + 0.3 m",
            )
            return mavlink.MAV_RESULT_DENIED, None

        def go() -> None:
            self._enter_mode(FlightMode.TAKEOFF, t)
            self._takeoff_z = target_z

        return mavlink.MAV_RESULT_ACCEPTED, go

    def _cmd_land(self, p: tuple[float, ...], t: float) -> tuple[int, Any]:
        if not self.armed:
            return mavlink.MAV_RESULT_DENIED, None
        return mavlink.MAV_RESULT_ACCEPTED, lambda: self._enter_mode(FlightMode.LAND, t)

    def _cmd_request_message(self, p: tuple[float, ...], t: float) -> tuple[int, Any]:
        msgid = int(p[0]) if math.isfinite(p[0]) else -1
        if msgid in _ON_REQUEST or msgid in _STREAM_BY_ID:
            return mavlink.MAV_RESULT_ACCEPTED, lambda: self.send_message(msgid, t)
        return mavlink.MAV_RESULT_DENIED, None

    def _cmd_capabilities(self, p: tuple[float, ...], t: float) -> tuple[int, Any]:
        return mavlink.MAV_RESULT_ACCEPTED, lambda: self._send_version()

    def _cmd_set_interval(self, p: tuple[float, ...], t: float) -> tuple[int, Any]:
        msgid = int(p[0]) if math.isfinite(p[0]) else -1
        name = _STREAM_BY_ID.get(msgid)
        if name is None or not math.isfinite(p[1]):
            return mavlink.MAV_RESULT_DENIED, None
        us = p[1]
        if us < -1:
            return mavlink.MAV_RESULT_DENIED, None
        if us == -1:
            self._intervals[name] = math.inf
        elif us == 0:
            self._intervals[name] = self._default_intervals[name]
        else:
            # At most one message per physics step.
            self._intervals[name] = max(us * 1e-6, 0.001)
        self._next_due[name] = t
        self._next_any = t
        self._next_urgent = t
        return mavlink.MAV_RESULT_ACCEPTED, None

    def _cmd_get_interval(self, p: tuple[float, ...], t: float) -> tuple[int, Any]:
        msgid = int(p[0]) if math.isfinite(p[0]) else -1
        name = _STREAM_BY_ID.get(msgid)
        if name is None:
            return mavlink.MAV_RESULT_DENIED, None
        iv = self._intervals[name]
        us = -1 if math.isinf(iv) else int(round(iv * 1e6))
        return mavlink.MAV_RESULT_ACCEPTED, lambda: self.mav.message_interval_send(msgid, us)

    def stagger(self, t_first: float, spacing: float = 0.001) -> None:
        """Spread this vehicle's periodic work over steps from sim time ``t_first``.

        ATTITUDE_QUATERNION at ``t_first``, the VIO sample (and so the position
        controller) one ``spacing`` later, LOCAL_POSITION_NED two, the slower
        streams three: no single physics step carries all of it. ``spacing=0``
        puts all of it on one step (the bridge does: one wake-up per period).
        """
        offsets = {"ATTITUDE_QUATERNION": 0.0, "LOCAL_POSITION_NED": 2.0 * spacing}
        for name in self._intervals:
            self._next_due[name] = t_first + offsets.get(name, 3.0 * spacing)
        self._next_any = t_first
        self._next_urgent = t_first
        self.vio.start_at(t_first + spacing)

    def interval(self, name: str) -> float:
        """Current interval of stream ``name`` (s; inf when off)."""
        return self._intervals[name]

    # ------------------------------------------------------------------ parameters

    def _send_param(self, name: str) -> None:
        value, mav_type = self.params.wire_value(name)
        self.mav.param_value_send(
            name.encode(), value, mav_type, len(self.params), self.params.index(name)
        )

    @staticmethod
    def _param_name(raw: Any) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", "replace")
        return str(raw).rstrip("\x00")

    def _on_param_read(self, msg: Any) -> None:
        try:
            if msg.param_index >= 0:
                name = self.params.name_at(msg.param_index)
            else:
                name = self.params.spec(self._param_name(msg.param_id)).name
        except ParamError as e:
            self.status_text(mavlink.MAV_SEVERITY_WARNING, f"param read: {e}")
            return
        self._send_param(name)

    def _on_param_set(self, msg: Any) -> None:
        name = self._param_name(msg.param_id)
        if name not in self.params:
            self.counters.param_sets_refused += 1
            self.status_text(mavlink.MAV_SEVERITY_WARNING, f"param set: unknown {name}")
            return
        try:
            value = decode_param_value(msg.param_value, msg.param_type)
            if name in INNER_LOOP_PARAMS:
                self._check_inner_loop_gain(name, value)
            self.params.set(name, value)
            self.counters.params_set += 1
        except ParamError as e:
            self.counters.param_sets_refused += 1
            self.status_text(mavlink.MAV_SEVERITY_WARNING, f"param set refused: {e}")
        # The answer is the value now in force, whether or not the set was taken.
        self._send_param(name)

    def _check_inner_loop_gain(self, name: str, value: float | int) -> None:
        # The world validates the gain before the table stores it: no half-done set.
        if self._inner_loop_setter is None:
            raise ParamError(f"{name}: read-only in this world")
        stored = self.params.spec(name).check(value)
        field, axis = INNER_LOOP_PARAMS[name]
        try:
            self._inner_loop_setter(self.index, field, axis, float(stored))
        except ValueError as e:  # the world's WorldStateError
            # Short: STATUSTEXT carries 50 characters ("MC_ROLL_P: must be > 0, got 0.0").
            reason = str(e).rsplit("): ", 1)[-1].removeprefix("value ")
            raise ParamError(f"{name}: {reason}") from e

    # ------------------------------------------------------------------ send

    def _telemetry(self, t: float) -> None:
        if t + 1e-9 < self._next_any:
            return
        for name, iv in self._intervals.items():
            if iv == math.inf:
                continue
            due = self._next_due.get(name, t)
            if t + 1e-9 >= due:
                # Deadline schedule; after a stall, restart from now instead of bursting.
                self._next_due[name] = due + iv if due + iv > t else t + iv
                self.send_message(_STREAMS_ID[name], t)
        self._next_any = min(
            (self._next_due.get(n, t) for n, iv in self._intervals.items() if iv != math.inf),
            default=math.inf,
        )
        self._next_urgent = min(
            (self._next_due.get(n, t) for n, iv in self._intervals.items() if iv < DEFERRABLE_S),
            default=math.inf,
        )

    def send_message(self, msgid: int, t: float) -> None:
        """Send message ``msgid`` now (a stream's next sample or a requested message)."""
        sender = self._senders[msgid]
        sender(self, t)

    def send_heartbeat(self, t: float) -> None:
        """HEARTBEAT as PX4 sends it."""
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if self.mode in (FlightMode.HOLD, FlightMode.TAKEOFF, FlightMode.LAND):
            base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        elif self.mode == FlightMode.OFFBOARD:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.failsafe_active and self.armed:
            state = mavlink.MAV_STATE_CRITICAL
        elif self.armed:
            state = mavlink.MAV_STATE_ACTIVE
        else:
            state = mavlink.MAV_STATE_STANDBY
        self.mav.heartbeat_send(
            mavlink.MAV_TYPE_QUADROTOR,
            mavlink.MAV_AUTOPILOT_PX4,
            base,
            self.mode.custom_mode,
            state,
        )

    def _send_sys_status(self, t: float) -> None:
        health = _SENSORS
        if not self.position_valid:
            health &= ~_POSITION_SENSORS
        if self.arming_check() is not None and not self.armed:
            health &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
        lc = self._link_counters()
        c = self.counters
        self.mav.sys_status_send(
            _SENSORS,
            _SENSORS,
            health,
            0,
            16000,
            -1,
            100,
            0,
            min(lc.get("bad_frames", 0), 65535),
            min(lc.get("truncated", 0), 65535),
            min(c.wrong_target, 65535),
            min(c.setpoints_rejected, 65535),
            min(c.setpoints_clamped, 65535),
        )

    def _link_counters(self) -> dict[str, int]:
        counters = getattr(self.mav.file, "counters", None)
        return counters.as_dict() if counters is not None else {}

    def _landed_state(self) -> int:
        if self._landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.mode == FlightMode.TAKEOFF:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.mode == FlightMode.LAND:
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def _send_extended_sys_state(self, t: float) -> None:
        self.mav.extended_sys_state_send(mavlink.MAV_VTOL_STATE_UNDEFINED, self._landed_state())

    def _attitude_ned(self) -> tuple[np.ndarray, np.ndarray]:
        v = self._state
        return q_enu_flu_to_ned_frd(v.attitude), flu_to_frd(v.body_rates)

    def _send_attitude_quaternion(self, t: float) -> None:
        q, w = self._attitude_ned()
        self.mav.attitude_quaternion_send(
            _ms(t), q[0], q[1], q[2], q[3], w[0], w[1], w[2], [0.0, 0.0, 0.0, 0.0]
        )

    def _send_attitude(self, t: float) -> None:
        q, w = self._attitude_ned()
        roll, pitch, yaw = euler_from_quat_ned(q)
        self.mav.attitude_send(_ms(t), roll, pitch, yaw, w[0], w[1], w[2])

    def _send_local_position(self, t: float) -> None:
        pos, vel = self._estimate()
        p, v = enu_to_ned(pos), enu_to_ned(vel)
        self.mav.local_position_ned_send(_ms(t), p[0], p[1], p[2], v[0], v[1], v[2])

    def _send_odometry(self, t: float) -> None:
        pos, vel = self._estimate()
        q, w = self._attitude_ned()
        p = enu_to_ned(pos)
        # Velocity in the child (body FRD) frame, as the message defines it.
        v_body = quat_to_rotation(q).T @ enu_to_ned(vel)
        pose_cov, vel_cov = self._odometry_covariance()
        self.mav.odometry_send(
            _us(t),
            mavlink.MAV_FRAME_LOCAL_NED,
            mavlink.MAV_FRAME_BODY_FRD,
            p[0],
            p[1],
            p[2],
            list(q),
            v_body[0],
            v_body[1],
            v_body[2],
            w[0],
            w[1],
            w[2],
            pose_cov,
            vel_cov,
            0,
            mavlink.MAV_ESTIMATOR_TYPE_VIO,
            100,
        )

    def _odometry_covariance(self) -> tuple[list[float], list[float]]:
        # Upper triangles (21 values) of the 6x6 covariances; the diagonal is what the
        # VIO model's noise says, the rotational part is unknown (NaN). Built once.
        if self._odo_cov is not None:
            return self._odo_cov
        cfg = self.vio.config
        pose_cov = [0.0] * 21
        vel_cov = [0.0] * 21
        for k in (0, 6, 11):
            pose_cov[k] = cfg.position_noise_m**2
            vel_cov[k] = cfg.velocity_noise_mps**2
        for k in (15, 18, 20):
            pose_cov[k] = math.nan
            vel_cov[k] = math.nan
        self._odo_cov = (pose_cov, vel_cov)
        return self._odo_cov

    def _geodetic(self, pos_enu: np.ndarray) -> tuple[int, int, int]:
        lat0, lon0, alt0 = self.origin
        lat = lat0 + math.degrees(pos_enu[1] / _R_EARTH)
        lon = lon0 + math.degrees(pos_enu[0] / (_R_EARTH * math.cos(math.radians(lat0))))
        return int(round(lat * 1e7)), int(round(lon * 1e7)), int(round((alt0 + pos_enu[2]) * 1e3))

    def _send_global_position(self, t: float) -> None:
        pos, vel = self._estimate()
        lat, lon, alt = self._geodetic(pos)
        v = enu_to_ned(vel)
        yaw_ned = yaw_enu_to_ned(self._yaw_of(self._state.attitude))
        hdg = int(round(math.degrees(yaw_ned) % 360.0 * 100)) % 36000
        self.mav.global_position_int_send(
            _ms(t),
            lat,
            lon,
            alt,
            int(round((pos[2] - self.home[2]) * 1e3)),
            _cm(v[0]),
            _cm(v[1]),
            _cm(v[2]),
            hdg,
        )

    def _send_home(self, t: float) -> None:
        lat, lon, alt = self._geodetic(self.home)
        p = enu_to_ned(self.home)
        self.mav.home_position_send(
            lat, lon, alt, p[0], p[1], p[2], [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, _us(t)
        )

    def _send_version(self, t: float = 0.0) -> None:
        self.mav.autopilot_version_send(
            _CAPABILITIES,
            _PX4_VERSION,
            0,
            0,
            0,
            list(b"twinlift"),
            [0] * 8,
            [0] * 8,
            0,
            0,
            0x7117_0000 + self.sysid,
            [0] * 18,
        )

    _senders: dict[int, Callable[[Autopilot, float], None]] = {
        mavlink.MAVLINK_MSG_ID_HEARTBEAT: send_heartbeat,
        mavlink.MAVLINK_MSG_ID_SYS_STATUS: _send_sys_status,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _send_extended_sys_state,
        mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: _send_attitude_quaternion,
        mavlink.MAVLINK_MSG_ID_ATTITUDE: _send_attitude,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _send_local_position,
        mavlink.MAVLINK_MSG_ID_ODOMETRY: _send_odometry,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _send_global_position,
        mavlink.MAVLINK_MSG_ID_HOME_POSITION: _send_home,
        mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: _send_version,
    }


_STREAMS_ID = {name: msgid for name, (msgid, _) in STREAMS.items()}


def _ms(t: float) -> int:
    return int(t * 1e3) & 0xFFFFFFFF


def _us(t: float) -> int:
    return int(t * 1e6)


def _cm(v: float) -> int:
    return max(-32768, min(32767, int(round(v * 100))))
