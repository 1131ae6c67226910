"""Every MAVLink message the emulated autopilot sends, encoded as PX4 does.

This is the autopilot's MAVLink edge: callers speak ENU/FLU and SI units, the
writer converts with :mod:`groundstation.core.frames` (NED/FRD on the wire),
scales to MAVLink's units and sends through the vehicle's pymavlink encoder.
"""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from groundstation.core.frames import (
    enu_to_ned,
    euler_from_quat_ned,
    flu_to_frd,
    q_enu_flu_to_ned_frd,
    quat_to_rotation,
    yaw_enu_to_ned,
)
from groundstation.core.local_frame import IDENTITY, LocalFrame
from sim_bridge.autopilot.counters import AutopilotCounters
from sim_bridge.config import VioConfig
from sim_bridge.link import LinkCounters
from sim_bridge.physics.state import Vec, VehicleState
from twinlift.px4 import FlightMode

__all__ = ["MessageWriter", "SENSORS", "POSITION_SENSORS", "PX4_VERSION"]

_R_EARTH = 6378137.0  # m, WGS-84 equatorial radius (flat-earth offsets around the origin)
PX4_VERSION = (1 << 24) | (16 << 16) | (0 << 8) | 255  # v1.16.0 official
_CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
)
#: Sensors reported in SYS_STATUS. VIO stands in for GPS: MAVSDK derives
#: "local position ok" from the GPS bit, so it is set while the estimate is valid.
SENSORS = (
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
POSITION_SENSORS = mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_VISION_POSITION
_AUTO_MODES = (FlightMode.HOLD, FlightMode.TAKEOFF, FlightMode.LAND)


def _ms(t: float) -> int:
    return int(t * 1e3) & 0xFFFFFFFF


def _us(t: float) -> int:
    return int(t * 1e6)


def _cm(v: float) -> int:
    return max(-32768, min(32767, int(round(v * 100))))


def _u16(n: int) -> int:
    return min(n, 65535)


class MessageWriter:
    """Encodes and sends one vehicle's messages.

    Parameters
    ----------
    mav
        The vehicle's pymavlink encoder (its ``file`` sends).
    sysid
        The vehicle's system id (AUTOPILOT_VERSION's uid).
    origin
        ``(lat_deg, lon_deg, alt_m)`` of the local origin (ENU 0).
    vio
        The estimate's noise model (ODOMETRY's covariances).
    frame
        The vehicle's own local frame in the world (the local messages are in it;
        GLOBAL_POSITION_INT's latitude and longitude stay the world's).
    """

    def __init__(
        self,
        mav: Any,
        sysid: int,
        origin: tuple[float, float, float],
        vio: VioConfig,
        frame: LocalFrame = IDENTITY,
    ) -> None:
        self.mav = mav
        #: The vehicle's local frame: positions, velocities and attitudes are sent in it.
        self.frame = frame
        self.sysid = sysid
        self.origin = origin
        # Upper triangles (21 values) of the 6x6 covariances; the diagonal is what the
        # VIO model's noise says, the rotational part is unknown (NaN).
        pose_cov = [0.0] * 21
        vel_cov = [0.0] * 21
        for k in (0, 6, 11):
            pose_cov[k] = vio.position_noise_m**2
            vel_cov[k] = vio.velocity_noise_mps**2
        for k in (15, 18, 20):
            pose_cov[k] = math.nan
            vel_cov[k] = math.nan
        self._odometry_covariance = (pose_cov, vel_cov)

    # -- status ---------------------------------------------------------------------------

    def heartbeat(self, mode: FlightMode, armed: bool, failsafe: bool) -> None:
        """HEARTBEAT as PX4 sends it (PX4's ``custom_mode``, SAFETY_ARMED when armed)."""
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if mode in _AUTO_MODES:
            base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        elif mode == FlightMode.OFFBOARD:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if failsafe and armed:
            state = mavlink.MAV_STATE_CRITICAL
        elif armed:
            state = mavlink.MAV_STATE_ACTIVE
        else:
            state = mavlink.MAV_STATE_STANDBY
        self.mav.heartbeat_send(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, mode.custom_mode, state
        )

    def sys_status(
        self,
        *,
        position_ok: bool,
        prearm_ok: bool,
        link: LinkCounters | None,
        counters: AutopilotCounters,
    ) -> None:
        """SYS_STATUS: sensor health, the prearm bit, and the error counters (see README)."""
        health = SENSORS
        if not position_ok:
            health &= ~POSITION_SENSORS
        if not prearm_ok:
            health &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
        lc = link if link is not None else LinkCounters()
        self.mav.sys_status_send(
            SENSORS,
            SENSORS,
            health,
            0,
            16000,
            -1,
            100,
            0,
            _u16(lc.bad_frames),
            _u16(lc.truncated),
            _u16(counters.wrong_target),
            _u16(counters.setpoints_rejected),
            _u16(counters.setpoints_clamped),
        )

    def extended_sys_state(self, landed_state: int) -> None:
        """EXTENDED_SYS_STATE with ``landed_state`` (``MAV_LANDED_STATE_*``)."""
        self.mav.extended_sys_state_send(mavlink.MAV_VTOL_STATE_UNDEFINED, landed_state)

    def status_text(self, severity: int, text: str) -> None:
        """STATUSTEXT (PX4 style: "Arming denied: ..."), cut to MAVLink's 50 characters."""
        self.mav.statustext_send(severity, text[:50].encode())

    def autopilot_version(self) -> None:
        """AUTOPILOT_VERSION: PX4 v1.16, MAVLink 2, bytewise parameters, attitude setpoints."""
        self.mav.autopilot_version_send(
            _CAPABILITIES,
            PX4_VERSION,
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

    # -- state ----------------------------------------------------------------------------

    def attitude_quaternion(self, t: float, state: VehicleState) -> None:
        """ATTITUDE_QUATERNION (NED/FRD) of the vehicle's state at sim time ``t``."""
        q, w = self._q(state), flu_to_frd(state.body_rates)
        self.mav.attitude_quaternion_send(
            _ms(t), q[0], q[1], q[2], q[3], w[0], w[1], w[2], [0.0, 0.0, 0.0, 0.0]
        )

    def attitude(self, t: float, state: VehicleState) -> None:
        """ATTITUDE (Euler angles NED/FRD) of the vehicle's state at sim time ``t``."""
        q, w = self._q(state), flu_to_frd(state.body_rates)
        roll, pitch, yaw = euler_from_quat_ned(q)
        self.mav.attitude_send(_ms(t), roll, pitch, yaw, w[0], w[1], w[2])

    def _q(self, state: VehicleState) -> Vec:
        """The attitude FRD -> local NED of a world-frame state."""
        return q_enu_flu_to_ned_frd(self.frame.attitude_to_local(state.attitude))

    def _local(self, position: Vec, velocity: Vec) -> tuple[Vec, Vec]:
        """A world ENU position and velocity as local NED."""
        f = self.frame
        return enu_to_ned(f.position_to_local(position)), enu_to_ned(f.vector_to_local(velocity))

    def local_position(self, t: float, position: Vec, velocity: Vec) -> None:
        """LOCAL_POSITION_NED of an ENU (world) estimate, in the vehicle's local frame."""
        p, v = self._local(position, velocity)
        self.mav.local_position_ned_send(_ms(t), p[0], p[1], p[2], v[0], v[1], v[2])

    def odometry(self, t: float, position: Vec, velocity: Vec, state: VehicleState) -> None:
        """ODOMETRY (frame LOCAL_NED, child BODY_FRD, estimator VIO) of an ENU estimate."""
        q, w = self._q(state), flu_to_frd(state.body_rates)
        p, v_local = self._local(position, velocity)
        # Velocity in the child (body FRD) frame, as the message defines it.
        v_body = quat_to_rotation(q).T @ v_local
        pose_cov, vel_cov = self._odometry_covariance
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

    def _geodetic(self, pos_enu: Vec) -> tuple[int, int, int]:
        lat0, lon0, alt0 = self.origin
        lat = lat0 + math.degrees(pos_enu[1] / _R_EARTH)
        lon = lon0 + math.degrees(pos_enu[0] / (_R_EARTH * math.cos(math.radians(lat0))))
        return int(round(lat * 1e7)), int(round(lon * 1e7)), int(round((alt0 + pos_enu[2]) * 1e3))

    def global_position(
        self, t: float, position: Vec, velocity: Vec, heading: float, home: Vec
    ) -> None:
        """GLOBAL_POSITION_INT of an ENU estimate; ``heading`` is the ENU yaw (rad)."""
        lat, lon, alt = self._geodetic(position)
        v = enu_to_ned(velocity)
        hdg = int(round(math.degrees(yaw_enu_to_ned(heading)) % 360.0 * 100)) % 36000
        self.mav.global_position_int_send(
            _ms(t),
            lat,
            lon,
            alt,
            int(round((position[2] - home[2]) * 1e3)),
            _cm(v[0]),
            _cm(v[1]),
            _cm(v[2]),
            hdg,
        )

    def home_position(self, t: float, home: Vec) -> None:
        """HOME_POSITION of the ENU point ``home``."""
        lat, lon, alt = self._geodetic(home)
        p = enu_to_ned(self.frame.position_to_local(home))
        self.mav.home_position_send(
            lat, lon, alt, p[0], p[1], p[2], [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, _us(t)
        )

    # -- answers --------------------------------------------------------------------------

    def command_ack(self, command: int, result: int, to_system: int, to_component: int) -> None:
        """COMMAND_ACK of ``command`` to its sender."""
        self.mav.command_ack_send(command, result, 0, 0, to_system, to_component)

    def param_value(self, name: str, value: float, mav_type: int, count: int, index: int) -> None:
        """PARAM_VALUE (``value`` already encoded for the wire)."""
        self.mav.param_value_send(name.encode(), value, mav_type, count, index)

    def message_interval(self, msgid: int, interval_us: int) -> None:
        """MESSAGE_INTERVAL (``-1``: off)."""
        self.mav.message_interval_send(msgid, interval_us)

    def timesync(self, tc1: int, ts1: int) -> None:
        """TIMESYNC answer."""
        self.mav.timesync_send(tc1, ts1)

    def ping(self, time_usec: int, seq: int, to_system: int, to_component: int) -> None:
        """PING answer."""
        self.mav.ping_send(time_usec, seq, to_system, to_component)
