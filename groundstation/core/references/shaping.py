"""Input shapers (ZV, ZVD, ZVDD) for the swing mode, and their robustness.

A shaper is a train of impulses ``sum_i A_i delta(t - t_i)`` (``sum A_i = 1``) that,
convolved with any reference, leaves no residual vibration of a second-order mode of
natural frequency ``omega`` and damping ``zeta`` (Singer & Seering 1990). With
``K = exp(-zeta pi / sqrt(1 - zeta^2))`` and the half period ``dT = pi / omega_d``:

* ZV:   ``A = [1, K] / (1 + K)``,                 ``t = [0, dT]``
* ZVD:  ``A = [1, 2K, K^2] / (1 + K)^2``,          ``t = [0, dT, 2 dT]``
* ZVDD: ``A = [1, 3K, 3K^2, K^3] / (1 + K)^3``,   ``t = [0, dT, 2 dT, 3 dT]``

Each added impulse lengthens the shaper by half a period and widens the band of
frequencies it tolerates. The residual vibration of a mode at ``omega'`` relative to the
unshaped input is :meth:`Shaper.residual`; :meth:`Shaper.band` is the frequency-ratio
interval around the design frequency within which it stays below a given fraction (5 %
by convention): about +-3 % for ZV, +-14 % for ZVD and +-24 % for ZVDD undamped, computed
here, not tabulated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from groundstation.core.references.base import ReferenceError

__all__ = ["SHAPERS", "Shaper"]

#: The shapers by name, with how many impulses each has.
SHAPERS = {"zv": 2, "zvd": 3, "zvdd": 4}


@dataclass(frozen=True)
class Shaper:
    """An impulse train that cancels one lightly damped mode.

    Attributes
    ----------
    kind : str
        ``zv``, ``zvd`` or ``zvdd``.
    omega : float
        Design natural frequency (rad/s).
    zeta : float
        Design damping ratio (0 for the undamped pendulum).
    times, amplitudes : tuple of float
        The impulses (s, from 0; fractions summing to 1).
    """

    kind: str
    omega: float
    zeta: float
    times: tuple[float, ...]
    amplitudes: tuple[float, ...]

    @classmethod
    def design(cls, kind: str, omega: float, zeta: float = 0.0) -> Shaper:
        """The ``kind`` shaper for a mode of ``omega`` rad/s and damping ``zeta``."""
        if kind not in SHAPERS:
            raise ReferenceError(f"unknown shaper {kind!r}; choose one of {', '.join(SHAPERS)}")
        if not (math.isfinite(omega) and omega > 0):
            raise ReferenceError(f"shaper frequency must be positive, got {omega!r} rad/s")
        if not 0.0 <= zeta < 1.0:
            raise ReferenceError(f"shaper damping must be within [0, 1), got {zeta!r}")
        n = SHAPERS[kind]
        K = math.exp(-zeta * math.pi / math.sqrt(1.0 - zeta * zeta))
        half_period = math.pi / (omega * math.sqrt(1.0 - zeta * zeta))
        weights = [math.comb(n - 1, i) * K**i for i in range(n)]
        total = sum(weights)
        return cls(
            kind=kind,
            omega=omega,
            zeta=zeta,
            times=tuple(i * half_period for i in range(n)),
            amplitudes=tuple(w / total for w in weights),
        )

    @property
    def duration(self) -> float:
        """How much the shaper lengthens a reference (s)."""
        return self.times[-1]

    def residual(self, omega: float, zeta: float | None = None) -> float:
        """Residual vibration of a mode at ``omega`` (rad/s), as a fraction of the unshaped one."""
        z = self.zeta if zeta is None else zeta
        wd = omega * math.sqrt(1.0 - z * z)
        t_end = self.times[-1]
        c = s = 0.0
        for ti, ai in zip(self.times, self.amplitudes, strict=True):
            decay = math.exp(-z * omega * (t_end - ti))
            c += ai * decay * math.cos(wd * ti)
            s += ai * decay * math.sin(wd * ti)
        return math.hypot(c, s)

    def band(self, tolerance: float = 0.05) -> tuple[float, float]:
        """Frequency ratios ``(r_lo, r_hi)`` around 1 where :meth:`residual` <= ``tolerance``."""
        if not 0.0 < tolerance < 1.0:
            raise ReferenceError(f"residual tolerance must be within (0, 1), got {tolerance!r}")

        def edge(direction: float) -> float:
            # Walk out from r = 1 in steps of 0.1 %, then bisect the crossing.
            step = 1e-3
            r = 1.0
            while self.residual(self.omega * (r + direction * step)) <= tolerance:
                r += direction * step
                if not 0.05 < r < 3.0:
                    return r
            lo, hi = r, r + direction * step
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                if self.residual(self.omega * mid) <= tolerance:
                    lo = mid
                else:
                    hi = mid
            return lo

        return edge(-1.0), edge(+1.0)

    def tolerated_error(self, tolerance: float = 0.05) -> float:
        """The largest relative frequency error (both ways) the shaper tolerates."""
        lo, hi = self.band(tolerance)
        return float(min(1.0 - lo, hi - 1.0))
