"""The paper's model linearised about a hovering formation: the swing mode and the design plant.

About an equilibrium ``q0 = [xi, 0]`` (both vehicles hovering at ``xi``, the cargo at
rest, ``q' = 0``) the dynamics (9) ``M q'' + V q' + G(q) = [u, 0]`` linearise to

    M(q0) dq'' + K dq = [du, 0],      K = dG/dq (q0)

because ``V q'`` is quadratic in ``q'`` and ``G(q0) = [u0, 0]``. ``K`` is block diagonal:
``G_7 = m_o g w sin(theta_s)`` and the theta_s-dependent part of ``G_1..6`` is
``m_o g (1 - cos theta_s) grad w``, so every cross term carries a ``sin theta_s`` and
vanishes at theta_s = 0 (``w = d_p L / d``). What remains:

* ``K_thth = m_o g w`` -- the swing's stiffness;
* ``K_xixi = dG_t/dxi`` -- the stiffness of the cable load, which a controller that
  adds ``G_t(xi)`` to its output (35) cancels exactly.

The swing couples to the vehicles only through the mass matrix: the theta_s row reads
``M_thxi xi'' + M_thth theta'' + K_thth theta = 0``. Hence

* the swing's natural frequency with the vehicles held on their path (position
  controlled, the case a reference shaper must cancel) ``omega^2 = K_thth / M_thth``,
  which is ``g d_p / (d L)``: a pendulum of length ``L d / d_p``;
* with the vehicles free (no position control) ``omega^2 = K_thth / S``, ``S`` the
  Schur complement of ``M_xixi`` in ``M`` (the vehicles recoil, the mode is faster);
* the quasi-static swing a formation acceleration ``a`` demands,
  ``theta_qs = -M_thxi a / K_thth``: the lag angle of a cargo that accelerates with the
  vehicles (for motion across the cables it is ``atan(a / g)``, to first order).

All functions are pure; each evaluates the derived model (no hand-written formula).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from groundstation.core.model import DualLiftModel

__all__ = [
    "FormationLinearization",
    "linearize",
    "stiffness",
    "swing_frequency",
    "swing_response",
]

Vec = NDArray[np.float64]
Mat = NDArray[np.float64]


@dataclass(frozen=True)
class FormationLinearization:
    """The model linearised about the hovering formation ``xi`` (cargo at rest).

    Attributes
    ----------
    xi : ndarray, (6,)
        The formation ``[xi1, xi2]`` (m, ENU).
    M : ndarray, (7, 7)
        Mass matrix ``M_c(q0)``.
    k_theta : float
        Swing stiffness ``K_thth = m_o g d_p L / d`` (N m / rad).
    """

    xi: Vec
    M: Mat
    k_theta: float

    @property
    def coupling(self) -> Vec:
        """``M_thxi``: how a formation acceleration drives the swing (6 entries, kg m)."""
        return np.asarray(self.M[6, :6], dtype=float)

    @property
    def omega_held(self) -> float:
        """Swing frequency (rad/s) with the vehicles held on their path."""
        return math.sqrt(self.k_theta / float(self.M[6, 6]))

    @property
    def omega_free(self) -> float:
        """Swing frequency (rad/s) of the free system (vehicles without position control)."""
        m_xx = self.M[:6, :6]
        m_xt = self.M[:6, 6]
        schur = float(self.M[6, 6] - m_xt @ np.linalg.solve(m_xx, m_xt))
        return math.sqrt(self.k_theta / schur)

    def quasi_static_swing(self, a: ArrayLike) -> float:
        """theta_s (rad) at which the cargo accelerates with the formation at ``a`` (6)."""
        return float(-(self.coupling @ np.asarray(a, dtype=float)) / self.k_theta)

    def design_plant(self) -> tuple[Mat, Mat]:
        """``(A, B)`` of ``M dq'' + diag(0, K_thth) dq = [v, 0]``, state ``[dq, dq']`` (14).

        The plant a controller sees once it adds ``G_t(xi)`` to its output: the cable
        load's stiffness ``K_xixi`` is cancelled, ``v = u - G_t(xi)``.
        """
        Minv = np.linalg.inv(self.M)
        A = np.zeros((14, 14))
        A[:7, 7:] = np.eye(7)
        A[7:, 6] = -Minv[:, 6] * self.k_theta
        B = np.zeros((14, 6))
        B[7:, :] = Minv[:, :6]
        return A, B


def linearize(model: DualLiftModel, xi: ArrayLike) -> FormationLinearization:
    """Linearise ``model`` about the hovering formation ``xi`` (raises on a singular one)."""
    x = np.asarray(xi, dtype=float).reshape(6)
    q0 = np.concatenate([x, [0.0]])
    geo = model.geometry(q0)  # ModelSingularityError where the model breaks down
    p = model.params
    k_theta = p.mo * p.g * geo.d_p * geo.L / geo.d
    return FormationLinearization(xi=x.copy(), M=model.mass_matrix(q0), k_theta=k_theta)


def stiffness(model: DualLiftModel, q: ArrayLike, h: float = 1e-6) -> Mat:
    """``K = dG/dq`` at ``q`` by central differences of the derived ``G`` (7 x 7)."""
    q0 = np.asarray(q, dtype=float).reshape(7)
    K = np.empty((7, 7))
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = h
        K[:, j] = (model.gravity(q0 + dq) - model.gravity(q0 - dq)) / (2.0 * h)
    return K


def swing_frequency(model: DualLiftModel, xi: ArrayLike, *, vehicles_held: bool = True) -> float:
    """The swing's natural frequency (rad/s) at the formation ``xi``.

    ``vehicles_held`` (the default): the vehicles follow their path, as under position
    control; otherwise the free mode of the uncontrolled system.
    """
    lin = linearize(model, xi)
    return lin.omega_held if vehicles_held else lin.omega_free


def swing_response(
    model: DualLiftModel,
    t: ArrayLike,
    xi: ArrayLike,
    a: ArrayLike,
    theta0: float = 0.0,
    rate0: float = 0.0,
) -> Vec:
    """theta_s(t) of the linear model when the vehicles follow ``xi(t)`` exactly.

    Integrates ``theta'' + omega^2 theta = -M_thxi a / M_thth`` with each step solved
    exactly for the forcing and coefficients frozen at the step's midpoint (the
    formation may change along the way).

    Parameters
    ----------
    t : array_like, (N,)
        Increasing times (s), uniformly spaced or not.
    xi, a : array_like, (N, 6)
        The formation and its acceleration at those times.
    theta0, rate0 : float
        Initial swing (rad) and rate (rad/s).
    """
    ts = np.asarray(t, dtype=float)
    xs = np.asarray(xi, dtype=float).reshape(-1, 6)
    acc = np.asarray(a, dtype=float).reshape(-1, 6)
    out = np.empty(ts.size)
    th, rate = theta0, rate0
    out[0] = th
    cache: dict[tuple[float, ...], FormationLinearization] = {}
    for k in range(ts.size - 1):
        mid_x = 0.5 * (xs[k] + xs[k + 1])
        # Only the shape of the formation matters (translation invariance): cache by it.
        key = tuple(np.round(mid_x[3:] - mid_x[:3], 4))
        lin = cache.get(key)
        if lin is None:
            lin = linearize(model, mid_x)
            cache[key] = lin
        w = lin.omega_held
        f = float(-(lin.coupling @ (0.5 * (acc[k] + acc[k + 1]))) / lin.M[6, 6])
        dt = ts[k + 1] - ts[k]
        c, s = math.cos(w * dt), math.sin(w * dt)
        d = th - f / (w * w)
        th = f / (w * w) + d * c + rate / w * s
        rate = -d * w * s + rate * c
        out[k + 1] = th
    return out
