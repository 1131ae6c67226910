"""MAVSDK 4 adapter: both vehicles through one ``Mavsdk`` instance.

This is the ground station's only MAVLink boundary. Telemetry arrives in
NED/FRD in each vehicle's own local frame and leaves this module in ENU/FLU in the
shared world frame (``groundstation.core.frames``, then the vehicle's
:class:`~groundstation.core.local_frame.LocalFrame` from the mission's ``[frames]``);
setpoints arrive in ENU/FLU world (from ``groundstation.core.setpoint``) and leave as
one SET_ATTITUDE_TARGET per call, in the vehicle's local NED/FRD (:func:`wire_attitude`). Flight
modes are :class:`twinlift.px4.FlightMode` (MAVSDK reports them by the same
names), commanded through PX4's one mode encoding in :mod:`twinlift.px4`.

Why not ``Offboard.set_attitude``: MAVSDK re-sends the last offboard setpoint
every 50 ms on its own thread, so a frozen ground station would keep the
vehicles flying its last command and PX4's offboard-loss failsafe would never
fire. ``MavlinkDirect.send_message`` sends exactly one packet per call: no
tick, no setpoint.

The synchronous (ctypes) plugins are used directly: their telemetry callbacks
run on MAVSDK's thread and only store the newest sample (an atomic reference
swap) stamped with ``time.monotonic()``, so the control loop reads each
input's true age; blocking commands run in a worker thread.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from groundstation.core.frames import ned_to_enu, q_enu_flu_to_ned_frd, q_ned_frd_to_enu_flu
from groundstation.core.local_frame import IDENTITY, LocalFrame
from groundstation.errors import GroundStationError
from groundstation.flight.plausibility import Implausible, TelemetryPlausibility
from groundstation.flight.setpoint_wire import SetpointSocket
from groundstation.flight.vehicle_messages import VehicleMessages
from twinlift.px4 import BASE_MODE_CUSTOM_ARMED, FlightMode

__all__ = [
    "VehicleLinkError",
    "VehicleConnectError",
    "VehicleCommandError",
    "StateSample",
    "AttitudeSample",
    "VehicleStatus",
    "LandedState",
    "StatusEvent",
    "VehicleLink",
    "VehicleLinks",
    "wire_attitude",
    "telemetry_to_world",
    "attitude_to_world",
]

Vec = NDArray[np.float64]

_MAV_CMD_DO_SET_MODE = 176
_MAV_CMD_COMPONENT_ARM_DISARM = 400
_MAV_CMD_NAV_TAKEOFF = 22
_MAV_CMD_NAV_LAND = 21
_MAV_CMD_SET_MESSAGE_INTERVAL = 511
#: Times a command goes out when no ack comes back (each round, MAVSDK itself sends it 4
#: times over 2 s). At 30 % uplink loss a whole round is lost about 1 time in 120, which
#: alone aborted a flight (tests/test_e2e_netns.py); PX4's commands here (mode, arm,
#: land, takeoff) are idempotent, so asking again is safe. A refusal is not retried.
COMMAND_ATTEMPTS = 3
#: Streams PX4 sends on a companion link that the station never reads (ODOMETRY,
#: ATTITUDE, GLOBAL_POSITION_INT): turned off, each frame of them would be signed,
#: verified and parsed for nothing at every hop.
UNUSED_STREAMS = (331, 30, 33)
_MAV_RESULT_ACCEPTED = 0
_MAV_RESULT_IN_PROGRESS = 5
# SET_ATTITUDE_TARGET type_mask: ignore the three body rates, use q and thrust.
_TYPE_MASK_ATTITUDE_THRUST = 0b0000_0111


class VehicleLinkError(GroundStationError):
    """Anything that goes wrong between the ground station and a vehicle."""


class VehicleConnectError(VehicleLinkError):
    """A vehicle did not show up as a connected PX4 autopilot in time."""


class VehicleCommandError(VehicleLinkError):
    """A command was refused or not acknowledged.

    ``unacknowledged``: no ack came back (lost on a lossy link), as opposed to a refusal.
    """

    def __init__(self, message: str, *, unacknowledged: bool = False) -> None:
        super().__init__(message)
        self.unacknowledged = unacknowledged


@dataclass(frozen=True)
class StateSample:
    """Position and velocity of one vehicle in ENU, with its receive time (``time.monotonic``)."""

    position: Vec
    velocity: Vec
    t_mono: float


@dataclass(frozen=True)
class AttitudeSample:
    """Attitude (FLU body -> ENU, ``(w, x, y, z)``) with its receive time.

    ``t_source_s``: the autopilot's own time of the sample (ATTITUDE_QUATERNION
    ``time_boot_ms``, s; 0 when unknown).
    """

    q_enu_flu: Vec
    t_mono: float
    t_source_s: float = 0.0


class LandedState(StrEnum):
    """Whether a vehicle is on the ground, by MAVSDK's names (EXTENDED_SYS_STATE)."""

    UNKNOWN = "UNKNOWN"
    ON_GROUND = "ON_GROUND"
    IN_AIR = "IN_AIR"
    TAKING_OFF = "TAKING_OFF"
    LANDING = "LANDING"

    @classmethod
    def from_name(cls, name: str) -> LandedState:
        """The state called ``name``; ``UNKNOWN`` for a name MAVSDK may add later."""
        try:
            return cls(str(name).upper())
        except ValueError:
            return cls.UNKNOWN


@dataclass
class VehicleStatus:
    """Heartbeat-driven state of one vehicle (what the autopilot says, not what we asked)."""

    connected: bool = False
    armed: bool = False
    flight_mode: FlightMode = FlightMode.UNKNOWN
    landed_state: LandedState = LandedState.UNKNOWN
    health_ok: bool = False
    health: dict[str, bool] | None = None
    t_heartbeat: float = 0.0

    @property
    def in_offboard(self) -> bool:
        """Whether the heartbeat says OFFBOARD."""
        return self.flight_mode is FlightMode.OFFBOARD

    @property
    def on_ground(self) -> bool:
        """Whether EXTENDED_SYS_STATE says ON_GROUND."""
        return self.landed_state is LandedState.ON_GROUND


@dataclass(frozen=True)
class StatusEvent:
    """A change of one status field, for the log: ``vehicle N <name>: <value>``.

    ``value`` is as the log writes it: a bool, or the name of a mode or state.
    """

    t_mono: float
    name: str
    value: bool | str


def wire_attitude(q_enu_flu: ArrayLike, frame: LocalFrame = IDENTITY) -> Vec:
    """An attitude setpoint (world ENU/FLU) as it goes out over MAVLink to a vehicle whose
    local frame is ``frame``: FRD body -> local NED, ``(w, x, y, z)``."""
    return q_enu_flu_to_ned_frd(frame.attitude_to_local(q_enu_flu))


def telemetry_to_world(
    frame: LocalFrame, position_ned: ArrayLike, velocity_ned: ArrayLike
) -> tuple[Vec, Vec]:
    """A vehicle's local NED position and velocity in the world frame (ENU)."""
    return (
        frame.position_to_world(ned_to_enu(position_ned)),
        frame.vector_to_world(ned_to_enu(velocity_ned)),
    )


def attitude_to_world(frame: LocalFrame, q_ned_frd: ArrayLike) -> Vec:
    """A vehicle's attitude (FRD -> local NED) as FLU -> world ENU."""
    return frame.attitude_to_world(q_ned_frd_to_enu_flu(q_ned_frd))


#: SET_ATTITUDE_TARGET's fields as libmav's JSON, written by a format string: json.dumps of the
#: dict cost ~90 us more CPU per setpoint (bench/bench_send_path.py).
_SETPOINT_JSON = (
    '{{"time_boot_ms":{},"target_system":{},"target_component":1,"type_mask":7,'
    '"q":[{!r},{!r},{!r},{!r}],"body_roll_rate":0.0,"body_pitch_rate":0.0,'
    '"body_yaw_rate":0.0,"thrust":{!r},"thrust_body":[0.0,0.0,0.0]}}'
)  # type_mask 7 = _TYPE_MASK_ATTITUDE_THRUST


def _setpoint_json(
    target_system: int, q_ned_frd: Sequence[float] | Vec, thrust: float, stamp_ms: int = 0
) -> str:
    return _SETPOINT_JSON.format(
        int(stamp_ms),
        int(target_system),
        float(q_ned_frd[0]),
        float(q_ned_frd[1]),
        float(q_ned_frd[2]),
        float(q_ned_frd[3]),
        float(thrust),
    )


class VehicleLink:
    """One vehicle: freshest telemetry in ENU/FLU, setpoints out, commands with acks.

    Built by :class:`VehicleLinks`; ``index`` is 0 or 1 (quadrotor 1 or 2).

    Every position/velocity sample is judged by ``plausibility``
    (:class:`~groundstation.flight.plausibility.TelemetryPlausibility`): an impossible one
    lands in :attr:`implausible`, which the flight's watch turns into a vehicle fault.
    :attr:`messages` holds the STATUSTEXTs and NAMED_VALUE_INTs of the vehicle's
    components (the autopilot, its router, the ground router).
    """

    def __init__(
        self,
        index: int,
        url: str,
        system: Any,
        *,
        history: int = 4096,
        plausibility: TelemetryPlausibility | None = None,
        frame: LocalFrame = IDENTITY,
    ) -> None:
        from mavsdk.plugins.mavlink_direct import MavlinkDirect
        from mavsdk.plugins.param import Param
        from mavsdk.plugins.telemetry import Telemetry

        self.index = index
        self.url = url
        #: Where this vehicle's local frame sits in the world (the mission's ``[frames]``).
        self.frame = frame
        self._system = system
        self.system_id: int = system.get_system_id()
        self.status = VehicleStatus(connected=True)
        self._state: StateSample | None = None
        self._attitude: AttitudeSample | None = None
        #: Receive times of the latest position samples (not drained: the loop aligns to them).
        self.arrivals: collections.deque[float] = collections.deque(maxlen=64)
        # Every sample, for the recorder; deques are safe between threads.
        self.state_history: collections.deque[StateSample] = collections.deque(maxlen=history)
        self.attitude_history: collections.deque[AttitudeSample] = collections.deque(maxlen=history)
        self.status_events: collections.deque[StatusEvent] = collections.deque(maxlen=history)
        self.setpoints_sent = 0
        #: Commands sent again because no ack came back (:data:`COMMAND_ATTEMPTS`).
        self.command_retries = 0
        #: Setpoints with nowhere to go (the ground router between a death and its restart).
        self.setpoints_unsent = 0
        #: The loop's own sender to the ground router (None: through MAVSDK).
        self.setpoint_socket: SetpointSocket | None = None
        #: Called (on MAVSDK's thread) after each position sample: wakes a locked tick.
        self.on_sample: Callable[[], None] | None = None
        self.plausibility = plausibility or TelemetryPlausibility()
        #: Samples physics does not allow (a forged or broken source), newest last.
        self.implausible: collections.deque[Implausible] = collections.deque(maxlen=64)
        self._telemetry = Telemetry(system)
        self._direct = MavlinkDirect(system)
        self._param = Param(system)
        self._handles: list[tuple[Any, Any]] = []
        self._subscribe()
        self.messages = VehicleMessages(self._direct)

    # -- telemetry (MAVSDK's thread) ---------------------------------------------------------

    def _subscribe(self) -> None:
        tel = self._telemetry
        self._handles += [
            (
                tel.unsubscribe_position_velocity_ned,
                tel.subscribe_position_velocity_ned(self._on_pv),
            ),
            (tel.unsubscribe_attitude_quaternion, tel.subscribe_attitude_quaternion(self._on_att)),
            (tel.unsubscribe_armed, tel.subscribe_armed(self._on_armed)),
            (tel.unsubscribe_flight_mode, tel.subscribe_flight_mode(self._on_mode)),
            (tel.unsubscribe_landed_state, tel.subscribe_landed_state(self._on_landed)),
            (tel.unsubscribe_health, tel.subscribe_health(self._on_health)),
        ]
        self._handles.append(
            (
                self._system.unsubscribe_is_connected,
                self._system.subscribe_is_connected(self._on_conn),
            )
        )

    def _on_pv(self, pv: Any, _ud: Any = None) -> None:
        p, v = pv.position, pv.velocity
        position, velocity = telemetry_to_world(
            self.frame, (p.north_m, p.east_m, p.down_m), (v.north_m_s, v.east_m_s, v.down_m_s)
        )
        sample = StateSample(position=position, velocity=velocity, t_mono=time.monotonic())
        why = self.plausibility.check(sample.t_mono, sample.position, sample.velocity)
        if why is not None:
            self.implausible.append(Implausible(sample.t_mono, why))
        self._state = sample
        self.state_history.append(sample)
        self.arrivals.append(sample.t_mono)
        hook = self.on_sample
        if hook is not None:
            hook()

    def _on_att(self, q: Any, _ud: Any = None) -> None:
        if not all(math.isfinite(c) for c in (q.w, q.x, q.y, q.z)):
            return  # MAVSDK's "not yet received" quaternion is all NaN
        sample = AttitudeSample(
            attitude_to_world(self.frame, (q.w, q.x, q.y, q.z)),
            time.monotonic(),
            getattr(q, "timestamp_us", 0) * 1e-6,
        )
        self._attitude = sample
        self.attitude_history.append(sample)

    def _event(self, name: str, value: bool | str) -> None:
        self.status_events.append(StatusEvent(time.monotonic(), name, value))

    def _on_armed(self, armed: bool, _ud: Any = None) -> None:
        if armed != self.status.armed:
            self._event("armed", bool(armed))
        self.status.armed = bool(armed)
        self.status.t_heartbeat = time.monotonic()

    def _on_mode(self, mode: Any, _ud: Any = None) -> None:
        # MAVSDK's FlightMode names are twinlift.px4.FlightMode's.
        flight_mode = FlightMode.from_name(getattr(mode, "name", str(mode)))
        if flight_mode is not self.status.flight_mode:
            self._event("flight_mode", flight_mode.name)
        self.status.flight_mode = flight_mode
        self.status.t_heartbeat = time.monotonic()

    def _on_landed(self, state: Any, _ud: Any = None) -> None:
        landed = LandedState.from_name(getattr(state, "name", str(state)))
        if landed is not self.status.landed_state:
            self._event("landed_state", landed.value)
        self.status.landed_state = landed

    def _on_health(self, h: Any, _ud: Any = None) -> None:
        health = {
            "gyrometer_calibration_ok": bool(h.is_gyrometer_calibration_ok),
            "accelerometer_calibration_ok": bool(h.is_accelerometer_calibration_ok),
            "local_position_ok": bool(h.is_local_position_ok),
            "armable": bool(h.is_armable),
        }
        ok = health["gyrometer_calibration_ok"] and health["accelerometer_calibration_ok"]
        ok = ok and health["local_position_ok"]
        if ok != self.status.health_ok:
            self._event("health_ok", ok)
        self.status.health = health
        self.status.health_ok = ok

    def _on_conn(self, connected: bool, _ud: Any = None) -> None:
        if connected != self.status.connected:
            self._event("connected", bool(connected))
        self.status.connected = bool(connected)

    # -- what the loop reads -------------------------------------------------------------------

    @property
    def state(self) -> StateSample | None:
        """Freshest position/velocity sample (ENU), or None before the first one."""
        return self._state

    @property
    def attitude(self) -> AttitudeSample | None:
        """Freshest attitude sample (ENU/FLU), or None before the first one."""
        return self._attitude

    def set_rates(self, rate_hz: float) -> None:
        """Ask for position/velocity and attitude at ``rate_hz`` (fire and forget)."""

        def ignore(*_a: Any) -> None:
            return None

        self._telemetry.set_rate_position_velocity_ned_async(float(rate_hz), ignore)
        self._telemetry.set_rate_attitude_quaternion_async(float(rate_hz), ignore)
        self.silence_unused_streams()

    def silence_unused_streams(self) -> None:
        """SET_MESSAGE_INTERVAL -1 for :data:`UNUSED_STREAMS` (fire and forget, as the rates).

        PX4 applies it to the link it came on only: a QGroundControl elsewhere keeps them.
        """
        from mavsdk.plugins.mavlink_direct import MavlinkDirectError

        for msgid in UNUSED_STREAMS:
            msg = self._command_message(_MAV_CMD_SET_MESSAGE_INTERVAL, (float(msgid), -1.0))
            with contextlib.suppress(MavlinkDirectError):  # a lost request costs only CPU
                self._direct.send_message(msg)

    # -- setpoints -------------------------------------------------------------------------------

    def send_attitude_target(
        self, q_enu_flu: Sequence[float] | Vec, thrust: float, stamp_s: float = 0.0
    ) -> float:
        """Send one SET_ATTITUDE_TARGET now; return the monotonic time it left.

        Parameters
        ----------
        q_enu_flu
            Attitude setpoint, FLU body -> ENU, ``(w, x, y, z)``; sent in NED/FRD.
        thrust
            Normalised collective thrust, 0..1.
        stamp_s
            The autopilot's time of the state the setpoint was computed from
            (:attr:`AttitudeSample.t_source_s`), sent as ``time_boot_ms`` (PX4 ignores it;
            the emulator measures the end-to-end loop delay by it).

        Raises
        ------
        VehicleLinkError
            If the values are not finite / out of range, or MAVSDK refuses to send.
        """
        if not (math.isfinite(thrust) and 0.0 <= thrust <= 1.0):
            raise VehicleLinkError(f"vehicle {self.index + 1}: thrust {thrust!r} outside 0..1")
        if len(q_enu_flu) != 4 or not all(math.isfinite(c) for c in q_enu_flu):
            raise VehicleLinkError(f"vehicle {self.index + 1}: bad quaternion {q_enu_flu!r}")
        q_ned_frd = wire_attitude(q_enu_flu, self.frame)
        stamp_ms = int(round(stamp_s * 1e3)) & 0xFFFFFFFF
        out = self.setpoint_socket
        if out is not None:
            if out.send(q_ned_frd, thrust, stamp_ms):
                self.setpoints_sent += 1
            else:
                self.setpoints_unsent += 1
            return time.monotonic()
        from mavsdk.plugins.mavlink_direct import MavlinkDirectError, MavlinkMessage

        msg = MavlinkMessage(
            "SET_ATTITUDE_TARGET",
            0,
            0,
            self.system_id,
            1,
            _setpoint_json(self.system_id, q_ned_frd, thrust, stamp_ms),
        )
        try:
            self._direct.send_message(msg)
        except MavlinkDirectError as e:
            raise VehicleLinkError(f"vehicle {self.index + 1}: setpoint not sent: {e}") from e
        self.setpoints_sent += 1
        return time.monotonic()

    # -- commands --------------------------------------------------------------------------------

    def _command_message(self, command: int, params: Sequence[float]) -> Any:
        from mavsdk.plugins.mavlink_direct import MavlinkMessage

        p = list(params) + [0.0] * (7 - len(params))
        fields: dict[str, int | float | None] = {
            "target_system": self.system_id,
            "target_component": 1,
            "command": command,
            "confirmation": 0,
        }
        # NaN is MAVLink's "keep current / use default" for float params (NAV_TAKEOFF yaw,
        # lat, lon...). libmav's JSON refuses NaN literals but sends null as a NaN float
        # (measured against a pymavlink receiver: tests/test_gs_vehicle_link.py).
        fields.update(
            {f"param{i + 1}": (None if math.isnan(v) else float(v)) for i, v in enumerate(p)}
        )
        return MavlinkMessage("COMMAND_LONG", 0, 0, self.system_id, 1, json.dumps(fields))

    def _command_blocking(self, command: int, params: Sequence[float]) -> None:
        from mavsdk.plugins.mavlink_direct import MavlinkDirectError

        msg = self._command_message(command, params)
        for attempt in range(1, COMMAND_ATTEMPTS + 1):
            try:
                ack = self._direct.send_command(msg)
                break
            except MavlinkDirectError as e:
                lost = e.result.name == "TIMEOUT"
                if not lost or attempt == COMMAND_ATTEMPTS:
                    rounds = f", {attempt} times" if lost else ""
                    raise VehicleCommandError(
                        f"vehicle {self.index + 1}: command {command} not acknowledged "
                        f"({e.result.name}{rounds})",
                        unacknowledged=lost,
                    ) from e
                self.command_retries += 1
        try:
            result = int(json.loads(ack.fields_json).get("result", -1))
        except (ValueError, TypeError) as e:
            raise VehicleCommandError(
                f"vehicle {self.index + 1}: command {command}: unreadable ack {ack.fields_json!r}"
            ) from e
        if result not in (_MAV_RESULT_ACCEPTED, _MAV_RESULT_IN_PROGRESS):
            raise VehicleCommandError(
                f"vehicle {self.index + 1}: command {command} refused (MAV_RESULT {result})"
            )

    async def command(self, command: int, *params: float, timeout_s: float = 15.0) -> None:
        """Send COMMAND_LONG and wait for an accepting COMMAND_ACK (worker thread).

        Sent again, up to :data:`COMMAND_ATTEMPTS` times, while no ack comes back.
        """
        try:
            await asyncio.wait_for(
                asyncio.to_thread(self._command_blocking, command, params), timeout_s
            )
        except TimeoutError as e:
            raise VehicleCommandError(
                f"vehicle {self.index + 1}: command {command}: no ack within {timeout_s} s",
                unacknowledged=True,
            ) from e

    async def set_mode(self, mode: FlightMode) -> None:
        """Ask for a PX4 mode (``OFFBOARD``, ``HOLD``...): DO_SET_MODE as MAVSDK sends it."""
        await self.command(_MAV_CMD_DO_SET_MODE, BASE_MODE_CUSTOM_ARMED, mode.main, mode.sub)

    async def arm(self) -> None:
        """Arm (the ack alone is not trusted: see :meth:`wait_for`)."""
        await self.command(_MAV_CMD_COMPONENT_ARM_DISARM, 1.0)

    async def disarm(self) -> None:
        """Disarm."""
        await self.command(_MAV_CMD_COMPONENT_ARM_DISARM, 0.0)

    async def takeoff(self, altitude_amsl_m: float) -> None:
        """NAV_TAKEOFF to ``altitude_amsl_m`` (param7, metres above mean sea level, as PX4).

        The caller converts from the local frame: AMSL = ENU z + the altitude of the
        local origin (``flight.origin_alt_m``, the emulator's ``origin_alt_m``). Pitch,
        yaw, latitude and longitude are NaN: keep the current heading and position.
        """
        nan = math.nan
        await self.command(_MAV_CMD_NAV_TAKEOFF, nan, nan, nan, nan, nan, nan, altitude_amsl_m)

    async def land(self) -> None:
        """NAV_LAND where the vehicle is."""
        await self.command(_MAV_CMD_NAV_LAND)

    async def hold(self) -> None:
        """Autopilot hold (AUTO.LOITER): the vehicle holds its position on its own."""
        await self.set_mode(FlightMode.HOLD)

    async def wait_for(
        self, predicate: Callable[[VehicleStatus], bool], timeout_s: float, what: str
    ) -> None:
        """Wait until ``predicate(status)`` holds (heartbeat-driven); else VehicleLinkError."""
        deadline = time.monotonic() + timeout_s
        while not predicate(self.status):
            if time.monotonic() > deadline:
                raise VehicleLinkError(
                    f"vehicle {self.index + 1}: {what} not reached within {timeout_s} s "
                    f"(mode {self.status.flight_mode.name}, armed {self.status.armed}, "
                    f"landed {self.status.landed_state})"
                )
            await asyncio.sleep(0.02)

    async def get_param(self, name: str) -> float:
        """Read a float parameter (``MPC_THR_HOVER``...)."""
        from mavsdk.plugins.param import ParamError

        try:
            return float(
                await asyncio.wait_for(asyncio.to_thread(self._param.get_param_float, name), 5.0)
            )
        except (ParamError, TimeoutError) as e:
            raise VehicleLinkError(
                f"vehicle {self.index + 1}: parameter {name} unreadable: {e}"
            ) from e

    def close(self) -> None:
        """Unsubscribe (plugins are destroyed with the Mavsdk instance)."""
        self.messages.close()
        if self.setpoint_socket is not None:
            self.setpoint_socket.close()
        for unsubscribe, handle in self._handles:
            with contextlib.suppress(Exception):  # best effort on the way out
                unsubscribe(handle)
        self._handles.clear()


class VehicleLinks:
    """Async context manager: one ``Mavsdk``, one connection per vehicle, both PX4 and connected.

    Parameters
    ----------
    urls
        One MAVSDK connection URL per vehicle (``udpin://0.0.0.0:14540``...).
    system_ids
        The MAVLink system id expected behind each URL.
    timeout_s
        How long to wait for both autopilots.
    telemetry_rate_hz
        Rate asked for position/velocity and attitude.
    should_stop
        Polled while waiting: a non-empty reason (an operator stop) ends the wait.
    setpoint_addresses
        Per vehicle, where its ground router's local socket is now: setpoints are then
        packed and sent from the loop's own socket (:mod:`~.setpoint_wire`), not by
        MAVSDK; None: through MAVSDK (no ground routers of ours).

    Examples
    --------
    >>> async with VehicleLinks(urls, (1, 2)) as (v1, v2):  # doctest: +SKIP
    ...     v1.send_attitude_target(q, 0.5)
    """

    def __init__(
        self,
        urls: Sequence[str],
        system_ids: Sequence[int] = (1, 2),
        *,
        timeout_s: float = 15.0,
        telemetry_rate_hz: float = 100.0,
        should_stop: Callable[[], str | None] | None = None,
        max_speed_mps: float = 10.0,
        max_accel_mps2: float = 40.0,
        frames: Sequence[LocalFrame] = (IDENTITY, IDENTITY),
        setpoint_addresses: Sequence[Callable[[], tuple[str, int] | None]] | None = None,
    ) -> None:
        self.frames = list(frames)
        self.setpoint_addresses = setpoint_addresses
        self.should_stop = should_stop
        self.max_speed_mps = max_speed_mps
        self.max_accel_mps2 = max_accel_mps2
        if len(urls) != 2 or len(system_ids) != 2:
            raise ValueError("VehicleLinks needs two URLs and two system ids")
        self.urls = list(urls)
        self.system_ids = list(system_ids)
        self.timeout_s = timeout_s
        self.telemetry_rate_hz = telemetry_rate_hz
        self._mavsdk: Any = None
        self.vehicles: list[VehicleLink] = []

    async def __aenter__(self) -> list[VehicleLink]:
        import mavsdk
        from mavsdk import ComponentType, Configuration, Mavsdk

        # MAVSDK logs to stdout unless a callback claims the messages.
        mavsdk.log_subscribe(lambda *_a: True)
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        self._mavsdk = Mavsdk(config)
        try:
            for url in self.urls:
                try:
                    self._mavsdk.add_any_connection_with_handle(url)
                except Exception as e:
                    raise VehicleConnectError(f"cannot open {url}: {e}") from e
            systems = await self._wait_for_autopilots()
            self.vehicles = [
                VehicleLink(
                    i,
                    url,
                    systems[sid],
                    plausibility=TelemetryPlausibility(
                        self.max_speed_mps,
                        self.max_accel_mps2,
                        period_s=1.0 / self.telemetry_rate_hz,
                    ),
                    frame=self.frames[i],
                )
                for i, (url, sid) in enumerate(zip(self.urls, self.system_ids, strict=True))
            ]
            for v in self.vehicles:
                v.set_rates(self.telemetry_rate_hz)
                if self.setpoint_addresses is not None:
                    # MAVSDK's system id: the vehicle's router sees one ground station.
                    v.setpoint_socket = SetpointSocket(
                        self.setpoint_addresses[v.index], int(config.system_id), v.system_id
                    )
        except BaseException:
            self._destroy()
            raise
        return self.vehicles

    async def _wait_for_autopilots(self) -> dict[int, Any]:
        from mavsdk import Autopilot

        deadline = time.monotonic() + self.timeout_s
        while True:
            found: dict[int, Any] = {}
            for s in self._mavsdk.get_systems():
                # A system can appear before its heartbeat is processed (GENERIC, not connected).
                if s.is_connected() and s.autopilot_type() == Autopilot.PX4:
                    found.setdefault(s.get_system_id(), s)
            if all(sid in found for sid in self.system_ids):
                return found
            stop = self.should_stop() if self.should_stop is not None else None
            if stop:
                raise VehicleConnectError(f"waiting for the autopilots stopped: {stop}")
            if time.monotonic() > deadline:
                missing = [
                    f"system {sid} at {url}"
                    for sid, url in zip(self.system_ids, self.urls, strict=True)
                    if sid not in found
                ]
                raise VehicleConnectError(
                    f"no connected PX4 autopilot within {self.timeout_s} s: {', '.join(missing)}"
                )
            await asyncio.sleep(0.05)

    def _destroy(self) -> None:
        for v in self.vehicles:
            v.close()
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None

    async def __aexit__(self, *exc: object) -> None:
        self._destroy()
