"""One emulated PX4 autopilot: the parts of :mod:`sim_bridge.autopilot` behind one interface.

The bridge calls :meth:`Autopilot.handle` for each received message and
:meth:`Autopilot.update` (or the cheaper :meth:`Autopilot.tick`) before every
physics step, all in sim time (``world.t``). The parts, each with one job:

* :class:`~.modes.ModeMachine` -- mode and arming, land detector, home;
* :class:`~.commands.CommandHandler` -- COMMAND_LONG / COMMAND_INT and their acks;
* :class:`~.param_protocol.ParamProtocol` and :class:`~.gains.GainBinding` --
  the PARAM protocol, and what the gains drive;
* :class:`~.offboard.OffboardInput` and :class:`~.offboard.OffboardLossFailsafe`;
* :class:`~.flight.OwnFlight` -- HOLD / TAKEOFF / LAND on the position controller;
* :class:`~.streams.StreamSchedule` -- when each telemetry stream is due;
* :class:`~.messages.MessageWriter` -- every message out, NED/FRD on the wire;
* :class:`~.nav.Navigation` -- the VIO estimate and the attitude.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from groundstation.core.local_frame import IDENTITY, LocalFrame
from sim_bridge.autopilot.commands import CommandHandler
from sim_bridge.autopilot.counters import AutopilotCounters
from sim_bridge.autopilot.flight import OwnFlight
from sim_bridge.autopilot.gains import GainBinding, InnerLoopSetter
from sim_bridge.autopilot.messages import MessageWriter
from sim_bridge.autopilot.modes import ModeMachine
from sim_bridge.autopilot.nav import Navigation
from sim_bridge.autopilot.offboard import OffboardInput, OffboardLossFailsafe
from sim_bridge.autopilot.param_protocol import ParamProtocol
from sim_bridge.autopilot.params import ParamTable
from sim_bridge.autopilot.position_control import PositionGains
from sim_bridge.autopilot.px4_params import vehicle_param_specs
from sim_bridge.autopilot.setpoints import SetpointStream
from sim_bridge.autopilot.streams import StreamSchedule
from sim_bridge.config import FailsafeConfig, TelemetryConfig, VioConfig
from sim_bridge.link import LinkCounters
from sim_bridge.physics.state import Vec, VehicleState
from sim_bridge.physics.vehicle import command_from_thrust
from sim_bridge.sensors.vio import VioSensor
from twinlift.px4 import FlightMode

if TYPE_CHECKING:
    from sim_bridge.physics import World

__all__ = ["Autopilot", "AutopilotWorld"]

_EPS = 1e-9  # s: a deadline this close counts as reached


class AutopilotWorld(Protocol):
    """What an autopilot needs of the physics world (:class:`sim_bridge.physics.World`).

    A world with ``set_inner_loop_gain(i, name, axis, value)`` also takes the
    ``MC_*`` parameters; without it they are read-only.
    """

    t: float

    @property
    def vehicles(self) -> Sequence[VehicleState]: ...

    def set_command(self, i: int, attitude: Vec, thrust: float) -> None: ...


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
        The parameter table (:func:`~.px4_params.vehicle_param_specs`).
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
    link_counters
        The link's counters, reported in SYS_STATUS (zeros without).
    frame
        The vehicle's own local frame in the world: telemetry is reported in it and
        attitude setpoints are read in it (the physics stays in the world frame).

    Raises
    ------
    ParamError
        An ``MC_*`` parameter the world refuses.
    """

    def __init__(
        self,
        index: int,
        mav: Any,
        world: AutopilotWorld,
        params: ParamTable,
        telemetry: TelemetryConfig,
        vio: VioSensor,
        origin: tuple[float, float, float],
        *,
        armed: bool,
        max_thrust_n: float,
        link_counters: LinkCounters | None = None,
        frame: LocalFrame = IDENTITY,
    ) -> None:
        self.index = index
        #: The vehicle's own local frame: what it reports in, and reads setpoints in.
        self.frame = frame
        self.mav = mav
        self.sysid: int = mav.srcSystem
        self.world = world
        self.params = params
        self.origin = origin
        self.counters = AutopilotCounters()
        self._link_counters = link_counters
        state = world.vehicles[index]
        t = world.t
        self._nav = Navigation(vio, state)
        self._vio = vio
        self._writer = MessageWriter(mav, self.sysid, origin, vio.config, frame)
        self._schedule = StreamSchedule(telemetry)
        setter: InnerLoopSetter | None = getattr(world, "set_inner_loop_gain", None)
        gains = GainBinding(index, params, PositionGains(), setter)
        self._flight = OwnFlight(index, world, params, gains.gains, state.position, state.attitude)
        stream = SetpointStream()
        self._modes = ModeMachine(
            self._writer, self._flight, self._nav, stream, params, self.counters, armed=armed, t=t
        )
        self._failsafe = OffboardLossFailsafe(
            stream, self._modes, params, self._writer, self.counters
        )
        self._offboard = OffboardInput(stream, self._modes, self._flight, self.counters, frame)
        self._param_protocol = ParamProtocol(params, self._writer, self.counters, gains.check)
        self._commands = CommandHandler(
            self._modes,
            self._flight,
            stream,
            self._schedule,
            params,
            self._writer,
            self.counters,
            origin[2],
            self.send_message,
        )
        w = self._writer
        self._senders: dict[int, Callable[[float], None]] = {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: self.send_heartbeat,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: self._send_sys_status,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: (
                lambda t: w.extended_sys_state(self._modes.landed_state())
            ),
            mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: (
                lambda t: w.attitude_quaternion(t, self._nav.state)
            ),
            mavlink.MAVLINK_MSG_ID_ATTITUDE: lambda t: w.attitude(t, self._nav.state),
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: (
                lambda t: w.local_position(t, *self._nav.estimate())
            ),
            mavlink.MAVLINK_MSG_ID_ODOMETRY: (
                lambda t: w.odometry(t, *self._nav.estimate(), self._nav.state)
            ),
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: (
                lambda t: w.global_position(
                    t, *self._nav.estimate(), self._nav.heading, self._modes.home
                )
            ),
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: lambda t: w.home_position(t, self._modes.home),
            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: lambda t: w.autopilot_version(),
        }
        if armed:
            # Hover start: hold with the thrust the world hovers at (bumpless).
            s = command_from_thrust(float(state.thrust), max_thrust_n, gains.gains.thrust_curve)
            self._flight.controller.reset(state.attitude, s)
        else:
            self._flight.motors_off(state.attitude)

    @classmethod
    def for_vehicle(
        cls,
        index: int,
        mav: Any,
        world: World,
        *,
        params: Mapping[str, float],
        telemetry: TelemetryConfig,
        vio: VioConfig,
        failsafe: FailsafeConfig,
        origin: tuple[float, float, float],
        armed: bool,
        rng: np.random.Generator,
        link_counters: LinkCounters | None = None,
        frame: LocalFrame = IDENTITY,
    ) -> Autopilot:
        """The autopilot of vehicle ``index`` of ``world``: parameters describing that vehicle.

        ``params`` are initial values (``[emulator.params]``) over the defaults of
        :func:`~.px4_params.vehicle_param_specs`; ``rng`` seeds the VIO noise; the sysid
        is ``mav.srcSystem``.

        Raises
        ------
        ParamError
            An unknown parameter, or a value its range or the world refuses.
        """
        wcfg = world.config
        vehicle = wcfg.vehicles[index]
        specs = vehicle_param_specs(
            vehicle, g=wcfg.g, inner_loop=wcfg.inner_loop, sysid=mav.srcSystem, failsafe=failsafe
        )
        return cls(
            index,
            mav,
            world,
            ParamTable(specs, params),
            telemetry,
            VioSensor(vio, rng),
            origin,
            armed=armed,
            max_thrust_n=vehicle.max_thrust,
            link_counters=link_counters,
            frame=frame,
        )

    # ------------------------------------------------------------------ state

    @property
    def mode(self) -> FlightMode:
        """The flight mode."""
        return self._modes.mode

    @property
    def armed(self) -> bool:
        """Whether the motors are armed."""
        return self._modes.armed

    @property
    def failsafe_active(self) -> bool:
        """The offboard-loss failsafe has acted and OFFBOARD was not entered since."""
        return self._modes.failsafe_active

    @property
    def home(self) -> Vec:
        """Home (ENU, m): where the vehicle was armed on the ground."""
        return self._modes.home

    @property
    def landed(self) -> bool:
        """The land detector's verdict (ground contact for at least 0.2 s)."""
        return self._modes.landed

    @property
    def position_valid(self) -> bool:
        """The estimate is fresh enough to fly on (arming check, health bits)."""
        return self._nav.valid(self.world.t)

    def arming_check(self) -> str | None:
        """PX4-like preflight checks now; the reason arming is refused, or ``None``."""
        return self._modes.arming_check(self.world.t)

    def interval(self, name: str) -> float:
        """Current interval of stream ``name`` (s; inf when off)."""
        return self._schedule.interval(name)

    # ------------------------------------------------------------------ per step

    def update(self, t: float, state: VehicleState | None = None) -> None:
        """Advance the autopilot to sim time ``t`` (before the world's next step).

        ``state`` is the vehicle's ``VehicleState`` now (read from the world if omitted;
        the bridge reads both vehicles once per step).
        """
        self.tick(t)
        v = self.world.vehicles[self.index] if state is None else state
        fresh = self._nav.update(t, v)
        modes = self._modes
        modes.ground_contact(t, bool(v.on_ground))
        if modes.armed:
            if modes.mode != FlightMode.OFFBOARD and fresh:
                position, velocity = self._nav.estimate()
                self._flight.step(
                    t,
                    modes.mode,
                    modes.landed,
                    position,
                    velocity,
                    self._nav.attitude,
                    self._takeoff_done,
                )
            modes.auto_disarm(t)
        for msgid in self._schedule.due(t):
            self.send_message(msgid, t)

    def _takeoff_done(self, t: float) -> None:
        self._modes.enter(FlightMode.HOLD, t, reason="Takeoff detected, holding")

    def tick(self, t: float) -> None:
        """The per-step check that needs no vehicle state: offboard-loss failsafe."""
        self._failsafe.check(t)

    def needs_state(self, t: float) -> bool:
        """True if :meth:`update` has work at ``t`` (a stream or the estimate is due).

        Between those instants :meth:`tick` is enough, which spares reading the
        world's state at every physics step.
        """
        return t + _EPS >= self._schedule.next_any or self._vio.due(t)

    @property
    def wake_t(self) -> float:
        """Sim time before which neither :meth:`update` nor :meth:`tick` has anything to do.

        The earliest of: the next telemetry message, the next VIO sample, and the
        offboard-loss deadline. The bridge skips a vehicle's step work until then.
        """
        return min(self._schedule.next_any, self._vio.next_due(), self._failsafe.deadline())

    @property
    def urgent_t(self) -> float:
        """Like :attr:`wake_t`, but without the slow streams (``DEFERRABLE_S`` or longer).

        A real-time loop must wake by this sim time; a slow stream's sample may
        wait for the next wake (at most a few ms), still taken at its own sim
        time. That spares the wake-ups a 30 Hz stream off the 100 Hz grid costs.
        """
        return min(self._schedule.next_urgent, self._vio.next_due(), self._failsafe.deadline())

    def stagger(self, t_first: float, spacing: float = 0.001) -> None:
        """Spread this vehicle's periodic work over steps from sim time ``t_first``.

        ATTITUDE_QUATERNION at ``t_first``, the VIO sample (and so the position
        controller) one ``spacing`` later, LOCAL_POSITION_NED two, the slower
        streams three: no single physics step carries all of it. ``spacing=0``
        puts all of it on one step (the bridge does: one wake-up per period).
        """
        self._schedule.stagger(t_first, spacing)
        self._vio.start_at(t_first + spacing)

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
            return self._offboard.receive(msg, t)
        if kind == "COMMAND_LONG":
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
            self._commands.handle(msg.command, p, msg, t)
        elif kind == "COMMAND_INT":
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
            self._commands.handle(msg.command, p, msg, t)
        elif kind == "PARAM_REQUEST_LIST":
            self._param_protocol.request_list()
        elif kind == "PARAM_REQUEST_READ":
            self._param_protocol.request_read(msg)
        elif kind == "PARAM_SET":
            self._param_protocol.set(msg)
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                self._writer.timesync(int(t * 1e9), msg.ts1)
        elif kind == "PING":
            if msg.target_system == 0:
                self._writer.ping(
                    msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
                )
        elif kind == "HEARTBEAT":
            pass  # a ground station's heartbeat: nothing to do
        else:
            c.unhandled += 1
        return False

    # ------------------------------------------------------------------ send

    def status_text(self, severity: int, text: str) -> None:
        """Send a STATUSTEXT (PX4 style messages: "Arming denied: ...")."""
        self._writer.status_text(severity, text)

    def send_heartbeat(self, t: float) -> None:
        """HEARTBEAT as PX4 sends it."""
        self._modes.heartbeat()

    def send_message(self, msgid: int, t: float) -> None:
        """Send message ``msgid`` now (a stream's next sample or a requested message)."""
        self._senders[msgid](t)

    def _send_sys_status(self, t: float) -> None:
        prearm_ok = self._modes.arming_check(t) is None or self._modes.armed
        self._writer.sys_status(
            position_ok=self._nav.valid(t),
            prearm_ok=prearm_ok,
            link=self._link_counters,
            counters=self.counters,
        )
