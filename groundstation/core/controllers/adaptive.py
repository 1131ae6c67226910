"""The paper's nonlinear adaptive controller, Section III, as printed.

Virtual control (35)::

    u = -Kp e - Kd e' - ks theta_s'^2 e' + G_t + Phi_hat

with the regressors (24)-(30), ``phi_j = [q'_j, xi_o'.rho_j + theta_s' mu_j.rho_7]``
(``mu_j = rho_j``: ``eta = xi_o' - rho_7 theta_s' = [rho_1 .. rho_6] xi'``, so
Q of (22) is the first six columns of P_o), ``Phi_hat_j = phi_j . omega_hat_j``
and the update law (33) ``omega_hat_j' = -Gamma_j phi_j e'_j``, integrated
with the controller's own period (explicit Euler, zero-order hold).

Note, kept as printed: the first regressor entry of each axis is the
velocity and e' is the velocity too, so (33) makes every drag estimate's first
entry decrease monotonically (its rate is ``-Gamma q'_j^2 <= 0``): the
"estimates" act as a growing damping term rather than converging to the drag
coefficients.

Where following a reference extends the printed (35). The paper drives the
vehicles to a fixed target (Section II-B: ``xi_d`` constant, so ``e' = xi'``). With a
reference ``xi_d(t)`` (:mod:`groundstation.core.references`), exactly three things change,
and for a :class:`~groundstation.core.references.Hold` (the paper's step) none does:

1. ``e = xi - xi_d(t)`` and ``e' = xi' - v_d(t)`` in (35) (printed: ``e' = xi'``);
2. the first entry of each regressor (25)-(30) and the ``e'_j`` of the update law (33)
   are the tracking-rate error ``e'_j`` where the paper has ``q'_j`` (equal for a hold);
3. nothing else is added: no feed-forward of ``a_d``. The error dynamics then carry
   ``M_c xi''_d + V_c xi'_d``, which (34) does not cancel, so the Lyapunov argument (36)
   covers the hold after the reference's ``end_time`` only; a move is a bounded
   transient before it. ``G_t`` stays the dynamic compensation at the measured ``xi``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from groundstation.core.controllers.base import (
    ControlOutput,
    ReferenceFollower,
    SystemState,
    checked_array,
    step_dt,
)
from groundstation.core.model import DualLiftModel, ModelParams
from groundstation.errors import ControllerError

__all__ = ["AdaptiveController", "AdaptiveGains"]

AXES = ("x1", "y1", "z1", "x2", "y2", "z2")


@dataclass(frozen=True)
class AdaptiveGains:
    """Gains of (35) and (33), one per axis in the order x1, y1, z1, x2, y2, z2."""

    kp: tuple[float, ...] = (3.7, 3.8, 8.0, 3.7, 3.8, 8.0)
    kd: tuple[float, ...] = (5.5, 6.0, 10.5, 5.5, 6.0, 10.5)
    ks: float = 1.2
    #: diagonals of Gamma_x1 .. Gamma_z2 (each 2 x 2)
    gamma: tuple[tuple[float, ...], ...] = ((1.6, 1.6), (1.4, 1.4), (0.9, 0.9)) * 2
    #: initial estimates omega_hat(0) = [d_axis, d_c] per axis
    omega0: tuple[tuple[float, ...], ...] = ((0.0, 0.0),) * 6

    def __post_init__(self) -> None:
        for name in ("kp", "kd"):
            a = checked_array(name, getattr(self, name), (6,))
            if np.any(a <= 0):
                raise ControllerError(f"{name} must be positive (paper: positive gain matrix)")
        if not self.ks >= 0:
            raise ControllerError("ks must be >= 0")
        g = checked_array("gamma", self.gamma, (6, 2))
        if np.any(g <= 0):
            raise ControllerError("gamma must be positive definite (positive diagonals)")
        checked_array("omega0", self.omega0, (6, 2))


@dataclass
class AdaptiveController(ReferenceFollower):
    """Nonlinear adaptive anti-swing controller of the paper.

    Parameters
    ----------
    params : ModelParams
        The model the controller believes.
    gains : AdaptiveGains
    xi1_d, xi2_d : array_like
        Target positions (world frame, m).
    """

    params: ModelParams
    gains: AdaptiveGains
    xi1_d: ArrayLike
    xi2_d: ArrayLike
    name: str = "adaptive"
    _omega_hat: np.ndarray = field(init=False, repr=False)
    _t_prev: float | None = field(init=False, default=None, repr=False)

    def __post_init__(self) -> None:
        self.model = DualLiftModel(self.params)
        self.set_target(self.xi1_d, self.xi2_d)
        self._kp = np.asarray(self.gains.kp, float)
        self._kd = np.asarray(self.gains.kd, float)
        self._gamma = np.asarray(self.gains.gamma, float)
        self.reset()

    def reset(self) -> None:
        self._omega_hat = np.array(self.gains.omega0, dtype=float)
        self._t_prev = None

    @property
    def omega_hat(self) -> np.ndarray:
        """Current estimates omega_hat (6 x 2): rows x1..z2, columns [d_axis, d_c]."""
        return self._omega_hat.copy()

    def step(self, t: float, state: SystemState) -> ControlOutput:
        q = state.q
        qd = state.qd
        P, G_t = self.model.controller_terms(q)
        ref = self.reference.sample(t)
        e = q[:6] - ref.xi_d
        e_dot = qd[:6] - ref.v_d
        theta_dot = qd[6]
        rho = P[:, :6]
        # Regressors (25)-(30): phi_j = [q'_j, xi_o'.rho_j + theta_s' rho_j.rho_7].
        phi = np.empty((6, 2))
        phi[:, 0] = e_dot
        phi[:, 1] = rho.T @ (P @ qd + theta_dot * P[:, 6])
        Phi_hat = (phi * self._omega_hat).sum(axis=1)
        u = (
            -self._kp * e
            - (self._kd + self.gains.ks * theta_dot * theta_dot) * e_dot
            + G_t
            + Phi_hat
        )
        internals = {
            "e": e,
            "e_dot": e_dot,
            "G_t": G_t,
            "Phi_hat": Phi_hat,
            "omega_hat": self._omega_hat,  # replaced, never mutated, by the update below
            "phi": phi,
        }
        # Update law (33), applied after the output so that u uses omega_hat(t).
        dt = step_dt(t, self._t_prev)
        self._omega_hat = self._omega_hat - dt * self._gamma * phi * e_dot[:, None]
        self._t_prev = t
        return ControlOutput(thrust_vectors=u, internals=internals)
