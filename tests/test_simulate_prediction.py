"""Offline prediction of delayed measurements (simulate(..., predict=True))."""

from __future__ import annotations

import numpy as np
import pytest

from sim_bridge.plant import SensorNoise
from sim_bridge.simulate import _Sensors


class _V:
    def __init__(self, position, velocity):
        self.position = np.asarray(position, float)
        self.velocity = np.asarray(velocity, float)


@pytest.mark.parametrize("predict", [False, True])
def test_constant_velocity_is_measured_where_it_is_now_when_predicted(predict):
    period, latency = 0.01, 0.03
    s = _Sensors(SensorNoise(latency_s=latency), np.random.default_rng(0), period, predict=predict)
    vel = np.array([1.0, 0.0, -0.5])
    for k in range(10):
        t = k * period
        state = s.measure(_V(vel * t, vel), _V(vel * t + 1, vel), 0.2 * t, 0.2)
    t = 9 * period
    expected = vel * t if predict else vel * (t - latency)
    np.testing.assert_allclose(state.xi1, expected, atol=1e-12)
    assert state.swing_angle == pytest.approx(0.2 * t if predict else 0.2 * (t - latency))
