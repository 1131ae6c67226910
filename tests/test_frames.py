"""The one ENU/FLU <-> NED/FRD boundary."""

from __future__ import annotations

import math

import numpy as np
import pytest

from groundstation.core import frames

A = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1]], dtype=float)  # ENU -> NED
B = np.diag([1.0, -1.0, -1.0])  # FRD -> FLU (and back)


def random_quats(n, seed=2):
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1)[:, None]


def test_vectors():
    np.testing.assert_array_equal(frames.enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    np.testing.assert_array_equal(frames.ned_to_enu([2.0, 1.0, -3.0]), [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(frames.flu_to_frd([1.0, 2.0, 3.0]), [1.0, -2.0, -3.0])


@pytest.mark.parametrize("q", random_quats(20))
def test_quaternion_conversion_matches_rotation_matrices(q):
    R_enu_flu = frames.quat_to_rotation(q)
    q_ned = frames.q_enu_flu_to_ned_frd(q)
    np.testing.assert_allclose(frames.quat_to_rotation(q_ned), A @ R_enu_flu @ B, atol=1e-12)
    back = frames.q_ned_frd_to_enu_flu(q_ned)
    np.testing.assert_allclose(frames.quat_to_rotation(back), R_enu_flu, atol=1e-12)
    assert back[0] >= 0


def test_level_vehicle_facing_east():
    # ENU identity: body x east, level. In NED/FRD that is yaw 90 deg, no roll, no pitch.
    q_ned = frames.q_enu_flu_to_ned_frd([1.0, 0.0, 0.0, 0.0])
    roll, pitch, yaw = frames.euler_from_quat_ned(q_ned)
    assert roll == pytest.approx(0.0, abs=1e-12)
    assert pitch == pytest.approx(0.0, abs=1e-12)
    assert yaw == pytest.approx(math.pi / 2)
    assert frames.yaw_enu_to_ned(0.0) == pytest.approx(math.pi / 2)
    assert frames.yaw_ned_to_enu(math.pi / 2) == pytest.approx(0.0)


def test_thrust_axis_maps_to_minus_body_z_down():
    # A vehicle pitched to accelerate north (ENU +y) tilts its thrust axis towards +y.
    tilt = math.radians(10)
    R = np.array(
        [[1, 0, 0], [0, math.cos(tilt), math.sin(tilt)], [0, -math.sin(tilt), math.cos(tilt)]]
    )
    q = frames.rotation_to_quat(R)
    thrust_enu = frames.quat_to_rotation(q) @ [0, 0, 1]
    assert thrust_enu[1] > 0
    # In NED the thrust acts along -z_FRD, which must point north (+x NED) and up (-z NED).
    R_ned = frames.quat_to_rotation(frames.q_enu_flu_to_ned_frd(q))
    thrust_ned = R_ned @ [0, 0, -1]
    np.testing.assert_allclose(thrust_ned, frames.enu_to_ned(thrust_enu), atol=1e-12)
    assert thrust_ned[0] > 0 and thrust_ned[2] < 0


@pytest.mark.parametrize("angles", [(0.1, -0.2, 0.3), (-0.5, 0.4, -2.9), (0.0, 0.0, 3.1)])
def test_euler_round_trip(angles):
    q = frames.quat_from_euler_ned(*angles)
    np.testing.assert_allclose(frames.euler_from_quat_ned(q), angles, atol=1e-12)


@pytest.mark.parametrize("q", random_quats(10, seed=9))
def test_rotation_quat_round_trip(q):
    q = q if q[0] >= 0 else -q
    np.testing.assert_allclose(frames.rotation_to_quat(frames.quat_to_rotation(q)), q, atol=1e-12)
