"""The paper's model of two quadrotors carrying one cargo on two cables.

Generalised coordinates ``q = [x1, y1, z1, x2, y2, z2, theta_s]`` in the world
frame (ENU, z up). The dynamics are (9) of the paper:

    M_c(q) q'' + V_c(q, q') q' + G(q) = F + F_a

with ``M_c = blkdiag(m1 I3, m2 I3, 0) + m_o P_o^T P_o`` and
``V_c = m_o P_o^T dP_o/dt``, where ``P_o = d xi_o / d q`` (7). That choice of
``V_c`` makes ``dM_c/dt - 2 V_c`` skew-symmetric (Property 1).

Sign of theta_s: positive is a right-handed rotation of the cargo about the
axis from quadrotor 1 to quadrotor 2 (Q1 -> Q2), measured from the rest
position (the lowest point of the circle the two cables allow). Seen from
above and facing from Q1 to Q2, a positive theta_s swings the cargo to the
left, towards ``(-dy, dx, 0)``. An IMU on the cargo with its +y axis along
Q1 -> Q2 measures +theta_s as its angle about y.

The numeric terms come from ``_model_generated.py``, generated from the
symbolic derivation in ``derivation.py`` (checked by the tests).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from groundstation.core._model_generated import geometry_terms, gravity_terms, jacobian_rate_terms
from groundstation.errors import ModelSingularityError

__all__ = ["DualLiftModel", "Geometry", "ModelParams", "ModelSingularityError", "check_geometry"]

Vec = NDArray[np.float64]
Q7 = tuple[float, float, float, float, float, float, float]

#: Below these the model's coordinates are singular (one quadrotor above the
#: other, or the cables in line): the model refuses instead of returning NaN.
MIN_HORIZONTAL_DISTANCE = 1e-3  # m, d_p
MIN_VIRTUAL_CABLE = 1e-3  # m, L


@dataclass(frozen=True)
class ModelParams:
    """Physical parameters the controller believes (SI units)."""

    m1: float = 1.675
    m2: float = 1.675
    mo: float = 0.43
    l1: float = 1.68
    l2: float = 1.71
    g: float = 9.8

    def __post_init__(self) -> None:
        for name in ("m1", "m2", "mo", "l1", "l2", "g"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")


@dataclass(frozen=True)
class Geometry:
    """Derived geometry of a configuration (Section II-A)."""

    d: float  #: distance between the quadrotors
    d_p: float  #: its horizontal projection
    d_m: float  #: |Q1 Q_m| / |Q1 Q2|
    L: float  #: virtual cable length |Q_m C_o|
    xi_m: Vec  #: virtual suspension point Q_m
    xi_o: Vec  #: cargo position


def check_geometry(d: float, d_p: float, L: float, l1: float, l2: float) -> None:
    """Raise :class:`ModelSingularityError` where the model breaks down."""
    if not (math.isfinite(d) and math.isfinite(d_p)):
        raise ModelSingularityError(f"quadrotor positions are not finite (d={d!r})")
    if d >= l1 + l2:
        raise ModelSingularityError(
            f"quadrotors {d:.4f} m apart: the cables ({l1} m + {l2} m) cannot reach the cargo"
        )
    if d <= abs(l1 - l2):
        raise ModelSingularityError(
            f"quadrotors {d:.4f} m apart, not more than |l1 - l2| = {abs(l1 - l2):.4f} m: "
            "the cables cannot both be taut"
        )
    if d_p < MIN_HORIZONTAL_DISTANCE:
        raise ModelSingularityError(
            f"horizontal distance d_p = {d_p:.2e} m: one quadrotor is above the other, "
            "theta_s is undefined"
        )
    if not L >= MIN_VIRTUAL_CABLE:
        raise ModelSingularityError(
            f"virtual cable length L = {L:.2e} m: the cables are in line, theta_s is undefined"
        )


class DualLiftModel:
    """Numeric model of the paper, fast enough for a 100 Hz controller.

    Parameters
    ----------
    params : ModelParams
        Masses, cable lengths and gravity.
    """

    def __init__(self, params: ModelParams | None = None) -> None:
        self.params = params or ModelParams()
        p = self.params
        self._mass_diag = np.array([p.m1, p.m1, p.m1, p.m2, p.m2, p.m2, 0.0])
        self._gravity_base = np.array([0.0, 0.0, p.m1 * p.g, 0.0, 0.0, p.m2 * p.g, 0.0])

    # -- geometry ---------------------------------------------------------------------------
    def _geometry_raw(self, q: ArrayLike) -> tuple[tuple[float, ...], Q7]:
        """Validated generated terms of ``q``, and ``q`` as a tuple of floats."""
        qa = np.asarray(q, dtype=float)
        if qa.shape != (7,):
            raise ValueError(
                f"q must have 7 entries [x1, y1, z1, x2, y2, z2, theta_s], got {qa.shape}"
            )
        p = self.params
        x1, y1, z1, x2, y2, z2, th = (float(v) for v in qa)
        qt = (x1, y1, z1, x2, y2, z2, th)
        dx, dy, dz = x2 - x1, y2 - y1, z2 - z1
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        d_p = math.sqrt(dx * dx + dy * dy)
        if not math.isfinite(th):
            raise ModelSingularityError(f"theta_s is not finite ({th!r})")
        # L from the same formula as the derivation, guarded before taking the root.
        if d > 0.0:
            a = (p.l1 * p.l1 - p.l2 * p.l2 + d * d) / (2.0 * d)
            L2 = p.l1 * p.l1 - a * a
        else:
            L2 = -1.0
        check_geometry(d, d_p, math.sqrt(L2) if L2 > 0 else 0.0, p.l1, p.l2)
        return geometry_terms(x1, y1, z1, x2, y2, z2, th, p.l1, p.l2), qt

    def geometry(self, q: ArrayLike) -> Geometry:
        """d, d_p, d_m, L, Q_m and the cargo position of configuration ``q``."""
        t, _ = self._geometry_raw(q)
        q = np.asarray(q, dtype=float)
        d_m = t[2]
        xi_m = q[:3] + d_m * (q[3:6] - q[:3])
        return Geometry(d=t[0], d_p=t[1], d_m=d_m, L=t[3], xi_m=xi_m, xi_o=np.array(t[4:7]))

    def cargo_position(self, q: ArrayLike) -> Vec:
        """Cargo position xi_o(q), eqs. (1)-(3) derived."""
        return np.array(self._geometry_raw(q)[0][4:7])

    def jacobian(self, q: ArrayLike) -> NDArray[np.float64]:
        """P_o = d xi_o / d q (3 x 7); column j is the paper's rho_j."""
        return np.array(self._geometry_raw(q)[0][7:28]).reshape(3, 7)

    def controller_terms(self, q: ArrayLike) -> tuple[NDArray[np.float64], Vec]:
        """P_o (3 x 7) and G_t (6) from one validated evaluation: the controller's hot path."""
        t, qt = self._geometry_raw(q)
        p = self.params
        g = gravity_terms(*qt, p.l1, p.l2)
        mog = p.mo * p.g
        # G_t = (G_r + G_o)[:6] = base + m_o g (grad z_m - grad w), see gravity_split.
        G_t = self._gravity_base[:6] + mog * (np.array(g[0:6]) - np.array(g[7:13]))
        return np.array(t[7:28]).reshape(3, 7), G_t

    def swing_terms(self, q: ArrayLike) -> tuple[NDArray[np.float64], Vec, float, Vec]:
        """P_o (3 x 7), G_t (6), ``w = d_p L / d`` and xi_o from one validated evaluation.

        The anti-swing controller's hot path: ``m_o g w`` is the swing's stiffness
        (:mod:`groundstation.core.linear`), xi_o tells whether the cargo is where the
        model puts it.
        """
        t, qt = self._geometry_raw(q)
        p = self.params
        g = gravity_terms(*qt, p.l1, p.l2)
        mog = p.mo * p.g
        G_t = self._gravity_base[:6] + mog * (np.array(g[0:6]) - np.array(g[7:13]))
        return np.array(t[7:28]).reshape(3, 7), G_t, float(g[13]), np.array(t[4:7])

    def cargo_position_and_jacobian(self, q: ArrayLike) -> tuple[Vec, NDArray[np.float64]]:
        """xi_o and P_o from one evaluation (the controller's hot path)."""
        t, _ = self._geometry_raw(q)
        return np.array(t[4:7]), np.array(t[7:28]).reshape(3, 7)

    def jacobian_rate(self, q: ArrayLike, qd: ArrayLike) -> NDArray[np.float64]:
        """dP_o/dt (3 x 7) along the velocity ``qd``."""
        _, qt = self._geometry_raw(q)  # validates q
        p = self.params
        qda = np.asarray(qd, dtype=float)
        if qda.shape != (7,):
            raise ValueError(f"qd must have 7 entries, got {qda.shape}")
        v1, v2, v3, v4, v5, v6, v7 = (float(v) for v in qda)
        terms = jacobian_rate_terms(*qt, v1, v2, v3, v4, v5, v6, v7, p.l1, p.l2)
        return np.array(terms, dtype=float).reshape(3, 7)

    # -- dynamics ---------------------------------------------------------------------------
    def mass_matrix(self, q: ArrayLike) -> NDArray[np.float64]:
        """M_c(q), 7 x 7, symmetric positive definite where the model is regular."""
        P = self.jacobian(q)
        return np.diag(self._mass_diag) + self.params.mo * (P.T @ P)

    def coriolis(self, q: ArrayLike, qd: ArrayLike) -> NDArray[np.float64]:
        """V_c(q, q') = m_o P_o^T dP_o/dt, 7 x 7."""
        return self.params.mo * (self.jacobian(q).T @ self.jacobian_rate(q, qd))

    def gravity_split(self, q: ArrayLike) -> tuple[Vec, Vec, Vec, Vec]:
        """The split (17): ``G_r``, ``G_s``, ``G_o`` (7 each) and ``G_t`` (6).

        ``G_r`` is the gradient of the potential with the cargo at Q_m,
        ``G_s`` that of ``-m_o g w cos(theta_s)`` with ``w = d_p L / d``,
        ``G_o`` is ``G_s`` at theta_s = 0 and ``G_t`` the first six entries of
        ``G_r + G_o``: the cable load of the cargo hanging at rest.
        """
        q = np.asarray(q, dtype=float)
        _, qt = self._geometry_raw(q)
        p = self.params
        t = gravity_terms(*qt, p.l1, p.l2)
        mog = p.mo * p.g
        grad_zm = np.array(t[0:7])
        grad_w = np.zeros(7)
        grad_w[:6] = t[7:13]
        w = t[13]
        th = float(q[6])
        G_r = self._gravity_base + mog * grad_zm
        G_s = -mog * math.cos(th) * grad_w
        G_s[6] = mog * w * math.sin(th)
        G_o = -mog * grad_w
        G_t = (G_r + G_o)[:6]
        return G_r, G_s, G_o, G_t

    def cable_load(self, q: ArrayLike) -> Vec:
        """G_t(q): the dynamic compensation term of (35), 6 entries."""
        return self.gravity_split(q)[3]

    def gravity(self, q: ArrayLike) -> Vec:
        """G(q) = dH/dq (7)."""
        G_r, G_s, _, _ = self.gravity_split(q)
        return G_r + G_s

    def drag_forces(
        self, q: ArrayLike, qd: ArrayLike, d_q1: ArrayLike, d_q2: ArrayLike, d_c: float
    ) -> Vec:
        """Generalised drag F_a (7) of the paper's linear drag model (8)."""
        qdv = np.asarray(qd, dtype=float)
        P = self.jacobian(q)
        f_c = -d_c * (P @ qdv)
        F_a: Vec = P.T @ f_c
        F_a[:3] -= np.asarray(d_q1, dtype=float) * qdv[:3]
        F_a[3:6] -= np.asarray(d_q2, dtype=float) * qdv[3:6]
        return F_a

    def forward_dynamics(
        self, q: ArrayLike, qd: ArrayLike, F: ArrayLike, F_a: ArrayLike | None = None
    ) -> Vec:
        """q'' from (9) for generalised input forces ``F`` (and drag ``F_a``)."""
        q = np.asarray(q, dtype=float)
        qd = np.asarray(qd, dtype=float)
        P = self.jacobian(q)
        Pdot = self.jacobian_rate(q, qd)
        M = np.diag(self._mass_diag) + self.params.mo * (P.T @ P)
        rhs = np.asarray(F, dtype=float) - self.params.mo * (P.T @ (Pdot @ qd)) - self.gravity(q)
        if F_a is not None:
            rhs = rhs + np.asarray(F_a, dtype=float)
        return np.linalg.solve(M, rhs)

    def energy(self, q: ArrayLike, qd: ArrayLike) -> tuple[float, float]:
        """Kinetic energy T (4) and potential energy H (5)."""
        q = np.asarray(q, dtype=float)
        qd = np.asarray(qd, dtype=float)
        p = self.params
        xi_o, P = self.cargo_position_and_jacobian(q)
        v_o = P @ qd
        T = 0.5 * (p.m1 * qd[:3] @ qd[:3] + p.m2 * qd[3:6] @ qd[3:6] + p.mo * v_o @ v_o)
        H = p.g * (p.m1 * q[2] + p.m2 * q[5] + p.mo * xi_o[2])
        return float(T), float(H)
