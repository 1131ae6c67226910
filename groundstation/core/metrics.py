"""The paper's Table I metrics, pure functions of recorded signals.

Definitions (Section V-B), with time measured from the start of the transport:

* ``theta_max_deg``: max |theta_s| over the record;
* ``theta_mean_deg``: mean |theta_s| over the record;
* ``t_s`` (anti-swing time): the earliest time from which |theta_s| stays
  below 5 deg until the end of the record; 0 if it never reaches 5 deg, ``None``
  if it is still at or above 5 deg at the end;
* ``e_xi1``, ``e_xi2``: mean absolute tracking error per axis (x, y, z) over
  6-17 s (``nan`` where the record does not reach into the window);
* ``final_error_m``: each vehicle's distance to its target at the last sample.

Samples are treated as equally weighted (the recorders sample at a fixed rate).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["TableOne", "anti_swing_time", "format_table", "table_one"]

SWING_THRESHOLD_DEG = 5.0
ERROR_WINDOW_S = (6.0, 17.0)


@dataclass(frozen=True)
class TableOne:
    """One row of the paper's Table I (plus the final errors)."""

    theta_max_deg: float
    theta_mean_deg: float
    t_s: float | None
    e_xi1: tuple[float, float, float]
    e_xi2: tuple[float, float, float]
    final_error_m: tuple[float, float]

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (``nan`` becomes ``None``)."""

        def clean(v: Any) -> Any:
            if isinstance(v, (list, tuple)):
                return [clean(x) for x in v]
            if isinstance(v, float) and not math.isfinite(v):
                return None
            return v

        return {k: clean(v) for k, v in asdict(self).items()}

    def dumps(self) -> str:
        return json.dumps(self.to_json())


def anti_swing_time(
    t: ArrayLike, swing_angle_rad: ArrayLike, threshold_deg: float = SWING_THRESHOLD_DEG
) -> float | None:
    """Earliest time from which |theta_s| < threshold for the rest of the record."""
    t = np.asarray(t, dtype=float)
    a = np.abs(np.degrees(np.asarray(swing_angle_rad, dtype=float)))
    if t.size == 0:
        return None
    above = np.nonzero(a >= threshold_deg)[0]
    if above.size == 0:
        return float(t[0])
    last = int(above[-1])
    if last == t.size - 1:
        return None
    return float(t[last + 1])


def table_one(
    t: ArrayLike,
    swing_angle_rad: ArrayLike,
    xi1: ArrayLike,
    xi2: ArrayLike,
    xi1_d: ArrayLike,
    xi2_d: ArrayLike,
    *,
    swing_t: ArrayLike | None = None,
    window: tuple[float, float] = ERROR_WINDOW_S,
    threshold_deg: float = SWING_THRESHOLD_DEG,
) -> TableOne:
    """Table I from time series.

    Parameters
    ----------
    t : array_like, (N,)
        Times of the position samples (s from the start of the transport).
    swing_angle_rad : array_like
        theta_s samples (rad), at ``swing_t`` if given, else at ``t``.
    xi1, xi2 : array_like, (N, 3)
        Vehicle positions.
    xi1_d, xi2_d : array_like, (3,) or (N, 3)
        Targets.
    """
    t = np.asarray(t, dtype=float)
    theta_t = t if swing_t is None else np.asarray(swing_t, dtype=float)
    theta = np.asarray(swing_angle_rad, dtype=float)
    if theta.shape != theta_t.shape:
        raise ValueError(f"swing angle has {theta.shape} samples but its times {theta_t.shape}")
    xi1 = np.asarray(xi1, dtype=float).reshape(-1, 3)
    xi2 = np.asarray(xi2, dtype=float).reshape(-1, 3)
    if not (len(xi1) == len(xi2) == len(t)) or len(t) == 0:
        raise ValueError("positions and times must have the same, non-zero number of samples")
    abs_deg = np.abs(np.degrees(theta))
    e1 = np.abs(xi1 - np.asarray(xi1_d, dtype=float))
    e2 = np.abs(xi2 - np.asarray(xi2_d, dtype=float))
    in_window = (t >= window[0]) & (t <= window[1])
    if np.any(in_window):
        m1 = tuple(float(v) for v in e1[in_window].mean(axis=0))
        m2 = tuple(float(v) for v in e2[in_window].mean(axis=0))
    else:
        m1 = m2 = (math.nan,) * 3
    return TableOne(
        theta_max_deg=float(abs_deg.max()) if abs_deg.size else math.nan,
        theta_mean_deg=float(abs_deg.mean()) if abs_deg.size else math.nan,
        t_s=anti_swing_time(theta_t, theta, threshold_deg),
        e_xi1=m1,  # type: ignore[arg-type]
        e_xi2=m2,  # type: ignore[arg-type]
        final_error_m=(float(np.linalg.norm(e1[-1])), float(np.linalg.norm(e2[-1]))),
    )


#: The paper's Table I, for side-by-side reports.
PAPER_TABLE_ONE = {
    ("indoor", "adaptive"): TableOne(
        9.38, 2.27, 4.10, (0.08, 0.08, 0.07), (0.09, 0.02, 0.09), (math.nan,) * 2
    ),
    ("indoor", "pid"): TableOne(
        18.42, 5.28, 12.93, (0.10, 0.10, 0.04), (0.05, 0.09, 0.05), (math.nan,) * 2
    ),
    ("outdoor", "adaptive"): TableOne(
        9.49, 2.18, 7.92, (0.06, 0.19, 0.03), (0.10, 0.13, 0.03), (math.nan,) * 2
    ),
    ("outdoor", "pid"): TableOne(
        17.55, 4.88, 12.33, (0.08, 0.12, 0.04), (0.06, 0.07, 0.06), (math.nan,) * 2
    ),
}


def _fmt(v: float | None, spec: str = ".2f") -> str:
    if v is None:
        return "never"
    if isinstance(v, float) and math.isnan(v):
        return "-"
    return format(v, spec)


def _vec(v: Iterable[float | None]) -> str:
    return "[" + ", ".join(_fmt(x) for x in v) + "]"


def format_table(rows: dict[str, TableOne]) -> str:
    """Table I as text, one row per label."""
    header = ("", "|θs|max °", "mean|θs| °", "t_s s", "ē_ξ1 m", "ē_ξ2 m", "final m")
    lines = [
        (
            label,
            _fmt(r.theta_max_deg),
            _fmt(r.theta_mean_deg),
            _fmt(r.t_s),
            _vec(r.e_xi1),
            _vec(r.e_xi2),
            _vec(r.final_error_m),
        )
        for label, r in rows.items()
    ]
    widths = [max(len(str(x[i])) for x in [header, *lines]) for i in range(len(header))]
    out = []
    for row in [header, *lines]:
        out.append("  ".join(str(c).ljust(w) for c, w in zip(row, widths, strict=True)).rstrip())
    out.insert(1, "-" * len(out[0]))
    return "\n".join(out)
