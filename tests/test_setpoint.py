"""Thrust vector -> attitude + normalised thrust setpoint."""

from __future__ import annotations

import math

import numpy as np
import pytest

from groundstation.core import frames
from groundstation.core.setpoint import SetpointLimits, ThrustModel, thrust_to_setpoint

LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
MODEL = ThrustModel(max_thrust_n=40.0, curve=0.3)
LIMITS = SetpointLimits(max_tilt_deg=35.0, thrust_min=0.05, thrust_max=0.95)


@pytest.mark.parametrize("s", [0.0, 0.1, 0.5, 0.77, 1.0])
def test_thrust_model_inverts(s):
    assert MODEL.command(MODEL.thrust(s)) == pytest.approx(s, abs=1e-12)
    linear = ThrustModel(40.0, 0.0)
    assert linear.command(linear.thrust(s)) == pytest.approx(s)


def test_thrust_model_from_hover():
    m = ThrustModel.from_hover(0.5, 18.5, 0.3)
    assert m.thrust(0.5) == pytest.approx(18.5)


def test_vertical_thrust_gives_level_attitude_with_yaw():
    sp = thrust_to_setpoint([0, 0, 20.0], LEVEL, math.radians(30), MODEL, LIMITS)
    R = frames.quat_to_rotation(sp.q_enu_flu)
    np.testing.assert_allclose(R[:, 2], [0, 0, 1], atol=1e-12)
    assert math.atan2(R[1, 0], R[0, 0]) == pytest.approx(math.radians(30))
    assert sp.thrust == pytest.approx(MODEL.command(20.0))
    assert not sp.tilt_saturated and not sp.thrust_saturated
    # As the vehicle link sends it (NED/FRD): level, yaw measured from north
    roll, pitch, yaw = frames.euler_from_quat_ned(frames.q_enu_flu_to_ned_frd(sp.q_enu_flu))
    assert abs(roll) < 1e-12 and abs(pitch) < 1e-12
    assert yaw == pytest.approx(math.radians(60))


def test_thrust_axis_follows_vector_and_projection_on_current_axis():
    u = np.array([3.0, -2.0, 18.0])
    sp = thrust_to_setpoint(u, LEVEL, 0.0, MODEL, LIMITS)
    np.testing.assert_allclose(frames.quat_to_rotation(sp.q_enu_flu)[:, 2], u / np.linalg.norm(u))
    # current axis is vertical: f = u . e3
    assert sp.collective_thrust_n == pytest.approx(18.0)
    tilted = frames.rotation_to_quat(frames.quat_to_rotation(sp.q_enu_flu))
    sp2 = thrust_to_setpoint(u, tilted, 0.0, MODEL, LIMITS)
    assert sp2.collective_thrust_n == pytest.approx(np.linalg.norm(u))


def test_tilt_limit_keeps_azimuth_and_reports():
    u = np.array([10.0, 10.0, 5.0])
    sp = thrust_to_setpoint(u, LEVEL, 0.0, MODEL, LIMITS)
    assert sp.tilt_saturated
    assert sp.tilt_deg == pytest.approx(35.0)
    axis = frames.quat_to_rotation(sp.q_enu_flu)[:, 2]
    assert math.atan2(axis[1], axis[0]) == pytest.approx(math.atan2(10, 10))


@pytest.mark.parametrize(
    "u, expected", [([0, 0, 100.0], 0.95), ([0, 0, 0.1], 0.05), ([0, 0, -5.0], 0.05)]
)
def test_thrust_limits_saturate_and_report(u, expected):
    sp = thrust_to_setpoint(u, LEVEL, 0.0, MODEL, LIMITS)
    assert sp.thrust == pytest.approx(expected)
    assert sp.thrust_saturated


def test_downward_or_zero_vector_is_level():
    for u in ([0, 0, -5.0], [0, 0, 0]):
        sp = thrust_to_setpoint(u, LEVEL, 0.0, MODEL, LIMITS)
        np.testing.assert_allclose(
            frames.quat_to_rotation(sp.q_enu_flu)[:, 2], [0, 0, 1], atol=1e-12
        )
        assert sp.tilt_saturated


def test_rejects_nan():
    with pytest.raises(ValueError, match="finite"):
        thrust_to_setpoint([np.nan, 0, 1], LEVEL, 0.0, MODEL, LIMITS)


def test_limits_validated():
    with pytest.raises(ValueError):
        SetpointLimits(max_tilt_deg=95)
    with pytest.raises(ValueError):
        SetpointLimits(thrust_min=0.5, thrust_max=0.4)
    with pytest.raises(ValueError):
        ThrustModel(max_thrust_n=-1)
