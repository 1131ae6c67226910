"""The PID baseline of the paper's experiments, with a static weight feed-forward.

    u = -Kp e - Ki integral(e) - Kd e' + u_ff

The paper gives only the PID gains. A position PID without gravity
compensation would need its integrator to carry each vehicle's whole weight
(about 18 N), so we add the classical *static* compensation that the paper's
Remark 1 contrasts with its dynamic G_t: the cable load evaluated once, at
the target configuration with the cargo at rest, ``u_ff = G_t(xi_d, 0)``. It
includes the lateral cable pull at the target but not its change on the way.
The integrator is clamped (``integral_limit_n`` on ``Ki * integral(e)`` per axis)
against wind-up during the long transport.

With a reference ``xi_d(t)``: ``e = xi - xi_d(t)``, ``e' = xi' - v_d(t)``, the integral
is of that ``e``, and ``u_ff`` is the cable load where the reference *ends* (still
static); no feed-forward of ``a_d``. For a hold (the paper's step) nothing changes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from groundstation.core.controllers.base import (
    ControlOutput,
    ReferenceFollower,
    SystemState,
    step_dt,
)
from groundstation.core.model import DualLiftModel, ModelParams
from groundstation.errors import ControllerError

__all__ = ["PidController", "PidGains"]


@dataclass(frozen=True)
class PidGains:
    """Gains per axis x1, y1, z1, x2, y2, z2 (paper, Section V)."""

    kp: tuple[float, ...] = (3.7, 3.8, 8.0, 3.7, 3.8, 8.0)
    ki: tuple[float, ...] = (1.0, 1.0, 4.0, 1.0, 1.0, 4.0)
    kd: tuple[float, ...] = (5.5, 6.0, 10.5, 5.5, 6.0, 10.5)
    integral_limit_n: float = 3.0

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd"):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape != (6,) or not np.all(np.isfinite(a)) or np.any(a < 0):
                raise ControllerError(f"{name} must be 6 non-negative numbers")
        if not self.integral_limit_n >= 0:
            raise ControllerError("integral_limit_n must be >= 0")


@dataclass
class PidController(ReferenceFollower):
    """Per-axis PID on both quadrotor positions plus static feed-forward."""

    params: ModelParams
    gains: PidGains
    xi1_d: ArrayLike
    xi2_d: ArrayLike
    name: str = "pid"
    _integral: np.ndarray = field(init=False, repr=False)
    _t_prev: float | None = field(init=False, default=None, repr=False)

    def __post_init__(self) -> None:
        self.model = DualLiftModel(self.params)
        self._kp = np.asarray(self.gains.kp, float)
        self._ki = np.asarray(self.gains.ki, float)
        self._kd = np.asarray(self.gains.kd, float)
        # The clamp on integral(e) that bounds Ki * integral(e) to integral_limit_n per axis.
        with np.errstate(divide="ignore"):
            self._bound = np.where(self._ki > 0, self.gains.integral_limit_n / self._ki, 0.0)
        self.set_target(self.xi1_d, self.xi2_d)
        self.reset()

    def _reference_changed(self) -> None:
        # The static feed-forward: the cable load where the reference ends, cargo at rest.
        end = self.reference.sample(self.reference.end_time).xi_d
        self.u_ff = self.model.cable_load(np.concatenate([end, [0.0]]))

    def reset(self) -> None:
        self._integral = np.zeros(6)
        self._t_prev = None

    def step(self, t: float, state: SystemState) -> ControlOutput:
        q = state.q
        ref = self.reference.sample(t)
        e = q[:6] - ref.xi_d
        e_dot = state.qd[:6] - ref.v_d
        dt = step_dt(t, self._t_prev)
        self._integral = np.clip(self._integral + dt * e, -self._bound, self._bound)
        self._t_prev = t
        i_term = self._ki * self._integral
        u = -self._kp * e - i_term - self._kd * e_dot + self.u_ff
        internals = {"e": e, "e_dot": e_dot, "i_term": i_term, "u_ff": self.u_ff}
        return ControlOutput(thrust_vectors=u, internals=internals)
