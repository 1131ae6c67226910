"""The physics world (Cartesian, constrained) against the paper's model (Lagrangian, 7 DOF).

Both describe the same rigid-cable system but share no code: the world solves
for cable tensions between three point masses, the model integrates the
generalised coordinates [xi1, xi2, theta_s]. With taut cables, no drag, no
wind and the same forces, they must agree.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from groundstation.core.model import DualLiftModel, ModelParams
from sim_bridge.physics import World, WorldConfig

DURATION = 2.0
SAMPLE_EVERY = 10  # physics steps between comparisons


def _ideal_config() -> WorldConfig:
    # The paper's model knows no drag, wind or ground.
    return WorldConfig.from_dict({"drag": {"enabled": False}, "ground": {"enabled": False}})


def _params(cfg: WorldConfig) -> ModelParams:
    return ModelParams(
        m1=cfg.vehicles[0].mass,
        m2=cfg.vehicles[1].mass,
        mo=cfg.cargo.mass,
        l1=cfg.cables[0].length,
        l2=cfg.cables[1].length,
        g=cfg.g,
    )


def _force_profile(model: DualLiftModel, q0: np.ndarray, amplitude: float):
    """Hover forces of the rest configuration plus smooth, different sinusoids per axis."""
    q_rest = q0.copy()
    q_rest[6] = 0.0
    hover = model.gravity(q_rest)[:6]
    rng = np.random.default_rng(7)
    omega = rng.uniform(1.5, 4.0, 6)
    phase = rng.uniform(0.0, 2.0 * math.pi, 6)
    amp = amplitude * rng.uniform(0.5, 1.0, 6)

    def force(t: float) -> np.ndarray:
        return hover + amp * np.sin(omega * t + phase)

    return force


@pytest.mark.parametrize(
    ("theta0_deg", "amplitude", "velocity"),
    [
        (0.0, 2.0, (0.0, 0.0, 0.0)),  # from rest, pushed around
        (10.0, 1.5, (0.0, 0.0, 0.0)),  # swinging start
        (-6.0, 1.0, (0.3, -0.2, 0.1)),  # swinging and moving
    ],
)
def test_world_matches_model_with_taut_cables(theta0_deg, amplitude, velocity):
    cfg = _ideal_config()
    model = DualLiftModel(_params(cfg))
    q0 = np.array([-1.0, -0.3, 1.54, -0.6, 1.0, 1.54, math.radians(theta0_deg)])
    qd0 = np.zeros(7)
    qd0[0:3] = velocity
    qd0[3:6] = velocity
    force = _force_profile(model, q0, amplitude)

    # The model: generalised forces F = [u1, u2, 0], continuous in time.
    def rhs(t, y):
        F = np.zeros(7)
        F[:6] = force(t)
        return np.concatenate([y[7:], model.forward_dynamics(y[:7], y[7:], F)])

    world = World(cfg)
    dt = world.dt
    n_steps = int(round(DURATION / dt))
    t_eval = np.arange(0, n_steps + 1, SAMPLE_EVERY) * dt
    sol = solve_ivp(
        rhs,
        (0.0, t_eval[-1]),
        np.concatenate([q0, qd0]),
        method="DOP853",
        t_eval=t_eval,
        rtol=1e-10,
        atol=1e-12,
    )
    assert sol.success, sol.message

    # The world: the same initial state in Cartesian form.
    P = model.jacobian(q0)
    world.set_state(
        [q0[0:3], q0[3:6]],
        [qd0[0:3], qd0[3:6]],
        model.cargo_position(q0),
        P @ qd0,
    )
    assert world.swing_angle()[0] == pytest.approx(q0[6], abs=1e-9)

    pos_err, theta_err, cargo_err, min_tension = [], [], [], math.inf
    for k in range(n_steps + 1):
        if k % SAMPLE_EVERY == 0:
            q = sol.y[:7, k // SAMPLE_EVERY]
            v1, v2 = world.vehicles
            pos_err.append(
                max(np.abs(v1.position - q[0:3]).max(), np.abs(v2.position - q[3:6]).max())
            )
            theta_err.append(abs(world.swing_angle()[0] - q[6]))
            cargo_err.append(np.abs(world.cargo.position - model.cargo_position(q)).max())
        if k == n_steps:
            break
        # Zero-order hold sampled at the step's midpoint: second order, like the integrator.
        f = force(world.t + 0.5 * dt)
        world.set_external_force(0, f[0:3])
        world.set_external_force(1, f[3:6])
        world.step()
        min_tension = min(min_tension, *world.cable_tensions)

    assert min_tension > 0.5, "the comparison needs taut cables throughout"
    # The motion is not trivial: the system moved and swung.
    assert np.ptp(sol.y[6]) > math.radians(1.0)
    assert np.abs(sol.y[0:6, -1] - q0[0:6]).max() > 0.02
    assert max(pos_err) < 1e-3, f"vehicle positions differ by {max(pos_err) * 1e3:.3f} mm"
    assert max(cargo_err) < 1e-3, f"cargo positions differ by {max(cargo_err) * 1e3:.3f} mm"
    assert math.degrees(max(theta_err)) < 0.05, (
        f"theta_s differs by {math.degrees(max(theta_err)):.4f} deg"
    )


def test_swing_rate_matches_model_rate():
    cfg = _ideal_config()
    model = DualLiftModel(_params(cfg))
    q = np.array([0.1, -0.2, 2.0, 0.9, 0.7, 2.3, 0.3])
    qd = np.array([0.2, -0.1, 0.05, -0.3, 0.2, 0.1, 0.8])
    world = World(cfg)
    world.set_state(
        [q[0:3], q[3:6]], [qd[0:3], qd[3:6]], model.cargo_position(q), model.jacobian(q) @ qd
    )
    theta, rate = world.swing_angle()
    assert theta == pytest.approx(0.3, abs=1e-9)
    assert rate == pytest.approx(0.8, abs=1e-6)
