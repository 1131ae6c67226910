"""Piecewise-polynomial formation references: one fast evaluator behind every smooth kind.

Every time-varying reference TwinLift builds (point-to-point, input-shaped, waypoints) is
a piecewise polynomial of the formation ``xi_d(t)`` (6 entries), so one evaluator serves
them all and a controller tick costs one segment lookup and one small matrix product,
whatever the reference (an input-shaped reference is not three evaluations of its base:
:func:`shift_and_sum` folds the delayed copies into new segments once, when it is built).

Segment ``j`` covers ``[b_j, b_{j+1}]`` and is stored in the normalised local time
``s = (t - b_j) / h_j`` in ``[0, 1]`` (ascending powers), which keeps the coefficients
well conditioned for segments of any length. Before the first break the reference holds
its first formation, after the last it holds its last, both with zero derivatives: the
builders make the derivatives vanish there, so position, velocity, acceleration and jerk
are continuous at both ends (the tests check it).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from groundstation.core.references.base import ReferenceError, ReferenceSample

__all__ = ["PiecewisePolynomial", "shift_and_sum"]

Vec = NDArray[np.float64]

#: Derivatives a sample carries: position, velocity, acceleration, jerk, snap.
N_DERIV = 5


class PiecewisePolynomial:
    """A formation reference given by polynomial segments.

    Parameters
    ----------
    breaks : array_like, (n + 1,)
        Increasing segment boundaries (s, controller time).
    coeffs : array_like, (n, degree + 1, 6)
        Coefficients of each segment in its normalised local time ``s`` (ascending).
    """

    def __init__(self, breaks: ArrayLike, coeffs: ArrayLike) -> None:
        b = np.asarray(breaks, dtype=float)
        c = np.asarray(coeffs, dtype=float)
        if b.ndim != 1 or b.size < 2 or not np.all(np.diff(b) > 0):
            raise ReferenceError("a piecewise reference needs increasing breaks")
        if c.ndim != 3 or c.shape[0] != b.size - 1 or c.shape[2] != 6 or c.shape[1] < 1:
            raise ReferenceError(f"coefficients of shape {c.shape} do not match {b.size} breaks")
        if not (np.all(np.isfinite(b)) and np.all(np.isfinite(c))):
            raise ReferenceError("a piecewise reference must be finite")
        self.breaks = b
        self.coeffs = c
        self.degree = c.shape[1] - 1
        self._breaks = [float(x) for x in b]  # bisect on a list: no numpy call per tick
        h = np.diff(b)
        # One (degree + 1) x 30 matrix per segment: [position | velocity | ... | snap],
        # each derivative's coefficients already divided by h^k, so a sample is powers @ table.
        deg = self.degree
        table = np.zeros((c.shape[0], deg + 1, 6 * N_DERIV))
        for k in range(N_DERIV):
            for p in range(k, deg + 1):
                factor = math.perm(p, k)
                table[:, p - k, 6 * k : 6 * k + 6] = factor * c[:, p, :] / h[:, None] ** k
        self._table = table
        start = c[0, 0, :].copy()
        end = c[-1, :, :].sum(axis=0)
        start.setflags(write=False)
        end.setflags(write=False)
        self._first = ReferenceSample(start)
        self._last = ReferenceSample(end)

    @property
    def start_time(self) -> float:
        return self._breaks[0]

    @property
    def end_time(self) -> float:
        return self._breaks[-1]

    @property
    def first(self) -> Vec:
        """The formation the reference starts in."""
        return self._first.xi_d

    @property
    def last(self) -> Vec:
        """The formation the reference ends in."""
        return self._last.xi_d

    def segment(self, t: float) -> int:
        """Index of the segment that holds ``t`` (-1 before the start, n after the end)."""
        if t < self._breaks[0]:
            return -1
        if t >= self._breaks[-1]:
            return len(self._breaks) - 1
        return bisect.bisect_right(self._breaks, t) - 1

    def sample(self, t: float) -> ReferenceSample:
        """Position and its first four derivatives at ``t``."""
        j = self.segment(t)
        if j < 0:
            return self._first
        if j >= len(self._breaks) - 1:
            return self._last
        b0 = self._breaks[j]
        s = (t - b0) / (self._breaks[j + 1] - b0)
        powers = [1.0]
        for _ in range(self.degree):
            powers.append(powers[-1] * s)
        out = np.dot(powers, self._table[j])
        return ReferenceSample(out[0:6], out[6:12], out[12:18], out[18:24], out[24:30])

    def sample_many(self, t: ArrayLike) -> NDArray[np.float64]:
        """Samples at many times at once, ``(N, 5, 6)``: [xi_d, v_d, a_d, j_d, s_d] (planning)."""
        ts = np.asarray(t, dtype=float).reshape(-1)
        n_seg = len(self._breaks) - 1
        idx = np.clip(np.searchsorted(self.breaks, ts, side="right") - 1, 0, n_seg - 1)
        h = self.breaks[idx + 1] - self.breaks[idx]
        s = np.clip((ts - self.breaks[idx]) / h, 0.0, 1.0)
        powers = s[:, None] ** np.arange(self.degree + 1)[None, :]
        out: NDArray[np.float64] = np.einsum("np,npc->nc", powers, self._table[idx]).reshape(
            -1, N_DERIV, 6
        )
        before = ts < self._breaks[0]
        after = ts >= self._breaks[-1]
        out[before] = 0.0
        out[before, 0] = self.first
        out[after] = 0.0
        out[after, 0] = self.last
        return out


def _chebyshev_nodes(n: int) -> Vec:
    """``n`` Chebyshev points in [0, 1] (a well-conditioned polynomial fit)."""
    k = np.arange(n)
    return np.asarray(0.5 - 0.5 * np.cos(np.pi * (k + 0.5) / n), dtype=float)


def shift_and_sum(
    base: PiecewisePolynomial, delays: Sequence[float], weights: Sequence[float]
) -> PiecewisePolynomial:
    """``sum_i w_i base(t - delay_i)`` as one piecewise polynomial (an input shaper's output).

    Each delayed copy is a polynomial (or constant) between consecutive breaks of the
    union of the shifted break sets, so the sum is exactly a polynomial there of the
    base's degree; it is recovered from ``degree + 1`` Chebyshev samples per segment.
    The weights must sum to one, so the sum starts and ends where the base does.
    """
    if len(delays) != len(weights) or not delays:
        raise ReferenceError("a shaper needs as many weights as delays, at least one")
    if not math.isclose(sum(weights), 1.0, rel_tol=0.0, abs_tol=1e-9):
        raise ReferenceError(f"shaper weights must sum to 1, got {sum(weights)}")
    cuts = np.unique(np.concatenate([base.breaks + d for d in delays]))
    # Merge breaks closer than a microsecond: they are the same instant, rounded.
    keep = np.concatenate([[True], np.diff(cuts) > 1e-6])
    cuts = cuts[keep]
    deg = base.degree
    nodes = _chebyshev_nodes(deg + 1)
    vander = nodes[:, None] ** np.arange(deg + 1)[None, :]
    coeffs = np.empty((cuts.size - 1, deg + 1, 6))
    for j in range(cuts.size - 1):
        ts = cuts[j] + nodes * (cuts[j + 1] - cuts[j])
        values = np.zeros((deg + 1, 6))
        for d, w in zip(delays, weights, strict=True):
            values += w * base.sample_many(ts - d)[:, 0, :]
        coeffs[j] = np.linalg.solve(vander, values)
    return PiecewisePolynomial(cuts, coeffs)
