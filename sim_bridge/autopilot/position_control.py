"""The autopilot's own position controller (HOLD, TAKEOFF, LAND), in the PX4 style.

Cascade: position P -> velocity PI -> acceleration -> thrust vector. It works
in *linear* normalised thrust (fraction of full collective thrust), as PX4
does: ``thrust = (a + g) * hover_lin / g``. Only the hover thrust
(``MPC_THR_HOVER``) and the thrust curve (``THR_MDL_FAC``, the model the world's
motors follow: :func:`~sim_bridge.physics.thrust_from_command`) are needed, never
the vehicle's mass; the velocity integrator learns the cargo's pull.

Pure computation: no clock, no I/O. World frame ENU, body FLU.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from groundstation.core.frames import quat_to_rotation, rotation_to_quat
from sim_bridge.physics.vehicle import command_from_thrust, thrust_from_command

__all__ = ["PositionGains", "PositionController", "attitude_from_thrust_axis"]

Vec = NDArray[np.float64]
Vector = Sequence[float] | Vec  #: a 3-vector (ENU) or a quaternion, as a sequence or array
Vec3 = tuple[float, float, float]
G = 9.80665  # PX4's CONSTANTS_ONE_G: the controller's own, not the world's g


def _linear(s: float, k: float) -> float:
    # PX4's thrust model (THR_MDL_FAC), as a fraction of full thrust.
    return thrust_from_command(s, 1.0, k)


def _command(fraction: float, k: float) -> float:
    return command_from_thrust(fraction, 1.0, k)


@dataclass
class PositionGains:
    """Gains and limits (PX4 parameter names in brackets)."""

    xy_p: float = 0.95  # MPC_XY_P, 1/s
    z_p: float = 1.0  # MPC_Z_P, 1/s
    xy_vel_p: float = 1.8  # MPC_XY_VEL_P_ACC, 1/s
    xy_vel_i: float = 0.4  # MPC_XY_VEL_I_ACC, 1/s^2
    z_vel_p: float = 4.0  # MPC_Z_VEL_P_ACC
    z_vel_i: float = 2.0  # MPC_Z_VEL_I_ACC
    xy_vel_max: float = 2.0  # MPC_XY_VEL_MAX, m/s
    z_vel_max_up: float = 1.5  # MPC_Z_VEL_MAX_UP
    z_vel_max_down: float = 1.0  # MPC_Z_VEL_MAX_DN
    tilt_max_deg: float = 35.0  # MPC_TILTMAX_AIR
    thrust_min: float = 0.05  # MPC_THR_MIN
    thrust_max: float = 1.0  # MPC_THR_MAX
    hover_thrust: float = 0.5  # MPC_THR_HOVER (command, not linear)
    thrust_curve: float = 0.3  # THR_MDL_FAC


class PositionController:
    """Position hold / velocity-limited moves for one vehicle.

    Parameters
    ----------
    gains
        Mutable: parameter changes take effect on the next :meth:`step`.
    """

    def __init__(self, gains: PositionGains) -> None:
        self.gains = gains
        self._integral = np.zeros(3)  # m/s^2, what the cargo (and drag) need beyond hover

    @property
    def integral(self) -> Vec:
        """Velocity-loop integrator (acceleration, ENU)."""
        return self._integral.copy()

    def _hover_lin(self) -> float:
        return _linear(self.gains.hover_thrust, self.gains.thrust_curve)

    def reset(self, attitude: Vector | None = None, thrust: float | None = None) -> None:
        """Start bumpless from the thrust the vehicle produces now.

        With ``attitude`` (ENU/FLU quaternion) and the normalised ``thrust``
        command being flown, the integrator is set so that zero position and
        velocity error reproduce that thrust vector; without them, from hover.
        """
        self._integral = np.zeros(3)
        if attitude is None or thrust is None or thrust <= 0.0:
            return
        lin = _linear(min(max(thrust, 0.0), 1.0), self.gains.thrust_curve)
        b = quat_to_rotation(attitude)[:, 2]
        acc = b * lin * G / self._hover_lin() - np.array([0.0, 0.0, G])
        self._integral = self._clip_integral(acc)

    def _clip_integral(self, i: Vector) -> Vec:
        x, y, z = (float(c) for c in i)
        lim = 0.5 * G
        return np.array(
            [min(max(x, -lim), lim), min(max(y, -lim), lim), min(max(z, -0.9 * G), 1.5 * G)]
        )

    def step(
        self,
        dt: float,
        position: Vector,
        velocity: Vector,
        position_sp: Vector,
        yaw_sp: float,
        *,
        velocity_z_sp: float | None = None,
        z_vel_max_up: float | None = None,
    ) -> tuple[Vec, float]:
        """One control step: ``(attitude setpoint q ENU/FLU, normalised thrust)``.

        Parameters
        ----------
        dt
            Time since the previous step (s).
        position, velocity
            Estimate (ENU).
        position_sp
            Position to hold (ENU).
        yaw_sp
            Heading (ENU yaw, rad).
        velocity_z_sp
            If given, fly this vertical speed instead of holding ``position_sp[2]`` (landing).
        z_vel_max_up
            Climb-rate limit overriding the gains' (takeoff speed).
        """
        # Plain floats throughout: this runs at 100 Hz per vehicle inside the 1 kHz loop.
        g = self.gains
        px, py, pz = (float(c) for c in position)
        vx, vy, vz = (float(c) for c in velocity)
        sx, sy, sz = (float(c) for c in position_sp)
        vsx, vsy = g.xy_p * (sx - px), g.xy_p * (sy - py)
        vsz = g.z_p * (sz - pz) if velocity_z_sp is None else float(velocity_z_sp)
        vxy = math.hypot(vsx, vsy)
        if vxy > g.xy_vel_max:
            vsx, vsy = vsx * g.xy_vel_max / vxy, vsy * g.xy_vel_max / vxy
        up = g.z_vel_max_up if z_vel_max_up is None else z_vel_max_up
        vsz = min(max(vsz, -g.z_vel_max_down), up)
        ex, ey, ez = vsx - vx, vsy - vy, vsz - vz
        ix, iy, iz = self._integral
        ax = g.xy_vel_p * ex + ix
        ay = g.xy_vel_p * ey + iy
        az = g.z_vel_p * ez + iz
        self._integral = self._clip_integral(
            (ix + g.xy_vel_i * ex * dt, iy + g.xy_vel_i * ey * dt, iz + g.z_vel_i * ez * dt)
        )
        hover_lin = self._hover_lin()
        k = hover_lin / G
        fx, fy, fz = ax * k, ay * k, max((az + G) * k, 0.1 * hover_lin)
        # Tilt limit: keep the vertical part, shorten the horizontal one.
        fxy = math.hypot(fx, fy)
        max_xy = fz * math.tan(math.radians(g.tilt_max_deg))
        if fxy > max_xy:
            fx, fy = fx * max_xy / fxy, fy * max_xy / fxy
        magnitude = math.sqrt(fx * fx + fy * fy + fz * fz)
        s = _command(magnitude, g.thrust_curve)
        s = min(max(s, g.thrust_min), g.thrust_max)
        axis = (fx / magnitude, fy / magnitude, fz / magnitude)
        return attitude_from_thrust_axis(axis, yaw_sp), s


def _cross(a: Vec3, b: Vec3) -> Vec3:
    # Plain floats: numpy's cross costs ~20 us on 3-vectors, this ~1 us.
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def attitude_from_thrust_axis(z_body: Vector, yaw: float) -> Vec:
    """ENU/FLU quaternion with body z along ``z_body`` (unit) and heading ``yaw`` (ENU)."""
    z0, z1, z2 = (float(c) for c in z_body)
    z = (z0, z1, z2)
    x_c = (math.cos(yaw), math.sin(yaw), 0.0)
    y = _cross(z, x_c)
    n = math.sqrt(y[0] * y[0] + y[1] * y[1] + y[2] * y[2])
    # Thrust axis horizontal along the heading is degenerate: keep any y.
    y = (-math.sin(yaw), math.cos(yaw), 0.0) if n < 1e-6 else (y[0] / n, y[1] / n, y[2] / n)
    x = _cross(y, z)
    R = np.array([[x[0], y[0], z[0]], [x[1], y[1], z[1]], [x[2], y[2], z[2]]])
    return rotation_to_quat(R)
