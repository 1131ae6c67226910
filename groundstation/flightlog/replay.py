"""The paper's Table I from a flight log, and a log re-run through a fresh controller.

Table I is computed with :func:`groundstation.core.metrics.table_one` twice when
the log allows it:

``measured``
    the swing angle from ``/swing/sample`` (what the swing sensor sent), the
    vehicle positions from ``/vehicle1/telemetry`` and ``/vehicle2/telemetry``
    (quadrotor 2 interpolated onto quadrotor 1's sample times);
``truth``
    the emulator's ground truth from ``/truth``, when recorded.

Time zero is the start of the transport phase (the first ``/mission/event``
with ``phase = "transport"``), falling back to the first ``/control/output``;
the record ends at the next phase event (hover, land, abort...) or abort
event, or at the end of the log: the transport alone, as the offline
``groundstation simulate`` records ``duration_s`` from the start. The
targets come from the transport event (``target_xi1``, ``target_xi2``), else
the log's metadata, else the controller's desired positions in
``/control/input``, else the mission TOML kept in the metadata.

``groundstation replay`` (:mod:`groundstation.flightlog.replay_cli`) prints it;
its ``--rates`` lists every channel's message count and rate against the
catalogue (:func:`groundstation.flightlog.reader.check_channel_rates`).

The flight app prints its Table I with :func:`flight_tables` on the log it
just wrote, so ``replay`` of that log prints the same table. Beside Table I, per
source, the transport metrics of :class:`~groundstation.core.metrics.FlightMetrics`
(arrival, time above 5 deg, tracking along the reference from ``/control/input``,
peak commanded tilt and thrust and effort from ``/control/output``, the smallest cable
tension from ``/truth`` when recorded); the swing is interpolated onto the position
samples for them.

:func:`rerun_controller` feeds a log's ``/control/input`` through a fresh controller
with the references the flight gave it: the holds before the transport (its
``xi1_d``/``xi2_d``), and from the transport on the reference the transport phase event
describes, planned again from the mission in the log, from the logged start formation.
"""

from __future__ import annotations

import collections
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import tomllib
from numpy.typing import NDArray

from groundstation.flightlog import schema as logschema
from groundstation.flightlog.errors import ReplayError
from groundstation.flightlog.reader import FlightLog, iter_messages, read_log
from groundstation.flightlog.status import FlightStatus, flight_status

if TYPE_CHECKING:
    from groundstation.core.metrics import Columns, FlightMetrics, TableOne
    from groundstation.core.references import Reference

__all__ = [
    "RERUN_TOLERANCE_N",
    "ReplayError",
    "FlightSeries",
    "ReplayResult",
    "transport_window",
    "targets_from_log",
    "flight_tables",
    "rerun_controller",
    "RerunResult",
    "logged_reference",
    "replan_reference",
]

Vec = NDArray[np.float64]

#: Phases that belong to Table I's record (it ends at the first other phase):
#: the transport alone, as in the offline ``simulate`` (its ``duration_s``).
TABLE_PHASES = (logschema.TRANSPORT_PHASE,)


@dataclass(frozen=True)
class FlightSeries:
    """Time series of one source, time zero at the transport start.

    Attributes
    ----------
    t
        Times of the position samples, s.
    xi1, xi2
        Positions at ``t``, (N, 3), ENU m.
    swing_t, swing_angle
        Swing-angle samples (s, rad).
    """

    source: str
    t: Vec
    xi1: Vec
    xi2: Vec
    swing_t: Vec
    swing_angle: Vec


@dataclass
class ReplayResult:
    """Table I of one log, per source, and what it was computed from."""

    log: FlightLog
    tables: dict[str, TableOne]  #: per source (measured, truth)
    series: dict[str, FlightSeries]
    t0_ns: int
    t_end_ns: int
    t0_source: str
    targets: tuple[Vec, Vec]
    target_source: str
    notes: list[str] = field(default_factory=list)
    #: transport metrics beyond Table I, per source
    metrics: dict[str, FlightMetrics] = field(default_factory=dict)
    #: aborted, cut short, truncated, error window not covered (None: not judged)
    status: FlightStatus | None = None

    @property
    def label(self) -> str:
        """``<mission> <controller>`` from the log's metadata."""
        info = self.log.info
        return f"{info.get('mission_name', '?')} {info.get('controller', '?')}"

    def to_json(self) -> dict[str, Any]:
        """``{"measured": {...}, "truth": {...}, "log": {...}}`` (keys as in Table I)."""
        out: dict[str, Any] = {src: table.to_json() for src, table in self.tables.items()}
        out["metrics"] = {src: m.to_json() for src, m in self.metrics.items()}
        out["log"] = {
            **self.log.summary_dict(),
            "t0_source": self.t0_source,
            "record_s": (self.t_end_ns - self.t0_ns) * 1e-9,
            "targets": [self.targets[0].tolist(), self.targets[1].tolist()],
            "target_source": self.target_source,
            "notes": list(self.notes),
        }
        if self.status is not None:
            out["status"] = self.status.to_json()
            out["log"]["status"] = "ok" if self.status.ok else self.status.tag
        return out


# --------------------------------------------------------------------------- window and targets


def transport_window(log: FlightLog) -> tuple[int, int, str]:
    """``(t0_ns, t_end_ns, how t0 was found)`` of Table I's record, ``[t0, t_end)``.

    Raises
    ------
    ReplayError
        If the log has neither a transport event nor a control output.
    """
    events = log.topic(logschema.MISSION_EVENT_TOPIC)
    t0: int | None = None
    source = ""
    t_end = log.end_ns + 1  # exclusive: the last message belongs to the record
    for t, msg in zip(events.log_time_ns.tolist(), events.messages, strict=True):
        is_phase = msg.get("event") == "phase"
        if t0 is None:
            if is_phase and msg.get("phase") == logschema.TRANSPORT_PHASE:
                t0, source = t, "transport phase event"
        elif (is_phase and msg.get("phase") not in TABLE_PHASES) or msg.get("event") == "abort":
            t_end = t
            break
    if t0 is None:
        outputs = log.topic(logschema.CONTROL_OUTPUT_TOPIC)
        if not len(outputs):
            raise ReplayError(
                f"{log.path}: no transport phase event and no control output: nothing to measure"
            )
        t0, source = int(outputs.log_time_ns[0]), "first control output (no transport event)"
    return t0, max(t_end, t0), source


def _vec3(value: Any) -> Vec | None:
    try:
        arr = np.asarray(value, dtype=float).reshape(3)
    except (TypeError, ValueError):
        return None
    return arr if np.all(np.isfinite(arr)) else None


def targets_from_log(log: FlightLog, t0_ns: int) -> tuple[Vec, Vec, str]:
    """Desired positions of the transport (see the module docstring for the order tried)."""
    events = log.topic(logschema.MISSION_EVENT_TOPIC)
    # The last targets named at or before the end of the transport phase win
    # (waypoints: the transport event may name the final target, later ones update it).
    found: tuple[Vec, Vec] | None = None
    for t, msg in zip(events.log_time_ns.tolist(), events.messages, strict=True):
        a, b = _vec3(msg.get("target_xi1")), _vec3(msg.get("target_xi2"))
        if a is not None and b is not None and t >= t0_ns and msg.get("event") == "phase":
            if msg.get("phase") not in TABLE_PHASES:
                break
            found = (a, b)
    if found is not None:
        return found[0], found[1], "mission event"
    info = log.info
    if "target_xi1" in info and "target_xi2" in info:
        try:
            a, b = _vec3(json.loads(info["target_xi1"])), _vec3(json.loads(info["target_xi2"]))
        except ValueError:
            a = b = None
        if a is not None and b is not None:
            return a, b, "log metadata"
    inputs = log.topic(logschema.CONTROL_INPUT_TOPIC)
    if len(inputs):
        d1, d2 = inputs.field("xi1_d"), inputs.field("xi2_d")
        if d1.ndim == 2 and d2.ndim == 2:
            ok = np.all(np.isfinite(d1), axis=1) & np.all(np.isfinite(d2), axis=1)
            if np.any(ok):
                last = int(np.nonzero(ok)[0][-1])
                return d1[last], d2[last], "control input (desired positions)"
    toml_text = info.get("mission_toml", "")
    if toml_text:
        try:
            target = tomllib.loads(toml_text).get("target", {})
            a, b = _vec3(target.get("xi1")), _vec3(target.get("xi2"))
        except (tomllib.TOMLDecodeError, AttributeError):
            a = b = None
        if a is not None and b is not None:
            return a, b, "mission TOML in the log metadata"
    raise ReplayError(f"{log.path}: no target positions in events, metadata or control inputs")


# --------------------------------------------------------------------------- series


def _interp_rows(t_new: Vec, t: Vec, values: Vec) -> Vec:
    out = np.empty((len(t_new), values.shape[1]))  # filled in place: no list of columns
    for k in range(values.shape[1]):
        out[:, k] = np.interp(t_new, t, values[:, k])
    return out


def _between(t: Vec, lo: float, hi: float, *, hi_closed: bool = False) -> slice | NDArray[np.bool_]:
    """The rows of ``t`` in ``[lo, hi)`` (``[lo, hi]``): a slice (a view) when ``t`` is sorted,
    as a channel's log times are, else a mask."""
    if len(t) < 2 or bool(np.all(t[1:] >= t[:-1])):
        i0 = int(np.searchsorted(t, lo, side="left"))
        i1 = int(np.searchsorted(t, hi, side="right" if hi_closed else "left"))
        return slice(i0, max(i0, i1))
    return (t >= lo) & ((t <= hi) if hi_closed else (t < hi))


def _finite_rows(t: Vec, values: Vec) -> tuple[Vec, Vec]:
    ok = np.isfinite(t) & np.all(np.isfinite(values.reshape(len(t), -1)), axis=1)
    if ok.all():  # the usual case: no copies (a long log's columns are large)
        return t, values
    return t[ok], values[ok]


def _span(t: NDArray[np.int64], t0: int, t_end: int) -> slice:
    """The rows of sorted log times ``t`` in ``[t0, t_end)``, as a slice (a view, no copy)."""
    i0, i1 = np.searchsorted(t, [t0, t_end], side="left")
    return slice(int(i0), int(i1))


def _measured_series(log: FlightLog, t0: int, t_end: int, notes: list[str]) -> FlightSeries:
    tel1 = log.topic(logschema.VEHICLE_TELEMETRY_TOPICS[0])
    tel2 = log.topic(logschema.VEHICLE_TELEMETRY_TOPICS[1])
    swing = log.topic(logschema.SWING_TOPIC)
    inputs = log.topic(logschema.CONTROL_INPUT_TOPIC)

    if len(tel1) and len(tel2):
        t1, p1 = _finite_rows(tel1.times(t0), tel1.field("position"))
        t2, p2 = _finite_rows(tel2.times(t0), tel2.field("position"))
    elif len(inputs):
        notes.append("no vehicle telemetry: positions from /control/input")
        t1, p1 = _finite_rows(inputs.times(t0), inputs.field("xi1"))
        t2, p2 = _finite_rows(inputs.times(t0), inputs.field("xi2"))
    else:
        raise ReplayError(f"{log.path}: no vehicle telemetry and no control input")
    span = (t_end - t0) * 1e-9
    # Quadrotor 2 is interpolated onto quadrotor 1's samples, both inside the
    # window (a sample of the next phase must not leak in), never extrapolated.
    in2 = _between(t2, 0.0, span)
    t2, p2 = t2[in2], p2[in2]
    keep: slice | NDArray[np.bool_] = _between(t1, 0.0, span)
    if not len(t2):
        keep = slice(0, 0)
    elif isinstance(keep, slice):
        inner = _between(t1[keep], float(t2[0]), float(t2[-1]), hi_closed=True)
        keep = (
            slice(keep.start + inner.start, keep.start + inner.stop)
            if isinstance(inner, slice)
            else np.flatnonzero(inner) + keep.start
        )
    else:
        keep &= (t1 >= t2[0]) & (t1 <= t2[-1])
    t_pos = t1[keep]
    if len(t_pos) == 0:
        raise ReplayError(
            f"{log.path}: no position samples of both vehicles in the transport phase"
        )
    xi2 = _interp_rows(t_pos, t2, p2)

    if len(swing):
        ts, th = _finite_rows(swing.times(t0), swing.field("swing_angle"))
    elif len(inputs):
        notes.append("no swing samples: swing angle from /control/input")
        ts, th = _finite_rows(inputs.times(t0), inputs.field("swing_angle"))
    else:
        raise ReplayError(f"{log.path}: no swing samples and no control input")
    sel = _between(ts, 0.0, span)
    if not len(ts[sel]):
        raise ReplayError(f"{log.path}: no swing samples in the transport phase")
    return FlightSeries("measured", t_pos, p1[keep], xi2, ts[sel], th[sel])


def _truth_series(log: FlightLog, t0: int, t_end: int) -> FlightSeries | None:
    truth = log.topic(logschema.TRUTH_TOPIC)
    if not len(truth):
        return None
    sel = _span(truth.log_time_ns, t0, t_end)
    t = truth.times(t0)[sel]
    xi1 = truth.field("xi1")[sel]
    xi2 = truth.field("xi2")[sel]
    th = truth.field("swing_angle")[sel]
    ok = np.isfinite(th) & np.all(np.isfinite(xi1), axis=1) & np.all(np.isfinite(xi2), axis=1)
    if not np.any(ok):
        return None
    if ok.all():  # the usual case: views, no copies
        return FlightSeries("truth", t, xi1, xi2, t, th)
    return FlightSeries("truth", t[ok], xi1[ok], xi2[ok], t[ok], th[ok])


def flight_tables(log: FlightLog | str | Path, *, for_plots: bool = False) -> ReplayResult:
    """Table I of a flight log, from the measured signals and (if recorded) from truth.

    A path is read in bounded memory (:func:`read_for_tables`: only what Table I, the
    metrics and, with ``for_plots``, the plots use).

    Raises
    ------
    ReplayError
        When the log lacks what Table I needs (names what is missing).
    LogReadError
        When ``log`` is a path that cannot be read.
    """
    from groundstation.core.metrics import table_one

    if not isinstance(log, FlightLog):
        log = read_for_tables(log, for_plots=for_plots)
    notes: list[str] = [log.note] if log.note else []
    t0, t_end, t0_source = transport_window(log)
    xi1_d, xi2_d, target_source = targets_from_log(log, t0)
    series = {"measured": _measured_series(log, t0, t_end, notes)}
    truth = _truth_series(log, t0, t_end)
    if truth is not None:
        series["truth"] = truth
    tables = {}
    metrics = {}
    for name, s in series.items():
        tables[name] = table_one(s.t, s.swing_angle, s.xi1, s.xi2, xi1_d, xi2_d, swing_t=s.swing_t)
        metrics[name] = _flight_metrics(log, s, t0, t_end, (xi1_d, xi2_d))
    status = flight_status(log, t0, t_end)
    return ReplayResult(
        log,
        tables,
        series,
        t0,
        t_end,
        t0_source,
        (xi1_d, xi2_d),
        target_source,
        notes,
        metrics,
        status,
    )


#: Samples interpolated at once by :func:`_on` (bounds np.interp's temporaries).
_INTERP_BLOCK = 1 << 15


def _on(t: Vec, log: FlightLog, topic: str, t0: int, t_end: int, *fields: Vec) -> Columns:
    """``fields`` (rows, one per message of ``topic``, side by side) in the window, interpolated
    onto ``t`` a column at a time: the ``(len(t), width)`` array is never made whole."""
    from groundstation.core.metrics import Columns

    tl = log.topic(topic)
    sel = _span(tl.log_time_ns, t0, t_end)
    parts = [f[sel].reshape(sel.stop - sel.start, -1) for f in fields]
    width = sum(p.shape[1] for p in parts)
    if sel.stop == sel.start:  # a flight that ended before any message of the window
        return Columns.nan(len(t), width)
    ok = np.ones(sel.stop - sel.start, dtype=bool)  # (log times are integers: finite)
    for p in parts:
        ok &= np.all(np.isfinite(p), axis=1)
    keep = None if ok.all() else np.flatnonzero(ok)  # the usual case: no copies
    if keep is not None and len(keep) == 0:
        return Columns.nan(len(t), width)
    cols = [(p, k) for p in parts for k in range(p.shape[1])]

    def times() -> Vec:
        # Made again for each column: the sources' times held at once would be N each.
        tt = (tl.log_time_ns[sel] - t0).astype(np.float64)
        tt *= 1e-9
        return tt if keep is None else tt[keep]

    def values(j: int) -> Vec:
        p, k = cols[j]
        return p[:, k] if keep is None else p[keep, k]

    def column(j: int) -> Vec:
        # Onto a block of t at a time: np.interp onto all of t would precompute the slopes
        # of every interval (N more); the values are the same.
        tt, fp = times(), np.ascontiguousarray(values(j))
        out = np.empty(len(t))
        for i in range(0, len(t), _INTERP_BLOCK):
            out[i : i + _INTERP_BLOCK] = np.interp(t[i : i + _INTERP_BLOCK], tt, fp)
        return out

    def rows(index: NDArray[np.intp]) -> Vec:
        out = np.empty((len(index), width))
        tt = times()
        for j in range(width):
            out[:, j] = np.interp(t[index], tt, values(j))
        return out

    return Columns(width, column, rows, fresh=True)


def _flight_metrics(
    log: FlightLog, s: FlightSeries, t0: int, t_end: int, targets: tuple[Vec, Vec]
) -> FlightMetrics:
    """The transport metrics of one source (module docstring)."""
    from groundstation.core.metrics import Columns, flight_metrics

    theta = np.interp(s.t, s.swing_t, s.swing_angle)
    inputs = log.topic(logschema.CONTROL_INPUT_TOPIC)
    outputs = log.topic(logschema.CONTROL_OUTPUT_TOPIC)
    n = len(s.t)
    desired = (inputs.field("xi1_d"), inputs.field("xi2_d")) if len(inputs) else ()
    xi_d = (
        _on(s.t, log, logschema.CONTROL_INPUT_TOPIC, t0, t_end, *desired)
        if desired and sum(int(np.prod(d.shape[1:])) for d in desired) == 6
        else Columns.nan(n, 6)
    )
    u, tilt, thrust = Columns.nan(n, 6), Columns.nan(n, 2), Columns.nan(n, 2)
    if len(outputs):
        per = {
            (i, k): _column(outputs.field(f"setpoints.{i}.{k}"), len(outputs))
            for i in (0, 1)
            for k in ("tilt_deg", "thrust_normalised")
        }
        topic = logschema.CONTROL_OUTPUT_TOPIC
        u = _on(s.t, log, topic, t0, t_end, outputs.field("thrust_vectors"))
        tilt = _on(s.t, log, topic, t0, t_end, per[0, "tilt_deg"], per[1, "tilt_deg"])
        thrust = _on(
            s.t, log, topic, t0, t_end, per[0, "thrust_normalised"], per[1, "thrust_normalised"]
        )
    tension = Columns.nan(n, 2)
    truth = log.topic(logschema.TRUTH_TOPIC)
    if len(truth):
        tension = _on(s.t, log, logschema.TRUTH_TOPIC, t0, t_end, truth.field("cable_tensions"))
    return flight_metrics(
        s.t,
        theta,
        s.xi1,
        s.xi2,
        targets[0],
        targets[1],
        xi_d,
        cable_tensions=tension,
        tilt_deg=tilt,
        thrust=thrust,
        thrust_vectors=u,
    )


def _column(a: Vec, n: int) -> Vec:
    """A scalar field as an ``(n,)`` column (NaN where it is not one number)."""
    return a if a.ndim == 1 and len(a) == n else np.full(n, np.nan)


#: What Table I and the transport metrics read, per topic (the streaming read keeps only these).
TABLE_FIELDS: dict[str, tuple[str, ...]] = {
    logschema.VEHICLE_TELEMETRY_TOPICS[0]: ("position",),
    logschema.VEHICLE_TELEMETRY_TOPICS[1]: ("position",),
    logschema.SWING_TOPIC: ("swing_angle",),
    logschema.CONTROL_INPUT_TOPIC: ("xi1_d", "xi2_d"),
    logschema.CONTROL_OUTPUT_TOPIC: (
        "thrust_vectors",
        "setpoints.0.tilt_deg",
        "setpoints.0.thrust_normalised",
        "setpoints.1.tilt_deg",
        "setpoints.1.thrust_normalised",
    ),
    logschema.TRUTH_TOPIC: ("xi1", "xi2", "swing_angle", "cable_tensions"),
}


#: Read only for a log without vehicle telemetry or swing samples (Table I's fallbacks).
FALLBACK_FIELDS: dict[str, tuple[str, ...]] = {
    logschema.CONTROL_INPUT_TOPIC: ("xi1", "xi2", "swing_angle"),
}
#: What the plots and the comparison figures read beyond :data:`TABLE_FIELDS`.
PLOT_FIELDS: dict[str, tuple[str, ...]] = {
    logschema.CONTROL_OUTPUT_TOPIC: ("omega_hat", "Phi_hat", "error"),
    logschema.CONTROL_TIMING_TOPIC: ("period_s", "compute_s"),
    logschema.TRUTH_TOPIC: ("cargo_position",),
}


def _projected(log: FlightLog) -> bool:
    """Whether ``log`` is a column read (:func:`read_for_tables`): messages not kept."""
    return any(t.columns and not t.messages and len(t.log_time_ns) for t in log.topics.values())


def read_for_tables(path: str | Path, *, for_plots: bool = False) -> FlightLog:
    """The log with what :func:`flight_tables` (and with ``for_plots`` the plots) need, in
    bounded memory.

    The streaming column read (:func:`~groundstation.flightlog.columns.read_columns`);
    a truncated or damaged file falls back to :func:`read_log`, which recovers what it can.
    """
    from groundstation.flightlog.columns import ColumnsUnavailableError, read_columns

    def merged(*extras: dict[str, tuple[str, ...]]) -> dict[str, tuple[str, ...]]:
        fields = dict(TABLE_FIELDS)
        for extra in extras:
            for topic, names in extra.items():
                fields[topic] = fields.get(topic, ()) + names
        return fields

    wanted = [PLOT_FIELDS] if for_plots else []
    try:
        log = read_columns(path, merged(*wanted))
        needs_fallback = not all(
            log.has(t) for t in (*logschema.VEHICLE_TELEMETRY_TOPICS, logschema.SWING_TOPIC)
        )
        if needs_fallback:  # rare: read again with the control inputs' positions and swing
            log = read_columns(path, merged(*wanted, FALLBACK_FIELDS))
        return log
    except ColumnsUnavailableError:
        return read_log(path)


# --------------------------------------------------------------------------- re-run


#: A re-run within this (N) of the log flies the same controller: the designs of the
#: antiswing controller (LAPACK) can differ in their last bit between processes.
RERUN_TOLERANCE_N = 1e-9


@dataclass(frozen=True)
class RerunResult:
    """A flight's recorded controller inputs fed again through a fresh controller."""

    controller: str
    ticks: int
    #: largest |u_rerun - u_logged| over all ticks and axes (N); 0 for a faithful replay
    max_abs_difference_n: float


def logged_reference(flight: FlightLog) -> dict[str, Any] | None:
    """The ``reference`` of the log's transport phase event (None: an older log, a step)."""
    for _, msg in iter_messages(flight, logschema.MISSION_EVENT_TOPIC):
        if msg.get("event") == "phase" and msg.get("phase") == logschema.TRANSPORT_PHASE:
            ref = msg.get("reference")
            return ref if isinstance(ref, dict) else None
    return None


def replan_reference(flight: FlightLog, mission: Any) -> Reference | None:
    """The transport's reference planned again as the log describes it (None if none logged).

    Raises
    ------
    ReplayError
        If it cannot be planned again, or comes out unlike the logged one.
    """
    logged = logged_reference(flight)
    return None if logged is None else _plan_logged(flight, mission, logged)


def resumed_references(flight: FlightLog) -> list[dict[str, Any] | None]:
    """Each resume of the transport, in order: the reference it re-planned, or None."""
    out: list[dict[str, Any] | None] = []
    for _, msg in iter_messages(flight, logschema.MISSION_EVENT_TOPIC):
        if str(msg.get("message", "")).startswith(f"resumed {logschema.TRANSPORT_PHASE} "):
            ref = msg.get("reference")
            out.append(ref if isinstance(ref, dict) else None)
    return out


def _plan_logged(flight: FlightLog, mission: Any, logged: dict[str, Any]) -> Reference:
    from groundstation.errors import MissionError
    from groundstation.missions import mission_reference

    fence = logged.get("geofence")
    try:
        planned = mission_reference(
            mission,
            str(logged["kind"]),
            start=np.asarray(logged["start"], dtype=float),
            geofence=None if fence is None else (fence[0], fence[1]),
        )
    except (MissionError, KeyError, TypeError, ValueError) as e:
        raise ReplayError(
            f"{flight.path}: the logged reference cannot be planned again: {e}"
        ) from None
    if planned.description != logged.get("description") or planned.end_time != logged.get(
        "duration_s"
    ):
        raise ReplayError(
            f"{flight.path}: the reference planned again ({planned.description}, "
            f"{planned.end_time!r} s) is not the logged one ({logged.get('description')}, "
            f"{logged.get('duration_s')!r} s): another version of the planner?"
        )
    return planned


def rerun_controller(log: FlightLog | str | Path, controller: str | None = None) -> RerunResult:
    """Replay ``/control/input`` through the named controller and compare with ``/control/output``.

    The controller is built from the mission recorded in the log and given the references the
    flight gave it: each recorded hold target; at the start of the transport phase, as the
    flight runner does, a fresh controller following the transport's reference, planned again
    from the logged start formation (:func:`replan_reference`; an older log without one: the
    controller reset); a hold after that, such as a waypoint of ``step``, shows as a target
    the reference does not give. Controllers are pure and deterministic, so a faithful replay
    reproduces the logged outputs exactly.
    """
    from groundstation.core.controllers import SystemState, make_controller
    from groundstation.core.references import Hold
    from groundstation.missions import load_mission_text

    flight = log if isinstance(log, FlightLog) else read_log(log)
    if _projected(flight):  # a column read (flight_tables of a path): the whole log is needed
        flight = read_log(flight.path)
    info = flight.info
    text = info.get("mission_toml") or ""
    if not text:
        raise ReplayError(f"{flight.path}: the log holds no mission to rebuild the controller from")
    name = controller or info.get("controller") or ""
    # Tick numbers start again with each run of the loop (a resume restarts it): an input
    # and its output pair up by tick number and how often that number has come so far.
    outputs: dict[tuple[Any, int], Any] = {}
    seen_out: collections.Counter[Any] = collections.Counter()
    for _, m in iter_messages(flight, logschema.CONTROL_OUTPUT_TOPIC):
        outputs[(m.get("tick"), seen_out[m.get("tick")])] = m
        seen_out[m.get("tick")] += 1
    seen_in: collections.Counter[Any] = collections.Counter()
    mission = load_mission_text(text, info.get("mission_name") or "log")
    ctrl = make_controller(name, mission)
    transport = replan_reference(flight, mission)
    # A resume inside the transport re-plans its reference from where the vehicles held.
    resumes = resumed_references(flight)
    following: Reference | None = None
    started = False
    phase: Any = None
    target = None
    ticks = 0
    worst = 0.0
    for _, m in iter_messages(flight, logschema.CONTROL_INPUT_TOPIC):
        if m.get("phase") != phase:
            previous, phase = phase, m.get("phase")
            if phase == logschema.TRANSPORT_PHASE and previous == "recover" and resumes:
                again = resumes.pop(0)
                if again is not None:
                    following = _plan_logged(flight, mission, again)
                    ctrl = make_controller(name, mission)
                    ctrl.set_reference(following)
            elif phase == logschema.TRANSPORT_PHASE and not started:
                started = True
                if transport is None:
                    ctrl.reset()
                else:
                    ctrl = make_controller(name, mission)
                    ctrl.set_reference(transport)
                    following = transport
        xi1_d, xi2_d = m.get("xi1_d"), m.get("xi2_d")
        if xi1_d is not None and xi2_d is not None and (xi1_d, xi2_d) != target:
            target = (xi1_d, xi2_d)
            # Following the transport's reference, its own targets are no holds.
            given = following.sample(m["t"]) if following is not None else None
            if given is None or (given.xi1_d.tolist(), given.xi2_d.tolist()) != target:
                following = None
                ctrl.set_reference(Hold(xi1_d, xi2_d))
        state = SystemState.from_arrays(
            m["xi1"], m["xi2"], m["v1"], m["v2"], m["swing_angle"], m["swing_rate"]
        )
        u = ctrl.step(m["t"], state).thrust_vectors
        logged = outputs.get((m.get("tick"), seen_in[m.get("tick")]))
        seen_in[m.get("tick")] += 1
        if logged is None or logged.get("controller") != name:
            continue
        worst = max(worst, float(np.max(np.abs(u - np.asarray(logged["thrust_vectors"], float)))))
        ticks += 1
    return RerunResult(controller=name, ticks=ticks, max_abs_difference_n=worst)
