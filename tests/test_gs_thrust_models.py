"""Which thrust model a vehicle flies: the mission's, or the autopilot's when they differ (pure)."""

from __future__ import annotations

import pytest

from groundstation.core.setpoint import ThrustModel
from groundstation.flight.thrust_models import (
    THRUST_MODEL_TOLERANCE,
    ModelSource,
    reconcile_thrust_model,
)

MISSION = ThrustModel(42.0, 0.3)
WEIGHT = 1.675 * 9.81


def test_agreeing_models_fly_the_missions():
    hover = MISSION.command(WEIGHT)
    choice = reconcile_thrust_model(1, MISSION, hover, 0.3, WEIGHT)
    assert choice.flown is MISSION and choice.source is ModelSource.MISSION
    assert choice.relative_difference < 1e-9 and not choice.warning
    assert choice.message == "vehicle 1: thrust models agree"
    assert choice.details["autopilot"]["max_thrust_n"] == pytest.approx(42.0)


def test_a_model_off_by_more_than_the_tolerance_flies_the_autopilots():
    choice = reconcile_thrust_model(2, MISSION, 0.35, 0.3, WEIGHT)
    assert choice.source is ModelSource.AUTOPILOT and choice.flown is choice.autopilot
    assert choice.flown.thrust(0.35) == pytest.approx(WEIGHT)
    assert choice.relative_difference > THRUST_MODEL_TOLERANCE and choice.warning
    assert choice.message.startswith("vehicle 2: mission thrust model differs from the autopilot's")
    assert choice.message.endswith("%; flying the autopilot's")


def test_unreadable_parameters_fly_the_missions_with_a_warning_and_bad_ones_raise():
    choice = reconcile_thrust_model(1, MISSION, None, 0.3, WEIGHT)
    assert choice.flown is MISSION and choice.autopilot is None and choice.details is None
    assert choice.warning and "no MPC_THR_HOVER/THR_MDL_FAC" in choice.message
    with pytest.raises(ValueError):
        reconcile_thrust_model(1, MISSION, 0.5, 1.5, WEIGHT)  # THR_MDL_FAC outside 0..1
