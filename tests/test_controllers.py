"""The paper's adaptive controller and the PID baseline behind one interface."""

from __future__ import annotations

import numpy as np
import pytest

from groundstation.core.controllers import (
    AdaptiveController,
    AdaptiveGains,
    Controller,
    PidController,
    PidGains,
    SystemState,
    make_controller,
)
from groundstation.core.model import DualLiftModel, ModelParams
from groundstation.errors import ControllerError

P = ModelParams()
MODEL = DualLiftModel(P)
XI1_D = np.array([1.0, -0.7, 1.8])
XI2_D = np.array([1.4, 0.6, 1.8])


def state_at(xi1, xi2, v1=(0, 0, 0), v2=(0, 0, 0), th=0.0, thd=0.0):
    return SystemState.from_arrays(xi1, xi2, v1, v2, th, thd)


def random_states(n, seed=4):
    rng = np.random.default_rng(seed)
    return [
        state_at(
            XI1_D + rng.normal(0, 0.5, 3),
            XI2_D + rng.normal(0, 0.5, 3),
            rng.normal(0, 0.5, 3),
            rng.normal(0, 0.5, 3),
            rng.normal(0, 0.2),
            rng.normal(0, 0.5),
        )
        for _ in range(n)
    ]


def test_both_implement_the_interface():
    for c in (
        AdaptiveController(P, AdaptiveGains(), XI1_D, XI2_D),
        PidController(P, PidGains(), XI1_D, XI2_D),
    ):
        assert isinstance(c, Controller)


def test_adaptive_at_equilibrium_outputs_the_cable_load():
    c = AdaptiveController(P, AdaptiveGains(), XI1_D, XI2_D)
    out = c.step(0.0, state_at(XI1_D, XI2_D))
    G_t = MODEL.cable_load(np.r_[XI1_D, XI2_D, 0.0])
    np.testing.assert_allclose(out.thrust_vectors, G_t, atol=1e-12)
    # total vertical force carries both vehicles and the cargo
    assert out.thrust_vectors[2] + out.thrust_vectors[5] == pytest.approx(
        (P.m1 + P.m2 + P.mo) * P.g
    )
    # lateral components push the vehicles apart against the cable pull
    d = XI2_D - XI1_D
    assert out.thrust_vectors[:2] @ d[:2] < 0 < out.thrust_vectors[3:5] @ d[:2]


@pytest.mark.parametrize("s", random_states(8))
def test_adaptive_virtual_control_is_35(s):
    g = AdaptiveGains(omega0=((0.3, 0.1),) * 6)
    c = AdaptiveController(P, g, XI1_D, XI2_D)
    out = c.step(0.0, s)
    q, qd = s.q, s.qd
    Pm = MODEL.jacobian(q)
    v_o = Pm @ qd
    # regressors (25)-(30), mu_j = rho_j
    phi2 = np.array([v_o @ Pm[:, j] + qd[6] * Pm[:, j] @ Pm[:, 6] for j in range(6)])
    Phi_hat = 0.3 * qd[:6] + 0.1 * phi2
    e = q[:6] - np.r_[XI1_D, XI2_D]
    expected = (
        -np.array(g.kp) * e
        - np.array(g.kd) * qd[:6]
        - g.ks * qd[6] ** 2 * qd[:6]
        + MODEL.cable_load(q)
        + Phi_hat
    )
    np.testing.assert_allclose(out.thrust_vectors, expected, atol=1e-10)
    np.testing.assert_allclose(out.internals["Phi_hat"], Phi_hat, atol=1e-12)


def test_adaptive_update_law_33_as_printed():
    c = AdaptiveController(P, AdaptiveGains(), XI1_D, XI2_D)
    s = random_states(1, seed=8)[0]
    out = c.step(0.0, s)
    c.step(0.01, s)
    phi = out.internals["phi"]
    expected = -0.01 * np.array(AdaptiveGains().gamma) * phi * s.qd[:6, None]
    np.testing.assert_allclose(c.omega_hat, expected, atol=1e-14)
    # As printed, the first entry of every estimate can only decrease (rate -Gamma v^2).
    assert np.all(c.omega_hat[:, 0] <= 0)


def test_deterministic_and_reset():
    states = random_states(20, seed=12)
    c = make_controller_for("adaptive")
    first = [c.step(0.01 * k, s).thrust_vectors for k, s in enumerate(states)]
    c.reset()
    second = [c.step(0.01 * k, s).thrust_vectors for k, s in enumerate(states)]
    np.testing.assert_array_equal(np.array(first), np.array(second))
    with pytest.raises(ControllerError, match="backwards"):
        c.step(0.0, states[0])


def make_controller_for(name):
    from groundstation.missions import load_mission

    return make_controller(name, load_mission("indoor"))


def test_closed_loop_on_the_paper_model_decreases_lyapunov_function():
    """With u_Delta = 0 (forces applied directly), V of (31) never increases (36)."""
    gains = AdaptiveGains()
    c = AdaptiveController(P, gains, XI1_D, XI2_D)
    Dq = np.array([0.2, 0.2, 0.1, 0.2, 0.2, 0.1])
    dc = 0.05
    omega_true = np.column_stack([Dq, np.full(6, dc)])
    q = np.r_[[-1.0, -0.3, 1.54], [-0.6, 1.0, 1.54], 0.0]
    qd = np.zeros(7)
    dt = 0.001
    Kp = np.array(gains.kp)
    Gam = np.array(gains.gamma)
    V = []

    def f(y, F):
        Fa = MODEL.drag_forces(y[:7], y[7:], Dq[:3], Dq[3:], dc)
        return np.r_[y[7:], MODEL.forward_dynamics(y[:7], y[7:], F, Fa)]

    for k in range(4000):
        s = SystemState.from_arrays(q[:3], q[3:6], qd[:3], qd[3:6], q[6], qd[6])
        u = c.step(k * dt, s).thrust_vectors
        F = np.r_[u, 0.0]
        # one classical RK4 step with the input held (zero-order hold)
        y0 = np.r_[q, qd]
        k1 = f(y0, F)
        k2 = f(y0 + 0.5 * dt * k1, F)
        k3 = f(y0 + 0.5 * dt * k2, F)
        k4 = f(y0 + dt * k3, F)
        y = y0 + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        q, qd = y[:7], y[7:]
        e = q[:6] - np.r_[XI1_D, XI2_D]
        geo = MODEL.geometry(q)
        lam = P.mo * P.g * geo.d_p * geo.L / geo.d * (1 - np.cos(q[6]))
        w_err = omega_true - c.omega_hat
        V.append(
            0.5 * qd @ MODEL.mass_matrix(q) @ qd
            + lam
            + 0.5 * e @ (Kp * e)
            + 0.5 * np.sum(w_err**2 / Gam)
        )
    V = np.array(V)
    assert np.max(np.diff(V)) < 1e-4 * V[0]  # ZOH at 1 kHz: tiny discretisation slack only
    assert V[-1] < 0.5 * V[0]


def test_pid_feedforward_and_integrator_clamp():
    g = PidGains(integral_limit_n=2.0)
    c = PidController(P, g, XI1_D, XI2_D)
    out = c.step(0.0, state_at(XI1_D, XI2_D))
    np.testing.assert_allclose(out.thrust_vectors, MODEL.cable_load(np.r_[XI1_D, XI2_D, 0.0]))
    s = state_at(XI1_D + 1.0, XI2_D + 1.0)
    for k in range(1, 2000):
        out = c.step(0.01 * k, s)
    np.testing.assert_allclose(np.abs(out.internals["i_term"]), 2.0)
    np.testing.assert_allclose(out.thrust_vectors, -np.array(g.kp) * 1.0 - 2.0 + c.u_ff, atol=1e-12)


def test_unknown_controller_name():
    from groundstation.missions import load_mission

    with pytest.raises(ControllerError, match="adaptive, pid"):
        make_controller("lqr", load_mission("indoor"))


def test_bad_gains_rejected():
    with pytest.raises(ControllerError):
        AdaptiveGains(kp=(1, 1, 1, 1, 1, -1))
    with pytest.raises(ControllerError):
        AdaptiveGains(gamma=((1, 1),) * 5)


def test_a_stalled_loop_does_not_integrate_over_the_stall():
    from groundstation.core.controllers.base import MAX_STEP_S

    s = random_states(1, seed=21)[0]
    a = AdaptiveController(P, AdaptiveGains(), XI1_D, XI2_D)
    b = AdaptiveController(P, AdaptiveGains(), XI1_D, XI2_D)
    a.step(0.0, s)
    b.step(0.0, s)
    a.step(MAX_STEP_S, s)
    b.step(30.0, s)  # a 30 s stall
    np.testing.assert_array_equal(a.omega_hat, b.omega_hat)
    pid = PidController(P, PidGains(integral_limit_n=100.0), XI1_D, XI2_D)
    pid.step(0.0, s)
    out = pid.step(30.0, s)
    e = s.q[:6] - np.r_[XI1_D, XI2_D]
    np.testing.assert_allclose(out.internals["i_term"], np.array(PidGains().ki) * MAX_STEP_S * e)


def test_the_paper_controllers_track_a_moving_reference():
    """e = xi - xi_d(t), e' = xi' - v_d(t); PID's static feed-forward is where the move ends."""
    from groundstation.core.references import point_to_point

    start = np.r_[XI1_D, XI2_D] - np.r_[0.5, 0.0, 0.0, 0.5, 0.0, 0.0]
    ref = point_to_point(start, np.r_[XI1_D, XI2_D], 4.0)
    s = ref.sample(1.3)
    st = state_at(XI1_D, XI2_D, (0.1, 0, 0), (0.1, 0, 0))
    for c in (
        AdaptiveController(P, AdaptiveGains(), XI1_D, XI2_D),
        PidController(P, PidGains(), XI1_D, XI2_D),
    ):
        c.set_reference(ref)
        out = c.step(1.3, st)
        np.testing.assert_allclose(out.internals["e"], np.r_[XI1_D, XI2_D] - s.xi_d)
        np.testing.assert_allclose(out.internals["e_dot"], st.qd[:6] - s.v_d)
    pid = PidController(P, PidGains(), XI1_D, XI2_D)
    pid.set_reference(ref)
    np.testing.assert_allclose(pid.u_ff, MODEL.cable_load(np.r_[XI1_D, XI2_D, 0.0]))


def test_antiswing_is_a_controller_by_name():
    c = make_controller_for("antiswing")
    assert isinstance(c, Controller) and c.name == "antiswing"
