"""One vehicle's local frame inside the shared world frame.

Each PX4 estimator's local frame starts where that vehicle was switched on (VIO),
with its own heading. A :class:`LocalFrame` says where that frame sits in the
model's world frame (ENU): its origin (world ENU, m) and its yaw (degrees, counter-
clockwise about up, from the world's x axis to the local frame's ENU x axis). A point
``p_local`` (the vehicle's LOCAL_POSITION_NED, already turned to ENU) is at::

    p_world = origin + Rz(yaw) @ p_local

Velocities rotate only, attitudes are premultiplied by the yaw quaternion. The
vehicle link applies it at its one MAVLink boundary (after NED -> ENU on the way in,
before ENU -> NED on the way out); the emulator applies the inverse to report each
vehicle in its own frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from groundstation.core.frames import quat_multiply

__all__ = ["LocalFrame", "IDENTITY"]

Vec = NDArray[np.float64]


def _canonical(q: Vec) -> Vec:
    return -q if q[0] < 0.0 else q


@dataclass(frozen=True)
class LocalFrame:
    """Origin (world ENU, m) and yaw (deg) of one vehicle's local frame."""

    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_deg: float = 0.0

    def __post_init__(self) -> None:
        if len(self.origin) != 3 or not all(math.isfinite(c) for c in self.origin):
            raise ValueError(f"local frame origin must be 3 finite numbers, got {self.origin!r}")
        if not math.isfinite(self.yaw_deg):
            raise ValueError(f"local frame yaw must be finite, got {self.yaw_deg!r}")

    @property
    def is_identity(self) -> bool:
        """True if the local frame is the world frame."""
        return self.origin == (0.0, 0.0, 0.0) and math.remainder(self.yaw_deg, 360.0) == 0.0

    def _rz(self) -> NDArray[np.float64]:
        c, s = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def _qz(self, sign: float = 1.0) -> Vec:
        half = sign * math.radians(self.yaw_deg) / 2.0
        return np.array([math.cos(half), 0.0, 0.0, math.sin(half)])

    # -- local -> world ------------------------------------------------------------------------
    def position_to_world(self, p_local: ArrayLike) -> Vec:
        """A local ENU position in the world frame."""
        out: Vec = np.asarray(self.origin, dtype=float) + self._rz() @ np.asarray(p_local, float)
        return out

    def vector_to_world(self, v_local: ArrayLike) -> Vec:
        """A local ENU vector (velocity) in the world frame."""
        out: Vec = self._rz() @ np.asarray(v_local, dtype=float)
        return out

    def attitude_to_world(self, q_local: ArrayLike) -> Vec:
        """An attitude (FLU body -> local ENU, ``(w, x, y, z)``) as FLU body -> world ENU."""
        return _canonical(quat_multiply(self._qz(), q_local))

    # -- world -> local ------------------------------------------------------------------------
    def position_to_local(self, p_world: ArrayLike) -> Vec:
        """A world position in the local ENU frame."""
        d = np.asarray(p_world, dtype=float) - np.asarray(self.origin, dtype=float)
        out: Vec = self._rz().T @ d
        return out

    def vector_to_local(self, v_world: ArrayLike) -> Vec:
        """A world vector in the local ENU frame."""
        out: Vec = self._rz().T @ np.asarray(v_world, dtype=float)
        return out

    def attitude_to_local(self, q_world: ArrayLike) -> Vec:
        """An attitude FLU body -> world ENU as FLU body -> local ENU."""
        return _canonical(quat_multiply(self._qz(-1.0), q_world))

    def yaw_to_world(self, yaw_local_rad: float) -> float:
        """A local ENU heading (rad) as a world ENU heading."""
        return math.remainder(yaw_local_rad + math.radians(self.yaw_deg), 2.0 * math.pi)

    def yaw_to_local(self, yaw_world_rad: float) -> float:
        """A world ENU heading (rad) as a local ENU heading."""
        return math.remainder(yaw_world_rad - math.radians(self.yaw_deg), 2.0 * math.pi)

    def as_table(self) -> dict[str, object]:
        """The TOML table of this frame (``origin``, ``yaw_deg``)."""
        return {"origin": [float(c) for c in self.origin], "yaw_deg": float(self.yaw_deg)}

    @classmethod
    def from_measurement(
        cls, world_a: ArrayLike, world_b: ArrayLike, local_a: ArrayLike, local_b: ArrayLike
    ) -> LocalFrame:
        """The frame that maps two local positions onto their known world positions.

        The yaw is the angle between the two horizontal baselines; the origin makes
        the midpoints agree (a least-squares fit with two points).
        """
        wa, wb = np.asarray(world_a, float), np.asarray(world_b, float)
        la, lb = np.asarray(local_a, float), np.asarray(local_b, float)
        dw, dl = wb - wa, lb - la
        yaw = math.atan2(dw[1], dw[0]) - math.atan2(dl[1], dl[0])
        frame = cls((0.0, 0.0, 0.0), math.degrees(math.remainder(yaw, 2.0 * math.pi)))
        mid_w, mid_l = (wa + wb) / 2.0, frame.position_to_world((la + lb) / 2.0)
        o = mid_w - mid_l
        return cls((float(o[0]), float(o[1]), float(o[2])), frame.yaw_deg)


IDENTITY = LocalFrame()
