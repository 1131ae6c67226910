"""The phase sequencer: from a passed preflight to both vehicles landed (or holding).

Phases after ``preflight``: ``arm`` (confirmed from the heartbeat) -> ``takeoff``
(ground start only: the autopilot's NAV_TAKEOFF, or an offboard climb) ->
``offboard`` (setpoints streamed for ``flight.offboard_warmup_s`` before OFFBOARD
is requested, confirmed from the heartbeat; the target then ramps from where the
vehicles are to the start formation at ``flight.climb_speed_mps``) ->
``transport`` (the reference planned from where the vehicles are, for the mission's
``duration_s``; time zero of Table I, a fresh controller) -> ``hover`` -> ``land`` ->
``disarm``; or ``hold`` with ``flight.land = false``.

The transport's reference (:mod:`~groundstation.flight.transport`) is planned again at
the transport's start from the measured formation, in a worker thread while the loop
holds the vehicles there; one that cannot be planned there ends the flight (``policy.abort_action``)
before the transport starts. The controller's time restarts at 0 with it. Under
``step`` the older ``[[target.waypoints]]`` are flown as holds, each until reached.

While waiting, every 20 ms, :meth:`PhaseSequencer.check` turns an operator stop,
a failed or policy-stopped control loop, a disconnected vehicle, and what the
station's own checks find (:mod:`~groundstation.flight.vehicle_watch`: a vehicle that
disarmed, landed or left OFFBOARD without being told to, implausible telemetry, a
degraded link) into :class:`StopFlight`. :meth:`PhaseSequencer.end_safely`
then sends both vehicles to the stop's action (land or hold) while the loop still
streams, so no vehicle is ever left in offboard without setpoints. A stop of kind
``resume`` (a lost link, ``policy.stale_telemetry = "resume"``) is recovered from
where it is noticed (:mod:`~groundstation.flight.recovery`) and the phase goes on.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Awaitable, Callable, Sequence
from typing import Any, Protocol, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from groundstation.core.controllers import Controller
from groundstation.core.references import Hold, PlannedReference, Reference
from groundstation.errors import MissionError, TwinLiftError
from groundstation.flight.config import AbortAction, FlightConfig, PolicyAction, TakeoffMode
from groundstation.flight.loop import TickResult
from groundstation.flight.phases import EventKind, FlightState, Phase, StopFlight
from groundstation.flight.plausibility import Implausible
from groundstation.flight.preflight import EventLog, PreflightReport
from groundstation.flight.recovery import recover
from groundstation.flight.transport import PreparedTransport, ReferencePlanner, TransportPlan
from groundstation.flight.vehicle_link import (
    LandedState,
    StateSample,
    VehicleLinkError,
    VehicleStatus,
)
from groundstation.flight.vehicle_watch import Expectations, VehicleWatch
from groundstation.missions import Mission
from twinlift.px4 import FlightMode

__all__ = [
    "StopFlight",
    "FlightVehicle",
    "FlightLoop",
    "LoopFactory",
    "LoopTask",
    "PhaseSequencer",
]

Vec = NDArray[np.float64]

#: How long both vehicles may take to leave OFFBOARD once commanded (modes come with the 1 Hz
#: heartbeat), while the loop keeps streaming.
LEAVE_OFFBOARD_S = 2.5
#: Longest the transport's reference may take to plan (and design) at the transport's start.
PLAN_TIMEOUT_S = 30.0


class FlightVehicle(Protocol):
    """What the sequencer needs of a vehicle link (a :class:`~.vehicle_link.VehicleLink`)."""

    @property
    def index(self) -> int: ...

    @property
    def status(self) -> VehicleStatus: ...

    @property
    def state(self) -> StateSample | None: ...

    @property
    def implausible(self) -> Sequence[Implausible]: ...

    async def arm(self) -> None: ...

    async def disarm(self) -> None: ...

    async def takeoff(self, altitude_amsl_m: float) -> None: ...

    async def set_mode(self, mode: FlightMode) -> None: ...

    async def land(self) -> None: ...

    async def hold(self) -> None: ...


class FlightLoop(Protocol):
    """What the sequencer needs of the control loop (a :class:`~.loop.ControlLoop`)."""

    phase: str
    enforce_limits: bool

    def set_target(self, xi1_d: ArrayLike, xi2_d: ArrayLike) -> None: ...

    def set_reference(self, reference: Reference) -> None: ...

    def restart(
        self,
        t_mono: float | None = None,
        *,
        controller: Controller | None = None,
        reference: Reference | None = None,
    ) -> float: ...

    async def run(
        self,
        *,
        until: Callable[[TickResult], bool] | None = None,
        duration_s: float | None = None,
    ) -> TickResult | None: ...


#: Builds the control loop once preflight has passed (it flies preflight's thrust models).
LoopFactory = Callable[[PreflightReport], FlightLoop]
_T = TypeVar("_T")


async def _off_loop(
    wait: Callable[[Callable[[], bool], float, str], Awaitable[Any]],
    work: Awaitable[_T],
    what: str,
) -> _T:
    """``work`` (a worker's), waited for by ``wait`` (stop requests and checks served)."""
    task = asyncio.ensure_future(work)
    try:
        await wait(task.done, PLAN_TIMEOUT_S, what)
        return task.result()
    finally:
        if not task.done():
            task.cancel()  # (the worker finishes on its own; its result is dropped)


def _vec(x: ArrayLike) -> list[float]:
    return [float(v) for v in np.asarray(x, dtype=float).ravel()]


def _position(v: FlightVehicle) -> Vec:
    s = v.state
    if s is None:  # preflight waited for telemetry: only a lost link gets here
        raise VehicleLinkError(f"vehicle {v.index + 1}: no position telemetry")
    return s.position


async def _ramp(
    seq: PhaseSequencer, loop: FlightLoop, a: tuple[Vec, Vec], b: tuple[Vec, Vec]
) -> None:
    """Move the target from formation ``a`` to ``b`` at the climb speed, then hold ``b``."""
    fl = seq.config.flight
    a1, a2 = a
    b1, b2 = b
    dist = max(float(np.linalg.norm(b1 - a1)), float(np.linalg.norm(b2 - a2)))
    dur = max(dist / fl.climb_speed_mps, 0.1)
    t0 = time.monotonic()
    while True:
        t0 += await seq._checked()
        s = min(1.0, (time.monotonic() - t0) / dur)
        loop.set_target(a1 + s * (b1 - a1), a2 + s * (b2 - a2))
        if s >= 1.0:
            return
        if time.monotonic() - t0 > fl.takeoff_timeout_s:
            raise StopFlight(
                PolicyAction.ABORT, seq.config.policy.abort_action, "climb took too long"
            )
        await asyncio.sleep(0.05)


class LoopTask:
    """The control loop running as a task until stopped; says why it ended."""

    def __init__(self, loop: FlightLoop) -> None:
        self.loop = loop
        self._stop = False
        self._task: asyncio.Task[TickResult | None] = asyncio.create_task(
            loop.run(until=lambda _r: self._stop), name="control-loop"
        )

    @property
    def alive(self) -> bool:
        """Whether the loop still ticks."""
        return not self._task.done()

    def verdict(self, abort_action: AbortAction) -> StopFlight | None:
        """Why the flight must stop because of the loop (failed, policy), None while fine."""
        task = self._task
        if not task.done() or task.cancelled():
            return None
        exc = task.exception()
        if exc is not None:
            return StopFlight(PolicyAction.ABORT, abort_action, f"control loop failed: {exc!r}")
        res = task.result()
        if res is None or res.decision.action is PolicyAction.CONTINUE:
            return None
        reason = f"policy: {res.decision.reason}"
        if res.decision.action is PolicyAction.HOVER:
            return StopFlight(PolicyAction.HOVER, AbortAction.HOLD, reason)
        if res.decision.action is PolicyAction.RESUME:
            return StopFlight(PolicyAction.RESUME, AbortAction.HOLD, reason)
        return StopFlight(PolicyAction.ABORT, abort_action, reason)

    async def stop(self, timeout_s: float = 1.0) -> None:
        """Let the loop finish its tick and end (cancelled after ``timeout_s``)."""
        self._stop = True
        with contextlib.suppress(Exception, asyncio.CancelledError):
            await asyncio.wait_for(asyncio.shield(self._task), timeout_s)
        if not self._task.done():
            self._task.cancel()


class PhaseSequencer:
    """Flies the phases after preflight (see the module docstring).

    Parameters
    ----------
    mission, config
        The mission (start, target, waypoints, duration) and the flight tables.
    vehicles
        Both vehicle links.
    log
        The flight's event log.
    state
        The flight's shared state (phase, stop requests).
    make_loop
        Builds the control loop when offboard starts.
    transport
        Plans the transport's reference (default: the mission's kind, ``[limits]``'s fence).
    watch
        The station's own checks of both vehicles (default: with the mission's policy).
    planner
        Plans and designs off the loop (:class:`ReferencePlanner`; default: in a thread).
    """

    def __init__(
        self,
        mission: Mission,
        config: FlightConfig,
        vehicles: Sequence[FlightVehicle],
        log: EventLog,
        state: FlightState,
        make_loop: LoopFactory,
        *,
        transport: TransportPlan | None = None,
        watch: VehicleWatch | None = None,
        planner: ReferencePlanner | None = None,
    ) -> None:
        self.mission = mission
        self.config = config
        self.transport = transport or TransportPlan.for_flight(mission, config)
        self.planner = planner or ReferencePlanner(processes=False)
        #: The reference the transport flies (once planned at its start).
        self.reference: PlannedReference | None = None
        self.vehicles = list(vehicles)
        self.log = log
        self.state = state
        self.make_loop = make_loop
        self.loop: FlightLoop | None = None
        #: Monotonic time of the transport's start (time zero of Table I).
        self.transport_t0: float | None = None
        #: When :attr:`reference` started, and when the transport ends (a resume re-plans both).
        self.reference_t0 = self.transport_end = 0.0
        self._loop_task: LoopTask | None = None
        self.watch = watch or VehicleWatch(config.policy)
        self._recovering = False

    # -- phases and checks --------------------------------------------------------------------

    def enter(self, phase: Phase, **fields: Any) -> None:
        """Enter ``phase``: the loop logs it from now on, and a phase event says so."""
        prev, self.state.phase = self.state.phase, phase
        self.state.phases.append(phase)
        if self.loop is not None:
            self.loop.phase = phase
        self.log.event(EventKind.PHASE, previous_phase=prev, **fields)

    @property
    def expect(self) -> Expectations:
        """What the station has told both vehicles to be (the watch holds them to it)."""
        return self.watch.expect

    def event(self, kind: str, **fields: Any) -> None:
        """A mission event."""
        self.log.event(kind, **fields)

    def check(self) -> None:
        """Raise :class:`StopFlight` if the operator, the loop or a vehicle ends the flight."""
        abort_action = self.config.policy.abort_action
        if self.state.stop_requested:
            raise StopFlight(PolicyAction.ABORT, abort_action, self.state.stop_requested)
        verdict = self._loop_task.verdict(abort_action) if self._loop_task else None
        if verdict is not None:
            raise verdict
        for v in self.vehicles:
            if not v.status.connected:
                raise StopFlight(
                    PolicyAction.ABORT, abort_action, f"vehicle {v.index + 1} disconnected"
                )
        watched = self.watch.check(self.vehicles, time.monotonic())
        if watched is not None:
            raise StopFlight(watched.kind, watched.action, watched.reason)

    async def _checked(self) -> float:
        """:meth:`check`; a stop of kind ``resume`` is recovered from here (the seconds it took).

        Inside a recovery, or when it fails, the stop ends the flight as it says.
        """
        try:
            self.check()
            return 0.0
        except StopFlight as stop:
            if stop.kind is not PolicyAction.RESUME:
                raise
            if self._recovering:
                raise StopFlight(PolicyAction.HOVER, AbortAction.HOLD, stop.reason) from None
            self._recovering = True
            try:
                return await recover(self, stop.reason)
            finally:
                self._recovering = False

    async def wait(self, predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
        """Wait for ``predicate``, checking every 20 ms; :class:`StopFlight` on a timeout."""
        deadline = time.monotonic() + timeout_s
        while True:
            # Time spent recovering from a lost link does not count against the wait.
            deadline += await self._checked()
            if predicate():
                return
            if time.monotonic() > deadline:
                raise StopFlight(
                    PolicyAction.ABORT,
                    self.config.policy.abort_action,
                    f"{what}: not within {timeout_s:g} s",
                )
            await asyncio.sleep(0.02)

    async def _both(self, command: Callable[[FlightVehicle], Awaitable[None]]) -> None:
        results = await asyncio.gather(*(command(v) for v in self.vehicles), return_exceptions=True)
        errors = [r for r in results if isinstance(r, BaseException)]
        if errors:
            raise errors[0]

    def _reached(self, xi1: ArrayLike, xi2: ArrayLike, tol: float) -> bool:
        p1, p2 = (_position(v) for v in self.vehicles)
        e1, e2 = p1 - np.asarray(xi1, dtype=float), p2 - np.asarray(xi2, dtype=float)
        return bool(np.linalg.norm(e1) <= tol and np.linalg.norm(e2) <= tol)

    def _modes(self) -> list[str]:
        return [v.status.flight_mode.name for v in self.vehicles]

    # -- the control loop ---------------------------------------------------------------------

    async def _start_loop(self, preflight: PreflightReport, xi1_d: Vec, xi2_d: Vec) -> FlightLoop:
        # Its first controller designed off the loop (antiswing's first design in the loop
        # stalled it 0.4 s on a loaded machine: stale swing samples).
        work = self.planner.holding(self.transport, np.concatenate([xi1_d, xi2_d]))
        held = await _off_loop(self.wait, work, "the first design")
        loop = self.make_loop(preflight)
        loop.phase = self.state.phase
        if held is not None:
            loop.restart(controller=held, reference=Hold(xi1_d, xi2_d))
        else:
            loop.set_target(xi1_d, xi2_d)
        self.loop = loop
        self._loop_task = LoopTask(loop)
        return loop

    async def _stop_loop(self) -> None:
        if self._loop_task is not None:
            await self._loop_task.stop()

    async def stop_loop(self) -> None:
        """Stop the control loop's task and forget why it ended (the recovery restarts it)."""
        await self._stop_loop()
        self._loop_task = None

    def restart_loop(self) -> None:
        """Run the control loop again (after a recovery)."""
        assert self.loop is not None
        self._loop_task = LoopTask(self.loop)

    async def ramp(self, a: tuple[Vec, Vec], b: tuple[Vec, Vec]) -> None:
        """:func:`_ramp` on the flight's loop."""
        assert self.loop is not None
        await _ramp(self, self.loop, a, b)

    # -- the flight ---------------------------------------------------------------------------

    async def fly(self, preflight: PreflightReport) -> None:
        """Fly from ``arm`` to the end (:class:`StopFlight` when it must end early)."""
        m, fl = self.mission, self.config.flight
        xi1_0, xi2_0 = np.asarray(m.start.xi1, float), np.asarray(m.start.xi2, float)
        # Decided in preflight from both landed states and the mission (never guessed here).
        on_ground = bool(preflight.on_ground)
        self.enter(Phase.ARM)
        self.watch.reset_seen(self.vehicles)
        if not all(v.status.armed for v in self.vehicles):
            await self._both(lambda v: v.arm())
            await self.wait(lambda: all(v.status.armed for v in self.vehicles), 5.0, "arming")
        self.expect.armed = True
        self.expect.airborne = not on_ground
        if on_ground and fl.takeoff is TakeoffMode.AUTOPILOT:
            self.enter(Phase.TAKEOFF, target_xi1=_vec(xi1_0), target_xi2=_vec(xi2_0))
            alt = (float(xi1_0[2]), float(xi2_0[2]))
            # NAV_TAKEOFF's param7 is AMSL; ENU z = 0 sits at flight.origin_alt_m.
            await asyncio.gather(
                *(v.takeoff(alt[v.index] + fl.origin_alt_m) for v in self.vehicles)
            )
            await self.wait(
                lambda: all(_position(v)[2] > alt[v.index] - 0.15 for v in self.vehicles),
                fl.takeoff_timeout_s,
                "autopilot takeoff",
            )
            self.expect.airborne = True
        # Offboard starts by holding where the vehicles are (on the ground, after the
        # autopilot's takeoff, or in hover), then the target ramps to the start formation at
        # flight.climb_speed_mps: never a step the controller would answer with a jerk.
        hold1, hold2 = (_position(v).copy() for v in self.vehicles)
        self.enter(Phase.OFFBOARD, target_xi1=_vec(hold1), target_xi2=_vec(hold2))
        loop = await self._start_loop(preflight, hold1, hold2)
        if on_ground:
            # On the ground the cargo rests: limits on swing do not apply yet.
            loop.enforce_limits = False
        t_warm = time.monotonic() + fl.offboard_warmup_s
        await self.wait(lambda: time.monotonic() >= t_warm, fl.offboard_warmup_s + 1.0, "warm-up")
        await self._both(lambda v: v.set_mode(FlightMode.OFFBOARD))
        await self.wait(
            lambda: all(v.status.in_offboard for v in self.vehicles), 3.0, "OFFBOARD mode"
        )
        self.expect.offboard = True
        if on_ground and fl.takeoff is TakeoffMode.OFFBOARD:
            self.enter(Phase.TAKEOFF, target_xi1=_vec(xi1_0), target_xi2=_vec(xi2_0))
        await _ramp(self, loop, (hold1, hold2), (xi1_0, xi2_0))
        loop.enforce_limits = True
        # A hover start may begin off the start formation: get there before the clock starts.
        await self.wait(
            lambda: self._reached(xi1_0, xi2_0, fl.waypoint_tolerance_m),
            fl.takeoff_timeout_s,
            "initial formation",
        )
        self.expect.airborne = True
        await self._transport(loop)
        if fl.land:
            await self._land()
        else:
            self.enter(Phase.HOLD)
            await self._leave_offboard(AbortAction.HOLD)

    async def plan_transport(self, start: Vec) -> PreparedTransport:
        """The transport's reference from ``start`` (:attr:`planner`; the loop holds meanwhile).

        :class:`StopFlight` (``policy.abort_action``) if it cannot be planned there.
        """
        try:
            work = self.planner.prepare(self.transport, start)
            return await _off_loop(self.wait, work, "planning the transport's reference")
        except MissionError as e:
            raise StopFlight(
                PolicyAction.ABORT, self.config.policy.abort_action, f"reference: {e}"
            ) from e

    async def _transport(self, loop: FlightLoop) -> None:
        """Transport (time zero of Table I, a fresh controller as offline), then hover."""
        m, fl = self.mission, self.config.flight
        start = np.concatenate([_position(v) for v in self.vehicles])
        # Held where they are while the reference is planned from there (up to a few
        # seconds): at the transport's start they are where it begins, not where they drifted.
        loop.set_target(start[:3], start[3:])
        prepared = await self.plan_transport(start)
        planned = self.reference = prepared.reference
        # Nothing awaits from here to the phase event: the next tick flies the reference at
        # t = 0 with the fresh controller prepared for it.
        self.transport_t0 = t0 = loop.restart(controller=prepared.controller, reference=planned)
        self.reference_t0, self.transport_end = t0, t0 + m.duration_s
        tx1, tx2 = np.asarray(m.target.xi1, float), np.asarray(m.target.xi2, float)
        self.enter(
            Phase.TRANSPORT,
            target_xi1=_vec(tx1),
            target_xi2=_vec(tx2),
            reference=self.transport.describe(planned, start),
        )
        t_end, holds = self.transport_end, self.transport.holds
        for k, (w1, w2) in enumerate(holds):
            loop.set_target(w1, w2)
            self.log.event(
                EventKind.WAYPOINT,
                message=f"waypoint {k + 1}",
                target_xi1=_vec(w1),
                target_xi2=_vec(w2),
            )
            await self.wait(
                self._reached_fn(w1, w2, fl.waypoint_tolerance_m),
                max(1.0, t_end - time.monotonic()),
                f"waypoint {k + 1}",
            )
        if holds:
            loop.set_target(tx1, tx2)
        await self.wait(
            lambda: time.monotonic() >= self.transport_end,
            m.duration_s + planned.end_time + 1.0,  # a resume may re-plan the reference once
            "transport",
        )
        self.enter(Phase.HOVER, target_xi1=_vec(tx1), target_xi2=_vec(tx2))
        t_hover = time.monotonic() + fl.hover_s
        await self.wait(lambda: time.monotonic() >= t_hover, fl.hover_s + 1.0, "hover")
        settled = self._reached(tx1, tx2, fl.settle_tolerance_m)
        self.log.event(
            EventKind.INFO,
            message=f"target {'reached' if settled else 'NOT reached'} "
            f"within {fl.settle_tolerance_m} m",
        )

    def _reached_fn(self, xi1: ArrayLike, xi2: ArrayLike, tol: float) -> Callable[[], bool]:
        return lambda: self._reached(xi1, xi2, tol)

    async def _land(self) -> None:
        self.enter(Phase.LAND)
        await self._leave_offboard(AbortAction.LAND)
        await self.wait(
            lambda: all(v.status.on_ground for v in self.vehicles),
            self.config.flight.land_timeout_s,
            "landing",
        )
        self.enter(Phase.DISARM)
        if any(v.status.armed for v in self.vehicles):
            with contextlib.suppress(TwinLiftError):
                await self._both(lambda v: v.disarm())
            with contextlib.suppress(StopFlight):
                await self.wait(
                    lambda: not any(v.status.armed for v in self.vehicles), 5.0, "disarm"
                )

    # -- ending ---------------------------------------------------------------------------------

    async def _leave_offboard(self, action: AbortAction) -> None:
        """Command ``action`` (land | hold) to both while the loop still streams, then stop it."""
        mode = FlightMode.LAND if action is AbortAction.LAND else FlightMode.HOLD
        self.expect.released()
        errors: list[BaseException] = []
        for attempt in range(2):
            results = await asyncio.gather(
                *((v.land() if action is AbortAction.LAND else v.hold()) for v in self.vehicles),
                return_exceptions=True,
            )
            errors = [r for r in results if isinstance(r, BaseException)]
            if not errors:
                break
            self.log.event(
                EventKind.FAULT,
                reason=f"{mode.name} command failed (attempt {attempt + 1}): {errors[0]}",
            )
        # Modes come with the heartbeat (1 Hz): keep streaming until both have left offboard.
        deadline = time.monotonic() + LEAVE_OFFBOARD_S
        while time.monotonic() < deadline:
            if not any(v.status.in_offboard for v in self.vehicles):
                break
            await asyncio.sleep(0.02)
        await self._stop_loop()
        self.log.event(EventKind.INFO, message=f"{mode.name} commanded; modes now {self._modes()}")
        if errors:
            raise VehicleLinkError(f"{mode.name} not acknowledged by every vehicle: {errors[0]}")

    async def end_safely(self, stop: StopFlight) -> None:
        """End an interrupted flight: both vehicles to ``stop.action``.

        The loop keeps streaming while the command goes out if it still runs (operator
        stop, fault elsewhere). If the policy or a failure stopped it, the command goes
        out at once: until it lands the autopilot holds the last setpoint for at most
        its offboard-loss timeout, then fails safe on its own.
        """
        aborting = stop.kind is PolicyAction.ABORT
        self.log.event(EventKind.ABORT if aborting else EventKind.POLICY, reason=stop.reason)
        in_offboard = any(v.status.in_offboard for v in self.vehicles)
        airborne = any(
            v.status.landed_state not in (LandedState.ON_GROUND, LandedState.UNKNOWN)
            for v in self.vehicles
        )
        loop_alive = self._loop_task is not None and self._loop_task.alive
        if in_offboard or airborne or loop_alive:
            prev = self.state.phase
            self.enter(Phase.ABORT if aborting else Phase.HOVER_HOLD, reason=stop.reason)
            try:
                await self._leave_offboard(stop.action)
            except Exception as e:  # noqa: BLE001 - the autopilot's own failsafe remains
                self.log.event(EventKind.FAULT, reason=f"while ending the flight after {prev}: {e}")
        elif any(v.status.armed for v in self.vehicles):
            # Stopped on the ground after arming: disarm rather than leave motors spinning.
            try:
                await self._both(lambda v: v.disarm())
            except Exception as e:  # noqa: BLE001 - PX4 auto-disarms on the ground
                self.log.event(EventKind.FAULT, reason=f"disarm after stop: {e}")
        await self._stop_loop()
