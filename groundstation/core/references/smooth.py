"""Smooth rest-to-rest profiles: minimum jerk and minimum snap, and point-to-point moves.

A point-to-point move of the formation from ``xi_a`` to ``xi_b`` in ``T`` seconds is
``xi_d(t) = xi_a + (xi_b - xi_a) p(t / T)`` with a normalised profile ``p`` rising from
0 to 1:

* minimum jerk (Flash & Hogan 1985): ``p = 10 s^3 - 15 s^4 + 6 s^5``; velocity and
  acceleration vanish at both ends, the jerk does not;
* minimum snap: ``p = 35 s^4 - 84 s^5 + 70 s^6 - 20 s^7``; velocity, acceleration and
  jerk vanish at both ends, so the jerk a controller may feed forward is continuous too.

``PROFILE_PEAKS[name]`` are the profile's peak |p'|, |p''|, |p'''| (computed from the
polynomial when the module loads): a move of length ``D`` peaks at ``c_v D / T`` in speed
and ``c_a D / T^2`` in acceleration, which is how durations follow from limits.
"""

from __future__ import annotations

import numpy as np
from numpy.polynomial import polynomial as npoly
from numpy.typing import ArrayLike, NDArray

from groundstation.core.references.base import ReferenceError, formation
from groundstation.core.references.piecewise import PiecewisePolynomial

__all__ = ["PROFILES", "PROFILE_PEAKS", "point_to_point"]

#: Normalised rest-to-rest profiles, ascending coefficients in s = t / T.
PROFILES: dict[str, tuple[float, ...]] = {
    "minimum_jerk": (0.0, 0.0, 0.0, 10.0, -15.0, 6.0),
    "minimum_snap": (0.0, 0.0, 0.0, 0.0, 35.0, -84.0, 70.0, -20.0),
}


def _peaks(coeffs: tuple[float, ...]) -> tuple[float, float, float]:
    s = np.linspace(0.0, 1.0, 20001)
    c = np.asarray(coeffs)
    return (
        float(np.abs(npoly.polyval(s, npoly.polyder(c, 1))).max()),
        float(np.abs(npoly.polyval(s, npoly.polyder(c, 2))).max()),
        float(np.abs(npoly.polyval(s, npoly.polyder(c, 3))).max()),
    )


#: (peak speed, peak acceleration, peak jerk) of each profile, for D = 1 and T = 1.
PROFILE_PEAKS: dict[str, tuple[float, float, float]] = {k: _peaks(v) for k, v in PROFILES.items()}


def point_to_point(
    xi_a: ArrayLike,
    xi_b: ArrayLike,
    duration_s: float,
    profile: str = "minimum_jerk",
    t0: float = 0.0,
) -> PiecewisePolynomial:
    """The formation moving from ``xi_a`` to ``xi_b`` (6 each) in ``duration_s``, from ``t0``."""
    if profile not in PROFILES:
        raise ReferenceError(f"unknown profile {profile!r}; choose one of {', '.join(PROFILES)}")
    if not duration_s > 0:
        raise ReferenceError(f"a move needs a positive duration, got {duration_s!r} s")
    a = np.asarray(xi_a, dtype=float).reshape(6)
    b = np.asarray(xi_b, dtype=float).reshape(6)
    formation(a[:3], a[3:])  # finite, or an error naming the bad one
    formation(b[:3], b[3:])
    p = np.asarray(PROFILES[profile])
    coeffs: NDArray[np.float64] = p[:, None] * (b - a)[None, :]
    coeffs[0] += a
    return PiecewisePolynomial([t0, t0 + duration_s], coeffs[None, :, :])
