"""The PX4-like inner loop and the motors: attitude steps, motor lag, landed behaviour."""

from __future__ import annotations

import math

import numpy as np
import pytest

from groundstation.core.frames import quat_multiply
from sim_bridge.physics import World, WorldConfig

START = [(-1.0, -0.3, 2.54), (-0.6, 1.0, 2.54)]


def _angle_between(q: np.ndarray, p: np.ndarray) -> float:
    e = quat_multiply(np.array([q[0], -q[1], -q[2], -q[3]]), p)
    return 2.0 * math.atan2(float(np.linalg.norm(e[1:])), abs(float(e[0])))


def _step_response(axis: int, angle_deg: float, seconds: float) -> tuple[np.ndarray, float]:
    world = World(WorldConfig.from_dict({"drag": {"enabled": False}}))
    world.reset(START)
    q0 = world.vehicles[0].attitude
    half = math.radians(angle_deg) / 2.0
    dq = np.zeros(4)
    dq[0] = math.cos(half)
    dq[1 + axis] = math.sin(half)
    q_sp = quat_multiply(q0, dq)  # a step about the body axis
    world.set_command(0, q_sp, world.command(0)[1])
    progress = []
    for _ in range(int(round(seconds / world.dt))):
        world.step()
        q = world.vehicles[0].attitude
        progress.append(1.0 - _angle_between(q, q_sp) / math.radians(angle_deg))
    return np.array(progress), world.dt


@pytest.mark.parametrize("axis", [0, 1])
def test_roll_pitch_step_settles_in_a_quarter_second(axis):
    y, dt = _step_response(axis, 10.0, 0.8)
    rise90 = np.argmax(y >= 0.9) * dt
    overshoot = y.max() - 1.0
    outside = np.nonzero(np.abs(y - 1.0) > 0.05)[0]
    settle = (outside[-1] + 1) * dt
    assert 0.08 < rise90 < 0.25, rise90
    assert overshoot < 0.15, overshoot
    assert settle < 0.3, settle
    assert abs(y[-1] - 1.0) < 0.01


def test_yaw_step_is_slower_but_settles():
    y, dt = _step_response(2, 20.0, 1.5)
    assert 0.2 < np.argmax(y >= 0.9) * dt < 0.8
    assert y.max() < 1.1
    assert abs(y[-1] - 1.0) < 0.02


def _peak_roll_rate(max_rate: float) -> tuple[float, float]:
    cfg = WorldConfig.from_dict(
        {"drag": {"enabled": False}, "inner_loop": {"max_rate": [max_rate, max_rate, 3.49]}}
    )
    world = World(cfg)
    world.reset(START)
    q0 = world.vehicles[0].attitude
    q_sp = quat_multiply(q0, np.array([math.cos(0.5), math.sin(0.5), 0.0, 0.0]))  # 57 deg roll
    world.set_command(0, q_sp, world.command(0)[1])
    peak = 0.0
    for _ in range(800):
        world.step()
        peak = max(peak, abs(world.vehicles[0].body_rates[0]))
    return peak, _angle_between(world.vehicles[0].attitude, q_sp)


def test_large_step_is_rate_limited():
    limit = WorldConfig().inner_loop.max_rate[0]
    peak, final_error = _peak_roll_rate(limit)
    # The rate loop overshoots its (limited) setpoint a little, as a P loop with motor lag does.
    assert limit <= peak < 1.2 * limit
    assert final_error < math.radians(1.0)
    unlimited, _ = _peak_roll_rate(20.0)
    assert unlimited > 1.5 * limit


def test_motor_lag_is_first_order():
    world = World(WorldConfig.from_dict({"drag": {"enabled": False}}))
    world.reset(START)
    tau = world.config.motors.time_constant
    v = world.config.vehicles[0]
    t0 = world.vehicles[0].thrust
    s1 = 0.8
    t1 = v.max_thrust * ((1 - v.thrust_curve) * s1 + v.thrust_curve * s1 * s1)
    world.set_command(0, world.vehicles[0].attitude, s1)
    n = int(round(tau / world.dt))
    world.advance(n * world.dt)
    assert (world.vehicles[0].thrust - t0) / (t1 - t0) == pytest.approx(1 - math.exp(-1), abs=1e-3)
    world.advance(5 * tau)
    assert world.vehicles[0].thrust == pytest.approx(t1, rel=1e-2)


def test_landed_vehicle_stays_level_whatever_the_attitude_command():
    world = World()
    world.reset([(-0.6, 0.0, 0.0), (0.6, 0.0, 0.0)], on_ground=True)
    tilted = np.array([math.cos(0.2), math.sin(0.2), 0.0, 0.0])
    world.set_command(0, tilted, 0.2)  # well below hover thrust
    world.advance(1.0)
    v = world.vehicles[0]
    assert v.on_ground
    assert np.allclose(v.attitude, [1.0, 0.0, 0.0, 0.0])
    assert np.array_equal(v.body_rates, np.zeros(3))
    # Integrators stay frozen on the ground (no windup before take-off).
    assert world.inner_loop_integral(0) == (0.0, 0.0, 0.0)
