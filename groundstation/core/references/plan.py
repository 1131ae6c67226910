"""Planning a reference from a mission's ``[reference]`` table: the kinds, their timing, the check.

A plug-in registry (like rotorpy's ``trajectories/``): :data:`REFERENCES` maps a kind's
name to a builder ``(ReferencePlan) -> PlannedReference``; :func:`plan_reference`
builds the requested kind and checks it against the envelope before anything flies.
The kinds:

``step``
    :class:`~groundstation.core.references.base.Hold` at the target: the paper's step.
``smooth``
    A rest-to-rest minimum-jerk (or minimum-snap) move from the start to the target.
    Its duration is given (``duration_s``) or the shortest that keeps within the limits:
    speed (``c_v D / T``), acceleration (``c_a D / T^2``), the quasi-static swing the
    acceleration demands (``max_swing_deg``: the swing a controller that plans it, such as
    ``antiswing``, flies exactly; one that only follows the reference rings about it),
    feed-forward tilt and thrust, taut cables.
``shaped``
    The same move through an input shaper (ZV, ZVD, ZVDD) tuned to the swing's natural
    frequency, computed from the model linearised at the formations along the move
    (:func:`~groundstation.core.linear.swing_frequency`), unless ``frequency_hz`` says
    otherwise. It must tolerate ``frequency_error`` (relative) plus the spread of that
    frequency along the move, with at most ``residual`` of the unshaped swing left
    (5 %): a shaper that cannot is refused with the figures. The base move's duration is
    the shortest for which the *shaped* reference keeps within the limits.
``waypoints``
    Through the mission's waypoints (:mod:`.waypoints`) to the target, each at its time
    ``t_s``, or after its segment at ``speed_mps``, or as the limits allow.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from groundstation.core.linear import linearize, swing_response
from groundstation.core.model import DualLiftModel
from groundstation.core.references.base import Hold, ReferenceError, ReferenceSample
from groundstation.core.references.check import (
    Envelope,
    FeedForward,
    ReferenceReport,
    check_reference,
)
from groundstation.core.references.piecewise import PiecewisePolynomial, shift_and_sum
from groundstation.core.references.shaping import SHAPERS, Shaper
from groundstation.core.references.smooth import PROFILE_PEAKS, PROFILES, point_to_point
from groundstation.core.references.waypoints import through_waypoints

__all__ = [
    "KINDS",
    "REFERENCES",
    "PlannedReference",
    "ReferencePlan",
    "ReferenceSpec",
    "Waypoint",
    "plan_reference",
    "predicted_swing_deg",
]

Vec = NDArray[np.float64]


@dataclass(frozen=True)
class Waypoint:
    """A formation to pass through: at ``t_s`` (s from the start), or after ``speed_mps``."""

    xi1: tuple[float, float, float]
    xi2: tuple[float, float, float]
    t_s: float | None = None
    speed_mps: float | None = None


@dataclass(frozen=True)
class ReferenceSpec:
    """A mission's ``[reference]`` table (defaults: the paper's step).

    Attributes
    ----------
    kind : str
        One of :data:`KINDS`.
    profile : str
        ``minimum_jerk`` or ``minimum_snap`` (smooth and shaped moves).
    duration_s : float or None
        Duration of the move (for ``shaped``, of the move before shaping); ``None``: the
        shortest the limits allow.
    max_speed_mps, max_accel_mps2 : float
        Per-vehicle speed and acceleration the reference may ask for.
    max_swing_deg : float
        The quasi-static swing (``atan(a / g)`` across the cables) its acceleration may
        demand: the lag every controller must accept to accelerate the cargo.
    shaper : str
        ``zv``, ``zvd`` or ``zvdd``.
    frequency_error : float
        The relative error of the swing frequency the shaper must tolerate.
    residual : float
        The fraction of the unshaped swing the shaper may leave within that error.
    damping : float
        The swing's damping ratio the shaper assumes (0: the undamped pendulum).
    frequency_hz : float or None
        The shaper's frequency, instead of the model's.
    waypoints : tuple of Waypoint
        For ``waypoints`` (the target is the last formation).
    """

    kind: str = "step"
    profile: str = "minimum_jerk"
    duration_s: float | None = None
    max_speed_mps: float = 1.0
    max_accel_mps2: float = 1.0
    max_swing_deg: float = 3.0
    shaper: str = "zvd"
    frequency_error: float = 0.10
    residual: float = 0.05
    damping: float = 0.0
    frequency_hz: float | None = None
    waypoints: tuple[Waypoint, ...] = ()

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ReferenceError(
                f"unknown reference {self.kind!r}; choose one of {', '.join(KINDS)}"
            )
        if self.profile not in PROFILES:
            raise ReferenceError(
                f"unknown profile {self.profile!r}; choose one of {', '.join(PROFILES)}"
            )
        if self.shaper not in SHAPERS:
            raise ReferenceError(
                f"unknown shaper {self.shaper!r}; choose one of {', '.join(SHAPERS)}"
            )


@dataclass(frozen=True)
class ReferencePlan:
    """What a builder gets: the spec, the model, where the move starts and ends, the envelope."""

    spec: ReferenceSpec
    model: DualLiftModel
    start: Vec
    target: Vec
    envelope: Envelope
    #: the model's terms per formation shape, shared by every candidate the search tries
    feedforward: FeedForward


@dataclass(frozen=True, eq=False)
class PlannedReference:
    """A checked reference of a named kind (a :class:`~.base.Reference`).

    ``sample`` is the underlying path's own (bound once: no extra call per tick).
    """

    kind: str
    path: PiecewisePolynomial | Hold
    description: str
    report: ReferenceReport | None = None
    #: (time, name) of each waypoint, for messages that name one
    marks: tuple[tuple[float, str], ...] = ()
    shaper: Shaper | None = None
    #: the swing frequencies (rad/s, vehicles held) along the move
    swing_omega: tuple[float, float] | None = None
    sample: Callable[[float], ReferenceSample] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "sample", self.path.sample)

    @property
    def end_time(self) -> float:
        return float(self.path.end_time)

    def label_at(self, t: float) -> str:
        """Which part of the reference ``t`` falls in (``after waypoint 1``...)."""
        if not self.marks:
            return self.kind
        previous = "the start"
        for tm, name in self.marks:
            if t <= tm + 1e-9:
                return f"between {previous} and {name}"
            previous = name
        return f"after {previous}"


# -- timing ----------------------------------------------------------------------------------
def _shortest(
    fits: Callable[[float], bool], lo: float, hi: float, tol: float = 1e-3, grow_max: int = 12
) -> float:
    """The smallest duration in ``[lo, hi]`` for which ``fits`` holds (``fits`` monotone)."""
    if fits(lo):
        return lo
    grow = 0
    while not fits(hi):
        lo, hi = hi, 2.0 * hi
        grow += 1
        if grow > grow_max:
            raise ReferenceError(f"no duration up to {hi:.0f} s keeps the reference within limits")
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if fits(mid):
            hi = mid
        else:
            lo = mid
    return hi


#: The duration search checks candidates with limits this much tighter, so the final,
#: finer check of the chosen duration cannot find a peak the search's samples missed.
_SEARCH_MARGIN = 0.995


def _fits(path: PiecewisePolynomial, plan: ReferencePlan) -> bool:
    env = plan.envelope
    tight = replace(
        env,
        max_tilt_deg=env.max_tilt_deg * _SEARCH_MARGIN,
        max_thrust_n=(env.max_thrust_n[0] * _SEARCH_MARGIN, env.max_thrust_n[1] * _SEARCH_MARGIN),
        max_speed_mps=None if env.max_speed_mps is None else env.max_speed_mps * _SEARCH_MARGIN,
        max_accel_mps2=None if env.max_accel_mps2 is None else env.max_accel_mps2 * _SEARCH_MARGIN,
        max_swing_deg=None if env.max_swing_deg is None else env.max_swing_deg * _SEARCH_MARGIN,
        min_tension_n=env.min_tension_n / _SEARCH_MARGIN,
    )
    try:
        check_reference(
            path,
            plan.model,
            tight,
            dt=max(path.end_time / 200.0, 0.005),
            feedforward=plan.feedforward,
        )
    except ReferenceError:
        return False
    return True


def _search(
    plan: ReferencePlan,
    make: Callable[[float], PiecewisePolynomial],
    lo: float,
    hi: float,
) -> float:
    """The shortest duration whose path ``make(T)`` fits the envelope.

    If none does (a limit that holds whatever the duration: a cable slack at rest, a
    target outside the geofence), the check of a slow one says which.
    """
    try:
        return _shortest(lambda T: _fits(make(T), plan), lo, hi, grow_max=6)
    except ReferenceError:
        check_reference(make(64.0 * hi), plan.model, plan.envelope, feedforward=plan.feedforward)
        raise


def predicted_swing_deg(path: PiecewisePolynomial, model: DualLiftModel) -> float:
    """Peak |theta_s| (deg) of the linear model when the vehicles follow ``path`` exactly.

    Over the path and one swing period after it (where an unshaped move rings).
    """
    omega = linearize(model, path.first).omega_held
    t = np.arange(path.start_time, path.end_time + 2.0 * math.pi / omega, 0.01)
    s = path.sample_many(t)
    return float(np.degrees(np.abs(swing_response(model, t, s[:, 0], s[:, 2]))).max())


def _response_fits(path: PiecewisePolynomial, plan: ReferencePlan) -> bool:
    limit = plan.envelope.max_swing_deg
    return limit is None or predicted_swing_deg(path, plan.model) <= limit * _SEARCH_MARGIN


def _limit_duration(plan: ReferencePlan, xi_a: Vec, xi_b: Vec) -> float:
    """The speed and acceleration bound on a move's duration (the others are searched)."""
    c_v, c_a, _ = PROFILE_PEAKS[plan.spec.profile]
    dist = max(
        float(np.linalg.norm(xi_b[:3] - xi_a[:3])), float(np.linalg.norm(xi_b[3:] - xi_a[3:]))
    )
    env = plan.envelope
    t_v = c_v * dist / env.max_speed_mps if env.max_speed_mps else 0.0
    t_a = math.sqrt(c_a * dist / env.max_accel_mps2) if env.max_accel_mps2 else 0.0
    return max(t_v, t_a, 1e-3)


# -- the kinds -------------------------------------------------------------------------------
def build_step(plan: ReferencePlan) -> PlannedReference:
    hold = Hold(plan.target[:3], plan.target[3:])
    return PlannedReference("step", hold, "step to the target (the paper's)")


def _move(plan: ReferencePlan, duration: float) -> PiecewisePolynomial:
    return point_to_point(plan.start, plan.target, duration, plan.spec.profile)


def build_smooth(plan: ReferencePlan) -> PlannedReference:
    spec = plan.spec
    if spec.duration_s is not None:
        duration = spec.duration_s
    else:
        lo = _limit_duration(plan, plan.start, plan.target)
        duration = _search(plan, lambda T: _move(plan, T), lo, 2.0 * lo + 1.0)
    path = _move(plan, duration)
    name = spec.profile.replace("_", "-")
    return PlannedReference("smooth", path, f"{name} move in {duration:.2f} s")


def _swing_omegas(plan: ReferencePlan, path: PiecewisePolynomial) -> tuple[float, float]:
    """Lowest and highest swing frequency (vehicles held) along ``path``."""
    ts = np.linspace(path.start_time, path.end_time, 21)
    omegas = [linearize(plan.model, x).omega_held for x in path.sample_many(ts)[:, 0]]
    return min(omegas), max(omegas)


def design_shaper(plan: ReferencePlan, omegas: tuple[float, float]) -> Shaper:
    """The spec's shaper, centred on the frequencies ``omegas`` and checked for robustness."""
    spec = plan.spec
    if spec.frequency_hz is not None:
        lo = hi = 2.0 * math.pi * spec.frequency_hz
    else:
        lo, hi = omegas
    e = spec.frequency_error
    need_lo, need_hi = lo * (1.0 - e), hi * (1.0 + e)
    probe = Shaper.design(spec.shaper, 1.0, spec.damping)
    r_lo, r_hi = probe.band(spec.residual)
    # centre the band (in ratio terms) on the frequencies the swing may have
    omega = (need_lo + need_hi) / (r_lo + r_hi)
    shaper = Shaper.design(spec.shaper, omega, spec.damping)
    if need_lo < omega * r_lo * (1 - 1e-9) or need_hi > omega * r_hi * (1 + 1e-9):
        got = 0.5 * (r_hi - r_lo) / (0.5 * (r_hi + r_lo))
        want = 0.5 * (need_hi - need_lo) / (0.5 * (need_hi + need_lo))
        raise ReferenceError(
            f"the {spec.shaper} shaper tolerates +-{100 * got:.1f} % of frequency error "
            f"(residual {100 * spec.residual:g} %), the move needs +-{100 * want:.1f} %: the swing "
            f"frequency is {lo / (2 * math.pi):.3f}-{hi / (2 * math.pi):.3f} Hz along it and "
            f"frequency_error is {100 * e:g} %; choose a more robust shaper (zvd, zvdd) or a "
            "smaller frequency_error"
        )
    return shaper


def build_shaped(plan: ReferencePlan) -> PlannedReference:
    spec = plan.spec
    probe = _move(plan, max(spec.duration_s or 1.0, 1e-3))
    omegas = _swing_omegas(plan, probe)
    shaper = design_shaper(plan, omegas)

    def shaped(T: float) -> PiecewisePolynomial:
        return shift_and_sum(_move(plan, T), shaper.times, shaper.amplitudes)

    if spec.duration_s is not None:
        base = spec.duration_s
    else:
        # The shortest base move for which the shaped reference keeps within the limits and
        # the swing the model predicts, the vehicles following it exactly, within
        # max_swing_deg (a shaped reference is for controllers that follow it: its swing is
        # the response to it, which the shaper ends at rest).
        hi = _limit_duration(plan, plan.start, plan.target)

        def fits(T: float) -> bool:
            path = shaped(T)
            return _fits(path, plan) and _response_fits(path, plan)

        try:
            base = _shortest(fits, 0.05 * hi + 0.05, hi, grow_max=6)
        except ReferenceError:
            check_reference(
                shaped(64.0 * hi), plan.model, plan.envelope, feedforward=plan.feedforward
            )
            raise
    path = shaped(base)
    name = spec.profile.replace("_", "-")
    return PlannedReference(
        "shaped",
        path,
        f"{name} move in {base:.2f} s through a {spec.shaper.upper()} shaper at "
        f"{shaper.omega / (2 * math.pi):.3f} Hz ({path.end_time:.2f} s in all)",
        shaper=shaper,
        swing_omega=omegas,
    )


def build_waypoints(plan: ReferencePlan) -> PlannedReference:
    spec = plan.spec
    points: list[Vec] = [plan.start]
    # Per segment: a fixed duration (t_s or speed_mps), or one the limits bound (scaled below).
    fixed: list[float | None] = []
    marks_names: list[str] = []
    wps = list(spec.waypoints)
    t_prev = 0.0
    for i, wp in enumerate([*wps, None]):
        xi = plan.target if wp is None else np.array([*wp.xi1, *wp.xi2], dtype=float)
        name = "the target" if wp is None else f"waypoint {i}"
        seg = max(
            float(np.linalg.norm(xi[:3] - points[-1][:3])),
            float(np.linalg.norm(xi[3:] - points[-1][3:])),
        )
        if wp is not None and wp.t_s is not None:
            if not wp.t_s > t_prev:
                raise ReferenceError(f"{name}: t_s = {wp.t_s:g} s must come after {t_prev:g} s")
            fixed.append(wp.t_s - t_prev)
            t_prev = wp.t_s
        elif wp is not None and wp.speed_mps is not None:
            span = max(seg / wp.speed_mps, 0.1)
            fixed.append(span)
            t_prev += span
        else:
            fixed.append(None)
            t_prev += max(_limit_duration(plan, points[-1], xi), 0.1)
        points.append(xi)
        marks_names.append(name)
    bounds = [max(_limit_duration(plan, points[k], points[k + 1]), 0.1) for k in range(len(fixed))]

    def timed(scale: float) -> tuple[PiecewisePolynomial, list[float]]:
        times = [0.0]
        for f, b in zip(fixed, bounds, strict=True):
            times.append(times[-1] + (f if f is not None else scale * b))
        return through_waypoints(np.array(points), times), times

    def planned(scale: float) -> PlannedReference:
        path, times = timed(scale)
        return PlannedReference(
            "waypoints",
            path,
            f"{len(wps)} waypoint(s) to the target in {times[-1]:.2f} s",
            marks=tuple(zip(times[1:], marks_names, strict=True)),
        )

    if all(f is not None for f in fixed):
        return planned(1.0)
    # the segments the mission did not time share one scale: the smallest that fits
    try:
        scale = _shortest(lambda s: _fits(timed(s)[0], plan), 0.5, 1.0, tol=1e-3, grow_max=4)
    except ReferenceError:
        # the mission's own times break a limit whatever the others do: say where
        slow = planned(16.0)
        check_reference(
            slow.path,
            plan.model,
            plan.envelope,
            label_at=slow.label_at,
            name="reference 'waypoints'",
            feedforward=plan.feedforward,
        )
        raise
    return planned(scale)


#: The reference kinds by name: a builder each (add yours here).
REFERENCES: dict[str, Callable[[ReferencePlan], PlannedReference]] = {
    "step": build_step,
    "smooth": build_smooth,
    "shaped": build_shaped,
    "waypoints": build_waypoints,
}
KINDS = tuple(REFERENCES)


def plan_reference(
    spec: ReferenceSpec,
    model: DualLiftModel,
    start: ArrayLike,
    target: ArrayLike,
    envelope: Envelope,
    *,
    kind: str | None = None,
) -> PlannedReference:
    """Build the ``kind`` (default: the spec's) reference from ``start`` to ``target``, checked.

    Raises
    ------
    ReferenceError
        If it cannot be built, or breaks a limit (naming the time or the waypoint).
    """
    name = spec.kind if kind is None else kind
    try:
        builder = REFERENCES[name]
    except KeyError:
        raise ReferenceError(
            f"unknown reference {name!r}; choose one of {', '.join(REFERENCES)}"
        ) from None
    plan = ReferencePlan(
        spec=spec,
        model=model,
        start=np.asarray(start, dtype=float).reshape(6),
        target=np.asarray(target, dtype=float).reshape(6),
        envelope=envelope,
        feedforward=FeedForward(model, envelope.cable_margin_m),
    )
    planned = builder(plan)
    report = check_reference(
        planned.path,
        model,
        envelope,
        label_at=planned.label_at,
        name=f"reference {name!r}",
        feedforward=plan.feedforward,
    )
    return PlannedReference(
        planned.kind,
        planned.path,
        planned.description,
        report,
        planned.marks,
        planned.shaper,
        planned.swing_omega,
    )
