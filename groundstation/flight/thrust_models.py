"""Which thrust model to fly per vehicle: the mission's, or the autopilot's when they differ.

Pure. The autopilot's model is built from MPC_THR_HOVER and THR_MDL_FAC as the
emulator defines them (``sim_bridge.bridge.hover_thrust``): the command at which
the vehicle alone (mass m_i, no cargo) hovers. It replaces the mission's
``[setpoint.vehicleN]`` model when the two differ by more than
:data:`THRUST_MODEL_TOLERANCE` anywhere over the command range; the result says
what to log.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from groundstation.core.setpoint import ThrustModel

__all__ = [
    "THRUST_MODEL_TOLERANCE",
    "COMMAND_GRID",
    "ModelSource",
    "ThrustModelChoice",
    "reconcile_thrust_model",
]

#: Relative thrust difference between the mission's model and the autopilot's beyond which
#: the autopilot's model is flown.
THRUST_MODEL_TOLERANCE = 0.05
#: Normalised commands at which the two models are compared.
COMMAND_GRID = (0.2, 0.4, 0.6, 0.8, 1.0)


class ModelSource(StrEnum):
    """Whose thrust model is flown."""

    MISSION = "mission"
    AUTOPILOT = "autopilot"


@dataclass(frozen=True)
class ThrustModelChoice:
    """The thrust model one vehicle flies, and why.

    Attributes
    ----------
    vehicle
        1 or 2.
    flown
        The model to fly.
    source
        Whose it is.
    mission, autopilot
        Both models (``autopilot`` None when its parameters were not readable).
    relative_difference
        Largest relative thrust difference over :data:`COMMAND_GRID` (None without
        the autopilot's model).
    """

    vehicle: int
    flown: ThrustModel
    source: ModelSource
    mission: ThrustModel
    autopilot: ThrustModel | None = None
    relative_difference: float | None = None

    @property
    def warning(self) -> bool:
        """Whether the choice deserves a warning (not the mission's model as is)."""
        return self.autopilot is None or self.source is ModelSource.AUTOPILOT

    @property
    def message(self) -> str:
        """One line for the log."""
        v = f"vehicle {self.vehicle}"
        if self.autopilot is None:
            return f"{v}: no MPC_THR_HOVER/THR_MDL_FAC; flying the mission's thrust model"
        if self.source is ModelSource.AUTOPILOT:
            diff = 100.0 * (self.relative_difference or 0.0)
            return (
                f"{v}: mission thrust model differs from the autopilot's by {diff:.1f} %; "
                "flying the autopilot's"
            )
        return f"{v}: thrust models agree"

    @property
    def details(self) -> dict[str, Any] | None:
        """Both models and their difference, for the log (None without the autopilot's)."""
        if self.autopilot is None:
            return None
        return {
            "mission": {"max_thrust_n": self.mission.max_thrust_n, "curve": self.mission.curve},
            "autopilot": {
                "max_thrust_n": self.autopilot.max_thrust_n,
                "curve": self.autopilot.curve,
            },
            "relative_difference": self.relative_difference,
        }


def reconcile_thrust_model(
    vehicle: int,
    mission_model: ThrustModel,
    hover_thrust: float | None,
    curve: float | None,
    hover_force_n: float,
) -> ThrustModelChoice:
    """The model vehicle ``vehicle`` flies, from the autopilot's MPC_THR_HOVER and THR_MDL_FAC.

    Parameters
    ----------
    mission_model
        The mission's ``[setpoint.vehicleN]`` model.
    hover_thrust, curve
        MPC_THR_HOVER and THR_MDL_FAC as read (None: unreadable).
    hover_force_n
        The vehicle's weight alone, m_i g (N): the thrust at MPC_THR_HOVER.

    Raises
    ------
    ValueError
        When the parameters describe no valid thrust model.
    """
    if hover_thrust is None or curve is None:
        return ThrustModelChoice(vehicle, mission_model, ModelSource.MISSION, mission_model)
    ap_model = ThrustModel.from_hover(hover_thrust, hover_force_n, curve)
    diff = max(
        abs(mission_model.thrust(c) - ap_model.thrust(c)) / ap_model.thrust(c) for c in COMMAND_GRID
    )
    if diff > THRUST_MODEL_TOLERANCE:
        return ThrustModelChoice(
            vehicle, ap_model, ModelSource.AUTOPILOT, mission_model, ap_model, diff
        )
    return ThrustModelChoice(
        vehicle, mission_model, ModelSource.MISSION, mission_model, ap_model, diff
    )
