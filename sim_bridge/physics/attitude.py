"""Quaternion helpers of the physics world, in scalar math (the step calls them 2000 times per s).

Quaternions are ``(w, x, y, z)`` body (FLU) to world (ENU).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from groundstation.core.frames import rotation_to_quat
from sim_bridge.physics.state import Quat

__all__ = ["level", "rotate", "thrust_attitude", "yaw_quat"]


def yaw_quat(yaw: float) -> Quat:
    """Level attitude heading ``yaw`` (rad, ENU: 0 east, counter-clockwise)."""
    return math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)


def level(q: Quat) -> Quat:
    """``q`` with roll and pitch removed (the heading kept): a vehicle on its gear."""
    w, x, y, z = q
    return yaw_quat(math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def rotate(q: Quat, wx: float, wy: float, wz: float, dt: float) -> Quat:
    """``q * exp(w dt / 2)`` for body rates ``w`` (rad/s, FLU), normalised."""
    qw, qx, qy, qz = q
    hx, hy, hz = 0.5 * dt * wx, 0.5 * dt * wy, 0.5 * dt * wz
    a = math.sqrt(hx * hx + hy * hy + hz * hz)
    if a < 1e-9:
        cw, s = 1.0, 1.0
    else:
        cw, s = math.cos(a), math.sin(a) / a
    dx, dy, dz = s * hx, s * hy, s * hz
    rw = qw * cw - qx * dx - qy * dy - qz * dz
    rx = qw * dx + qx * cw + qy * dz - qz * dy
    ry = qw * dy - qx * dz + qy * cw + qz * dx
    rz = qw * dz + qx * dy - qy * dx + qz * cw
    n = 1.0 / math.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
    return rw * n, rx * n, ry * n, rz * n


def thrust_attitude(force: Sequence[float], yaw: float) -> Quat:
    """Attitude with body z along ``force`` (world, any length > 0) and heading ``yaw``."""
    b3 = np.asarray(force, dtype=float) / np.linalg.norm(force)
    xc = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    b2 = np.cross(b3, xc)
    b2 /= np.linalg.norm(b2)
    b1 = np.cross(b2, b3)
    q = rotation_to_quat(np.column_stack([b1, b2, b3]))
    return float(q[0]), float(q[1]), float(q[2]), float(q[3])
