"""Is a vehicle's telemetry physically possible? (pure: the times are arguments)

A forged or broken source shows as telemetry that jumps: a position that moved
further than the velocities allow since the previous sample, a velocity that
changed faster than any quadrotor accelerates, a speed no quadrotor of this kind
flies, a number that is not finite. :class:`TelemetryPlausibility` judges each
position/velocity sample against the one before it::

    |p - p_prev| <= max(|v|, |v_prev|) dt + a_max dt^2 / 2 + position_tol
    |v - v_prev| <= a_max dt + velocity_tol
    |v| <= v_max

``dt`` is the time between the receive times, never less than the nominal
sample period: samples that queued up on the way arrive together but were
taken a period apart. The tolerances cover the estimator's noise (VIO: millimetres,
centimetres per second); ``a_max`` (``limits.max_accel_mps2``) covers a cable
snapping taut. What it cannot tell: a forged source that moves smoothly; that is
what signing is for.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["Implausible", "TelemetryPlausibility"]


@dataclass(frozen=True)
class Implausible:
    """A sample that physics does not allow: when it arrived and why."""

    t_mono: float
    reason: str


#: A 3-vector: a sequence of floats or a numpy array.
Vec3 = Sequence[float] | Any


def _norm(x: Vec3) -> float:
    return math.sqrt(sum(float(c) * float(c) for c in x))


def _diff(a: Vec3, b: Vec3) -> list[float]:
    return [float(x) - float(y) for x, y in zip(a, b, strict=True)]


class TelemetryPlausibility:
    """Judges a stream of position/velocity samples of one vehicle (see the module docstring).

    Parameters
    ----------
    max_speed_mps, max_accel_mps2
        What the vehicle can do (``limits.max_speed_mps``, ``limits.max_accel_mps2``).
    period_s
        The nominal sample period (the telemetry rate asked for).
    position_tol_m, velocity_tol_mps
        The estimate's noise, added to what physics allows.
    """

    def __init__(
        self,
        max_speed_mps: float = 10.0,
        max_accel_mps2: float = 40.0,
        *,
        period_s: float = 0.01,
        position_tol_m: float = 0.15,
        velocity_tol_mps: float = 1.0,
    ) -> None:
        self.max_speed = max_speed_mps
        self.max_accel = max_accel_mps2
        self.period_s = period_s
        self.position_tol = position_tol_m
        self.velocity_tol = velocity_tol_mps
        self._prev: tuple[float, list[float], list[float]] | None = None
        self.implausible = 0

    def check(self, t: float, p: Vec3, v: Vec3) -> str | None:
        """Why the sample ``(p, v)`` received at ``t`` is impossible, None if it is fine.

        An implausible sample does not become the reference for the next one, so a
        single forged sample is reported once and the genuine stream stays fine.
        """
        reason = self._judge(t, p, v)
        if reason is None:
            self._prev = (t, [float(c) for c in p], [float(c) for c in v])
        else:
            self.implausible += 1
        return reason

    def _judge(self, t: float, p: Vec3, v: Vec3) -> str | None:
        if not all(math.isfinite(float(c)) for c in (*p, *v)):
            return f"non-finite telemetry: position {list(p)}, velocity {list(v)}"
        speed = _norm(v)
        if speed > self.max_speed:
            return f"speed {speed:.1f} m/s beyond limits.max_speed_mps {self.max_speed:g}"
        if self._prev is None:
            return None
        t0, p0, v0 = self._prev
        dt = max(t - t0, self.period_s)
        dv = _norm(_diff(v, v0))
        allowed_dv = self.max_accel * dt + self.velocity_tol
        if dv > allowed_dv:
            return (
                f"velocity jumped {dv:.2f} m/s in {dt * 1e3:.0f} ms "
                f"(at most {allowed_dv:.2f} with limits.max_accel_mps2 {self.max_accel:g})"
            )
        dp = _norm(_diff(p, p0))
        allowed_dp = max(speed, _norm(v0)) * dt + 0.5 * self.max_accel * dt * dt + self.position_tol
        if dp > allowed_dp:
            return (
                f"position jumped {dp:.2f} m in {dt * 1e3:.0f} ms "
                f"(at most {allowed_dp:.2f} m at the velocities reported)"
            )
        return None

    def reset(self) -> None:
        """Forget the previous sample (a link that came back after a long gap)."""
        self._prev = None
