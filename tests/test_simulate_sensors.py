"""The offline simulator's measurements ([sensors] bias and latency) and its wall-clock limit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from groundstation.missions import load_mission
from sim_bridge.errors import EmulatorConfigError
from sim_bridge.plant import sensor_noise
from sim_bridge.simulate import simulate

INDOOR = load_mission("indoor")
QUIET = {
    "position_noise_m": 0.0,
    "velocity_noise_mps": 0.0,
    "swing_angle_noise_deg": 0.0,
    "swing_rate_noise_dps": 0.0,
}


def with_sensors(**keys):
    return INDOOR.with_tables(sensors={**QUIET, **keys})


def test_latency_delays_every_measurement_by_whole_and_fractional_ticks():
    r = simulate(with_sensors(latency_s=0.05), "pid", 4.0)
    true, seen = r.swing_angle, r.swing_angle_measured
    assert np.abs(true).max() > math.radians(3.0), "no swing: the test proves nothing"
    np.testing.assert_allclose(seen[5:], true[:-5], rtol=0, atol=1e-12)
    np.testing.assert_allclose(seen[:5], true[0], atol=1e-12)  # the first tick until then
    half = simulate(with_sensors(latency_s=0.015), "pid", 4.0)
    mid = 0.5 * (half.swing_angle[:-2] + half.swing_angle[1:-1])
    np.testing.assert_allclose(half.swing_angle_measured[2:], mid, atol=1e-12)


def test_a_swing_bias_is_added_to_what_the_controller_measures():
    r = simulate(with_sensors(swing_angle_bias_deg=2.0), "pid", 2.0)
    np.testing.assert_allclose(r.swing_angle_measured - r.swing_angle, math.radians(2.0))


def test_a_position_bias_moves_where_the_vehicle_really_ends():
    # PID's integrator drives the *measured* position to the target: the true one ends
    # off by the bias
    bias = [0.1, 0.0, 0.0, 0.0, -0.05, 0.0]
    r = simulate(with_sensors(position_bias_m=bias), "pid", 20.0)
    off1 = r.xi1[-1] - INDOOR.target.xi1
    off2 = r.xi2[-1] - INDOOR.target.xi2
    assert off1[0] == pytest.approx(-0.1, abs=0.02) and off2[1] == pytest.approx(0.05, abs=0.02)


def test_bad_sensor_keys_name_the_key():
    with pytest.raises(EmulatorConfigError, match=r"sensors\.latency_s.*outside"):
        sensor_noise(with_sensors(latency_s=2.0))
    with pytest.raises(EmulatorConfigError, match=r"sensors\.position_bias_m.*list of 6"):
        sensor_noise(with_sensors(position_bias_m=[0.0, 0.0, 0.0]))


def test_a_flight_beyond_its_wall_clock_limit_ends_as_a_timeout():
    r = simulate(INDOOR, "pid", 25.0, wall_limit_s=0.05)
    assert not r.outcome.ok and r.outcome.cause.startswith("timeout: wall-clock limit")
    assert r.outcome.t_s < 25.0 and r.t[-1] < 25.0
