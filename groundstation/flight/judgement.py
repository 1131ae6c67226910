"""What one tick makes of its inputs: their ages, the flight envelope, the mission policy.

Pure: every function takes the time as an argument and does no I/O, so it is
tested without clocks.

* :func:`judge_inputs`: the age of each input's freshest sample, and which are
  stale (older than their limit) or missing.
* :func:`check_limits`: every breached limit (geofence, tilt, swing), as reasons.
* :class:`PolicyTracker`: turns conditions that persist into the mission policy's
  :class:`PolicyDecision` (``continue``, ``hover`` or ``abort``). A stale input's
  grace counts from the moment it *became* stale (sample time + limit), so a
  stalled process never flies seconds-old samples for another grace.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from groundstation.flight.config import LimitsConfig, PolicyAction, PolicyConfig

__all__ = [
    "InputJudgement",
    "judge_inputs",
    "stale_since",
    "tilt_deg",
    "check_limits",
    "PolicyDecision",
    "PolicyTracker",
    "SEVERITY",
]

Vec = NDArray[np.float64]

#: How severe each decision is: the most severe candidate wins.
SEVERITY: dict[PolicyAction, int] = {
    PolicyAction.CONTINUE: 0,
    PolicyAction.RESUME: 1,  # holds, and the flight goes on once the links are back
    PolicyAction.HOVER: 2,
    PolicyAction.ABORT: 3,
}


@dataclass(frozen=True)
class InputJudgement:
    """Ages of the inputs one tick used and which are stale."""

    ages: dict[str, float]
    stale: tuple[str, ...]
    missing: tuple[str, ...]


def judge_inputs(
    now: float, sample_times: Mapping[str, float | None], max_ages: Mapping[str, float]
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


def tilt_deg(q_enu_flu: Sequence[float] | Vec) -> float:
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

    action: PolicyAction
    reason: str = ""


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
            return PolicyDecision(PolicyAction.CONTINUE)
        return max(candidates, key=lambda d: SEVERITY[d.action])


def stale_since(
    now: float,
    names: Sequence[str],
    sample_times: Mapping[str, float | None],
    max_ages: Mapping[str, float],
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
