"""Offboard setpoints: validation of SET_ATTITUDE_TARGET and stream liveness.

Nothing here flies blindly: a NaN, a quaternion that is not a unit quaternion
or an attitude-less setpoint is rejected (counted, not flown); a thrust outside
0..1 is clamped (counted). A setpoint that ignores thrust is not an offboard
signal (as PX4 since 2026) and does not keep the stream alive.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink

from groundstation.core.frames import q_ned_frd_to_enu_flu

__all__ = [
    "Verdict",
    "SetpointCheck",
    "check_attitude_target",
    "SetpointStream",
    "TYPE_MASK_BODY_RATES_IGNORE",
    "TYPE_MASK_THRUST_IGNORE",
    "TYPE_MASK_ATTITUDE_IGNORE",
    "TYPE_MASK_THRUST_BODY_SET",
]

TYPE_MASK_BODY_RATES_IGNORE = (
    mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
    | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
)
TYPE_MASK_THRUST_BODY_SET = 0b0010_0000  # bit 5, newer than pymavlink's common dialect
TYPE_MASK_THRUST_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
TYPE_MASK_ATTITUDE_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
# A quaternion further than this from unit norm is a sender's bug, not rounding
# (MAVSDK's float32 Euler conversion is within 1e-6).
_NORM_TOLERANCE = 1e-2


class Verdict(Enum):
    """What the autopilot does with a setpoint."""

    ACCEPTED = "accepted"
    CLAMPED = "clamped"  # flown, thrust clamped into 0..1
    REJECTED = "rejected"  # not flown
    NO_THRUST = "no_thrust"  # not flown, not an offboard signal


@dataclass(frozen=True)
class SetpointCheck:
    """Result of :func:`check_attitude_target`.

    ``q_enu_flu`` and ``thrust`` are what to fly (``None`` unless flown).
    """

    verdict: Verdict
    reason: str = ""
    q_enu_flu: NDArray[np.float64] | None = None
    thrust: float | None = None

    @property
    def flown(self) -> bool:
        """True if the setpoint is to be flown (accepted or clamped)."""
        return self.verdict in (Verdict.ACCEPTED, Verdict.CLAMPED)


def check_attitude_target(
    type_mask: int, q_ned_frd: Sequence[float], thrust: float
) -> SetpointCheck:
    """Validate the fields of a SET_ATTITUDE_TARGET (NED/FRD quaternion, normalised thrust).

    Body rates are not flown (the inner loop tracks attitude), so their
    ignore bits do not matter; ``THRUST_BODY_SET`` (3-D thrust) is refused.
    """
    if type_mask & TYPE_MASK_ATTITUDE_IGNORE:
        return SetpointCheck(Verdict.REJECTED, "attitude ignored: rate-only setpoints unsupported")
    if type_mask & TYPE_MASK_THRUST_BODY_SET:
        return SetpointCheck(Verdict.REJECTED, "thrust_body setpoints unsupported")
    q = [float(c) for c in q_ned_frd]
    if len(q) != 4 or not all(math.isfinite(c) for c in q):
        return SetpointCheck(Verdict.REJECTED, f"quaternion not finite: {q}")
    norm = math.sqrt(sum(c * c for c in q))
    if abs(norm - 1.0) > _NORM_TOLERANCE:
        return SetpointCheck(Verdict.REJECTED, f"quaternion norm {norm:.4f} is not 1")
    if type_mask & TYPE_MASK_THRUST_IGNORE:
        return SetpointCheck(Verdict.NO_THRUST, "thrust ignored: not an offboard signal")
    if not math.isfinite(thrust):
        return SetpointCheck(Verdict.REJECTED, f"thrust not finite: {thrust}")
    q_enu = q_ned_frd_to_enu_flu(np.array(q) / norm)
    if 0.0 <= thrust <= 1.0:
        return SetpointCheck(Verdict.ACCEPTED, "", q_enu, float(thrust))
    return SetpointCheck(
        Verdict.CLAMPED, f"thrust {thrust:g} clamped into 0..1", q_enu, min(max(thrust, 0.0), 1.0)
    )


class SetpointStream:
    """Liveness of the offboard setpoint stream (sim time).

    PX4 enters offboard only on a live stream (faster than 2 Hz) and leaves it
    when the last setpoint is older than ``COM_OF_LOSS_T``.
    """

    def __init__(self) -> None:
        self.last_time: float | None = None
        self.last_q_enu_flu: NDArray[np.float64] | None = None
        self.last_thrust: float = 0.0
        self._recent: deque[float] = deque(maxlen=8)

    def push(self, t: float, q_enu_flu: NDArray[np.float64], thrust: float) -> None:
        """Record a flown setpoint received at sim time ``t``."""
        self.last_time = t
        self.last_q_enu_flu = q_enu_flu
        self.last_thrust = thrust
        self._recent.append(t)

    def age(self, t: float) -> float:
        """Seconds since the last flown setpoint (inf if none)."""
        return math.inf if self.last_time is None else t - self.last_time

    def is_live(self, t: float, timeout: float) -> bool:
        """Fit to enter offboard: two setpoints within 0.5 s, the last within ``timeout``."""
        if len(self._recent) < 2 or self.age(t) > timeout:
            return False
        return self._recent[-1] - self._recent[-2] <= 0.5
