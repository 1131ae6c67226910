"""Snapshots of the world's bodies and the checks on what callers hand to the world.

Frames: world ENU (z up), bodies FLU, quaternions ``(w, x, y, z)`` body to world, SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim_bridge.physics.errors import WorldStateError

__all__ = ["CargoState", "Quat", "Vec", "Vec3", "VehicleState", "unit_quat", "vec3"]

Vec = NDArray[np.float64]
Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


@dataclass(frozen=True)
class VehicleState:
    """Snapshot of one quadrotor (world ENU, body FLU, SI units)."""

    position: Vec  #: m
    velocity: Vec  #: m/s
    acceleration: Vec  #: m/s^2, over the last step
    attitude: Vec  #: quaternion (w, x, y, z) body to world
    body_rates: Vec  #: rad/s, body FLU
    thrust: float  #: N, collective thrust the motors produce now
    on_ground: bool  #: resting on its landing gear


@dataclass(frozen=True)
class CargoState:
    """Snapshot of the cargo (world ENU, SI units)."""

    position: Vec  #: m
    velocity: Vec  #: m/s
    acceleration: Vec  #: m/s^2, over the last step
    on_ground: bool  #: resting on the ground


def vec3(value: ArrayLike, what: str) -> Vec3:
    """``value`` as three finite floats, else :class:`WorldStateError` naming ``what``."""
    try:
        a = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise WorldStateError(f"{what}: not a numeric 3-vector ({exc})") from None
    if a.shape != (3,):
        raise WorldStateError(f"{what}: expected 3 numbers, got shape {np.shape(value)}")
    if not np.all(np.isfinite(a)):
        raise WorldStateError(f"{what}: must be finite, got {a.tolist()}")
    return float(a[0]), float(a[1]), float(a[2])


def unit_quat(value: ArrayLike, what: str) -> Quat:
    """``value`` as a normalised quaternion ``(w, x, y, z)``, else :class:`WorldStateError`."""
    try:
        a = np.asarray(value, dtype=float)
        if a.ndim != 1:
            a = a.reshape(-1)
    except (TypeError, ValueError) as exc:
        raise WorldStateError(f"{what}: not a numeric quaternion ({exc})") from None
    if a.shape != (4,):
        raise WorldStateError(f"{what}: expected 4 finite numbers (w, x, y, z), got {value!r}")
    w, x, y, z = a.tolist()
    if not (math.isfinite(w) and math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise WorldStateError(f"{what}: expected 4 finite numbers (w, x, y, z), got {value!r}")
    # np.linalg.norm(a) without its checks: this runs twice per control tick
    n = math.sqrt(a.dot(a))
    if n < 1e-6:
        raise WorldStateError(f"{what}: quaternion has zero norm")
    return w / n, x / n, y / n, z / n
