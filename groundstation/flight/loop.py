"""The ground station's control loop: one tick per deadline, one setpoint per vehicle and tick.

One tick: take the freshest sample of every input (both vehicles' position,
velocity and attitude, the swing angle) and its age, judge the inputs and the
flight envelope (:mod:`~groundstation.flight.judgement`), run the controller,
turn its two thrust vectors into attitude + thrust setpoints, send one
SET_ATTITUDE_TARGET per vehicle and record the tick
(:mod:`~groundstation.flight.tick_messages`). The loop never re-sends anything
on its own: no tick, no setpoint, so a stalled ground station ends in the
vehicles' failsafe.

The ticks follow a deadline grid (:mod:`~groundstation.flight.schedule`) started
just after the inputs usually arrive and nudged to follow their phase; locked to the
inputs (``lock``, :mod:`~groundstation.flight.lock`), a tick runs as soon as their
samples of the period are in, the grid being the safety net, and with ``predict``
each input is carried to the tick's time.

Stale inputs: a sample is stale once older than its limit, and the policy's
grace counts from that moment (sample time + limit). Only swing samples of
quality ``ok`` are fresh; a stale swing input feeds the last ``ok`` angle with
a zero rate, never a frozen rate.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from groundstation.core.controllers.base import Controller, SystemState
from groundstation.core.references import Hold, Reference
from groundstation.core.setpoint import Setpoint, SetpointLimits, ThrustModel, formation_setpoints
from groundstation.flight import tick_messages
from groundstation.flight.config import LimitsConfig, PolicyAction, PolicyConfig
from groundstation.flight.judgement import (
    InputJudgement,
    PolicyDecision,
    PolicyTracker,
    check_limits,
    judge_inputs,
    stale_since,
)
from groundstation.flight.lock import MIN_SPACING, InputLock, lock_slack, predict_inputs
from groundstation.flight.schedule import (
    MAX_PHASE_NUDGE_S,
    PHASE_DEADBAND_S,
    DeadlineSchedule,
    TickTiming,
    aligned_start,
    reduce_timer_slack,
    sleep_until,
)
from groundstation.flight.swing_link import SwingReading
from groundstation.flight.vehicle_link import AttitudeSample, StateSample
from groundstation.flightlog import schema as logschema

__all__ = [
    "VehicleLike",
    "SwingLike",
    "LoopStats",
    "TickResult",
    "ControlLoop",
    "RecordFn",
]

Vec = NDArray[np.float64]

#: ``record(topic, message)``: where the loop's messages go (the flight's log pump).
RecordFn = Callable[[str, Mapping[str, Any]], None]

_STALE_GROUPS = {
    "telemetry1": ("telemetry1", "attitude1"),
    "telemetry2": ("telemetry2", "attitude2"),
    "swing": ("swing",),
}
_TELEMETRY_INPUTS = ("telemetry1", "telemetry2", "attitude1", "attitude2")


class VehicleLike(Protocol):
    """What the loop needs of a vehicle link (a :class:`~.vehicle_link.VehicleLink`)."""

    @property
    def state(self) -> StateSample | None:
        """Freshest position/velocity sample (ENU), None before the first."""
        ...

    @property
    def attitude(self) -> AttitudeSample | None:
        """Freshest attitude sample (FLU -> ENU), None before the first."""
        ...

    @property
    def arrivals(self) -> Sequence[float]:
        """Receive times of the latest position samples (the loop aligns its ticks to them)."""
        ...

    def send_attitude_target(
        self, q_enu_flu: Sequence[float] | Vec, thrust: float, stamp_s: float = 0.0
    ) -> float:
        """Send one setpoint now (``stamp_s``: source time of its state); when it left."""
        ...


class SwingLike(Protocol):
    """What the loop needs of the swing link (a :class:`~.swing_link.SwingLink`)."""

    @property
    def latest(self) -> SwingReading | None:
        """Newest sample of any quality."""
        ...

    @property
    def latest_ok(self) -> SwingReading | None:
        """Newest sample of quality ``ok``: the only kind fed as fresh."""
        ...

    @property
    def arrivals(self) -> Sequence[float]:
        """Receive times of the latest samples."""
        ...


@dataclass
class LoopStats:
    """Cumulative loop health, shown live and logged."""

    phase_shift_s: float = 0.0  #: total shift of the schedule by phase alignment
    ticks: int = 0
    missed_deadlines: int = 0
    stale: dict[str, int] = field(
        default_factory=lambda: {"telemetry1": 0, "telemetry2": 0, "swing": 0}
    )
    saturations: int = 0
    #: Longest stall: wake minus the deadline a tick was originally due at, s.
    max_lateness_s: float = 0.0
    #: Ticks whose newest swing sample was not "ok" (degraded, uncalibrated): fed as stale.
    swing_not_ok: int = 0
    #: Ticks after missed deadlines: the controller's step spanned several periods.
    long_dt_ticks: int = 0
    last_latency_s: float = math.nan
    last_ages: dict[str, float] = field(default_factory=dict)
    #: Ticks run on the locked inputs' arrival, and at the deadline (an input late).
    locked_ticks: int = 0
    deadline_ticks: int = 0


@dataclass(frozen=True)
class TickResult:
    """What one tick did."""

    timing: TickTiming
    state: SystemState | None
    setpoints: tuple[Setpoint, Setpoint] | None
    decision: PolicyDecision
    sent_at: tuple[float, float] | None
    latency_s: float


class ControlLoop:
    """Deadline-scheduled control of both vehicles.

    Parameters
    ----------
    vehicles
        The two vehicle links (quadrotor 1, quadrotor 2).
    swing
        The swing link.
    controller
        Any :class:`groundstation.core.controllers.Controller`.
    thrust_models, setpoint_limits
        Per vehicle: thrust curve and setpoint limits for ``thrust_to_setpoint``.
    yaw_enu
        Commanded yaw per vehicle, ENU, rad.
    limits, policy
        The mission's ``[limits]`` and ``[policy]``.
    rate_hz
        Control rate.
    record
        ``record(topic, message)`` for the flight log, or None.
    controller_name
        Name logged with each output (default: the controller's own).
    lock, predict
        The mission's ``[control] lock`` and ``predict`` (:mod:`~groundstation.flight.lock`).

    Attributes
    ----------
    phase
        The flight's phase, logged with every tick (the sequencer sets it).
    enforce_limits
        Judge the envelope (off on the ground, where the cargo rests).
    last
        The latest tick's result (the live view shows it).
    """

    def __init__(
        self,
        vehicles: Sequence[VehicleLike],
        swing: SwingLike,
        controller: Controller,
        *,
        thrust_models: Sequence[ThrustModel],
        setpoint_limits: Sequence[SetpointLimits],
        yaw_enu: Sequence[float],
        limits: LimitsConfig,
        policy: PolicyConfig,
        rate_hz: float = 100.0,
        record: RecordFn | None = None,
        controller_name: str = "",
        lock: str = "none",
        predict: bool = False,
    ) -> None:
        v1, v2 = vehicles
        self.vehicles: tuple[VehicleLike, VehicleLike] = (v1, v2)
        self.swing = swing
        self.controller = controller
        self.controller_name = controller_name or controller.name
        self.thrust_models = list(thrust_models)
        self.setpoint_limits = list(setpoint_limits)
        self.yaw_enu = [float(y) for y in yaw_enu]
        self.limits = limits
        self.policy = PolicyTracker(policy)
        self.rate_hz = float(rate_hz)
        self.period = 1.0 / self.rate_hz
        self.record = record
        self.stats = LoopStats()
        self.phase = "idle"
        self.reference: Reference | None = None
        #: The formation the reference asks for at the latest tick.
        self.target: tuple[Vec, Vec] | None = None
        self.t_mission0 = time.monotonic()
        self.last: TickResult | None = None
        self._last_swing = (0.0, 0.0)
        self._last_t: float | None = None
        self._last_dt = math.nan
        self._prediction: dict[str, float] | None = None
        self.enforce_limits = True
        #: Start the schedule just after the inputs usually arrive (see ``aligned_start``).
        self.align = True
        self.lock = InputLock(lock, (v1, v2, swing))
        notify = self.lock.notifier()
        for link in (v1, v2, swing):
            if self.lock.enabled and hasattr(link, "on_sample"):
                link.on_sample = notify
        self.predict = bool(predict)
        self._locked = False
        self._last_wake: float | None = None

    def restart_clock(self, t_mono: float | None = None) -> None:
        """Make ``t_mono`` (now) time zero of the controller (a fresh controller's start)."""
        self.t_mission0 = time.monotonic() if t_mono is None else t_mono
        self._last_t = None

    def restart(
        self,
        t_mono: float | None = None,
        *,
        controller: Controller | None = None,
        reference: Reference | None = None,
    ) -> float:
        """A fresh controller whose time zero is ``t_mono`` (now); returns that time.

        The transport starts so, as the offline simulation does. Without ``controller``
        the loop's own is reset (estimates and integrators forgotten) and, if given, set
        to ``reference``; with it, ``controller`` takes over: a fresh one already following
        ``reference``, its gain designs made off the loop, so nothing slow runs here.
        """
        if controller is None:
            self.controller.reset()
        elif reference is None:
            raise ValueError("a controller taking over needs the reference it follows")
        else:
            self.controller = controller
        self.restart_clock(t_mono)
        if reference is not None:
            if controller is None:
                self.controller.set_reference(reference)
            self._follow(reference)
        return self.t_mission0

    def set_target(self, xi1_d: ArrayLike, xi2_d: ArrayLike) -> None:
        """Hold the formation ``(xi1_d, xi2_d)`` (waypoints, takeoff, landing)."""
        self.set_reference(Hold(xi1_d, xi2_d))

    def set_reference(self, reference: Reference) -> None:
        """Have the controller follow ``reference`` (controller time: :meth:`restart_clock`)."""
        self.controller.set_reference(reference)
        self._follow(reference)

    def _follow(self, reference: Reference) -> None:
        self.reference = reference
        now = reference.sample(0.0 if self._last_t is None else self._last_t)
        self.target = (now.xi1_d, now.xi2_d)

    # -- one tick ---------------------------------------------------------------------------

    def step(self, timing: TickTiming) -> TickResult:
        """Run one control tick now (synchronous: nothing awaits between input and send)."""
        result = self._step(timing)
        self.last = result
        return result

    def _step(self, timing: TickTiming) -> TickResult:
        now = timing.wake
        v1, v2 = self.vehicles
        s1, s2 = v1.state, v2.state
        a1, a2 = v1.attitude, v2.attitude
        newest_swing = self.swing.latest
        # Only "ok" samples are fresh: a degraded or uncalibrated one keeps the age of the
        # last ok sample, so a sensor reporting only bad samples goes stale like a dead one.
        sw = self.swing.latest_ok
        tel_age = self.limits.telemetry_max_age_s
        sample_times = {
            "telemetry1": None if s1 is None else s1.t_mono,
            "telemetry2": None if s2 is None else s2.t_mono,
            "attitude1": None if a1 is None else a1.t_mono,
            "attitude2": None if a2 is None else a2.t_mono,
            "swing": None if sw is None else sw.t_mono,
        }
        max_ages = {
            "telemetry1": tel_age,
            "telemetry2": tel_age,
            "attitude1": tel_age,
            "attitude2": tel_age,
            "swing": self.limits.swing_max_age_s,
        }
        judged = judge_inputs(now, sample_times, max_ages)
        st = self.stats
        st.ticks += 1
        st.missed_deadlines += timing.missed
        st.max_lateness_s = max(st.max_lateness_s, timing.stall_s)
        st.last_ages = judged.ages
        if newest_swing is not None and newest_swing is not sw:
            st.swing_not_ok += 1
        for key, names in _STALE_GROUPS.items():
            if any(n in judged.stale for n in names):
                st.stale[key] += 1
        tel_since = stale_since(now, _TELEMETRY_INPUTS, sample_times, max_ages, judged)
        swing_since = stale_since(now, ("swing",), sample_times, max_ages, judged)
        t = now - self.t_mission0
        # The controller integrates over the time since its previous step: after missed
        # deadlines that is several periods. Counted and recorded (controllers clamp it).
        dt = t - self._last_t if self._last_t is not None else self.period
        self._last_dt = dt
        if timing.missed > 0:
            st.long_dt_ticks += 1

        if s1 is None or s2 is None or a1 is None or a2 is None:
            # Without positions there is nothing to control: the policy decides.
            decision = self.policy.decide(
                now,
                stale_telemetry_since=now if tel_since is None else tel_since,
                stale_swing_since=swing_since,
                saturated=False,
                stall_s=timing.stall_s,
            )
            self._record_timing(timing, judged, math.nan, math.nan)
            return TickResult(timing, None, None, decision, None, math.nan)

        if swing_since is None and sw is not None:
            self._last_swing = (sw.sample.swing_angle, sw.sample.swing_rate)
        elif sw is not None:
            # Stale swing input: the last ok angle, but never a frozen nonzero rate.
            self._last_swing = (sw.sample.swing_angle, 0.0)
        else:
            self._last_swing = (self._last_swing[0], 0.0)
        swing_angle, swing_rate = self._last_swing
        xi1, xi2 = s1.position, s2.position
        self._prediction = None
        if self.predict:
            p = predict_inputs(
                now,
                ((xi1, s1.velocity, s1.t_mono), (xi2, s2.velocity, s2.t_mono)),
                None if sw is None else (swing_angle, swing_rate, sw.t_mono),
                max_s=tel_age,
                fresh=(
                    "telemetry1" not in judged.stale,
                    "telemetry2" not in judged.stale,
                    swing_since is None and sw is not None,
                ),
            )
            (xi1, xi2), self._prediction = p.positions, p.amounts
            if sw is not None:
                swing_angle = p.swing_angle
        state = SystemState(xi1, xi2, s1.velocity, s2.velocity, swing_angle, swing_rate)
        limit_reasons = (
            check_limits(
                (s1.position, s2.position), (a1.q_enu_flu, a2.q_enu_flu), swing_angle, self.limits
            )
            if self.enforce_limits
            else []
        )

        if self.reference is not None:
            ref = self.reference.sample(t)
            self.target = (ref.xi1_d, ref.xi2_d)
        out = self.controller.step(t, state)
        self._last_t = t
        sp1, sp2 = formation_setpoints(
            out.thrust_vectors,
            (a1.q_enu_flu, a2.q_enu_flu),
            self.yaw_enu,
            self.thrust_models,
            self.setpoint_limits,
        )
        saturated = (
            sp1.tilt_saturated or sp1.thrust_saturated or sp2.tilt_saturated or sp2.thrust_saturated
        )
        st.saturations += int(saturated)
        decision = self.policy.decide(
            now,
            stale_telemetry_since=tel_since,
            stale_swing_since=swing_since,
            saturated=saturated,
            stall_s=timing.stall_s,
            limit_reasons=limit_reasons,
        )
        sent_at = None
        latency = math.nan
        if decision.action is PolicyAction.CONTINUE:
            # Sent back to back: the two vehicles see the same tick.
            t1 = v1.send_attitude_target(sp1.q_enu_flu, sp1.thrust, a1.t_source_s)
            t2 = v2.send_attitude_target(sp2.q_enu_flu, sp2.thrust, a2.t_source_s)
            sent_at = (t1, t2)
            newest = max(s1.t_mono, s2.t_mono, a1.t_mono, a2.t_mono, sw.t_mono if sw else -math.inf)
            latency = t2 - newest
            st.last_latency_s = latency
        if self.record is not None:
            self.record(
                logschema.CONTROL_INPUT_TOPIC,
                tick_messages.control_input(t, timing.tick, self.phase, state, self.target),
            )
            self.record(
                logschema.CONTROL_OUTPUT_TOPIC,
                tick_messages.control_output(
                    t,
                    timing.tick,
                    self.controller_name,
                    out,
                    (sp1, sp2),
                    self.yaw_enu,
                    saturated=saturated,
                    sent=sent_at is not None,
                ),
            )
            compute = (sent_at[1] if sent_at else time.monotonic()) - timing.wake
            self._record_timing(timing, judged, compute, latency)
        return TickResult(timing, state, (sp1, sp2), decision, sent_at, latency)

    def _record_timing(
        self, timing: TickTiming, judged: InputJudgement, compute: float, latency: float
    ) -> None:
        if self.record is None:
            return
        msg = tick_messages.control_timing(
            timing,
            judged,
            self.stats,
            compute_s=compute,
            latency_s=latency,
            controller_dt_s=self._last_dt,
            phase=self.phase,
            locked=self._locked if self.lock.enabled else None,
            prediction_s=self._prediction,
        )
        self.record(logschema.CONTROL_TIMING_TOPIC, msg)

    # -- running ----------------------------------------------------------------------------

    def _arrivals(self) -> list[list[float]]:
        v1, v2 = self.vehicles
        return [list(v1.arrivals), list(v2.arrivals), list(self.swing.arrivals)]

    @property
    def _margin(self) -> float:
        # Locked, the deadline sits a slack after the inputs: they, not it, start the tick.
        return lock_slack(self.period) if self.lock.enabled else 3e-4

    async def _wait_tick(self, deadline: float) -> float:
        """Sleep until the tick is due (its deadline, or its locked inputs); the wake time."""
        if not self.lock.enabled:
            return await sleep_until(deadline)
        last = self._last_wake
        since = -math.inf if last is None else last
        if last is not None and time.monotonic() < last + MIN_SPACING * self.period:
            await sleep_until(min(deadline, last + MIN_SPACING * self.period))
        self._locked = await self.lock.wait(since, deadline, time.monotonic)
        if self._locked:
            self.stats.locked_ticks += 1
        else:
            self.stats.deadline_ticks += 1
        return time.monotonic()

    def phase_error(self, schedule: DeadlineSchedule) -> float:
        """Signed shift (s, within +-T/2) that would put the grid at the inputs' best phase."""
        nxt = schedule.next_deadline
        delta = aligned_start(nxt, self.period, self._arrivals(), self._margin) - nxt
        if delta > self.period / 2:
            delta -= self.period
        return delta if abs(delta) > PHASE_DEADBAND_S else 0.0

    async def run(
        self,
        *,
        until: Callable[[TickResult], bool] | None = None,
        duration_s: float | None = None,
    ) -> TickResult | None:
        """Tick until ``until(result)``, a hover/abort decision, or the end of ``duration_s``.

        Returns the last tick's result (its ``decision`` tells why the run ended).
        """
        reduce_timer_slack()
        now = time.monotonic()
        t0 = now + self.period
        if self.align:
            t0 = aligned_start(now + self.period, self.period, self._arrivals(), self._margin)
        schedule = DeadlineSchedule(self.period, t0)
        realign_every = max(1, int(round(self.rate_hz)))  # about once a second
        pending_shift = 0.0
        t_end = None if duration_s is None else schedule.t0 + duration_s
        result: TickResult | None = None
        while True:
            wake = await self._wait_tick(schedule.next_deadline)
            self._last_wake = wake
            timing = schedule.tick(wake)
            result = self.step(timing)
            if result.decision.action is not PolicyAction.CONTINUE:
                return result
            if until is not None and until(result):
                return result
            if t_end is not None and wake >= t_end:
                return result
            if self.align and timing.tick % realign_every == 0:
                # The inputs' phase drifts (their clocks, a rate change): follow it slowly.
                pending_shift = self.phase_error(schedule)
            if pending_shift:
                step = max(-MAX_PHASE_NUDGE_S, min(MAX_PHASE_NUDGE_S, pending_shift))
                schedule.shift(step)
                pending_shift -= step
                self.stats.phase_shift_s += step
            # Let the other tasks (MQTT reader, view, log pump) run between ticks.
            await asyncio.sleep(0)
