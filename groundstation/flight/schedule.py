"""When the control loop ticks: a deadline grid on the monotonic clock, aligned to the inputs.

Tick k is due at ``t0 + k * period`` (:class:`DeadlineSchedule`, pure
bookkeeping: the caller says when it woke). A tick that wakes after the next
deadline counts the deadlines it lost as missed and the schedule skips ahead;
it never accumulates drift. How long the loop was stalled
(:attr:`TickTiming.stall_s`) is measured from the deadline that was pending
before the skip, and the policy judges stalls by it.

The inputs (telemetry, swing samples) arrive at their own phase: :func:`aligned_start`
puts the grid just after them, so a tick uses samples a fraction of a period old
rather than half a period on average. :func:`sleep_until` is the one clock-reading
part: asyncio sleep, then ``time.sleep``, then a short spin.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "TickTiming",
    "DeadlineSchedule",
    "arrival_phase",
    "aligned_start",
    "sleep_until",
    "reduce_timer_slack",
    "MAX_PHASE_NUDGE_S",
    "PHASE_DEADBAND_S",
]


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


def reduce_timer_slack() -> None:
    """Make this thread's sleeps wake within about a microsecond (Linux timer slack)."""
    # Linux delays sleeping threads' timers by up to 50 us (timer slack) to batch wake-ups;
    # 1 us makes time.sleep exact enough that the final spin can stay short.
    with contextlib.suppress(Exception):
        ctypes.CDLL(None, use_errno=True).prctl(29, 1000)  # PR_SET_TIMERSLACK, ns
