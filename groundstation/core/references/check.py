"""Checking a reference against the flight envelope before it is flown.

:func:`check_reference` samples a reference and evaluates, with the controller's model,
what flying it asks of the vehicles and the cables if they follow it exactly, the cargo
accelerating with them at its quasi-static swing (:mod:`groundstation.core.linear`):

* the formation is reachable all along: the model is regular (cables neither too short
  nor too long for the vehicles' distance, one vehicle not above the other) with
  ``cable_margin_m`` to spare;
* the feed-forward force ``u_i = G_t(xi_d) + (M_xixi a_d)_i`` tilts each vehicle by no more
  than ``max_tilt_deg`` and needs no more than ``max_thrust_n``;
* both cables stay taut: the tensions that carry the cargo along, ``m_o (a_o + g e3) =
  T1 n1 + T2 n2``, stay above ``min_tension_n``;
* each vehicle stays inside the geofence, and within the speed, acceleration and
  quasi-static swing limits.

A violation raises :class:`~groundstation.core.references.base.ReferenceError` naming the
time and, for waypoints, the segment (``label_at``); otherwise the peaks come back as a
:class:`ReferenceReport`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from groundstation.core.linear import FormationLinearization, linearize
from groundstation.core.model import DualLiftModel
from groundstation.core.references.base import Reference, ReferenceError
from groundstation.core.references.piecewise import PiecewisePolynomial
from groundstation.errors import ModelSingularityError

__all__ = ["Envelope", "FeedForward", "ReferenceReport", "check_reference"]

Vec = NDArray[np.float64]

#: Relative slack on limits a duration was computed to meet exactly.
_TOL = 1e-6


@dataclass(frozen=True)
class Envelope:
    """What a reference may ask of the vehicles (ENU, SI units, degrees).

    ``None`` for a limit means it is not checked.
    """

    max_tilt_deg: float
    max_thrust_n: tuple[float, float]
    min_tension_n: float
    max_speed_mps: float | None = None
    max_accel_mps2: float | None = None
    max_swing_deg: float | None = None
    geofence_min: tuple[float, float, float] | None = None
    geofence_max: tuple[float, float, float] | None = None
    cable_margin_m: float = 0.02

    def __post_init__(self) -> None:
        if not 0.0 < self.max_tilt_deg < 90.0:
            raise ReferenceError(f"max_tilt_deg must be within (0, 90), got {self.max_tilt_deg}")
        if len(self.max_thrust_n) != 2 or not all(f > 0 for f in self.max_thrust_n):
            raise ReferenceError(f"max_thrust_n must be two positive forces, {self.max_thrust_n}")


@dataclass(frozen=True)
class ReferenceReport:
    """The peaks of a checked reference (what flying it exactly would ask)."""

    duration_s: float
    peak_speed_mps: float
    peak_accel_mps2: float
    peak_tilt_deg: float
    peak_thrust_n: float
    min_tension_n: float
    peak_swing_deg: float  #: quasi-static swing


@dataclass(frozen=True)
class _ShapeTerms:
    """What the model says about one formation shape (xi2 - xi1), hovering."""

    lin: FormationLinearization
    load: Vec  #: G_t (6)
    rho: NDArray[np.float64]  #: P_o's first six columns (3 x 6): cargo acceleration = rho a
    cables: NDArray[np.float64]  #: pseudo-inverse of [n1 n2] (2 x 3): tensions from the force
    unreachable: str | None


class FeedForward:
    """The model's view of a formation flying a reference: linearisation, load, cables.

    Cached by the formation's shape (the model is invariant to translation), so a
    reference that keeps its shape costs one model evaluation, however many samples.
    """

    def __init__(self, model: DualLiftModel, cable_margin_m: float = 0.02) -> None:
        self.model = model
        self.margin = cable_margin_m
        self._cache: dict[tuple[float, float, float], _ShapeTerms] = {}

    def terms(self, xi: Vec) -> _ShapeTerms:
        """The terms of the hovering formation ``xi`` (6)."""
        r = xi[3:] - xi[:3]
        key = (round(float(r[0]), 5), round(float(r[1]), 5), round(float(r[2]), 5))
        hit = self._cache.get(key)
        if hit is None:
            hit = self._compute(np.array([0.0, 0.0, 0.0, *key]))
            self._cache[key] = hit
        return hit

    def _compute(self, shape: Vec) -> _ShapeTerms:
        why = _geometry_ok(self.model, shape, self.margin)
        if why is not None:
            nan = np.full(6, np.nan)
            lin = FormationLinearization(shape, np.full((7, 7), np.nan), math.nan)
            return _ShapeTerms(lin, nan, np.full((3, 6), np.nan), np.full((2, 3), np.nan), why)
        lin = linearize(self.model, shape)
        q = np.concatenate([shape, [0.0]])
        xi_o, P = self.model.cargo_position_and_jacobian(q)
        load = self.model.cable_load(q)
        n1 = shape[:3] - xi_o
        n2 = shape[3:] - xi_o
        N = np.column_stack([n1 / np.linalg.norm(n1), n2 / np.linalg.norm(n2)])
        return _ShapeTerms(lin, load, P[:, :6], np.linalg.pinv(N), None)

    def forces(self, xi: Vec, a: Vec) -> tuple[Vec, float]:
        """Feed-forward thrust vectors ``G_t + M_xixi a`` and the quasi-static swing (rad)."""
        st = self.terms(xi)
        return st.load + st.lin.M[:6, :6] @ a, st.lin.quasi_static_swing(a)


def _geometry_ok(model: DualLiftModel, xi: Vec, margin: float) -> str | None:
    """Why the formation is not reachable with ``margin`` to spare, or None."""
    p = model.params
    d = float(np.linalg.norm(xi[3:] - xi[:3]))
    if d > p.l1 + p.l2 - margin:
        return f"the vehicles are {d:.3f} m apart, the cables reach {p.l1 + p.l2:.3f} m"
    if d < abs(p.l1 - p.l2) + margin:
        return (
            f"the vehicles are {d:.3f} m apart, the cables need more than {abs(p.l1 - p.l2):.3f} m"
        )
    try:
        geo = model.geometry(np.concatenate([xi, [0.0]]))
    except ModelSingularityError as exc:
        return str(exc)
    if geo.d_p < margin:
        return f"one vehicle is above the other (horizontal distance {geo.d_p:.3f} m)"
    if margin > geo.L:
        return f"the cables are nearly in line (virtual cable {geo.L:.3f} m)"
    return None


def check_reference(
    reference: Reference,
    model: DualLiftModel,
    envelope: Envelope,
    *,
    dt: float = 0.02,
    label_at: Callable[[float], str] | None = None,
    name: str = "reference",
    feedforward: FeedForward | None = None,
) -> ReferenceReport:
    """Check ``reference`` against ``envelope`` (module docstring); the report of its peaks.

    The cable tensions are those of the cable plane at rest (the swing carries the
    force across it), exact to first order in the quasi-static swing.

    Raises
    ------
    ReferenceError
        At the first sample that breaks a limit, naming its time (and ``label_at(t)``).
    """
    end = max(float(reference.end_time), 0.0)
    n = max(int(math.ceil(end / dt)), 1)
    ts = np.linspace(0.0, end, n + 1)
    if isinstance(reference, PiecewisePolynomial):
        samples = reference.sample_many(ts)
    else:
        samples = np.array(
            [np.stack([s.xi_d, s.v_d, s.a_d, s.j_d, s.s_d]) for s in map(reference.sample, ts)]
        )
    env = envelope
    ff = feedforward if feedforward is not None else FeedForward(model, env.cable_margin_m)
    xi, v, a = samples[:, 0], samples[:, 1], samples[:, 2]
    N = ts.size
    u = np.empty((N, 6))
    swing = np.empty(N)
    tension = np.empty((N, 2))
    unreachable: list[str | None] = [None] * N
    g = np.array([0.0, 0.0, model.params.g])
    # Group the samples by formation shape: one set of model terms per shape.
    rel = np.round(xi[:, 3:] - xi[:, :3], 5)
    shapes, which = np.unique(rel, axis=0, return_inverse=True)
    which = which.reshape(-1)
    for j, shape in enumerate(shapes):
        st = ff.terms(np.concatenate([np.zeros(3), shape]))
        rows = which == j
        if st.unreachable is not None:
            for row in np.nonzero(rows)[0]:
                unreachable[int(row)] = st.unreachable
            continue
        aj = a[rows]
        u[rows] = st.load + aj @ st.lin.M[:6, :6].T
        swing[rows] = -(aj @ st.lin.coupling) / st.lin.k_theta
        tension[rows] = (model.params.mo * (aj @ st.rho.T + g)) @ st.cables.T

    def fail(k: int, what: str) -> ReferenceError:
        t = float(ts[k])
        where = f" ({label_at(t)})" if label_at is not None else ""
        return ReferenceError(f"{name}: at t = {t:.2f} s{where}: {what}")

    def first(mask: NDArray[np.bool_]) -> int | None:
        idx = np.nonzero(mask)[0]
        return int(idx[0]) if idx.size else None

    bad = [k for k in range(N) if unreachable[k] is not None]
    if bad:
        raise fail(bad[0], f"formation not reachable: {unreachable[bad[0]]}")
    for i in (0, 1):
        p = xi[:, 3 * i : 3 * i + 3]
        for bound, below in ((env.geofence_min, True), (env.geofence_max, False)):
            if bound is None:
                continue
            out = (
                np.any(p < np.asarray(bound), axis=1)
                if below
                else np.any(p > np.asarray(bound), axis=1)
            )
            k = first(out)
            if k is not None:
                side = "below the geofence minimum" if below else "above the geofence maximum"
                raise fail(
                    k, f"vehicle {i + 1} at {np.round(p[k], 3).tolist()} is {side} {list(bound)}"
                )
    speed = np.stack([np.linalg.norm(v[:, :3], axis=1), np.linalg.norm(v[:, 3:], axis=1)], axis=1)
    accel = np.stack([np.linalg.norm(a[:, :3], axis=1), np.linalg.norm(a[:, 3:], axis=1)], axis=1)
    if env.max_speed_mps is not None:
        k = first(speed.max(axis=1) > env.max_speed_mps * (1 + _TOL))
        if k is not None:
            i = int(np.argmax(speed[k]))
            raise fail(
                k,
                f"vehicle {i + 1} at {speed[k, i]:.2f} m/s, faster than "
                f"max_speed_mps {env.max_speed_mps:g}",
            )
    if env.max_accel_mps2 is not None:
        k = first(accel.max(axis=1) > env.max_accel_mps2 * (1 + _TOL))
        if k is not None:
            i = int(np.argmax(accel[k]))
            raise fail(
                k,
                f"vehicle {i + 1} accelerates at {accel[k, i]:.2f} m/s^2, more than "
                f"max_accel_mps2 {env.max_accel_mps2:g}",
            )
    swing_deg = np.degrees(np.abs(swing))
    if env.max_swing_deg is not None:
        k = first(swing_deg > env.max_swing_deg * (1 + _TOL))
        if k is not None:
            raise fail(
                k,
                f"the acceleration swings the cargo to {swing_deg[k]:.2f} deg "
                f"(quasi-static), more than max_swing_deg {env.max_swing_deg:g}",
            )
    tan_tilt = math.tan(math.radians(env.max_tilt_deg))
    tilt = np.empty((N, 2))
    thrust = np.empty((N, 2))
    for i in (0, 1):
        ui = u[:, 3 * i : 3 * i + 3]
        horizontal = np.hypot(ui[:, 0], ui[:, 1])
        tilt[:, i] = np.degrees(np.arctan2(horizontal, ui[:, 2]))
        thrust[:, i] = np.linalg.norm(ui, axis=1)
        k = first((ui[:, 2] <= 0.0) | (horizontal > tan_tilt * ui[:, 2] * (1 + _TOL)))
        if k is not None:
            raise fail(
                k,
                f"vehicle {i + 1} must tilt {tilt[k, i]:.1f} deg, more than "
                f"max_tilt_deg {env.max_tilt_deg:g}",
            )
        k = first(thrust[:, i] > env.max_thrust_n[i] * (1 + _TOL))
        if k is not None:
            raise fail(
                k,
                f"vehicle {i + 1} needs {thrust[k, i]:.1f} N of thrust, more than "
                f"{env.max_thrust_n[i]:.1f} N",
            )
    k = first(tension.min(axis=1) < env.min_tension_n)
    if k is not None:
        i = int(np.argmin(tension[k]))
        raise fail(
            k,
            f"cable {i + 1} would carry {tension[k, i]:.2f} N, less than "
            f"min_tension_n {env.min_tension_n:g} (it would go slack)",
        )
    return ReferenceReport(
        duration_s=end,
        peak_speed_mps=float(speed.max()),
        peak_accel_mps2=float(accel.max()),
        peak_tilt_deg=float(tilt.max()),
        peak_thrust_n=float(thrust.max()),
        min_tension_n=float(tension.min()),
        peak_swing_deg=float(swing_deg.max()),
    )
