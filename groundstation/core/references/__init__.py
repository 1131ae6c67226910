"""What the formation is asked to follow: references behind one small interface.

A reference gives, at controller time ``t`` (s, zero when the transport starts), the
desired positions of both quadrotors and their first three derivatives (world frame ENU,
SI units)::

    sample = reference.sample(t)
    sample.xi_d, sample.v_d, sample.a_d, sample.j_d      # each [x1, y1, z1, x2, y2, z2]

Controllers track ``e = xi - xi_d(t)``, ``e' = xi' - v_d(t)``; one that feeds the
reference forward reads ``a_d`` and ``j_d``. References are pure: the same ``t`` gives the
same sample; before 0 they hold their first formation, after ``end_time`` their last.

The kinds (a plug-in registry, :data:`REFERENCES`; :mod:`.plan`):

- ``step``: :class:`Hold`, a constant formation -- the paper's step to the target;
- ``smooth``: a minimum-jerk or minimum-snap move, its duration from the limits;
- ``shaped``: the same move through a ZV/ZVD/ZVDD shaper at the swing's frequency, from
  the model linearised along the move;
- ``waypoints``: a spline through formations at given times or speeds.

Every planned reference is checked (:func:`check_reference`) against an
:class:`Envelope` (tilt, thrust, geofence, taut cables, reachable formation, speed,
acceleration, quasi-static swing) before it flies; a violation names the time or the
waypoint.
"""

from groundstation.core.references.base import (
    Hold,
    Reference,
    ReferenceError,
    ReferenceSample,
    formation,
)
from groundstation.core.references.check import Envelope, ReferenceReport, check_reference
from groundstation.core.references.piecewise import PiecewisePolynomial, shift_and_sum
from groundstation.core.references.plan import (
    KINDS,
    REFERENCES,
    PlannedReference,
    ReferencePlan,
    ReferenceSpec,
    Waypoint,
    plan_reference,
)
from groundstation.core.references.shaping import SHAPERS, Shaper
from groundstation.core.references.smooth import PROFILE_PEAKS, PROFILES, point_to_point
from groundstation.core.references.waypoints import through_waypoints

__all__ = [
    "KINDS",
    "PROFILES",
    "PROFILE_PEAKS",
    "REFERENCES",
    "SHAPERS",
    "Envelope",
    "Hold",
    "PiecewisePolynomial",
    "PlannedReference",
    "Reference",
    "ReferenceError",
    "ReferencePlan",
    "ReferenceReport",
    "ReferenceSample",
    "ReferenceSpec",
    "Shaper",
    "Waypoint",
    "check_reference",
    "formation",
    "plan_reference",
    "point_to_point",
    "shift_and_sum",
    "through_waypoints",
]
