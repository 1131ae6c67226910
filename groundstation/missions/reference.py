"""A mission's ``[reference]`` table: which reference the transport follows, and its limits.

::

    [reference]
    kind = "shaped"            # step (default: the paper's) | smooth | shaped | waypoints
    profile = "minimum_jerk"   # or "minimum_snap" (jerk continuous)
    # duration_s = 4.0         # the move's duration; absent: the shortest the limits allow
    max_speed_mps = 1.0        # per vehicle
    max_accel_mps2 = 1.0
    max_swing_deg = 3.0        # swing the acceleration may demand (see the kinds)
    # max_tilt_deg = 17.5      # feed-forward tilt; default half of [setpoint] max_tilt_deg
    thrust_fraction = 0.8      # feed-forward thrust within this share of the setpoint's maximum
    # min_tension_n = 0.42     # both cables taut; default a tenth of the cargo's weight

    [reference.shaper]         # for kind = "shaped"
    kind = "zvd"               # zv | zvd | zvdd
    frequency_error = 0.10     # the model's swing frequency may be off by this much ...
    residual = 0.05            # ... leaving at most this share of the unshaped swing
    damping = 0.0
    # frequency_hz = 0.40      # instead of the model's frequency

    [[reference.waypoints]]    # for kind = "waypoints"; the target is the last formation
    xi1 = [0.0, -0.5, 1.7]
    xi2 = [0.4, 0.8, 1.7]
    t_s = 3.0                  # or speed_mps = 0.5, or neither: as the limits allow

:func:`mission_reference` plans the reference (``--reference NAME`` picks another kind)
from the start (the mission's, or where the vehicles are) and checks it against the
envelope; the mission loader plans its own kind once, so a reference that breaks a limit
is refused with the mission, naming the key and the time or waypoint.

The older ``[[target.waypoints]]`` (formations without times, which the flight app flies
as holds, each until reached) keep working: with ``kind = "step"`` the flight app flies
them as before (the offline simulator goes straight to the target, as it always did);
``kind = "waypoints"`` passes through them (as the limits allow) when
``[[reference.waypoints]]`` gives none; ``smooth`` and ``shaped`` go straight to the target,
so a mission with ``[[target.waypoints]]`` is refused for them rather than skipping its
waypoints.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from groundstation.core.model import DualLiftModel, ModelParams
from groundstation.core.references import (
    KINDS,
    PROFILES,
    SHAPERS,
    Envelope,
    PlannedReference,
    ReferenceError,
    ReferenceSpec,
    Waypoint,
    plan_reference,
)
from groundstation.core.setpoint import SetpointLimits, ThrustModel
from groundstation.errors import MissionError
from twinlift.tables import Table

if TYPE_CHECKING:
    from groundstation.missions.mission import Mission

__all__ = [
    "ReferenceSettings",
    "mission_envelope",
    "mission_reference",
    "mission_spec",
    "read_reference",
]


@dataclass(frozen=True)
class ReferenceSettings:
    """The ``[reference]`` table: the spec of the reference and the envelope's own limits."""

    spec: ReferenceSpec
    max_tilt_deg: float | None = None
    thrust_fraction: float = 0.8
    min_tension_n: float | None = None


def read_reference(t: Table, source: str | None) -> ReferenceSettings:
    """Read ``[reference]`` (every key optional: the default is the paper's step)."""
    d = ReferenceSpec()
    kind = t.choice("kind", d.kind, KINDS)
    profile = t.choice("profile", d.profile, tuple(PROFILES))
    sh = t.table("shaper")
    shaper = sh.choice("kind", d.shaper, tuple(SHAPERS))
    frequency_error = sh.number("frequency_error", d.frequency_error, lo=0.0, hi=0.5)
    residual = sh.number("residual", d.residual, lo=0.001, hi=0.5)
    damping = sh.number("damping", d.damping, lo=0.0, hi=0.9)
    frequency_hz = sh.positive("frequency_hz", None, lo=0.01, hi=10.0, hint=" Hz")
    sh.done()
    waypoints = []
    for wt in t.tables("waypoints"):
        xi1 = wt.vector("xi1", 3)
        xi2 = wt.vector("xi2", 3)
        t_s = wt.positive("t_s", None, hi=3600.0, hint=" s")
        speed = wt.positive("speed_mps", None, hi=20.0, hint=" m/s")
        if t_s is not None and speed is not None:
            raise wt.error("speed_mps", "give t_s or speed_mps, not both")
        waypoints.append(Waypoint((xi1[0], xi1[1], xi1[2]), (xi2[0], xi2[1], xi2[2]), t_s, speed))
        wt.done()
    try:
        spec = ReferenceSpec(
            kind=kind,
            profile=profile,
            duration_s=t.positive("duration_s", None, lo=0.1, hi=3600.0, hint=" s"),
            max_speed_mps=t.positive("max_speed_mps", d.max_speed_mps, hi=20.0, hint=" m/s"),
            max_accel_mps2=t.positive("max_accel_mps2", d.max_accel_mps2, hi=50.0, hint=" m/s^2"),
            max_swing_deg=t.positive("max_swing_deg", d.max_swing_deg, hi=45.0, hint=" deg"),
            shaper=shaper,
            frequency_error=frequency_error,
            residual=residual,
            damping=damping,
            frequency_hz=frequency_hz,
            waypoints=tuple(waypoints),
        )
    except ReferenceError as exc:
        raise MissionError(t.key, str(exc), source) from None
    settings = ReferenceSettings(
        spec=spec,
        max_tilt_deg=t.positive("max_tilt_deg", None, hi=89.0, hint=" deg"),
        thrust_fraction=t.positive("thrust_fraction", 0.8, hi=1.0),
        min_tension_n=t.number("min_tension_n", None, lo=0.0, hi=1000.0, hint=" N"),
    )
    t.done()
    return settings


def envelope_for(
    settings: ReferenceSettings,
    params: ModelParams,
    limits: SetpointLimits,
    thrust_models: tuple[ThrustModel, ThrustModel],
    *,
    geofence: tuple[ArrayLike, ArrayLike] | None = None,
) -> Envelope:
    """The envelope a reference must keep within.

    Defaults: the feed-forward may tilt a vehicle by half the setpoint's clamp (the other
    half is the feedback's), use ``thrust_fraction`` of the thrust the setpoint allows,
    and must leave each cable a tenth of the cargo's weight.
    """
    spec = settings.spec
    tilt = settings.max_tilt_deg if settings.max_tilt_deg is not None else 0.5 * limits.max_tilt_deg
    thrust = tuple(settings.thrust_fraction * tm.thrust(limits.thrust_max) for tm in thrust_models)
    tension = settings.min_tension_n
    fence_lo = fence_hi = None
    if geofence is not None:
        lo = np.asarray(geofence[0], dtype=float).reshape(3)
        hi = np.asarray(geofence[1], dtype=float).reshape(3)
        fence_lo = (float(lo[0]), float(lo[1]), float(lo[2]))
        fence_hi = (float(hi[0]), float(hi[1]), float(hi[2]))
    return Envelope(
        max_tilt_deg=tilt,
        max_thrust_n=(thrust[0], thrust[1]),
        min_tension_n=0.1 * params.mo * params.g if tension is None else tension,
        max_speed_mps=spec.max_speed_mps,
        max_accel_mps2=spec.max_accel_mps2,
        max_swing_deg=spec.max_swing_deg,
        geofence_min=fence_lo,
        geofence_max=fence_hi,
    )


def mission_envelope(
    mission: Mission, *, geofence: tuple[ArrayLike, ArrayLike] | None = None
) -> Envelope:
    """The envelope of ``mission``'s reference (``geofence``: the flight app's ``[limits]``)."""
    return envelope_for(
        mission.reference,
        mission.system,
        mission.setpoint.limits,
        mission.setpoint.thrust_models,
        geofence=geofence,
    )


def mission_spec(mission: Mission, kind: str | None = None) -> ReferenceSpec:
    """The ``[reference]`` spec of ``mission`` for ``kind``, with ``[[target.waypoints]]``.

    Raises
    ------
    MissionError
        For ``smooth`` or ``shaped`` on a mission with ``[[target.waypoints]]`` (they would
        skip them: module docstring).
    """
    return spec_for(mission.reference.spec, kind, mission.target.waypoints, mission.source)


def spec_for(
    spec: ReferenceSpec,
    kind: str | None,
    target_waypoints: Sequence[tuple[ArrayLike, ArrayLike]],
    source: str | None,
) -> ReferenceSpec:
    """``spec`` for ``kind`` (``None``: its own) on a mission with ``target_waypoints``."""
    name = spec.kind if kind is None else kind
    if not target_waypoints:
        return spec
    if name == "waypoints" and not spec.waypoints:
        points = []
        for a, b in target_waypoints:
            p1 = np.asarray(a, dtype=float).reshape(3)
            p2 = np.asarray(b, dtype=float).reshape(3)
            points.append(
                Waypoint(
                    (float(p1[0]), float(p1[1]), float(p1[2])),
                    (float(p2[0]), float(p2[1]), float(p2[2])),
                )
            )
        return replace(spec, waypoints=tuple(points))
    if name in ("smooth", "shaped"):
        raise MissionError(
            "target.waypoints",
            f"reference {name!r} goes straight to the target and would skip the "
            f"{len(target_waypoints)} waypoint(s): fly them with reference kind 'waypoints' "
            "(through them) or 'step' (a hold at each, the paper's way)",
            source,
        )
    return spec


def mission_reference(
    mission: Mission,
    kind: str | None = None,
    *,
    start: ArrayLike | None = None,
    geofence: tuple[ArrayLike, ArrayLike] | None = None,
) -> PlannedReference:
    """The checked reference of ``mission`` (``kind`` overrides ``reference.kind``).

    Parameters
    ----------
    kind
        ``step``, ``smooth``, ``shaped`` or ``waypoints``; ``None``: the mission's.
    start
        The formation (6) the transport starts from; ``None``: the mission's ``[start]``.
    geofence
        ``(min, max)`` corners (ENU, m) the vehicles must stay within, if checked.

    Raises
    ------
    MissionError
        Naming ``reference`` and, in the message, the time or waypoint at fault.
    """
    s0 = (
        np.concatenate([mission.start.xi1, mission.start.xi2])
        if start is None
        else np.asarray(start, dtype=float).reshape(6)
    )
    target = np.concatenate([mission.target.xi1, mission.target.xi2])
    key = "reference.kind" if kind is None else "reference"
    spec = mission_spec(mission, kind)
    try:
        return plan_reference(
            spec,
            DualLiftModel(mission.system),
            s0,
            target,
            mission_envelope(mission, geofence=geofence),
            kind=kind,
        )
    except ReferenceError as exc:
        raise MissionError(key, str(exc), mission.source) from None
