"""A formation reference through waypoints: a septic spline, at rest at both ends.

The formation passes through each waypoint at its time without stopping: a 7th-degree
interpolating spline (continuous up to the sixth derivative inside) with zero velocity,
acceleration and jerk at the first and last formation, so everything a controller uses,
jerk included, is continuous from the hold before to the hold after. Times come from
the mission (``t_s``), from a speed per segment (``speed_mps``: the segment's length over
the speed), or from the limits (the segments the mission does not time share one
scale, the smallest that keeps the whole reference within them).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import make_interp_spline

from groundstation.core.references.base import ReferenceError
from groundstation.core.references.piecewise import PiecewisePolynomial

__all__ = ["through_waypoints"]


def through_waypoints(formations: ArrayLike, times: Sequence[float]) -> PiecewisePolynomial:
    """The spline through ``formations`` (``(n, 6)``, n >= 2) at ``times`` (increasing)."""
    pts = np.asarray(formations, dtype=float)
    ts = np.asarray(times, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 6 or pts.shape[0] < 2:
        raise ReferenceError(
            f"waypoints need at least two formations of 6 numbers, got {pts.shape}"
        )
    if ts.shape != (pts.shape[0],) or not np.all(np.diff(ts) > 0):
        raise ReferenceError("waypoint times must increase, one per formation")
    rest = [(1, np.zeros(6)), (2, np.zeros(6)), (3, np.zeros(6))]
    spline = make_interp_spline(ts, pts, k=7, bc_type=(rest, rest))
    # Taylor coefficients at the left end of each interval, in s = (t - t_j) / h_j.
    h = np.diff(ts)
    deg = 7
    coeffs: NDArray[np.float64] = np.empty((ts.size - 1, deg + 1, 6))
    for p in range(deg + 1):
        coeffs[:, p, :] = spline(ts[:-1], nu=p) / math.factorial(p) * (h**p)[:, None]
    return PiecewisePolynomial(ts, coeffs)
