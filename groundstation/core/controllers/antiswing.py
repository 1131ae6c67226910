"""The anti-swing controller: LQR with swing feedback, integral action and swing planning.

An extension of the paper, not part of it (the paper's two controllers stay as printed).
Designed from the model (:mod:`groundstation.core.linear`, :mod:`.lqr`)::

    u = G_t(xi)                                     cable load, as in (35)
        + M(q) [a_r, th_r''] (+ lead by the delay)   feed-forward of the planned motion
        - K(t) [e, th - th_r, e', th' - th_r', z, f^ - f_ff, v_fb(k-1) .. v_fb(k-D)]

* ``G_t(xi)`` cancels the cable load's stiffness exactly, which leaves the linear
  design plant ``M dq'' + diag(0, m_o g w) dq = [f, 0]``.
* **Swing planning.** A formation accelerating at ``a_d`` carries the cargo along only
  at the swing ``th_r = -M_thxi a_d / (m_o g w)`` (the quasi-static swing). For the cargo
  to swing exactly ``th_r`` -- no more, and no oscillation about it -- the theta_s row of
  the model, ``M_thxi xi'' + M_thth th'' + m_o g w th = 0``, asks the vehicles to lead the
  reference by ``-M_thth th_r M_thxi / |M_thxi|^2`` (the classical flat output of a
  pendulum: the suspension point leads the load by ``L/g`` times its acceleration). The
  vehicles track ``xi_r = xi_d + lead``, the swing tracks ``th_r``, and
  ``M_xixi a_r + M_xith th_r''`` (rows 1-6 of (9)) is the force that flies it; it uses the
  reference's derivatives up to the snap ``s_d``. ``lead = false`` tracks ``xi_d`` itself.
* **Swing feedback.** What is left -- the swing's deviation from ``th_r`` (an initial
  swing, a gust, a model error) -- is what the LQR damps, by moving the vehicles.
* **Integral action.** ``z`` integrates ``e``: a steady force (wind on vehicles and
  cargo, a wrong cargo mass, a thrust-model error) leaves no offset. Anti-windup: a
  vehicle's axes do not integrate while its command saturates (tilt or thrust), and the
  integral's share of the output is bounded by ``integral_limit_n``.
* **The inner loop is not instantaneous.** The force arrives a dead time and a lag
  after the command (:class:`~groundstation.core.controllers.lqr.Actuator`, from
  ``lag_s`` and ``delay_s``). The design includes both; the controller estimates the
  force ``f^`` by running its own commands through the same actuator model and keeps
  the commands still in flight as states; the feed-forward is led by the delay and lag.
  Robustness to an actuator unlike the design:
  :func:`~groundstation.core.controllers.lqr.closed_loop_poles`.

``K(t)`` comes from discrete LQR (``lqr.design_gains``) at the formations the reference
passes through, every ``schedule_step_s`` of reference time (at most 11), precomputed
when the reference is set and interpolated per tick; formations of the same shape share
one design (the model is invariant to translation; a cache keeps them across
controllers). No Riccati equation is solved in a tick. A design costs 0.05-0.3 s (and
holds the interpreter's lock for tens of ms), so a formation whose shape is within
:data:`HOLD_REDESIGN_M` of the shape of the last design made keeps that design: a held
target moved about (takeoff, ramps, measured positions) designs nothing, nor does a move
that keeps the formation's shape. A flight app prepares a fresh controller for a new
reference off its control loop and swaps it in.

Where the model breaks down, :meth:`AntiSwingController.step` never raises: a
non-finite input, a configuration near a singularity of the model, a swing beyond the
linearisation's validity, or a cargo the model puts on the ground (when the mission
gives the ground's height) switch to a safe law -- a critically damped PD on each
vehicle's position with the cable load (or, if the model cannot give it, each vehicle's
share of the weight) and no swing feedback -- with the integrator frozen. The output's
internals say which law ran and why (``mode``, ``degraded``).
"""

from __future__ import annotations

import bisect
import functools
import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from groundstation.core.controllers.base import (
    ControlOutput,
    ReferenceFollower,
    SystemState,
    step_dt,
)
from groundstation.core.controllers.lqr import (
    N_STATE,
    Actuator,
    AntiSwingWeights,
    GainSet,
    design_gains,
)
from groundstation.core.linear import linearize
from groundstation.core.model import DualLiftModel, ModelParams
from groundstation.errors import ControllerError

__all__ = ["AntiSwingController", "AntiSwingSettings"]

Vec = NDArray[np.float64]

_E3 = np.array([0.0, 0.0, 1.0])
#: Most gain designs one reference schedules (each is a Riccati solve when set).
MAX_SCHEDULE = 11
#: A formation whose shape (xi2 - xi1) is within this (m, per axis) of the shape the last
#: design was made for keeps that design (the gains change by 2 % at most over it).
HOLD_REDESIGN_M = 0.02


@dataclass(frozen=True)
class AntiSwingSettings:
    """``[control.antiswing]``: every gain and limit; ``None`` is derived from the system.

    The LQR weights (``position_m`` .. ``force_n``, ``vertical_factor``) are the
    acceptable excursions of :class:`~groundstation.core.controllers.lqr.AntiSwingWeights`.

    Attributes
    ----------
    lag_s, delay_s : tuple of float
        How the force follows the command, horizontal and vertical (s): a dead time, then
        a first-order lag. The horizontal force needs the vehicle to tilt (a PX4-like
        attitude loop reaches 10 % of a tilt step after about 50 ms and 63 % after
        about 120 ms: 0.04 s + 0.08 s); the vertical one only the motors (35 ms).
    integral_limit_n : float or None
        Largest share of the output the integrator may hold, per axis (N); default a
        third of the weight each vehicle carries.
    max_swing_deg : float
        Beyond this swing the linearisation is not trusted: the safe law flies.
    max_error_m : float
        A vehicle's tracking error is scaled back to this length (direction kept) before
        the linear law sees it: a far target (a step) is approached at a bounded pull.
    ground_z : float or None
        Height of the ground (m, world frame) if the mission knows it: a cargo the model
        puts within 2 cm of it is resting, and the safe law flies. ``None``: not checked.
    schedule_step_s : float
        Spacing of the gain schedule along the reference (s of reference time).
    safe_bandwidth_rad_s : float
        Natural frequency of the safe law's PD (critically damped).
    lead : bool
        Plan the swing the reference implies (module docstring); ``false`` tracks the
        reference itself with the quasi-static swing as the swing's reference.
    """

    position_m: float | None = None
    velocity_mps: float | None = None
    swing_deg: float | None = None
    swing_rate_dps: float | None = None
    integral_ms: float | None = None
    force_n: tuple[float, float] | None = None
    vertical_factor: float = 4.0
    lag_s: tuple[float, float] = (0.08, 0.035)
    delay_s: tuple[float, float] = (0.04, 0.0)
    integral_limit_n: float | None = None
    max_swing_deg: float = 40.0
    max_error_m: float = 0.3
    ground_z: float | None = None
    schedule_step_s: float = 0.5
    safe_bandwidth_rad_s: float = 1.5
    lead: bool = True

    def __post_init__(self) -> None:
        if len(self.lag_s) != 2 or not all(math.isfinite(v) and v > 0 for v in self.lag_s):
            raise ControllerError(f"lag_s must be two positive times, got {self.lag_s!r}")
        if len(self.delay_s) != 2 or not all(
            math.isfinite(v) and 0 <= v <= 0.5 for v in self.delay_s
        ):
            raise ControllerError(
                f"delay_s must be two times within [0, 0.5], got {self.delay_s!r}"
            )
        if self.integral_limit_n is not None and not self.integral_limit_n >= 0:
            raise ControllerError("integral_limit_n must be >= 0")
        if not 0 < self.max_swing_deg < 90:
            raise ControllerError("max_swing_deg must be within (0, 90)")
        if not (math.isfinite(self.max_error_m) and self.max_error_m > 0):
            raise ControllerError("max_error_m must be positive")
        if not (math.isfinite(self.schedule_step_s) and self.schedule_step_s > 0):
            raise ControllerError("schedule_step_s must be positive")
        if not (math.isfinite(self.safe_bandwidth_rad_s) and self.safe_bandwidth_rad_s > 0):
            raise ControllerError("safe_bandwidth_rad_s must be positive")

    def weights(self, params: ModelParams, swing_omega: float) -> AntiSwingWeights:
        """The LQR weights: the mission's where it gives them, else derived from the system."""
        w = AntiSwingWeights.for_system(params, swing_omega)
        given = {
            name: getattr(self, name)
            for name in (
                "position_m",
                "velocity_mps",
                "swing_deg",
                "swing_rate_dps",
                "integral_ms",
                "force_n",
            )
            if getattr(self, name) is not None
        }
        w = replace(w, vertical_factor=self.vertical_factor, **given)
        w.validate()
        return w

    def actuator(self, dt: float) -> Actuator:
        """The design actuator at control period ``dt``."""
        return Actuator.per_axis(self.lag_s, self.delay_s, dt)


@functools.lru_cache(maxsize=256)
def _gains_for_shape(
    params: ModelParams,
    settings: AntiSwingSettings,
    dt: float,
    shape: tuple[float, float, float],
) -> GainSet:
    """LQR gains for a formation of relative position ``shape`` (xi2 - xi1), cached.

    The model is invariant to translation, so the design depends on the shape alone; a
    Monte Carlo campaign of one mission designs each shape once.
    """
    model = DualLiftModel(params)
    lin = linearize(model, np.array([0.0, 0.0, 0.0, *shape]))
    weights = settings.weights(params, lin.omega_held)
    return design_gains(lin, weights, dt, settings.actuator(dt))


def design_for(
    params: ModelParams, settings: AntiSwingSettings, rate_hz: float, xi: ArrayLike
) -> GainSet:
    """The gains the controller flies at the formation ``xi`` (tests, reports)."""
    x = np.asarray(xi, dtype=float).reshape(6)
    r = x[3:] - x[:3]
    shape = (round(float(r[0]), 3), round(float(r[1]), 3), round(float(r[2]), 3))
    return _gains_for_shape(params, settings, 1.0 / rate_hz, shape)


class _DegradedError(Exception):
    """Internal: the model cannot be trusted this tick (the reason is the message)."""


@dataclass
class AntiSwingController(ReferenceFollower):
    """LQR anti-swing controller (module docstring), in the common interface.

    Parameters
    ----------
    params : ModelParams
        The model the controller believes.
    settings : AntiSwingSettings
    xi1_d, xi2_d : array_like
        Target positions (held until :meth:`set_reference`).
    rate_hz : float
        Control rate: the gains are designed for its zero-order hold.
    max_tilt_deg : float
        The setpoint conversion's tilt clamp (anti-windup knows when it bites).
    thrust_range_n : tuple of (float, float)
        Collective thrust each vehicle can produce (N), for anti-windup.
    """

    params: ModelParams
    settings: AntiSwingSettings
    xi1_d: ArrayLike
    xi2_d: ArrayLike
    rate_hz: float = 100.0
    max_tilt_deg: float = 35.0
    thrust_range_n: tuple[tuple[float, float], tuple[float, float]] = ((2.1, 39.9), (2.1, 39.9))
    name: str = "antiswing"
    _schedule_t: list[float] = field(init=False, repr=False, default_factory=list)
    _schedule_K: list[NDArray[np.float64]] = field(init=False, repr=False, default_factory=list)
    #: the last design made (or kept): the shape it was made for, and its gains
    _last_design: tuple[Vec, NDArray[np.float64]] | None = field(
        init=False, repr=False, default=None
    )

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and 10.0 <= self.rate_hz <= 1000.0):
            raise ControllerError(f"rate_hz must be within [10, 1000], got {self.rate_hz!r}")
        self.model = DualLiftModel(self.params)
        p = self.params
        self._dt = 1.0 / self.rate_hz
        self._mass_matrix = np.diag([p.m1] * 3 + [p.m2] * 3)
        self._mog = p.mo * p.g
        # which axes integrate, by (vehicle 1 saturated, vehicle 2 saturated)
        self._masks = {
            (a, b): np.repeat([not a, not b], 3) for a in (False, True) for b in (False, True)
        }
        act = self.settings.actuator(self._dt)
        self._actuator = act
        self._lag = np.asarray(act.lag_s)
        self._depth = act.depth
        self._delays = np.asarray(act.delay_steps)
        self._axes = np.arange(6)
        self._alpha = act.alpha(self._dt)
        # the feed-forward leads by the dead time and the lag of each axis
        self._ff_lead = self._lag + np.asarray(act.delay_steps) * self._dt
        self._tan_tilt = math.tan(math.radians(self.max_tilt_deg))
        share = 0.5 * p.mo
        weight = np.array([p.m1 + share, p.m2 + share]) * p.g
        limit = self.settings.integral_limit_n
        self._i_limit = float(weight.min() / 3.0) if limit is None else float(limit)
        # Safe law: a critically damped PD on each vehicle with its share of the cargo.
        w_s = self.settings.safe_bandwidth_rad_s
        m_eff = np.repeat(weight / p.g, 3)
        self._kp_safe = m_eff * w_s * w_s
        self._kd_safe = m_eff * 2.0 * w_s
        self._weight_share = np.array([0.0, 0.0, weight[0], 0.0, 0.0, weight[1]])
        self._max_swing = math.radians(self.settings.max_swing_deg)
        self._max_error = self.settings.max_error_m
        self.set_target(self.xi1_d, self.xi2_d)
        self.reset()

    # -- reference and gains ------------------------------------------------------------
    def _reference_changed(self) -> None:
        ref = self.reference
        end = max(float(ref.end_time), 0.0)
        n = 1
        if end > 0.0:
            n = min(int(math.ceil(end / self.settings.schedule_step_s)) + 1, MAX_SCHEDULE)
        times = [0.0] if n == 1 else [end * k / (n - 1) for k in range(n)]
        ts: list[float] = []
        Ks: list[NDArray[np.float64]] = []
        failures = []
        last = self._last_design
        for t in times:
            xi = ref.sample(t).xi_d
            shape = xi[3:] - xi[:3]
            if last is not None and float(np.abs(shape - last[0]).max()) <= HOLD_REDESIGN_M:
                K = last[1]  # close enough to the design in use: keep it (module docstring)
            else:
                try:
                    K = design_for(self.params, self.settings, self.rate_hz, xi).K
                except Exception as exc:  # noqa: BLE001 - a singular formation on the way
                    failures.append(f"t = {t:.2f} s: {exc}")
                    continue
                last = (shape, K)
            ts.append(t)
            Ks.append(K)
        if not Ks:
            raise ControllerError(
                "antiswing: no formation of the reference admits a design: " + "; ".join(failures)
            )
        self._schedule_t = ts
        self._schedule_K = Ks
        self._constant_K = all(K is Ks[0] for K in Ks)
        self._last_design = last
        self._hold_load = self._load_at(ref.sample(end).xi_d)

    def _load_at(self, xi: Vec) -> Vec:
        """The cable load holding the formation ``xi`` (the safe law's last resort)."""
        try:
            return self.model.cable_load(np.concatenate([xi, [0.0]]))
        except Exception:  # noqa: BLE001 - a reference ending singular: the weight shares
            return self._weight_share.copy()

    def gains_at(self, t: float) -> NDArray[np.float64]:
        """The scheduled gain matrix (6 x (26 + 6 D)) at reference time ``t``."""
        Ks = self._schedule_K
        if self._constant_K:
            return Ks[0]
        ts = self._schedule_t
        if t <= ts[0]:
            return Ks[0]
        if t >= ts[-1]:
            return Ks[-1]
        j = bisect.bisect_right(ts, t) - 1
        a = (t - ts[j]) / (ts[j + 1] - ts[j])
        return Ks[j] + a * (Ks[j + 1] - Ks[j])

    # -- state ---------------------------------------------------------------------------
    def reset(self) -> None:
        self._z = np.zeros(6)
        self._f_hat = np.zeros(6)
        self._t_prev: float | None = None
        # Commands beyond G_t as flown, newest first: row 0 is the last tick's, row i the one
        # i ticks before it. Totals (what reaches the vehicles, for f^) and feedback parts
        # (the LQR's states of the commands in flight).
        self._sent = np.zeros((self._depth + 1, 6))
        self._sent_fb = np.zeros((self._depth + 1, 6))
        self._e_prev = np.zeros(6)
        self._integrate_prev = np.zeros(6, dtype=bool)
        self._x = np.zeros(N_STATE + 6 * self._depth)
        self._q = np.zeros(7)
        self._qd = np.zeros(7)

    def _advance(self, t: float) -> None:
        """Bring the integrator, the force estimate and the commands in flight to ``t``."""
        try:
            dt = step_dt(t, self._t_prev)
        except ControllerError:
            dt = 0.0  # time went backwards: integrate nothing rather than raise mid-flight
        if dt > 0.0:
            # what reached the vehicles during the last period: each axis its delayed command
            reached = self._sent[self._delays, self._axes]
            alpha = self._alpha if dt == self._dt else np.exp(-dt / self._lag)
            self._f_hat = alpha * self._f_hat + (1.0 - alpha) * reached
            self._z = self._z + dt * np.where(self._integrate_prev, self._e_prev, 0.0)
            # one more period in flight
            self._sent[1:] = self._sent[:-1]
            self._sent_fb[1:] = self._sent_fb[:-1]
        self._t_prev = t

    # -- the law -------------------------------------------------------------------------
    def step(self, t: float, state: SystemState) -> ControlOutput:
        self._advance(t)
        try:
            return self._lqr(t, state)
        except _DegradedError as why:
            return self._safe(t, state, str(why))
        except Exception as exc:  # noqa: BLE001 - never let the model take the loop down
            return self._safe(t, state, f"{type(exc).__name__}: {exc}")

    def _lqr(self, t: float, state: SystemState) -> ControlOutput:
        # Written for few numpy calls: each costs about a microsecond, the tick is ~40 of them.
        q = self._q
        qd = self._qd
        q[0:3] = state.xi1
        q[3:6] = state.xi2
        q[6] = state.swing_angle
        qd[0:3] = state.v1
        qd[3:6] = state.v2
        qd[6] = state.swing_rate
        # (the model refuses a non-finite q itself; NaN and inf propagate through the dot)
        if not math.isfinite(float(qd @ qd)):
            raise _DegradedError("non-finite state")
        theta = float(q[6])
        if abs(theta) > self._max_swing:
            raise _DegradedError(
                f"swing {math.degrees(theta):.1f} deg beyond the model's "
                f"{self.settings.max_swing_deg:g} deg"
            )
        P, G_t, w, xi_o = self.model.swing_terms(q)  # ModelSingularityError -> safe
        gz = self.settings.ground_z
        if gz is not None and xi_o[2] < gz + 0.02:
            raise _DegradedError(f"cargo on the ground (the model puts it at z = {xi_o[2]:.2f} m)")
        ref = self.reference.sample(t)
        K = self.gains_at(t)
        mo = self.params.mo
        rho = P[:, :6]
        r7 = P[:, 6]
        m_thxi = mo * (r7 @ rho)  # M_thxi: how the formation's acceleration drives the swing
        M = self._mass_matrix + mo * (rho.T @ rho)  # M_xixi
        # The swing the reference's acceleration implies, with its rate and acceleration.
        th = np.array((ref.a_d, ref.j_d, ref.s_d)) @ m_thxi * (-1.0 / (self._mog * w))
        th_r, thd_r, thdd_r = float(th[0]), float(th[1]), float(th[2])
        planned = np.array((ref.xi_d, ref.v_d, ref.a_d))
        if self.settings.lead:
            # The vehicles lead so that the cargo swings exactly th_r (theta row of (9)):
            # rows xi_r, v_r, a_r = reference + lead * (th_r, th_r', th_r'').
            lead = m_thxi * (-mo * float(r7 @ r7) / float(m_thxi @ m_thxi))
            planned += np.outer(th, lead)
        else:
            thdd_r = 0.0
        # The force that flies it (rows 1-6 of (9)) and its rate, for the lead.
        forces = M @ np.array((planned[2], ref.j_d)).T
        f_ff = forces[:, 0] + m_thxi * thdd_r
        e = q[:6] - planned[0]
        e_dot = qd[:6] - planned[1]
        # A linear law is designed for small errors: a step of metres would ask for tens of
        # newtons. Beyond max_error_m per vehicle the error is scaled back (direction kept),
        # so a far target is approached at a bounded pull -- and the integrator with it.
        e = self._bounded(e)
        # The integrator's share of the output stays within integral_limit_n per axis.
        i_term = -(K[:, 14:20] @ self._z)
        peak = max(abs(v) for v in i_term.tolist())
        if peak > self._i_limit:
            scale = self._i_limit / peak
            self._z = self._z * scale
            i_term = i_term * scale
        x = self._x
        x[0:6] = e
        x[6] = theta - th_r
        x[7:13] = e_dot
        x[13] = float(qd[6]) - thd_r
        x[14:20] = self._z
        x[20:26] = self._f_hat - f_ff
        if self._depth:
            # the commands in flight: the last tick's is row 1 once _advance has shifted
            x[26:] = self._sent_fb[1:].reshape(-1)
        u_ff = f_ff + self._ff_lead * forces[:, 1]
        u = G_t + u_ff - K @ x
        sat = self._saturation(u)
        # Anti-windup: integrate only the vehicles whose command the setpoint can fly.
        self._integrate_prev = self._masks[sat]
        self._e_prev = e
        flown = (self._achievable(u, sat) if sat[0] or sat[1] else u) - G_t
        self._sent[0] = flown
        self._sent_fb[0] = flown - u_ff
        return ControlOutput(
            thrust_vectors=u,
            internals={
                "mode": "lqr",
                "degraded": "",
                "e": e,
                "e_dot": e_dot,
                "theta_ref": th_r,
                "lead": planned[0] - ref.xi_d,
                "G_t": G_t,
                "u_ff": u_ff,
                "i_term": i_term,
                "f_hat": self._f_hat,
                "saturated": list(sat),
            },
        )

    def _safe(self, t: float, state: SystemState, reason: str) -> ControlOutput:
        """PD on positions with the cable load; integrator frozen. Never raises."""
        self._integrate_prev = np.zeros(6, dtype=bool)
        try:
            ref = self.reference.sample(t)
            q = state.q
            qd = state.qd
            e = q[:6] - ref.xi_d
            e_dot = qd[:6] - ref.v_d
            if not (np.all(np.isfinite(e)) and np.all(np.isfinite(e_dot))):
                raise _DegradedError("non-finite state")
            try:
                load = self.model.cable_load(np.concatenate([q[:6], [0.0]]))
            except Exception:  # noqa: BLE001 - no model here: the weight shares will do
                load = self._hold_load
            u = load - self._kp_safe * e - self._kd_safe * e_dot
            if not np.all(np.isfinite(u)):
                raise _DegradedError("non-finite output")
        except Exception:  # noqa: BLE001 - the last resort: hold the hover load
            e = np.full(6, np.nan)
            e_dot = np.full(6, np.nan)
            load = self._hold_load
            u = load.copy()
        self._sent[0] = u - load
        self._sent_fb[0] = 0.0
        return ControlOutput(
            thrust_vectors=u,
            internals={
                "mode": "safe",
                "degraded": reason,
                "e": e,
                "e_dot": e_dot,
                "G_t": load,
                "saturated": [False, False],
            },
        )

    def _bounded(self, e: Vec) -> Vec:
        limit = self._max_error
        ex, ey, ez, fx, fy, fz = e.tolist()
        n1 = math.sqrt(ex * ex + ey * ey + ez * ez)
        n2 = math.sqrt(fx * fx + fy * fy + fz * fz)
        if n1 <= limit and n2 <= limit:
            return e
        out = e.copy()
        if n1 > limit:
            out[:3] *= limit / n1
        if n2 > limit:
            out[3:] *= limit / n2
        return out

    # -- what the setpoint can fly -------------------------------------------------------
    def _saturation(self, u: Vec) -> tuple[bool, bool]:
        """Per vehicle: does the setpoint conversion clip this command (tilt or thrust)?"""
        values = u.tolist()
        out = []
        for i in (0, 1):
            ux, uy, uz = values[3 * i : 3 * i + 3]
            horizontal = math.hypot(ux, uy)
            norm = math.sqrt(horizontal * horizontal + uz * uz)
            lo, hi = self.thrust_range_n[i]
            out.append(uz <= 0.0 or horizontal > self._tan_tilt * uz or not lo <= norm <= hi)
        return out[0], out[1]

    def _achievable(self, u: Vec, sat: tuple[bool, bool]) -> Vec:
        """The command the setpoint conversion will fly: tilt clipped, thrust bounded."""
        if not (sat[0] or sat[1]):
            return u
        out = u.copy()
        cos_max = 1.0 / math.sqrt(1.0 + self._tan_tilt * self._tan_tilt)
        sin_max = self._tan_tilt * cos_max
        for i in (0, 1):
            if not sat[i]:
                continue
            ui = out[3 * i : 3 * i + 3]
            lo, hi = self.thrust_range_n[i]
            norm = float(np.linalg.norm(ui))
            if norm < 1e-9 or ui[2] <= 0.0:
                ui[:] = _E3 * lo
                continue
            horizontal = math.hypot(float(ui[0]), float(ui[1]))
            if horizontal > self._tan_tilt * ui[2]:
                # keep the azimuth and the magnitude, tilt back to the clamp
                k = sin_max * norm / horizontal
                ui[0] *= k
                ui[1] *= k
                ui[2] = cos_max * norm
            ui *= min(max(norm, lo), hi) / norm
        return out

    def describe(self) -> dict[str, Any]:
        """The design along the reference (for reports and logs)."""
        return {
            "schedule_t": list(self._schedule_t),
            "states": N_STATE + 6 * self._depth,
            "integral_limit_n": self._i_limit,
            "lag_s": list(self.settings.lag_s),
            "delay_steps": list(self._actuator.delay_steps),
        }
