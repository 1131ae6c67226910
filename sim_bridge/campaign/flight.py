"""One flight of a campaign: sample ``index`` of ``seed``, one controller and reference, one row.

This is what a worker runs. Its arguments are the campaign file's text, the base
mission's text, the seed, the sample index and the names of the controller and the
reference: plain strings and integers, from which the worker rebuilds the campaign
(once per worker and campaign), draws the sample and flies it. Nothing else crosses
the wire, so a worker needs only the installed ``twinlift`` package, and its row is
the same on any machine.

A row (:func:`fly`) holds the sample's key, every drawn parameter (a list gives one
column per component, ``name[i]``), every metric of :mod:`groundstation.core.metrics`
(``None`` where undefined: ``t_s`` and ``arrival_s`` that never happen, a flight that did
not start), the outcome and its time and cause, and the wall time.

Outcomes: ``completed``; a failed flight's ``limit`` (a ``[limits]`` breach), ``crash``,
``diverged``, ``singularity`` (the model or the swing angle undefined), ``timeout`` (the
campaign's ``wall_limit_s``), ``error`` (anything else); and, before the flight,
``unreachable`` (a formation the cables cannot reach) and ``invalid`` (a sample the
mission refuses, e.g. a reference that breaks a limit). The engine adds ``lost``: a
flight whose worker died every time it was tried.
"""

from __future__ import annotations

import functools
import math
import os
import threading
import time
from collections.abc import Iterable
from typing import Any

from sim_bridge.campaign.spec import Campaign, DrawError
from sim_bridge.physics.errors import WorldStateError
from sim_bridge.simulate import SimulationResult, simulate
from twinlift.errors import TwinLiftError

__all__ = [
    "FAILURES",
    "KEY_COLUMNS",
    "METRIC_COLUMNS",
    "OUTCOMES",
    "fly",
    "parameter_columns",
    "run_flight",
]

KEY_COLUMNS = ("sample", "controller", "reference")
METRIC_COLUMNS = (
    "theta_max_deg",
    "theta_mean_deg",
    "t_s",
    "e_xi1_x_m",
    "e_xi1_y_m",
    "e_xi1_z_m",
    "e_xi2_x_m",
    "e_xi2_y_m",
    "e_xi2_z_m",
    "final_error_1_m",
    "final_error_2_m",
    "arrival_s",
    "time_above_5_deg_s",
    "rms_tracking_1_m",
    "rms_tracking_2_m",
    "min_tension_n",
    "peak_tilt_deg",
    "peak_thrust",
    "control_effort_n",
)
OUTCOMES = (
    "completed",
    "limit",
    "crash",
    "diverged",
    "singularity",
    "timeout",
    "error",
    "unreachable",
    "invalid",
    "lost",
)
FAILURES = OUTCOMES[1:]
#: A flight still running this long after its wall-clock limit is hung beyond its own
#: check: the worker exits, its nanny starts a new one and the scheduler retries the flight.
HANG_GRACE_S = 30.0


def parameter_columns(name: str, value: Any) -> dict[str, Any]:
    """The columns of one drawn parameter (a list: one per component)."""
    if isinstance(value, list):
        out: dict[str, Any] = {}
        for i, v in enumerate(value):
            out.update(parameter_columns(f"{name}[{i}]", v))
        return out
    if isinstance(value, bool | str):
        return {name: str(value).lower() if isinstance(value, bool) else value}
    return {name: float(value)}


def _num(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _metrics(r: SimulationResult) -> dict[str, Any]:
    t = r.table
    out: dict[str, Any] = {
        "theta_max_deg": _num(t.theta_max_deg),
        "theta_mean_deg": _num(t.theta_mean_deg),
        "t_s": _num(t.t_s),
    }
    for i, axis in enumerate("xyz"):
        out[f"e_xi1_{axis}_m"] = _num(t.e_xi1[i])
        out[f"e_xi2_{axis}_m"] = _num(t.e_xi2[i])
    out["final_error_1_m"] = _num(t.final_error_m[0])
    out["final_error_2_m"] = _num(t.final_error_m[1])
    m = r.metrics
    if m is not None:
        out.update(
            arrival_s=_num(m.arrival_s),
            time_above_5_deg_s=_num(m.time_above_5_deg_s),
            rms_tracking_1_m=_num(m.rms_tracking_m[0]),
            rms_tracking_2_m=_num(m.rms_tracking_m[1]),
            min_tension_n=_num(m.min_tension_n),
            peak_tilt_deg=_num(m.peak_tilt_deg),
            peak_thrust=_num(m.peak_thrust),
            control_effort_n=_num(m.control_effort_n),
        )
    return {k: out.get(k) for k in METRIC_COLUMNS}


def outcome_of(cause: str | None) -> str:
    """The outcome of a failed flight from its cause (``limit: ...``, ``crash: ...``)."""
    if cause is None:
        return "completed"
    head = cause.split(":", 1)[0]
    if head in ("limit", "crash", "diverged", "timeout"):
        return head
    if "Singularity" in head or "SwingAngleUndefined" in head:
        return "singularity"
    return "error"


def empty_row(
    campaign: Campaign,
    seed: int,
    index: int,
    controller: str,
    reference: str | None,
    values: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """A row with the sample's key and parameters (``values``: drawn already), no metrics."""
    row: dict[str, Any] = {
        "sample": index,
        "controller": controller,
        "reference": reference or campaign.base.reference.spec.kind,
        "seed": seed,
        "flight_seed": Campaign.flight_seed(seed, index),
    }
    drawn = campaign.draw(seed, index) if values is None else values
    for name, value in drawn.items():
        row.update(parameter_columns(name, value))
    row.update(dict.fromkeys(METRIC_COLUMNS))
    row.update(outcome=None, outcome_t_s=None, cause=None, warnings="", wall_s=None)
    return row


def fly(
    campaign: Campaign, seed: int, index: int, controller: str, reference: str | None
) -> dict[str, Any]:
    """Fly sample ``index`` of ``seed`` with ``controller`` following ``reference``: its row.

    Never raises for what a sample does: every failure is the row's outcome.
    """
    wall0 = time.perf_counter()
    values = campaign.draw(seed, index)
    row = empty_row(campaign, seed, index, controller, reference, values)
    try:
        mission = campaign.mission(values)
        result = simulate(
            mission,
            controller,
            campaign.duration_s,
            row["flight_seed"],
            reference=reference,
            wall_limit_s=campaign.wall_limit_s,
        )
    except DrawError as exc:
        row.update(outcome=exc.status, cause=exc.cause)
    except WorldStateError as exc:  # the plant's cables cannot reach the start formation
        status = "unreachable" if "cannot reach" in str(exc) else "invalid"
        row.update(outcome=status, cause=f"the plant: {exc}")
    except TwinLiftError as exc:  # e.g. a reference that breaks a limit of this sample
        row.update(outcome="invalid", cause=str(exc))
    except Exception as exc:  # noqa: BLE001 - a flight's bug is its row, the campaign goes on
        row.update(outcome="error", cause=f"{type(exc).__name__}: {exc}")
    else:
        out = result.outcome
        row.update(_metrics(result))
        row.update(
            outcome=outcome_of(out.cause) if not out.ok else "completed",
            outcome_t_s=out.t_s,
            cause=out.cause,
            warnings="; ".join(out.warnings),
        )
    row["wall_s"] = time.perf_counter() - wall0
    return row


@functools.lru_cache(maxsize=8)
def _campaign(text: str, source: str, mission_text: str, mission_source: str) -> Campaign:
    # The driver checked the file; a worker only rebuilds it.
    return Campaign.from_text(
        text, source, mission_text=mission_text, mission_source=mission_source, check=False
    )


def run_flight(
    text: str,
    source: str,
    mission_text: str,
    mission_source: str,
    seed: int,
    index: int,
    controller: str,
    reference: str | None,
) -> dict[str, Any]:
    """:func:`fly`, from the campaign's and the mission's texts: what a Dask worker runs.

    Inside a Dask worker a flight still running :data:`HANG_GRACE_S` after its wall-clock
    limit (hung where its own check cannot see, e.g. in compiled code) ends the worker
    process: its nanny starts a new one and the scheduler retries the flight elsewhere
    (``lost`` once every try died).
    """
    campaign = _campaign(text, source, mission_text, mission_source)
    timer = None
    if _in_dask_worker():
        timer = threading.Timer(campaign.wall_limit_s + HANG_GRACE_S, os._exit, (70,))
        timer.daemon = True
        timer.start()
    try:
        return fly(campaign, seed, index, controller, reference)
    finally:
        if timer is not None:
            timer.cancel()


def _in_dask_worker() -> bool:
    try:
        from distributed import get_worker

        get_worker()
    except (ImportError, ValueError):
        return False
    return True


def worker_info() -> dict[str, Any]:
    """What a worker runs: versions and the physics engine (checked against the driver's)."""
    import platform
    from importlib.metadata import version

    from sim_bridge.physics import engine_name

    return {
        "twinlift": version("twinlift"),
        "python": platform.python_version(),
        "numpy": version("numpy"),
        "engine": engine_name(),
        "pid": os.getpid(),
    }


def key_of(row: dict[str, Any]) -> tuple[int, str, str]:
    """The row's key: (sample, controller, reference)."""
    return int(row["sample"]), str(row["controller"]), str(row["reference"])


def keys(rows: Iterable[dict[str, Any]]) -> set[tuple[int, str, str]]:
    return {key_of(r) for r in rows}
