"""Gains of the anti-swing controller: discrete LQR with integral action on the linearised model.

The design plant (see :mod:`groundstation.core.linear`) is the paper's model linearised
about a hovering formation after the controller has added the cable load ``G_t(xi)``::

    M dq'' + diag(0, K_thth) dq = [f, 0],      f = what the vehicles produce of v = u - G_t(xi)

with the state ``x = [e (6), theta~, e' (6), theta~', z (6), f (6)]``: the formation's
tracking error, the swing's deviation from the swing the reference implies, their
rates, ``z = integral of e`` (integral action: a constant force disturbance -- steady
wind, a wrong cargo mass, a thrust-model error -- leaves no offset) and the force the
vehicles produce.

The vehicles produce the commanded force late: their attitude loop must first tilt them
(PX4's, and the emulator's: 10 % of a tilt step after 52 ms, 63 % after 123 ms) and the
motors lag. :class:`Actuator` models each axis as a dead time of whole control periods
followed by a first-order lag, ``f' = (v(t - delay) - f) / lag``; the design plant
includes it, with the commands still in flight as states (``[x, v_{k-1} .. v_{k-D}]``),
which the controller knows because they are its own. It is discretised with a
zero-order hold at the control period (the controller's own ZOH, exactly), and
``v = -K x`` minimises ``sum x'Qx + v'Rv`` (``scipy.linalg.solve_discrete_are``).

The weights follow Bryson's rule: ``Q = diag(1 / x_max^2)``, ``R = diag(1 / v_max^2)``,
with every ``x_max``/``v_max`` an acceptable excursion stated in the mission
(``[control.antiswing]``) or derived from the system (:class:`AntiSwingWeights`).

:func:`closed_loop_poles` closes the gains around a plant whose actuator may differ from
the design's (the controller estimates what it cannot measure through its design
actuator), the margin check of the tests over a grid of formations and cable lengths.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from groundstation.core.linear import FormationLinearization
from groundstation.core.model import ModelParams
from groundstation.errors import ControllerError

__all__ = [
    "N_STATE",
    "Actuator",
    "AntiSwingWeights",
    "GainSet",
    "closed_loop_poles",
    "design_gains",
    "discretise",
]

Mat = NDArray[np.float64]

#: e (6), theta~ (1), e' (6), theta~' (1), z (6), f (6): the force the vehicles produce
N_STATE = 26


@dataclass(frozen=True)
class AntiSwingWeights:
    """Acceptable excursions (Bryson's rule) that set the LQR weights.

    Attributes
    ----------
    position_m : float
        Tracking error per axis worth one unit of cost.
    velocity_mps : float
        Tracking-rate error per axis.
    swing_deg : float
        Swing (deviation from the quasi-static swing).
    swing_rate_dps : float
        Swing rate.
    integral_ms : float
        Integral of the tracking error (m s).
    force_n : tuple of float
        Force per vehicle beyond the cable load and feed-forward (N), one per vehicle.
    vertical_factor : float
        Vertical errors are worth ``vertical_factor`` times more: height is cheap to hold
        (no tilt, no swing), and the cargo hangs close to the floor (indoors, 4 cm above
        it at the paper's start), so a heavier cargo than believed must not sink it.
    """

    position_m: float
    velocity_mps: float
    swing_deg: float
    swing_rate_dps: float
    integral_ms: float
    force_n: tuple[float, float]
    vertical_factor: float = 4.0

    @classmethod
    def for_system(cls, params: ModelParams, swing_omega: float) -> AntiSwingWeights:
        """Defaults derived from the system (masses, cables) alone.

        * force budget: a quarter of the weight each vehicle carries
          (``0.25 (m_i + m_o / 2) g``), which keeps the commanded tilt near 14 deg;
        * position 0.1 m and velocity 0.5 m/s: the scale of the paper's tracking errors;
        * swing 2 deg (the arrival tolerance) and its rate at the swing frequency
          (``omega * 2 deg``): a swing costs as much as ten centimetres;
        * integral: the position scale over one swing period: an offset is gone within a
          few periods, slow enough against the swing not to excite it.
        """
        share = 0.5 * params.mo
        force = tuple(0.25 * (m + share) * params.g for m in (params.m1, params.m2))
        period = 2.0 * math.pi / swing_omega
        return cls(
            position_m=0.10,
            velocity_mps=0.5,
            swing_deg=2.0,
            swing_rate_dps=math.degrees(swing_omega * math.radians(2.0)),
            integral_ms=0.10 * period,
            force_n=(force[0], force[1]),
        )

    def validate(self) -> None:
        for name in ("position_m", "velocity_mps", "swing_deg", "swing_rate_dps", "integral_ms"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ControllerError(f"antiswing weight {name} must be positive, got {v!r}")
        if len(self.force_n) != 2 or not all(math.isfinite(f) and f > 0 for f in self.force_n):
            raise ControllerError(
                f"antiswing force_n must be two positive forces, got {self.force_n!r}"
            )
        if not (math.isfinite(self.vertical_factor) and self.vertical_factor > 0):
            raise ControllerError("antiswing vertical_factor must be positive")

    def matrices(self) -> tuple[Mat, Mat]:
        """``(Q, R)`` of the LQR cost (state order of :data:`N_STATE`)."""
        self.validate()
        vf = self.vertical_factor
        axis = np.array([1.0, 1.0, vf, 1.0, 1.0, vf])
        q = np.concatenate(
            [
                (axis / self.position_m) ** 2,
                [1.0 / math.radians(self.swing_deg) ** 2],
                (axis / self.velocity_mps) ** 2,
                [1.0 / math.radians(self.swing_rate_dps) ** 2],
                (axis / self.integral_ms) ** 2,
                np.zeros(6),  # the produced force is not penalised, the command is
            ]
        )
        f = np.repeat(np.asarray(self.force_n, dtype=float), 3)
        return np.diag(q), np.diag(1.0 / f**2)


@dataclass(frozen=True)
class GainSet:
    """LQR gains at one formation.

    Attributes
    ----------
    xi : ndarray, (6,)
        The formation they were designed for.
    K : ndarray, (6, 26 + 6 D)
        ``v = -K [x, v_{k-1} .. v_{k-D}]``.
    omega : float
        The swing frequency there (vehicles held), rad/s.
    spectral_radius : float
        Largest |eigenvalue| of the discrete closed loop of the design plant (< 1).
    """

    xi: NDArray[np.float64]
    K: Mat
    omega: float
    spectral_radius: float


@dataclass(frozen=True)
class Actuator:
    """How the vehicles' force follows the command, per axis (x1, y1, z1, x2, y2, z2).

    Attributes
    ----------
    lag_s : tuple of float
        First-order time constants (s).
    delay_steps : tuple of int
        Dead times in whole control periods.
    """

    lag_s: tuple[float, ...]
    delay_steps: tuple[int, ...]

    def __post_init__(self) -> None:
        if len(self.lag_s) != 6 or not all(math.isfinite(v) and v > 0 for v in self.lag_s):
            raise ControllerError(f"actuator lags must be 6 positive times, got {self.lag_s!r}")
        if len(self.delay_steps) != 6 or not all(0 <= d <= 50 for d in self.delay_steps):
            raise ControllerError(
                f"actuator delays must be 6 steps in 0..50, got {self.delay_steps!r}"
            )

    @classmethod
    def per_axis(
        cls, lag: tuple[float, float], delay_s: tuple[float, float], dt: float
    ) -> Actuator:
        """Horizontal and vertical lag and dead time (s), the dead time rounded to periods."""
        dh, dv = (int(round(d / dt)) for d in delay_s)
        h, v = lag
        return cls((h, h, v, h, h, v), (dh, dh, dv, dh, dh, dv))

    @property
    def depth(self) -> int:
        """How many past commands are still in flight (the longest dead time)."""
        return max(self.delay_steps)

    def alpha(self, dt: float) -> NDArray[np.float64]:
        """Per-step decay of the lag, ``exp(-dt / lag)``."""
        return np.asarray(np.exp(-dt / np.asarray(self.lag_s)), dtype=float)

    def taps(self) -> list[NDArray[np.float64]]:
        """``S_i`` (6 x 6 selectors): the plant's input is ``sum_i S_i v_{k-i}``."""
        out = []
        for i in range(self.depth + 1):
            out.append(np.diag([1.0 if d == i else 0.0 for d in self.delay_steps]))
        return out


def continuous_plant(lin: FormationLinearization, lag_s: NDArray[np.float64]) -> tuple[Mat, Mat]:
    """``(A, B)`` of the design plant with integral and force-lag states (26 states).

    ``lag_s`` (6): first-order time constant of each force axis, ``f' = (u - f) / lag``,
    ``u`` the command as it reaches the vehicle.
    """
    A14, B14 = lin.design_plant()
    A = np.zeros((N_STATE, N_STATE))
    A[:14, :14] = A14
    A[:14, 20:26] = B14  # the plant is driven by the force it produces, f
    A[14:20, 0:6] = np.eye(6)  # z' = e
    A[20:26, 20:26] = -np.diag(1.0 / lag_s)
    B = np.zeros((N_STATE, 6))
    B[20:26, :] = np.diag(1.0 / lag_s)
    return A, B


def discretise(A: Mat, B: Mat, dt: float) -> tuple[Mat, Mat]:
    """Zero-order-hold discretisation (the exponential of the augmented matrix)."""
    n, m = B.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = A
    aug[:n, n:] = B
    e = scipy.linalg.expm(aug * dt)
    return e[:n, :n], e[:n, n:]


def design_plant(lin: FormationLinearization, actuator: Actuator, dt: float) -> tuple[Mat, Mat]:
    """Discrete ``(F, G)`` of the design plant with the commands in flight as states.

    State ``[x (26), v_{k-1} .. v_{k-D}]``, input ``v_k``.
    """
    A, B = continuous_plant(lin, np.asarray(actuator.lag_s))
    Ad, Bd = discretise(A, B, dt)
    D = actuator.depth
    S = actuator.taps()
    n = N_STATE + 6 * D
    F = np.zeros((n, n))
    G = np.zeros((n, 6))
    F[:N_STATE, :N_STATE] = Ad
    G[:N_STATE] = Bd @ S[0]
    for i in range(1, D + 1):
        F[:N_STATE, N_STATE + 6 * (i - 1) : N_STATE + 6 * i] = Bd @ S[i]
    if D:
        G[N_STATE : N_STATE + 6] = np.eye(6)
        for i in range(1, D):
            a = N_STATE + 6 * i
            F[a : a + 6, a - 6 : a] = np.eye(6)
    return F, G


def design_gains(
    lin: FormationLinearization, weights: AntiSwingWeights, dt: float, actuator: Actuator
) -> GainSet:
    """Discrete LQR gains at the formation ``lin`` for control period ``dt``."""
    if not (math.isfinite(dt) and 0 < dt <= 0.1):
        raise ControllerError(f"control period must be within (0, 0.1] s, got {dt!r}")
    Qx, R = weights.matrices()
    F, G = design_plant(lin, actuator, dt)
    Q = np.zeros_like(F)
    Q[:N_STATE, :N_STATE] = Qx  # commands in flight cost nothing of their own
    try:
        P = scipy.linalg.solve_discrete_are(F, G, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ControllerError(f"no LQR solution at formation {lin.xi}: {exc}") from None
    K = np.linalg.solve(R + G.T @ P @ G, G.T @ P @ F)
    rho = float(np.abs(np.linalg.eigvals(F - G @ K)).max())
    if not rho < 1.0:
        raise ControllerError(f"LQR closed loop unstable at formation {lin.xi} (rho = {rho})")
    return GainSet(xi=lin.xi.copy(), K=K, omega=lin.omega_held, spectral_radius=rho)


def closed_loop_poles(
    lin: FormationLinearization,
    K: Mat,
    dt: float,
    design: Actuator,
    true: Actuator | None = None,
) -> NDArray[np.complex128]:
    """z-plane poles of the linearised loop as the controller runs it.

    The controller does not measure the force its vehicles produce: it estimates it by
    running its own commands through the ``design`` actuator. The plant's actuator may
    differ (``true``: another lag, another dead time). State: ``[x (20), f (6), f^ (6),
    v_{k-1} .. v_{k-D}]``, ``D`` the longer of the two dead times.
    """
    plant = design if true is None else true
    A, B = continuous_plant(lin, np.asarray(plant.lag_s))
    Ad, Bd = discretise(A, B, dt)
    alpha = design.alpha(dt)
    D = max(design.depth, plant.depth)
    St = plant.taps() + [np.zeros((6, 6))] * (D - plant.depth)
    Sd = design.taps() + [np.zeros((6, 6))] * (D - design.depth)
    nx = N_STATE  # x (20) and the true f (6)
    i_fh = nx
    i_buf = nx + 6
    size = i_buf + 6 * D
    # the command v_k = -K [x (20), f^ (6), v_{k-1} .. v_{k-Dd}] as a row block over the state
    Kv = np.zeros((6, size))
    Kv[:, :20] = K[:, :20]
    Kv[:, i_fh : i_fh + 6] = K[:, 20:26]
    for i in range(1, design.depth + 1):
        Kv[:, i_buf + 6 * (i - 1) : i_buf + 6 * i] = K[:, 26 + 6 * (i - 1) : 26 + 6 * i]
    T = np.zeros((size, size))
    # true plant
    T[:nx, :nx] = Ad
    T[:nx, :] += Bd @ St[0] @ (-Kv)
    for i in range(1, D + 1):
        T[:nx, i_buf + 6 * (i - 1) : i_buf + 6 * i] += Bd @ St[i]
    # the controller's estimate of f, through the design actuator
    T[i_fh : i_fh + 6, i_fh : i_fh + 6] = np.diag(alpha)
    T[i_fh : i_fh + 6, :] += np.diag(1.0 - alpha) @ Sd[0] @ (-Kv)
    for i in range(1, D + 1):
        T[i_fh : i_fh + 6, i_buf + 6 * (i - 1) : i_buf + 6 * i] += np.diag(1.0 - alpha) @ Sd[i]
    # the commands in flight
    if D:
        T[i_buf : i_buf + 6, :] = -Kv
        for i in range(1, D):
            a = i_buf + 6 * i
            T[a : a + 6, a - 6 : a] = np.eye(6)
    return np.asarray(np.linalg.eigvals(T))
