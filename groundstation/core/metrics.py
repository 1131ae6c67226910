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

Beyond Table I (:class:`FlightMetrics`, :func:`flight_metrics`), for the anti-swing work:

* ``arrival_s``: the earliest time from which both vehicles stay within 5 cm of their
  targets *and* |theta_s| stays within 2 deg until the end of the record (``None`` if
  that never holds at the end);
* ``time_above_5_deg_s``: how long |theta_s| is at or above 5 deg, in all;
* ``rms_tracking_m``: RMS distance of each vehicle to its reference ``xi_d(t)`` (not to
  the target: how well the reference is followed);
* ``min_tension_n``: the smallest cable tension of either cable;
* ``peak_tilt_deg`` / ``peak_thrust``: the largest commanded tilt and normalised thrust
  of either vehicle;
* ``control_effort_n``: RMS over the record of ``|u(t) - u_end|`` (both vehicles' thrust
  vectors, N), ``u_end`` the mean command over the last second: the force spent beyond
  holding the final formation.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "Columns",
    "FlightMetrics",
    "TableOne",
    "anti_swing_time",
    "arrival_time",
    "flight_metrics",
    "format_metrics",
    "format_table",
    "table_one",
]

SWING_THRESHOLD_DEG = 5.0
ERROR_WINDOW_S = (6.0, 17.0)
#: Arrival: both vehicles within this distance of their targets ...
ARRIVAL_POSITION_M = 0.05
#: ... and the swing within this angle, from then on.
ARRIVAL_SWING_DEG = 2.0


Vec = NDArray[np.float64]


@dataclass(frozen=True)
class Columns:
    """An ``(N, width)`` signal given a column at a time.

    A long flight's per-row signals (the reference, the thrust vectors, each ``(N, 6)``)
    need then never exist whole: replay interpolates each column when it is asked for.
    Every metric here is computed a column at a time, with the same sums, in the same
    order, as on the whole array.

    Attributes
    ----------
    width
        Columns.
    column
        Column ``j``, ``(N,)``.
    rows
        The rows at the given indices, ``(len(index), width)``.
    fresh
        ``column`` makes a new array each time (the metrics may overwrite it).
    """

    width: int
    column: Callable[[int], Vec]
    rows: Callable[[NDArray[np.intp]], Vec]
    fresh: bool = False

    @staticmethod
    def of(signal: ArrayLike | Columns, width: int | None = None) -> Columns:
        """``signal`` as columns (an array: ``(N, width)``, a 1-D one a single column)."""
        if isinstance(signal, Columns):
            return signal
        a = np.asarray(signal, dtype=float)
        if width is not None:
            a = a.reshape(-1, width)
        elif a.ndim != 2:
            a = a.reshape(len(a), -1) if a.ndim > 1 else a.reshape(-1, 1)
        return Columns(a.shape[1], lambda j: a[:, j], lambda index: a[index])

    @staticmethod
    def nan(n: int, width: int) -> Columns:
        """``width`` columns of ``n`` NaN (a signal not recorded), made only when asked for."""
        return Columns(
            width,
            lambda j: np.full(n, math.nan),
            lambda index: np.full((len(index), width), math.nan),
            fresh=True,
        )


def _abs_deg(angle_rad: ArrayLike) -> Vec:
    """``np.abs(np.degrees(angle_rad))`` with one temporary, not two."""
    a: Vec = np.degrees(np.asarray(angle_rad, dtype=float))
    np.abs(a, out=a)
    return a


def _sq_sum(width: int, diff: Callable[[int], Vec]) -> Vec:
    """``np.sum(d ** 2, axis=1)`` of the ``(N, width)`` differences ``d`` given a column at a
    time (``diff(j)``, a new array): no ``(N, width)`` temporaries, the same sums (numpy adds
    fewer than 8 terms per row left to right, as here)."""
    assert width < 8, "numpy sums 8 or more terms pairwise"
    out = diff(0)
    np.square(out, out=out)
    for j in range(1, width):
        d = diff(j)
        np.square(d, out=d)
        out += d
    return out


def _minus(a: Vec | np.float64, b: Columns, j: int) -> Vec:
    """``a - b.column(j)``, into the column when it is a new array (one N-sized array less)."""
    c = b.column(j)
    out: Vec = np.subtract(a, c, out=c) if b.fresh else np.subtract(a, c)
    return out


def _row_sq(a: Vec, b: Columns, first: int = 0) -> Vec:
    """``np.sum((a - b[:, first:first + k]) ** 2, axis=1)`` for ``a`` of ``k`` columns."""
    return _sq_sum(a.shape[1], lambda j: _minus(a[:, j], b, first + j))


def _nanmin(c: Columns) -> float:
    """``np.nanmin`` of all the columns (NaN when none is finite)."""
    lows = []
    for j in range(c.width):
        col = c.column(j)
        if np.any(np.isfinite(col)):
            lows.append(float(np.nanmin(col)))
    return min(lows) if lows else math.nan


def _max(c: Columns) -> float:
    """``np.max`` of all the columns (NaN as soon as one value is)."""
    return float(np.max([np.max(c.column(j)) for j in range(c.width)]))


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
    a = _abs_deg(swing_angle_rad)
    if t.size == 0:
        return None
    above = np.nonzero(a >= threshold_deg)[0]
    if above.size == 0:
        return float(t[0])
    last = int(above[-1])
    if last == t.size - 1:
        return None
    return float(t[last + 1])


def arrival_time(
    t: ArrayLike,
    swing_angle_rad: ArrayLike,
    xi1: ArrayLike,
    xi2: ArrayLike,
    xi1_d: ArrayLike,
    xi2_d: ArrayLike,
    *,
    position_m: float = ARRIVAL_POSITION_M,
    swing_deg: float = ARRIVAL_SWING_DEG,
) -> float | None:
    """Earliest time from which both position errors <= ``position_m`` and |theta_s| <=
    ``swing_deg`` for the rest of the record (all signals on the times ``t``)."""
    ts = np.asarray(t, dtype=float)
    if ts.size == 0:
        return None
    # One condition at a time, each signal dropped once compared (a long record's would
    # be several N-sized arrays at once); np.linalg.norm(x, axis=1) is the root of the
    # same sums as _row_sq's.
    ok = _abs_deg(swing_angle_rad) <= swing_deg
    for xi, d in ((xi1, xi1_d), (xi2, xi2_d)):
        e = _row_sq(np.asarray(xi, dtype=float).reshape(-1, 3), Columns.of(d, 3))
        ok &= np.sqrt(e, out=e) <= position_m
    bad = np.nonzero(~ok)[0]
    if bad.size == 0:
        return float(ts[0])
    last = int(bad[-1])
    if last == ts.size - 1:
        return None
    return float(ts[last + 1])


@dataclass(frozen=True)
class FlightMetrics:
    """How a transport went, beyond Table I (module docstring)."""

    arrival_s: float | None
    time_above_5_deg_s: float
    rms_tracking_m: tuple[float, float]
    min_tension_n: float
    peak_tilt_deg: float
    peak_thrust: float
    control_effort_n: float

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (``nan`` becomes ``None``)."""
        return {k: _clean(v) for k, v in asdict(self).items()}


def _clean(v: Any) -> Any:
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def flight_metrics(
    t: ArrayLike,
    swing_angle_rad: ArrayLike,
    xi1: ArrayLike,
    xi2: ArrayLike,
    xi1_target: ArrayLike,
    xi2_target: ArrayLike,
    xi_d: ArrayLike | Columns,
    *,
    cable_tensions: ArrayLike | Columns,
    tilt_deg: ArrayLike | Columns,
    thrust: ArrayLike | Columns,
    thrust_vectors: ArrayLike | Columns,
) -> FlightMetrics:
    """:class:`FlightMetrics` from time series (all on the times ``t``).

    Parameters
    ----------
    xi1, xi2 : array_like, (N, 3)
        Vehicle positions.
    xi1_target, xi2_target : array_like, (3,)
        Where the transport ends.
    xi_d : array_like or Columns, (N, 6)
        The reference the controller was given, at the same times.
    cable_tensions, tilt_deg, thrust : array_like or Columns, (N, 2)
        Per cable / vehicle: tension (N), commanded tilt (deg), normalised thrust.
    thrust_vectors : array_like or Columns, (N, 6)
        The controller's output.
    """
    ts = np.asarray(t, dtype=float)
    theta = np.asarray(swing_angle_rad, dtype=float)
    p1 = np.asarray(xi1, dtype=float).reshape(-1, 3)
    p2 = np.asarray(xi2, dtype=float).reshape(-1, 3)
    ref = Columns.of(xi_d, 6)
    if ts.size == 0:
        nan = math.nan
        return FlightMetrics(None, 0.0, (nan, nan), nan, nan, nan, nan)
    dt = float(np.median(np.diff(ts))) if ts.size > 1 else 0.0
    above = _abs_deg(theta) >= SWING_THRESHOLD_DEG
    rms1 = float(np.sqrt(np.mean(_row_sq(p1, ref, 0))))
    rms2 = float(np.sqrt(np.mean(_row_sq(p2, ref, 3))))
    u = Columns.of(thrust_vectors, 6)
    u_end = u.rows(np.flatnonzero(ts >= ts[-1] - 1.0)).mean(axis=0)
    # (u - u_end) ** 2 is (u_end - u) ** 2, bit for bit: the subtraction may go into u's column
    effort = float(np.sqrt(np.mean(_sq_sum(6, lambda j: _minus(u_end[j], u, j)))))
    return FlightMetrics(
        arrival_s=arrival_time(ts, theta, p1, p2, xi1_target, xi2_target),
        time_above_5_deg_s=float(above.sum()) * dt,
        rms_tracking_m=(rms1, rms2),
        min_tension_n=_nanmin(Columns.of(cable_tensions)),
        peak_tilt_deg=_max(Columns.of(tilt_deg)),
        peak_thrust=_max(Columns.of(thrust)),
        control_effort_n=effort,
    )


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
    abs_deg = _abs_deg(theta)
    d1, d2 = np.asarray(xi1_d, dtype=float), np.asarray(xi2_d, dtype=float)

    def error(xi: Vec, d: Vec, rows: Any) -> Vec:
        # |xi - d| of the rows used only (a long record's (N, 3) would be tens of MB)
        e: Vec = np.abs(xi[rows] - (d[rows] if d.ndim == 2 and len(d) == len(xi) else d))
        return e

    in_window = (t >= window[0]) & (t <= window[1])
    if np.any(in_window):
        m1 = tuple(float(v) for v in error(xi1, d1, in_window).mean(axis=0))
        m2 = tuple(float(v) for v in error(xi2, d2, in_window).mean(axis=0))
    else:
        m1 = m2 = (math.nan,) * 3
    e1, e2 = error(xi1, d1, -1), error(xi2, d2, -1)
    return TableOne(
        theta_max_deg=float(abs_deg.max()) if abs_deg.size else math.nan,
        theta_mean_deg=float(abs_deg.mean()) if abs_deg.size else math.nan,
        t_s=anti_swing_time(theta_t, theta, threshold_deg),
        e_xi1=m1,  # type: ignore[arg-type]
        e_xi2=m2,  # type: ignore[arg-type]
        final_error_m=(float(np.linalg.norm(e1)), float(np.linalg.norm(e2))),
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
    return _columns(header, lines)


def _columns(header: tuple[str, ...], lines: Sequence[tuple[str, ...]]) -> str:
    widths = [max(len(str(x[i])) for x in [header, *lines]) for i in range(len(header))]
    out = []
    for row in [header, *lines]:
        out.append("  ".join(str(c).ljust(w) for c, w in zip(row, widths, strict=True)).rstrip())
    out.insert(1, "-" * len(out[0]))
    return "\n".join(out)


def format_metrics(rows: dict[str, FlightMetrics]) -> str:
    """:class:`FlightMetrics` as text, one row per label."""
    header = (
        "",
        "arrival s",
        ">5° s",
        "RMS track m",
        "min tension N",
        "peak tilt °",
        "peak thrust",
        "effort N",
    )
    lines = [
        (
            label,
            _fmt(r.arrival_s),
            _fmt(r.time_above_5_deg_s),
            _vec(r.rms_tracking_m),
            _fmt(r.min_tension_n),
            _fmt(r.peak_tilt_deg, ".1f"),
            _fmt(r.peak_thrust),
            _fmt(r.control_effort_n),
        )
        for label, r in rows.items()
    ]
    return _columns(header, lines)
