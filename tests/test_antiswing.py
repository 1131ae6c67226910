"""The anti-swing controller: equilibrium, stable closed-loop eigenvalues, determinism, graceful."""

from __future__ import annotations

import math

import numpy as np
import pytest

from groundstation.core.controllers import (
    AntiSwingController,
    AntiSwingSettings,
    Controller,
    SystemState,
    make_controller,
)
from groundstation.core.controllers.antiswing import design_for
from groundstation.core.controllers.lqr import Actuator, closed_loop_poles
from groundstation.core.linear import linearize
from groundstation.core.model import DualLiftModel, ModelParams
from groundstation.core.references import Hold, point_to_point
from groundstation.errors import ControllerError, MissionError
from groundstation.missions import load_mission, mission_reference

P = ModelParams()
MODEL = DualLiftModel(P)
XI1 = np.array([1.0, -0.7, 1.8])
XI2 = np.array([1.4, 0.6, 1.8])
SETTINGS = AntiSwingSettings()


def state(xi1=XI1, xi2=XI2, v1=(0, 0, 0), v2=(0, 0, 0), th=0.0, thd=0.0):
    return SystemState.from_arrays(xi1, xi2, v1, v2, th, thd)


def controller(**settings):
    return AntiSwingController(P, AntiSwingSettings(**settings), XI1, XI2)


def test_implements_the_interface_and_is_registered():
    c = make_controller("antiswing", load_mission("indoor"))
    assert isinstance(c, Controller) and c.name == "antiswing"


def test_equilibrium_outputs_the_cable_load():
    c = controller()
    for k in range(50):  # and stays there: no integrator or estimate drifts at rest
        out = c.step(0.01 * k, state())
    G_t = MODEL.cable_load(np.r_[XI1, XI2, 0.0])
    np.testing.assert_allclose(out.thrust_vectors, G_t, atol=1e-9)
    assert out.internals["mode"] == "lqr"
    assert out.thrust_vectors[2] + out.thrust_vectors[5] == pytest.approx(
        (P.m1 + P.m2 + P.mo) * P.g
    )


def linear_flight(c, seconds, q0, disturbance=None, lag=0.08):
    """The controller at 100 Hz on the design plant at 1 kHz, with a lagging force."""
    disturbance = np.zeros(6) if disturbance is None else disturbance
    xi = q0[:6]
    lin = linearize(MODEL, xi)
    Minv = np.linalg.inv(lin.M)
    G = MODEL.cable_load(np.r_[xi, 0.0])
    q, qd, f, v = q0.copy(), np.zeros(7), np.zeros(6), np.zeros(6)
    dt = 0.001
    theta = []
    for k in range(int(seconds / dt)):
        if k % 10 == 0:
            s = SystemState.from_arrays(q[:3], q[3:6], qd[:3], qd[3:6], q[6], qd[6])
            v = c.step(k * dt, s).thrust_vectors - G
            theta.append(q[6])
        f += dt / lag * (v - f)
        acc = Minv @ (np.r_[f + disturbance, 0.0] - np.r_[np.zeros(6), lin.k_theta * q[6]])
        qd = qd + dt * acc
        q = q + dt * qd
    return q, np.array(theta)


def test_swing_feedback_damps_an_initial_swing():
    """Hovering with a 20 deg swing: the swing decays to under 5 deg within 3 s."""
    _, theta = linear_flight(controller(), 6.0, np.r_[XI1, XI2, math.radians(20.0)])
    t = np.arange(theta.size) * 0.01
    assert np.abs(np.degrees(theta[t >= 3.0])).max() < 5.0
    assert np.abs(np.degrees(theta[t >= 5.0])).max() < 1.0


FORMATIONS = [
    # (horizontal distance, height difference, azimuth) of xi2 - xi1
    (d, dz, az)
    for d in (0.8, 1.36, 2.2)
    for dz in (0.0, 0.3)
    for az in (0.0, 1.27)
]
CABLES = [(1.68, 1.71), (1.2, 2.0), (1.0, 1.0), (2.0, 2.0)]


@pytest.mark.parametrize("cables", CABLES)
def test_closed_loop_eigenvalues_stable_over_formations_and_cables(cables):
    params = ModelParams(l1=cables[0], l2=cables[1])
    model = DualLiftModel(params)
    design = SETTINGS.actuator(0.01)
    # an actuator half again slower, with a period more of dead time, than designed for
    slow = Actuator(tuple(1.5 * v for v in design.lag_s), tuple(d + 1 for d in design.delay_steps))
    checked = 0
    for d, dz, az in FORMATIONS:
        xi1 = np.array([0.0, 0.0, 2.0])
        xi2 = xi1 + np.array([d * math.cos(az), d * math.sin(az), dz])
        sep = float(np.linalg.norm(xi2 - xi1))
        if not abs(cables[0] - cables[1]) + 0.05 < sep < cables[0] + cables[1] - 0.05:
            continue  # not a formation these cables can hold
        xi = np.r_[xi1, xi2]
        lin = linearize(model, xi)
        g = design_for(params, SETTINGS, 100.0, xi)
        for true in (design, slow):
            z = closed_loop_poles(lin, g.K, 0.01, design, true)
            assert np.abs(z).max() < 1.0, (cables, d, dz, az, true, np.abs(z).max())
        # the swing mode is damped, not merely stable (design actuator)
        z = closed_loop_poles(lin, g.K, 0.01, design)
        s = np.log(z[np.abs(z) > 0.5].astype(complex)) / 0.01
        near_swing = s[np.abs(np.abs(s) - lin.omega_held) < 0.6 * lin.omega_held]
        assert near_swing.size and (-near_swing.real / np.abs(near_swing)).min() > 0.3
        checked += 1
    assert checked >= 4


def test_defaults_derive_from_the_system_so_a_users_mission_flies():
    heavy = ModelParams(m1=3.0, m2=2.5, mo=1.5, l1=1.0, l2=1.2)
    xi1, xi2 = np.array([0.0, 0.0, 2.0]), np.array([0.0, 1.4, 2.0])
    c = AntiSwingController(heavy, AntiSwingSettings(), xi1, xi2)
    out = c.step(0.0, state(xi1, xi2))
    np.testing.assert_allclose(
        out.thrust_vectors, DualLiftModel(heavy).cable_load(np.r_[xi1, xi2, 0.0]), atol=1e-9
    )
    lin = linearize(DualLiftModel(heavy), np.r_[xi1, xi2])
    g = design_for(heavy, AntiSwingSettings(), 100.0, np.r_[xi1, xi2])
    act = AntiSwingSettings().actuator(0.01)
    assert np.abs(closed_loop_poles(lin, g.K, 0.01, act)).max() < 1.0


def test_deterministic_and_reset():
    rng = np.random.default_rng(3)
    states = [
        state(
            XI1 + rng.normal(0, 0.2, 3),
            XI2 + rng.normal(0, 0.2, 3),
            rng.normal(0, 0.3, 3),
            rng.normal(0, 0.3, 3),
            rng.normal(0, 0.1),
            rng.normal(0, 0.3),
        )
        for _ in range(200)
    ]
    ref = point_to_point(np.r_[XI1, XI2] - 0.5, np.r_[XI1, XI2], 3.0, "minimum_snap")

    def run(c):
        c.set_reference(ref)
        return np.array([c.step(0.01 * k, s).thrust_vectors for k, s in enumerate(states)])

    c = controller()
    a = run(c)
    b = run(controller())
    np.testing.assert_array_equal(a, b)
    c.reset()
    np.testing.assert_array_equal(run(c), a)


@pytest.mark.parametrize(
    "bad, reason",
    [
        (dict(xi2=XI1 + [0.0, 0.0, 1.0]), "horizontal distance"),  # one above the other
        (dict(xi2=XI1 + [4.0, 0.0, 0.0]), "cannot reach"),  # farther than the cables
        (dict(xi1=[math.nan, 0.0, 1.0]), ""),  # a dead sensor
        (dict(v1=[math.inf, 0.0, 0.0]), "non-finite"),
        (dict(th=math.radians(50.0)), "beyond the model"),
    ],
)
def test_never_raises_where_the_model_breaks_down(bad, reason):
    c = controller()
    c.step(0.0, state())
    out = c.step(0.01, state(**bad))
    assert out.internals["mode"] == "safe" and reason in out.internals["degraded"]
    assert np.all(np.isfinite(out.thrust_vectors))
    # the vertical force still carries (about) the weight
    assert 0.5 * (P.m1 + P.m2) * P.g < out.thrust_vectors[2] + out.thrust_vectors[5]
    # and the LQR resumes once the model holds again
    assert c.step(0.02, state()).internals["mode"] == "lqr"


def test_a_cargo_on_the_ground_flies_the_safe_law_when_the_ground_is_known():
    c = controller(ground_z=0.0)  # the cargo hangs at about z = 0.25 m
    assert c.step(0.0, state()).internals["mode"] == "lqr"
    low = controller(ground_z=0.3)
    out = low.step(0.0, state())
    assert out.internals["mode"] == "safe" and "ground" in out.internals["degraded"]


def test_time_going_backwards_does_not_raise():
    c = controller()
    c.step(1.0, state())
    assert c.step(0.5, state()).internals["mode"] == "lqr"


def test_integral_action_removes_a_steady_force_and_winds_up_no_further_than_its_limit():
    """A constant force on vehicle 1 (wind, a heavier cargo): the offset goes to zero."""
    disturbance = np.array([1.5, -1.0, -2.0, 0.0, 0.0, 0.0])
    q, _ = linear_flight(controller(), 20.0, np.r_[XI1, XI2, 0.0], disturbance)
    assert np.abs(q[:6] - np.r_[XI1, XI2]).max() < 0.01
    assert abs(q[6]) < math.radians(0.2)
    # saturated: the integrator stops and its share stays within the limit
    sat = controller(integral_limit_n=1.0)
    far = state(XI1 + [3.0, 0.0, 0.0], XI2 + [3.0, 0.0, 0.0])
    for k in range(500):
        out = sat.step(0.01 * k, far)
    assert np.abs(out.internals["i_term"]).max() <= 1.0 + 1e-9


def test_the_lead_makes_the_linear_model_swing_as_planned():
    """Following a smooth move, the cargo swings the quasi-static swing it plans, no more."""
    m = load_mission("indoor")
    ref = mission_reference(m, "smooth")
    planned = math.radians(m.reference.spec.max_swing_deg)
    lin = linearize(DualLiftModel(m.system), ref.sample(0.0).xi_d)
    t = np.arange(0.0, ref.end_time + 3.0, 0.01)
    th_plan = np.array([lin.quasi_static_swing(ref.sample(x).a_d) for x in t])
    assert np.abs(th_plan).max() == pytest.approx(planned, rel=0.02)
    results = {}
    for lead in (True, False):
        c = make_controller("antiswing", m)
        if not lead:
            c = AntiSwingController(m.system, AntiSwingSettings(lead=False), XI1, XI2)
        c.set_reference(ref)
        q, theta = linear_flight(c, t[-1] + 0.01, np.r_[ref.sample(0.0).xi_d, 0.0])
        results[lead] = theta[: t.size]
        np.testing.assert_allclose(q[:6], ref.sample(ref.end_time).xi_d, atol=0.01)
    # with the lead the swing follows the plan closely; without it the cargo lags and overshoots
    assert np.abs(results[True] - th_plan).max() < 0.1 * planned
    assert np.abs(results[True]).max() < 1.05 * planned
    assert np.abs(results[False] - th_plan).max() > 2 * np.abs(results[True] - th_plan).max()


def test_mission_settings_are_read_and_errors_name_the_key():
    m = load_mission("indoor")
    control = dict(m.table("control"))
    control["antiswing"] = {"position_m": 0.2, "delay_s": [0.05, 0.0], "lead": False}
    s = m.with_tables(control=control).control.antiswing
    assert s.position_m == 0.2 and s.delay_s == (0.05, 0.0) and s.lead is False
    control["antiswing"] = {"postion_m": 0.2}
    with pytest.raises(MissionError, match=r"control\.antiswing\.postion_m.*did you mean"):
        m.with_tables(control=control)
    control["antiswing"] = {"lag_s": [0.1, -1.0]}
    with pytest.raises(MissionError, match=r"control\.antiswing\.lag_s\[1\]"):
        m.with_tables(control=control)


def test_bad_settings_are_refused():
    with pytest.raises(ControllerError):
        AntiSwingSettings(lag_s=(0.0, 0.1))
    with pytest.raises(ControllerError):
        AntiSwingController(P, SETTINGS, XI1, XI2, rate_hz=5.0)
    with pytest.raises(ControllerError, match="no formation"):
        controller().set_reference(Hold(XI1, XI1 + [5.0, 0.0, 0.0]))


def test_a_far_target_is_approached_at_a_bounded_pull():
    """Errors beyond max_error_m are scaled back: 3 m away pulls as hard as 0.3 m away."""
    near = controller().step(0.0, state(XI1 - [0.3, 0.0, 0.0], XI2 - [0.3, 0.0, 0.0]))
    far = controller().step(0.0, state(XI1 - [3.0, 0.0, 0.0], XI2 - [3.0, 0.0, 0.0]))
    np.testing.assert_allclose(far.thrust_vectors, near.thrust_vectors, atol=1e-9)
    assert np.linalg.norm(far.internals["e"][:3]) == pytest.approx(0.3)


def test_a_formation_within_2_cm_of_the_design_keeps_it_and_further_designs_anew():
    """A held target moved about (ramps, measured positions) costs no Riccati solve."""
    from groundstation.core.controllers.antiswing import HOLD_REDESIGN_M, _gains_for_shape

    c = controller()
    K0 = c.gains_at(0.0)
    # the whole formation moved (same shape), and its shape changed by less than 2 cm
    c.set_target(XI1 + [0.5, -0.3, 0.2], XI2 + [0.5, -0.3, 0.2])
    assert c.gains_at(0.0) is K0
    c.set_target(XI1, XI2 + [0.0, 0.015, -0.015])
    assert c.gains_at(0.0) is K0
    # a move that keeps the shape schedules the same design all along
    c.set_reference(point_to_point(np.r_[XI1, XI2], np.r_[XI1, XI2] + 1.0, 4.0))
    assert all(K is K0 for K in c._schedule_K)
    misses = _gains_for_shape.cache_info().misses
    c.set_target(XI1, XI2 + [0.0, 2.0 * HOLD_REDESIGN_M, 0.0])
    K1 = c.gains_at(0.0)
    assert K1 is not K0 and _gains_for_shape.cache_info().misses == misses + 1
    np.testing.assert_array_equal(
        K1, design_for(P, SETTINGS, 100.0, np.r_[XI1, XI2 + [0, 0.04, 0]]).K
    )
    # the same sequence of references gives the same gains: deterministic, replayable
    d = controller()
    d.set_target(XI1 + [0.5, -0.3, 0.2], XI2 + [0.5, -0.3, 0.2])
    d.set_target(XI1, XI2 + [0.0, 0.015, -0.015])
    d.set_target(XI1, XI2 + [0.0, 2.0 * HOLD_REDESIGN_M, 0.0])
    np.testing.assert_array_equal(d.gains_at(0.0), K1)
