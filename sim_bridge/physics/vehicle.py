"""A quadrotor's thrust model and PX4-like inner loop, in scalar math (no I/O, no clock).

The inner loop follows PX4's multicopter structure: the quaternion attitude
error gives a body-rate setpoint (proportional gain, rate limits), a rate PID
gives angular accelerations that are scaled by the inertia into torques, and
the motors follow thrust and torque commands with a first-order lag (applied
by the world). Everything is written with floats and :mod:`math` because the
world calls it 2000 times per simulated second.
"""

from __future__ import annotations

import math

from sim_bridge.physics.config import InnerLoopConfig, VehicleConfig
from sim_bridge.physics.errors import WorldStateError

__all__ = ["InnerLoop", "check_gain", "command_from_thrust", "thrust_from_command"]


def thrust_from_command(s: float, max_thrust: float, curve: float) -> float:
    """Steady-state collective thrust (N) of a normalised command ``s`` in 0..1.

    PX4's ``THR_MDL_FAC`` model: ``T = T_max ((1 - k) s + k s^2)``; ``s`` is
    clamped into 0..1 as PX4's mixer does.
    """
    s = 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)
    return max_thrust * ((1.0 - curve) * s + curve * s * s)


def command_from_thrust(thrust: float, max_thrust: float, curve: float) -> float:
    """Normalised command giving collective ``thrust`` (N); the inverse of the model, clamped."""
    x = thrust / max_thrust
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    if curve < 1e-9:
        return x
    # Root of k s^2 + (1 - k) s - x = 0 in the form that stays accurate for small k.
    b = 1.0 - curve
    return 2.0 * x / (b + math.sqrt(b * b + 4.0 * curve * x))


class InnerLoop:
    """Attitude and rate controller of one vehicle (PX4 multicopter structure).

    Parameters
    ----------
    cfg
        Gains and limits.
    vehicle
        Inertia and torque limits of the vehicle it flies.
    """

    __slots__ = (
        "_kp_att",
        "_kp_rate",
        "_ki_rate",
        "_kd_rate",
        "_max_rate",
        "_int_lim",
        "_inertia",
        "_max_torque",
        "_integral",
        "_last_rate",
    )

    def __init__(self, cfg: InnerLoopConfig, vehicle: VehicleConfig) -> None:
        self._kp_att = cfg.attitude_p
        self._kp_rate = cfg.rate_p
        self._ki_rate = cfg.rate_i
        self._kd_rate = cfg.rate_d
        self._max_rate = cfg.max_rate
        self._inertia = vehicle.inertia
        self._max_torque = vehicle.max_torque
        # PX4 bounds the integral as a fraction of full torque; here in rad/s^2.
        self._int_lim = tuple(
            f * t / i
            for f, t, i in zip(
                cfg.rate_integrator_limit, vehicle.max_torque, vehicle.inertia, strict=True
            )
        )
        self._integral = [0.0, 0.0, 0.0]
        self._last_rate: tuple[float, float, float] | None = None

    #: gain name (an ``InnerLoopConfig`` field) -> slot
    GAINS = {
        "attitude_p": "_kp_att",
        "rate_p": "_kp_rate",
        "rate_i": "_ki_rate",
        "rate_d": "_kd_rate",
    }

    def gain(self, name: str, axis: int) -> float:
        """Gain ``name`` (``attitude_p``, ``rate_p``, ``rate_i``, ``rate_d``) of ``axis`` (0..2)."""
        return float(getattr(self, self.GAINS[name])[axis])

    def set_gain(self, name: str, axis: int, value: float) -> None:
        """Replace one gain (unchecked: :func:`check_gain` validates)."""
        slot = self.GAINS[name]
        gains = list(getattr(self, slot))
        gains[axis] = value
        setattr(self, slot, (gains[0], gains[1], gains[2]))

    def reset(self) -> None:
        """Forget the integral and the derivative's memory (PX4 does this while landed)."""
        self._integral = [0.0, 0.0, 0.0]
        self._last_rate = None

    @property
    def integral(self) -> tuple[float, float, float]:
        """Current integral term (rad/s^2), for inspection."""
        return (self._integral[0], self._integral[1], self._integral[2])

    def rate_setpoint(
        self, q: tuple[float, float, float, float], q_sp: tuple[float, float, float, float]
    ) -> tuple[float, float, float]:
        """Body-rate setpoint (rad/s, FLU) from attitude ``q`` and its setpoint ``q_sp``."""
        qw, qx, qy, qz = q
        sw, sx, sy, sz = q_sp
        # Error quaternion conj(q) * q_sp, expressed in the body frame.
        ew = qw * sw + qx * sx + qy * sy + qz * sz
        ex = qw * sx - qx * sw - qy * sz + qz * sy
        ey = qw * sy + qx * sz - qy * sw - qz * sx
        ez = qw * sz - qx * sy + qy * sx - qz * sw
        if ew < 0.0:  # shortest way round
            ex, ey, ez = -ex, -ey, -ez
        kp = self._kp_att
        mr = self._max_rate
        rx = 2.0 * kp[0] * ex
        ry = 2.0 * kp[1] * ey
        rz = 2.0 * kp[2] * ez
        rx = mr[0] if rx > mr[0] else (-mr[0] if rx < -mr[0] else rx)
        ry = mr[1] if ry > mr[1] else (-mr[1] if ry < -mr[1] else ry)
        rz = mr[2] if rz > mr[2] else (-mr[2] if rz < -mr[2] else rz)
        return rx, ry, rz

    def torque(
        self,
        q: tuple[float, float, float, float],
        rates: tuple[float, float, float],
        q_sp: tuple[float, float, float, float],
        dt: float,
        integrate: bool = True,
    ) -> tuple[float, float, float]:
        """Torque command (N m, body FLU) for one control period ``dt``.

        Parameters
        ----------
        q, q_sp
            Attitude and attitude setpoint, ``(w, x, y, z)`` body to world.
        rates
            Measured body rates (rad/s, FLU).
        dt
            Control period (s).
        integrate
            False while landed: the integral is frozen, as in PX4.
        """
        sp = self.rate_setpoint(q, q_sp)
        last = self._last_rate if self._last_rate is not None else rates
        self._last_rate = rates
        integral = self._integral
        out = []
        for j, kp, ki, kd, lim, inertia, mt in zip(
            (0, 1, 2),
            self._kp_rate,
            self._ki_rate,
            self._kd_rate,
            self._int_lim,
            self._inertia,
            self._max_torque,
            strict=True,
        ):
            e = sp[j] - rates[j]
            if integrate:
                acc = integral[j] + ki * e * dt
                integral[j] = lim if acc > lim else (-lim if acc < -lim else acc)
            # Derivative on the measurement, not the error: no kick on setpoint steps.
            tau = inertia * (kp * e + integral[j] - kd * (rates[j] - last[j]) / dt)
            out.append(mt if tau > mt else (-mt if tau < -mt else tau))
        return out[0], out[1], out[2]


def check_gain(name: str, axis: int, value: float, where: str) -> float:
    """``value`` as gain ``name`` of ``axis``, else :class:`WorldStateError` naming ``where``.

    ``name`` is one of :attr:`InnerLoop.GAINS`, ``axis`` 0 roll, 1 pitch, 2 yaw; a
    gain must be finite, ``attitude_p`` and ``rate_p`` > 0, ``rate_i`` and
    ``rate_d`` >= 0.
    """
    if name not in InnerLoop.GAINS:
        raise WorldStateError(f"{where}: gain must be one of {sorted(InnerLoop.GAINS)}")
    if axis not in (0, 1, 2) or isinstance(axis, bool):
        raise WorldStateError(f"{where}: axis must be 0, 1 or 2")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise WorldStateError(f"{where}: value must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise WorldStateError(f"{where}: value must be finite, got {value!r}")
    if name in ("attitude_p", "rate_p") and not v > 0.0:
        raise WorldStateError(f"{where}: value must be > 0, got {v!r}")
    if v < 0.0:
        raise WorldStateError(f"{where}: value must be >= 0, got {v!r}")
    return v
