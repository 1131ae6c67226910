"""The one boundary between TwinLift's frames and MAVLink's.

TwinLift computes in the paper's world frame with z up. We fix it as ENU
(x east, y north, z up, REP-103, as mavros does), with bodies in FLU
(x forward, y left, z up), so a thrust vector points along body +z.
MAVLink and PX4 use NED (x north, y east, z down) and FRD bodies.

Every MAVLink adapter in TwinLift (the ground station's vehicle link and the
emulator's autopilot) converts with these functions and nowhere else.

Quaternions are ``(w, x, y, z)`` arrays, Hamilton convention, rotating body
vectors into the world frame: ``v_world = R(q) @ v_body``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "enu_to_ned",
    "ned_to_enu",
    "q_enu_flu_to_ned_frd",
    "q_ned_frd_to_enu_flu",
    "quat_multiply",
    "quat_to_rotation",
    "thrust_axis",
    "rotation_to_quat",
    "yaw_enu_to_ned",
    "yaw_ned_to_enu",
    "quat_from_euler_ned",
    "euler_from_quat_ned",
]

Vec = NDArray[np.float64]

_SQRT_HALF = math.sqrt(0.5)
# ENU -> NED for world vectors is a half turn about (1, 1, 0)/sqrt(2);
# FLU <-> FRD for body vectors is a half turn about body x.
_Q_NED_FROM_ENU = np.array([0.0, _SQRT_HALF, _SQRT_HALF, 0.0])
_Q_FLU_FROM_FRD = np.array([0.0, 1.0, 0.0, 0.0])


def _floats(v: ArrayLike, n: int) -> list[float]:
    """The ``n`` components of ``v`` as Python floats (ValueError for another shape)."""
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (n,):
        raise ValueError(f"expected {n} components, got shape {np.shape(v)}")
    out: list[float] = a.tolist()
    return out


def enu_to_ned(v: ArrayLike) -> Vec:
    """Convert a world vector (position, velocity, force) from ENU to NED."""
    x, y, z = _floats(v, 3)
    return np.array([y, x, -z])


def ned_to_enu(v: ArrayLike) -> Vec:
    """Convert a world vector from NED to ENU (the map is its own inverse)."""
    n, e, d = _floats(v, 3)
    return np.array([e, n, -d])


def flu_to_frd(v: ArrayLike) -> Vec:
    """Convert a body vector (angular rate, torque) from FLU to FRD."""
    x, y, z = _floats(v, 3)
    return np.array([x, -y, -z])


frd_to_flu = flu_to_frd


def quat_multiply(p: ArrayLike, q: ArrayLike) -> Vec:
    """Hamilton product ``p * q`` of two ``(w, x, y, z)`` quaternions."""
    pw, px, py, pz = _floats(p, 4)
    qw, qx, qy, qz = _floats(q, 4)
    return np.array(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ]
    )


def _canonical(q: Vec) -> Vec:
    # q and -q are the same rotation; keep w >= 0 so outputs are comparable.
    return -q if q[0] < 0.0 else q


def q_enu_flu_to_ned_frd(q: ArrayLike) -> Vec:
    """Attitude of an FLU body in ENU, as the attitude of its FRD body in NED."""
    return _canonical(quat_multiply(quat_multiply(_Q_NED_FROM_ENU, q), _Q_FLU_FROM_FRD))


def q_ned_frd_to_enu_flu(q: ArrayLike) -> Vec:
    """Attitude of an FRD body in NED, as the attitude of its FLU body in ENU."""
    # Both fixed rotations are half turns, hence their own inverses.
    return _canonical(quat_multiply(quat_multiply(_Q_NED_FROM_ENU, q), _Q_FLU_FROM_FRD))


def yaw_enu_to_ned(yaw_enu: float) -> float:
    """Heading: ENU yaw (from east, counter-clockwise) to NED yaw (from north, clockwise)."""
    return math.remainder(math.pi / 2.0 - yaw_enu, 2.0 * math.pi)


yaw_ned_to_enu = yaw_enu_to_ned  # the map is its own inverse


def quat_to_rotation(q: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrix of a unit quaternion ``(w, x, y, z)``."""
    w, x, y, z = _floats(q, 4)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def thrust_axis(q: ArrayLike) -> tuple[float, float, float]:
    """Body +z of attitude ``q`` in the world frame: the third column of ``R(q)`` (scalar math)."""
    w, x, y, z = _floats(q, 4)
    return 2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)


def rotation_to_quat(R: ArrayLike) -> Vec:
    """Unit quaternion ``(w, x, y, z)``, w >= 0, of a rotation matrix (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3):
        raise ValueError(f"expected a 3 x 3 rotation matrix, got shape {R.shape}")
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = np.array(
            [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
        )
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array(
            [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
        )
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array(
            [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
        )
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array(
            [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
        )
    q /= np.linalg.norm(q)
    return _canonical(q)


def quat_from_euler_ned(roll: float, pitch: float, yaw: float) -> Vec:
    """Quaternion of ZYX Euler angles (radians) in NED/FRD, as MAVLink and PX4 use them."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return _canonical(
        np.array(
            [
                cr * cp * cy + sr * sp * sy,
                sr * cp * cy - cr * sp * sy,
                cr * sp * cy + sr * cp * sy,
                cr * cp * sy - sr * sp * cy,
            ]
        )
    )


def euler_from_quat_ned(q: ArrayLike) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw; radians) of a NED/FRD quaternion."""
    w, x, y, z = _floats(q, 4)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw
