"""The ground station's control loop: deadline-scheduled ticks, input freshness, limits, policy.

One tick: take the freshest sample of every input (both vehicles' position,
velocity and attitude, the swing angle) and its age, judge the inputs and
the flight envelope, run the controller, convert its two thrust vectors to
attitude + thrust setpoints, send one SET_ATTITUDE_TARGET per vehicle and
record everything. The loop never re-sends anything on its own: no tick,
no setpoint, so a stalled ground station ends in the vehicles' failsafe.

Scheduling is by deadline on ``time.monotonic()``: tick k is due at
``t0 + k * period``; the loop sleeps with asyncio until shortly before the
deadline, then with ``time.sleep`` (sub-millisecond timer) and a final short
spin. A tick that wakes after the next deadline counts as missed deadlines
and the schedule skips ahead; it never accumulates drift. How long the loop
was stalled (:attr:`TickTiming.stall_s`) is measured from the deadline that
was pending before the skip, and the policy judges stalls by it.

Stale inputs: a sample is stale once older than its limit, and the policy's
grace counts from that moment (sample time + limit), so a stalled process
never flies old samples for another grace. A stale swing input feeds the last
"ok" angle with a zero rate, never a frozen rate.

The pure parts (:class:`DeadlineSchedule`, :func:`judge_inputs`,
:func:`check_limits`, :class:`PolicyTracker`) do no I/O and take the time as
an argument, so they are tested without clocks.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from groundstation.core.controllers.base import Controller, SystemState
from groundstation.core.references import Hold, Reference
from groundstation.core.setpoint import Setpoint, SetpointLimits, ThrustModel, formation_setpoints
from groundstation.flight.config import LimitsConfig, PolicyConfig
from groundstation.flight.vehicle_link import wire_attitude

__all__ = [
    "DeadlineSchedule",
    "TickTiming",
    "InputJudgement",
    "judge_inputs",
    "check_limits",
    "PolicyDecision",
    "PolicyTracker",
    "LoopStats",
    "TickResult",
    "ControlLoop",
    "sleep_until",
    "stale_since",
]

Vec = NDArray[np.float64]


# ----------------------------------------------------------------------------------- schedule


@dataclass(frozen=True)
class TickTiming:
    """When one tick ran relative to its deadline."""

    tick: int  #: index k of the deadline t0 + k * period this tick served
    deadline: float
    wake: float
    lateness: float  #: wake - deadline, s
    missed: int  #: deadlines skipped before this one (0 when on time)
    period: float  #: wake minus the previous tick's wake (nan for the first)
    #: wake minus the deadline that was pending before any skip (``missed * T + lateness``):
    #: how long the loop was stalled. ``lateness`` alone is always under one period after a
    #: skip, so it cannot show a stall; None: as ``lateness`` (no skip).
    stall: float | None = None

    @property
    def stall_s(self) -> float:
        """How late this tick is for the deadline it was originally due at, s (>= lateness)."""
        return self.lateness if self.stall is None else self.stall


class DeadlineSchedule:
    """Deadlines ``t0 + k * period``; pure bookkeeping, the caller sleeps.

    Parameters
    ----------
    period
        Tick period, s.
    t0
        Time of deadline 0 (monotonic seconds).
    """

    def __init__(self, period: float, t0: float) -> None:
        if not (period > 0 and math.isfinite(period)):
            raise ValueError(f"period must be positive, got {period!r}")
        self.period = period
        self.t0 = t0
        self.k = 0
        self.missed_total = 0
        self._last_wake = math.nan

    def shift(self, dt: float) -> None:
        """Move the whole grid by ``dt`` (phase alignment); callers keep ``|dt|`` small."""
        self.t0 += dt

    @property
    def next_deadline(self) -> float:
        """The deadline the next tick is due at."""
        return self.t0 + self.k * self.period

    def tick(self, wake: float) -> TickTiming:
        """Record a wake-up at ``wake`` for the pending deadline and advance.

        A wake-up later than the following deadline(s) means those ticks are lost:
        they are counted as missed and skipped, so the schedule stays anchored to t0.
        """
        pending = self.next_deadline
        stall = wake - pending
        missed = max(0, int(math.floor(stall / self.period))) if stall > 0 else 0
        k = self.k + missed
        deadline = self.t0 + k * self.period
        self.missed_total += missed
        period = wake - self._last_wake
        self._last_wake = wake
        self.k = k + 1
        return TickTiming(k, deadline, wake, wake - deadline, missed, period, max(0.0, stall))


def _reduce_timer_slack() -> None:
    # Linux delays sleeping threads' timers by up to 50 us (timer slack) to batch wake-ups;
    # 1 us makes time.sleep exact enough that the final spin can stay short.
    with contextlib.suppress(Exception):
        ctypes.CDLL(None, use_errno=True).prctl(29, 1000)  # PR_SET_TIMERSLACK, ns


def arrival_phase(times: Sequence[float], period: float) -> tuple[float, float] | None:
    """Circular mean phase of ``times`` modulo ``period`` and its spread (s), or None.

    None when there are too few samples or they do not arrive once per period
    (then no phase is stable enough to align to).
    """
    if len(times) < 8:
        return None
    gaps = np.diff(np.asarray(times, dtype=float))
    if not abs(float(np.median(gaps)) - period) < 0.1 * period:
        return None
    angles = 2.0 * math.pi * (np.asarray(times) % period) / period
    c, s = float(np.mean(np.cos(angles))), float(np.mean(np.sin(angles)))
    r = math.hypot(c, s)
    if r < 0.5:  # spread over the whole period: no phase to align to
        return None
    phase = (math.atan2(s, c) % (2.0 * math.pi)) * period / (2.0 * math.pi)
    spread = math.sqrt(-2.0 * math.log(r)) * period / (2.0 * math.pi)
    return phase, spread


def aligned_start(
    earliest: float, period: float, arrivals: Sequence[Sequence[float]], margin_s: float = 3e-4
) -> float:
    """The first deadline at or after ``earliest`` that falls just after the inputs arrive.

    Inputs arriving at a fixed rate equal to the loop's have a phase; a tick
    placed at a random phase uses samples ``period/2`` old on average. Among
    each input's phase (plus ``margin_s`` and twice its spread), pick the one
    that minimises the summed expected age of all aligned inputs; the schedule
    stays ``t0 + k * period`` from there. Without a usable phase: ``earliest``.
    """
    phases = [p for p in (arrival_phase(a, period) for a in arrivals) if p is not None]
    if not phases:
        return earliest
    best, best_cost = None, math.inf
    for phase, spread in phases:
        cand = (phase + margin_s + 2.0 * spread) % period
        cost = sum((cand - p) % period for p, _ in phases)
        if cost < best_cost:
            best, best_cost = cand, cost
    assert best is not None
    return earliest + ((best - earliest) % period)


#: Largest shift of the schedule per tick when it follows the inputs' phase (keeps jitter low).
MAX_PHASE_NUDGE_S = 1e-4
#: Phase errors below this are left alone.
PHASE_DEADBAND_S = 3e-4


async def sleep_until(
    deadline: float, *, spin_s: float = 0.0001, coarse_margin_s: float = 0.0015
) -> float:
    """Sleep until ``deadline`` (monotonic); return the wake-up time.

    asyncio's timers have millisecond granularity (epoll), so the loop sleeps
    with asyncio until ``coarse_margin_s`` before, then blocks in
    ``time.sleep`` (hrtimer, tens of microseconds) until ``spin_s`` before,
    then spins. The blocking part is under ``coarse_margin_s``: other tasks
    wait at most that long, and nothing else is due then anyway.
    """
    now = time.monotonic()
    remaining = deadline - now
    if remaining > coarse_margin_s:
        await asyncio.sleep(remaining - coarse_margin_s)
        now = time.monotonic()
        remaining = deadline - now
    if remaining > spin_s:
        time.sleep(remaining - spin_s)
    while True:
        now = time.monotonic()
        if now >= deadline:
            return now


# ----------------------------------------------------------------------------- pure judgement


@dataclass(frozen=True)
class InputJudgement:
    """Ages of the inputs one tick used and which are stale."""

    ages: dict[str, float]
    stale: tuple[str, ...]
    missing: tuple[str, ...]


def judge_inputs(
    now: float, sample_times: dict[str, float | None], max_ages: dict[str, float]
) -> InputJudgement:
    """Age of each input at ``now`` and whether it is stale (older than its limit) or missing.

    Parameters
    ----------
    now
        Time of the tick (same clock as the sample times).
    sample_times
        Receive time of the freshest sample per input name, None if none yet.
    max_ages
        Age limit per input name, s.
    """
    ages: dict[str, float] = {}
    stale: list[str] = []
    missing: list[str] = []
    for name, t in sample_times.items():
        if t is None:
            ages[name] = math.inf
            missing.append(name)
            stale.append(name)
            continue
        ages[name] = now - t
        if ages[name] > max_ages[name]:
            stale.append(name)
    return InputJudgement(ages, tuple(stale), tuple(missing))


def tilt_deg(q_enu_flu: Sequence[float]) -> float:
    """Tilt of the body z axis from vertical, degrees (R[2, 2] of the quaternion)."""
    _w, x, y, _z = (float(c) for c in q_enu_flu)
    return math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y)))))


def check_limits(
    positions: Sequence[Vec],
    attitudes: Sequence[Vec | None],
    swing_angle: float,
    limits: LimitsConfig,
) -> list[str]:
    """Every breached limit, as readable reasons (empty when inside the envelope)."""
    reasons = []
    lo, hi = limits.geofence_min, limits.geofence_max
    for i, p in enumerate(positions):
        # Plain floats: this runs every tick and numpy's per-call overhead dominates here.
        x, y, z = float(p[0]), float(p[1]), float(p[2])
        if not (lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1] and lo[2] <= z <= hi[2]):
            reasons.append(
                f"geofence: quadrotor {i + 1} at [{x:.2f}, {y:.2f}, {z:.2f}] outside "
                f"{list(lo)}..{list(hi)}"
            )
    for i, q in enumerate(attitudes):
        if q is not None:
            tilt = tilt_deg(q)
            if tilt > limits.max_tilt_deg:
                reasons.append(
                    f"max tilt: quadrotor {i + 1} tilted {tilt:.1f} deg > {limits.max_tilt_deg}"
                )
    swing_deg = abs(math.degrees(swing_angle))
    if swing_deg > limits.max_swing_deg:
        reasons.append(f"max swing: |theta_s| {swing_deg:.1f} deg > {limits.max_swing_deg}")
    return reasons


@dataclass(frozen=True)
class PolicyDecision:
    """What the mission policy wants now: ``continue``, ``hover`` or ``abort``, and why."""

    action: str
    reason: str = ""


# Controller internals promoted to named fields of /control/output (the rest stay in "internals").
_INTERNAL_NAMES = {
    "e": "error",
    "error": "error",
    "e_dot": "error_rate",
    "error_rate": "error_rate",
    "G_t": "G_t",
    "Phi_hat": "Phi_hat",
    "omega_hat": "omega_hat",
}

_STALE_GROUPS = {
    "telemetry1": ("telemetry1", "attitude1"),
    "telemetry2": ("telemetry2", "attitude2"),
    "swing": ("swing",),
}

_TELEMETRY_INPUTS = ("telemetry1", "telemetry2", "attitude1", "attitude2")

_SEVERITY = {"continue": 0, "hover": 1, "abort": 2}


class PolicyTracker:
    """Turns per-tick conditions into the mission policy's decision.

    A condition (stale telemetry, stale swing, saturation) acts only once it
    has lasted ``stale_grace_s``. For a stale input the grace counts from the
    moment the input *became* stale (its sample time plus its age limit), not
    from the tick that first noticed it: after a process stall, seconds-old
    samples must not fly for another grace. A stall (a tick that woke more than
    ``stale_grace_s`` after the deadline it was due at) and a breached limit
    act at once. The most severe decision wins.
    """

    def __init__(self, policy: PolicyConfig) -> None:
        self.policy = policy
        self._since: dict[str, float] = {}

    def _persisting(self, name: str, since: float | None, now: float) -> bool:
        """Whether condition ``name``, active since ``since`` (None: inactive), outlasted the grace.

        While it stays active the earliest start is kept: a newer but still stale
        sample does not restart the grace.
        """
        if since is None:
            self._since.pop(name, None)
            return False
        start = min(self._since.get(name, since), since)
        self._since[name] = start
        return now - start >= self.policy.stale_grace_s

    def decide(
        self,
        now: float,
        *,
        stale_telemetry_since: float | None,
        stale_swing_since: float | None,
        saturated: bool,
        stall_s: float,
        limit_reasons: Sequence[str] = (),
    ) -> PolicyDecision:
        """The decision for this tick (pure: ``now`` is the tick's time).

        Parameters
        ----------
        now
            Time of the tick.
        stale_telemetry_since, stale_swing_since
            When the input became stale (sample time + age limit; the tick's time for
            an input with no sample), None while it is fresh.
        saturated
            Whether this tick's setpoints were clamped.
        stall_s
            How late the tick woke for the deadline it was due at (:attr:`TickTiming.stall_s`).
        limit_reasons
            Breached limits (:func:`check_limits`).
        """
        p = self.policy
        candidates: list[PolicyDecision] = []
        if self._persisting("telemetry", stale_telemetry_since, now):
            candidates.append(PolicyDecision(p.stale_telemetry, "stale telemetry"))
        if self._persisting("swing", stale_swing_since, now):
            candidates.append(PolicyDecision(p.stale_swing, "stale swing sensor"))
        if self._persisting("saturation", now if saturated else None, now):
            candidates.append(PolicyDecision(p.saturation, "controller saturated"))
        if stall_s > p.stale_grace_s:
            candidates.append(PolicyDecision(p.missed_deadline, f"loop stalled {stall_s:.3f} s"))
        if limit_reasons:
            candidates.append(PolicyDecision(p.limit, "; ".join(limit_reasons)))
        if not candidates:
            return PolicyDecision("continue")
        return max(candidates, key=lambda d: _SEVERITY[d.action])


def stale_since(
    now: float,
    names: Sequence[str],
    sample_times: dict[str, float | None],
    max_ages: dict[str, float],
    judged: InputJudgement,
) -> float | None:
    """Earliest moment one of ``names`` became stale (sample time + limit), None if all fresh.

    An input with no sample at all counts as stale since ``now`` (the tracker keeps
    the earliest such tick).
    """
    since = None
    for n in names:
        if n not in judged.stale:
            continue
        t = sample_times.get(n)
        s = now if t is None else t + max_ages[n]
        since = s if since is None else min(since, s)
    return since


# ------------------------------------------------------------------------------------- loop


class VehicleLike(Protocol):
    """What the loop needs of a vehicle link (``groundstation.flight.vehicle_link.VehicleLink``)."""

    state: Any
    attitude: Any

    def send_attitude_target(self, q_enu_flu: Sequence[float], thrust: float) -> float: ...


class SwingLike(Protocol):
    """What the loop needs of the swing link (``groundstation.flight.swing_link.SwingLink``)."""

    latest: Any  #: newest sample of any quality
    latest_ok: Any  #: newest sample of quality "ok" (the only kind fed as fresh)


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


@dataclass(frozen=True)
class TickResult:
    """What one tick did."""

    timing: TickTiming
    state: SystemState | None
    setpoints: tuple[Setpoint, Setpoint] | None
    decision: PolicyDecision
    sent_at: tuple[float, float] | None
    latency_s: float


def _snapshot(d: dict[str, Any]) -> dict[str, Any]:
    """Shallow copy, arrays copied: messages are encoded later and controllers may reuse arrays."""
    return {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in d.items()}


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
        ``record(topic, message_dict)`` for the flight log, or None.
    clock
        Monotonic clock (injected in tests).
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
        record: Callable[[str, dict[str, Any]], None] | None = None,
        controller_name: str = "",
    ) -> None:
        self.vehicles = list(vehicles)
        self.swing = swing
        self.controller = controller
        self.controller_name = controller_name or getattr(controller, "name", "")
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
        self.on_tick: Callable[[TickResult], None] | None = None
        self._schedule: DeadlineSchedule | None = None
        self._last_swing = (0.0, 0.0)
        self._last_t: float | None = None
        self._last_dt = math.nan
        self.enforce_limits = True
        #: Start the schedule just after the inputs usually arrive (see :func:`aligned_start`).
        self.align = True

    def restart_clock(self, t_mono: float | None = None) -> None:
        """Make ``t_mono`` (now) time zero of the controller (a fresh controller's start)."""
        self.t_mission0 = time.monotonic() if t_mono is None else t_mono
        self._last_t = None

    def set_target(self, xi1_d: Sequence[float], xi2_d: Sequence[float]) -> None:
        """Hold the formation ``(xi1_d, xi2_d)`` (waypoints, takeoff, landing)."""
        self.set_reference(Hold(xi1_d, xi2_d))

    def set_reference(self, reference: Reference) -> None:
        """Have the controller follow ``reference`` (controller time: :meth:`restart_clock`)."""
        self.reference = reference
        self.controller.set_reference(reference)
        now = self.reference.sample(0.0 if self._last_t is None else self._last_t)
        self.target = (now.xi1_d, now.xi2_d)

    # -- one tick ---------------------------------------------------------------------------

    def step(self, timing: TickTiming) -> TickResult:
        """Run one control tick now (synchronous: nothing awaits between input and send)."""
        now = timing.wake
        v1, v2 = self.vehicles
        s1, s2 = v1.state, v2.state
        a1, a2 = v1.attitude, v2.attitude
        newest_swing = self.swing.latest
        # Only "ok" samples are fresh: a degraded or uncalibrated one keeps the age of the
        # last ok sample, so a sensor reporting only bad samples goes stale like a dead one.
        sw = getattr(self.swing, "latest_ok", newest_swing)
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
        state = SystemState(
            s1.position, s2.position, s1.velocity, s2.velocity, swing_angle, swing_rate
        )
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
        if decision.action == "continue":
            # Sent back to back: the two vehicles see the same tick.
            t1 = v1.send_attitude_target(sp1.q_enu_flu, sp1.thrust)
            t2 = v2.send_attitude_target(sp2.q_enu_flu, sp2.thrust)
            sent_at = (t1, t2)
            newest = max(s1.t_mono, s2.t_mono, a1.t_mono, a2.t_mono, sw.t_mono if sw else -math.inf)
            latency = t2 - newest
            st.last_latency_s = latency
        result = TickResult(timing, state, (sp1, sp2), decision, sent_at, latency)
        self._record_tick(t, timing, state, out, (sp1, sp2), saturated, judged, sent_at, latency)
        return result

    # -- recording --------------------------------------------------------------------------

    def _record_timing(
        self, timing: TickTiming, judged: InputJudgement, compute: float, latency: float
    ) -> None:
        if self.record is None:
            return
        self.record(
            "/control/timing",
            {
                "tick": timing.tick,
                "period_s": timing.period,
                "lateness_s": timing.lateness,
                "compute_s": compute,
                "latency_s": latency,
                "input_ages": {k: (v if v < 1e9 else None) for k, v in judged.ages.items()},
                "deadline_missed": timing.missed > 0,
                "missed": timing.missed,
                "stall_s": timing.stall_s,
                "controller_dt_s": self._last_dt,
                "long_dt_ticks": self.stats.long_dt_ticks,
                "swing_not_ok": self.stats.swing_not_ok,
                "missed_deadlines": self.stats.missed_deadlines,
                "stale_inputs": dict(self.stats.stale),
                "saturations": self.stats.saturations,
                "phase_shift_s": self.stats.phase_shift_s,
                "phase": self.phase,
            },
        )

    def _record_tick(
        self, t, timing, state, out, setpoints, saturated, judged, sent_at, latency
    ) -> None:
        if self.record is None:
            return
        xi_d = self.target if self.target is not None else (None, None)
        self.record(
            "/control/input",
            {
                "t": t,
                "tick": timing.tick,
                "phase": self.phase,
                "xi1": state.xi1,
                "xi2": state.xi2,
                "v1": state.v1,
                "v2": state.v2,
                "swing_angle": state.swing_angle,
                "swing_rate": state.swing_rate,
                "xi1_d": xi_d[0],
                "xi2_d": xi_d[1],
            },
        )
        internals = _snapshot(out.internals)
        msg = {
            "t": t,
            "tick": timing.tick,
            "controller": self.controller_name,
            "thrust_vectors": out.thrust_vectors,
            "setpoints": [
                {
                    "vehicle": i + 1,
                    "q_enu_flu": sp.q_enu_flu,
                    "q_ned_frd": wire_attitude(sp.q_enu_flu),
                    "thrust_normalised": sp.thrust,
                    "collective_thrust_n": sp.collective_thrust_n,
                    "yaw_enu": self.yaw_enu[i],
                    "tilt_deg": sp.tilt_deg,
                    "tilt_saturated": sp.tilt_saturated,
                    "thrust_saturated": sp.thrust_saturated,
                    "sent": sent_at is not None,
                }
                for i, sp in enumerate(setpoints)
            ],
            "saturated": saturated,
        }
        for key, name in _INTERNAL_NAMES.items():
            if key in internals:
                msg[name] = internals.pop(key)
        msg["internals"] = internals
        self.record("/control/output", msg)
        compute = (sent_at[1] if sent_at else time.monotonic()) - timing.wake
        self._record_timing(timing, judged, compute, latency)

    # -- running ----------------------------------------------------------------------------

    def _phase_error(self, schedule: DeadlineSchedule) -> float:
        """Signed shift (s, within +-T/2) that would put the grid at the inputs' best phase."""
        arrivals = [list(getattr(v, "arrivals", ())) for v in self.vehicles]
        arrivals.append(list(getattr(self.swing, "arrivals", ())))
        nxt = schedule.next_deadline
        delta = aligned_start(nxt, self.period, arrivals) - nxt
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
        _reduce_timer_slack()
        now = time.monotonic()
        t0 = now + self.period
        if self.align:
            arrivals = [list(getattr(v, "arrivals", ())) for v in self.vehicles]
            arrivals.append(list(getattr(self.swing, "arrivals", ())))
            t0 = aligned_start(now + self.period, self.period, arrivals)
        schedule = DeadlineSchedule(self.period, t0)
        self._schedule = schedule
        realign_every = max(1, int(round(self.rate_hz)))  # about once a second
        pending_shift = 0.0
        t_end = None if duration_s is None else schedule.t0 + duration_s
        result: TickResult | None = None
        while True:
            wake = await sleep_until(schedule.next_deadline)
            timing = schedule.tick(wake)
            result = self.step(timing)
            if self.on_tick is not None:
                self.on_tick(result)
            if result.decision.action != "continue":
                return result
            if until is not None and until(result):
                return result
            if t_end is not None and wake >= t_end:
                return result
            if self.align and timing.tick % realign_every == 0:
                # The inputs' phase drifts (their clocks, a rate change): follow it slowly.
                pending_shift = self._phase_error(schedule)
            if pending_shift:
                step = max(-MAX_PHASE_NUDGE_S, min(MAX_PHASE_NUDGE_S, pending_shift))
                schedule.shift(step)
                pending_shift -= step
                self.stats.phase_shift_s += step
            # Let the other tasks (MQTT reader, view, recorder) run between ticks.
            await asyncio.sleep(0)
