"""From a controller's thrust vector to an autopilot attitude-and-thrust setpoint.

The last step before the MAVLink boundary. For quadrotor i with force vector
u_i (world frame, N):

* desired thrust axis ``b_d = u_i / |u_i|``, tilted back to ``max_tilt_deg``
  if needed (azimuth kept); the commanded yaw completes the attitude;
* collective thrust ``f_i = u_i . b`` with ``b`` the *current* thrust axis, as
  in the paper's split ``u_f = u + u_Delta`` (``u = f b_d / (b_d . b)``): the
  part of u_i the vehicle can produce right now;
* normalised thrust 0..1 from the vehicle's thrust curve
  ``T = T_max ((1 - k) s + k s^2)`` (PX4's THR_MDL_FAC = k), clamped to
  ``[thrust_min, thrust_max]``.

Saturations (tilt, thrust) are reported, never hidden. The attitude is given
both in ENU/FLU and, through :mod:`groundstation.core.frames`, in NED/FRD.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from groundstation.core.frames import thrust_axis

__all__ = [
    "Setpoint",
    "SetpointLimits",
    "ThrustModel",
    "formation_setpoints",
    "thrust_to_setpoint",
]

Vec = NDArray[np.float64]


@dataclass(frozen=True)
class ThrustModel:
    """Steady-state collective thrust of one vehicle as a function of normalised thrust.

    Parameters
    ----------
    max_thrust_n : float
        Collective thrust at full command (N).
    curve : float
        PX4's THR_MDL_FAC: 0 is linear, 1 purely quadratic in the command.
    """

    max_thrust_n: float = 42.0
    curve: float = 0.3

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_thrust_n) and self.max_thrust_n > 0):
            raise ValueError(f"max_thrust_n must be positive, got {self.max_thrust_n!r}")
        if not 0.0 <= self.curve <= 1.0:
            raise ValueError(f"curve (THR_MDL_FAC) must be within 0..1, got {self.curve!r}")

    @classmethod
    def from_hover(cls, hover_thrust: float, hover_force_n: float, curve: float) -> ThrustModel:
        """The model in which ``hover_thrust`` (PX4's MPC_THR_HOVER) makes ``hover_force_n``."""
        if not 0.0 < hover_thrust < 1.0:
            raise ValueError(f"hover thrust must be within (0, 1), got {hover_thrust!r}")
        ratio = (1.0 - curve) * hover_thrust + curve * hover_thrust * hover_thrust
        return cls(max_thrust_n=hover_force_n / ratio, curve=curve)

    def thrust(self, command: float) -> float:
        """Collective thrust (N) for a normalised command."""
        k = self.curve
        return self.max_thrust_n * ((1.0 - k) * command + k * command * command)

    def command(self, thrust_n: float) -> float:
        """Normalised command (unclamped, >= 0) producing ``thrust_n``."""
        r = max(thrust_n, 0.0) / self.max_thrust_n
        k = self.curve
        if k < 1e-9:
            return r
        return (-(1.0 - k) + math.sqrt((1.0 - k) ** 2 + 4.0 * k * r)) / (2.0 * k)


@dataclass(frozen=True)
class SetpointLimits:
    """Explicit limits of the setpoint conversion."""

    max_tilt_deg: float = 35.0
    thrust_min: float = 0.05
    thrust_max: float = 0.95

    def __post_init__(self) -> None:
        if not 0.0 < self.max_tilt_deg < 90.0:
            raise ValueError(f"max_tilt_deg must be within (0, 90), got {self.max_tilt_deg!r}")
        if not 0.0 <= self.thrust_min < self.thrust_max <= 1.0:
            raise ValueError(
                f"need 0 <= thrust_min < thrust_max <= 1, got {self.thrust_min}, {self.thrust_max}"
            )


@dataclass(frozen=True)
class Setpoint:
    """One vehicle's attitude + normalised thrust setpoint."""

    q_enu_flu: Vec  #: desired attitude, ENU/FLU (w, x, y, z)
    thrust: float  #: normalised collective thrust 0..1
    collective_thrust_n: float  #: f_i = u_i . b before normalisation (N)
    thrust_axis: Vec  #: desired thrust axis after the tilt limit (ENU)
    tilt_deg: float  #: tilt of ``thrust_axis`` from vertical
    tilt_saturated: bool
    thrust_saturated: bool


_E3 = np.array([0.0, 0.0, 1.0])


def thrust_to_setpoint(
    thrust_vector: ArrayLike,
    attitude: ArrayLike,
    yaw: float,
    thrust_model: ThrustModel,
    limits: SetpointLimits,
) -> Setpoint:
    """Attitude and thrust setpoint for one vehicle.

    Parameters
    ----------
    thrust_vector : array_like
        u_i, the controller's force for this vehicle (world ENU, N).
    attitude : array_like
        The vehicle's current attitude (ENU/FLU quaternion), for the thrust projection.
    yaw : float
        Commanded yaw in ENU (rad, from east, counter-clockwise).
    """
    ux, uy, uz = np.asarray(thrust_vector, dtype=float).reshape(-1).tolist()
    if not (math.isfinite(ux) and math.isfinite(uy) and math.isfinite(uz)):
        raise ValueError(f"thrust vector must be 3 finite numbers, got {(ux, uy, uz)!r}")
    # Scalar math: this runs twice per control tick, numpy's per-call overhead dominates here.
    norm = math.sqrt(ux * ux + uy * uy + uz * uz)
    max_tilt = math.radians(limits.max_tilt_deg)
    tilt_saturated = False
    if norm < 1e-9:
        ax, ay, az = 0.0, 0.0, 1.0
        tilt_saturated = True  # no direction to follow: level is the safe choice
    else:
        ax, ay, az = ux / norm, uy / norm, uz / norm
        if math.acos(max(-1.0, min(1.0, az))) > max_tilt:
            tilt_saturated = True
            horizontal = math.hypot(ax, ay)
            if horizontal < 1e-12:  # straight down: no azimuth, fall back to level
                ax, ay, az = 0.0, 0.0, 1.0
            else:
                k = math.sin(max_tilt) / horizontal
                ax, ay, az = ax * k, ay * k, math.cos(max_tilt)
    tilt_deg = math.degrees(math.acos(max(-1.0, min(1.0, az))))

    # Attitude: body z along the axis, body x as close to the commanded heading as possible.
    hx, hy = math.cos(yaw), math.sin(yaw)
    # y_b = axis x heading (heading has no z), normalised; tilt < 90 deg keeps them apart
    yx, yy, yz = -az * hy, az * hx, ax * hy - ay * hx
    n = math.sqrt(yx * yx + yy * yy + yz * yz)
    yx, yy, yz = yx / n, yy / n, yz / n
    # x_b = y_b x axis
    xx, xy, xz = yy * az - yz * ay, yz * ax - yx * az, yx * ay - yy * ax
    q_enu = _quat_of_axes(xx, xy, xz, yx, yy, yz, ax, ay, az)

    bx, by, bz = thrust_axis(attitude)  # the current thrust axis b
    force = ux * bx + uy * by + uz * bz
    command = thrust_model.command(force)
    thrust = min(max(command, limits.thrust_min), limits.thrust_max)
    axis = np.array([ax, ay, az])
    return Setpoint(
        q_enu_flu=q_enu,
        thrust=thrust,
        collective_thrust_n=force,
        thrust_axis=axis,
        tilt_deg=tilt_deg,
        tilt_saturated=tilt_saturated,
        thrust_saturated=thrust != command,
    )


def _quat_of_axes(
    xx: float,
    xy: float,
    xz: float,
    yx: float,
    yy: float,
    yz: float,
    ax: float,
    ay: float,
    az: float,
) -> Vec:
    """:func:`~groundstation.core.frames.rotation_to_quat` of the matrix of columns x, y, a.

    The same arithmetic in scalar math (and the same normalisation, ``q / sqrt(q . q)``),
    without building the matrix: this runs twice per control tick.
    """
    tr = xx + yy + az
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [0.25 * s, (yz - ay) / s, (ax - xz) / s, (xy - yx) / s]
    elif xx > yy and xx > az:
        s = 2.0 * math.sqrt(1.0 + xx - yy - az)
        q = [(yz - ay) / s, 0.25 * s, (yx + xy) / s, (ax + xz) / s]
    elif yy > az:
        s = 2.0 * math.sqrt(1.0 + yy - xx - az)
        q = [(ax - xz) / s, (yx + xy) / s, 0.25 * s, (ay + yz) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + az - xx - yy)
        q = [(xy - yx) / s, (ax + xz) / s, (ay + yz) / s, 0.25 * s]
    a = np.array(q)
    a /= math.sqrt(a.dot(a))
    return -a if a[0] < 0.0 else a


def formation_setpoints(
    thrust_vectors: ArrayLike,
    attitudes: Sequence[ArrayLike],
    yaws: Sequence[float],
    thrust_models: Sequence[ThrustModel],
    limits: Sequence[SetpointLimits],
) -> tuple[Setpoint, Setpoint]:
    """Both vehicles' setpoints from a controller's six thrust forces (:func:`thrust_to_setpoint`).

    Parameters
    ----------
    thrust_vectors : array_like
        ``[u1, u2]``, 6 forces (world ENU, N).
    attitudes, yaws, thrust_models, limits
        Per vehicle: current attitude (ENU/FLU), commanded yaw (ENU, rad), thrust curve,
        setpoint limits.
    """
    u = np.asarray(thrust_vectors, dtype=float).reshape(6)
    return (
        thrust_to_setpoint(u[:3], attitudes[0], yaws[0], thrust_models[0], limits[0]),
        thrust_to_setpoint(u[3:], attitudes[1], yaws[1], thrust_models[1], limits[1]),
    )
