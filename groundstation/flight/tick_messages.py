"""The three log messages of one control tick: ``/control/input``, ``/output``, ``/timing``.

Pure builders: the tick passes what it used and computed, they return the
message dicts of :mod:`groundstation.flightlog.schema` (arrays stay numpy; the
recorder converts). Arrays a controller may reuse between steps (its internals)
are copied, so a message holds what that tick saw.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from groundstation.core.controllers.base import ControlOutput, SystemState
from groundstation.core.setpoint import Setpoint
from groundstation.flight.judgement import InputJudgement
from groundstation.flight.schedule import TickTiming
from groundstation.flight.vehicle_link import wire_attitude

if TYPE_CHECKING:
    from groundstation.flight.loop import LoopStats

__all__ = ["control_input", "control_output", "control_timing", "INTERNAL_NAMES"]

Vec = NDArray[np.float64]

#: Controller internals promoted to named fields of /control/output (the rest stay in
#: ``internals``), by the controller's name for them.
INTERNAL_NAMES = {
    "e": "error",
    "error": "error",
    "e_dot": "error_rate",
    "error_rate": "error_rate",
    "G_t": "G_t",
    "Phi_hat": "Phi_hat",
    "omega_hat": "omega_hat",
    # antiswing: which law ran and why, the swing it plans and the vehicles' lead
    "mode": "mode",
    "degraded": "degraded",
    "theta_ref": "theta_ref",
    "lead": "lead",
}


def _snapshot(d: Mapping[str, Any]) -> dict[str, Any]:
    """Shallow copy, arrays copied: controllers may reuse arrays and messages are encoded later."""
    return {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in d.items()}


def control_input(
    t: float,
    tick: int,
    phase: str,
    state: SystemState,
    target: tuple[Vec, Vec] | None,
) -> dict[str, Any]:
    """``/control/input``: the state fed to the controller, and the formation it was asked for."""
    xi1_d, xi2_d = target if target is not None else (None, None)
    return {
        "t": t,
        "tick": tick,
        "phase": phase,
        "xi1": state.xi1,
        "xi2": state.xi2,
        "v1": state.v1,
        "v2": state.v2,
        "swing_angle": state.swing_angle,
        "swing_rate": state.swing_rate,
        "xi1_d": xi1_d,
        "xi2_d": xi2_d,
    }


def control_output(
    t: float,
    tick: int,
    controller: str,
    out: ControlOutput,
    setpoints: Sequence[Setpoint],
    yaw_enu: Sequence[float],
    *,
    saturated: bool,
    sent: bool,
) -> dict[str, Any]:
    """``/control/output``: the thrust vectors, the controller's internals, both setpoints."""
    internals = _snapshot(out.internals)
    msg: dict[str, Any] = {
        "t": t,
        "tick": tick,
        "controller": controller,
        "thrust_vectors": out.thrust_vectors,
        "setpoints": [
            {
                "vehicle": i + 1,
                "q_enu_flu": sp.q_enu_flu,
                "q_ned_frd": wire_attitude(sp.q_enu_flu),
                "thrust_normalised": sp.thrust,
                "collective_thrust_n": sp.collective_thrust_n,
                "yaw_enu": yaw_enu[i],
                "tilt_deg": sp.tilt_deg,
                "tilt_saturated": sp.tilt_saturated,
                "thrust_saturated": sp.thrust_saturated,
                "sent": sent,
            }
            for i, sp in enumerate(setpoints)
        ],
        "saturated": saturated,
    }
    for key, name in INTERNAL_NAMES.items():
        if key in internals:
            msg[name] = internals.pop(key)
    msg["internals"] = internals
    return msg


def control_timing(
    timing: TickTiming,
    judged: InputJudgement,
    stats: LoopStats,
    *,
    compute_s: float,
    latency_s: float,
    controller_dt_s: float,
    phase: str,
    locked: bool | None = None,
    prediction_s: Mapping[str, float] | None = None,
) -> dict[str, Any]:
    """``/control/timing``: when the tick ran, its inputs' ages and the loop's counters so far.

    ``locked``: whether the tick ran on its locked inputs' arrival (None: not locked);
    ``prediction_s``: how far each input was predicted to the tick (None: no prediction).
    """
    return {
        "locked": locked,
        "prediction_s": None if prediction_s is None else dict(prediction_s),
        "tick": timing.tick,
        "period_s": timing.period,
        "lateness_s": timing.lateness,
        "compute_s": compute_s,
        "latency_s": latency_s,
        # A missing input's age is infinite: logged as null, like NaN.
        "input_ages": {k: (v if v < 1e9 else None) for k, v in judged.ages.items()},
        "deadline_missed": timing.missed > 0,
        "missed": timing.missed,
        "stall_s": timing.stall_s,
        "controller_dt_s": controller_dt_s,
        "long_dt_ticks": stats.long_dt_ticks,
        "swing_not_ok": stats.swing_not_ok,
        "missed_deadlines": stats.missed_deadlines,
        "stale_inputs": dict(stats.stale),
        "saturations": stats.saturations,
        "phase_shift_s": stats.phase_shift_s,
        "phase": phase,
    }
