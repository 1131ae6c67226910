"""The paper's model, proved by checks that cannot pass by accident."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from groundstation.core.model import DualLiftModel, ModelParams
from groundstation.errors import ModelSingularityError

PARAMS = ModelParams()  # the paper's vehicles
MODEL = DualLiftModel(PARAMS)


def random_configurations(n: int, seed: int = 7) -> list[np.ndarray]:
    """Valid q: d within (|l1-l2|, l1+l2) with margin, d_p well away from 0, any theta_s."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        xi1 = rng.uniform(-3, 3, 3)
        direction = rng.normal(size=3)
        direction[2] *= 0.5
        direction /= np.linalg.norm(direction)
        d = rng.uniform(0.3, 3.0)
        xi2 = xi1 + d * direction
        if math.hypot(*(xi2 - xi1)[:2]) < 0.1:
            continue
        out.append(np.concatenate([xi1, xi2, [rng.uniform(-1.4, 1.4)]]))
    return out


CONFIGS = random_configurations(40)


@pytest.mark.parametrize("q", CONFIGS[:20])
def test_both_cable_lengths_hold_exactly(q):
    xi_o = MODEL.cargo_position(q)
    assert np.linalg.norm(xi_o - q[:3]) == pytest.approx(PARAMS.l1, abs=1e-9)
    assert np.linalg.norm(xi_o - q[3:6]) == pytest.approx(PARAMS.l2, abs=1e-9)


@pytest.mark.parametrize("q", CONFIGS[:10])
def test_jacobian_is_derivative_of_cargo_position(q):
    P = MODEL.jacobian(q)
    h = 1e-6
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = h
        fd = (MODEL.cargo_position(q + dq) - MODEL.cargo_position(q - dq)) / (2 * h)
        np.testing.assert_allclose(P[:, j], fd, atol=1e-7)


@pytest.mark.parametrize("q", CONFIGS[:10])
def test_jacobian_rate_is_time_derivative(q):
    rng = np.random.default_rng(3)
    qd = rng.normal(size=7)
    h = 1e-6
    fd = (MODEL.jacobian(q + h * qd) - MODEL.jacobian(q - h * qd)) / (2 * h)
    np.testing.assert_allclose(MODEL.jacobian_rate(q, qd), fd, atol=1e-6)


@pytest.mark.parametrize("q", CONFIGS[:20])
def test_gravity_is_gradient_of_potential(q):
    def H(qq):
        return MODEL.energy(qq, np.zeros(7))[1]

    h = 1e-6
    fd = np.array([(H(q + h * e) - H(q - h * e)) / (2 * h) for e in np.eye(7)])
    np.testing.assert_allclose(MODEL.gravity(q), fd, atol=1e-6)


@pytest.mark.parametrize("q", CONFIGS[:10])
def test_gravity_split(q):
    G_r, G_s, G_o, G_t = MODEL.gravity_split(q)
    np.testing.assert_allclose(G_r + G_s, MODEL.gravity(q), atol=1e-12)
    # G_o is G_s at theta_s = 0, and the 7th entry of G_r + G_o vanishes (paper, after (20)).
    q0 = q.copy()
    q0[6] = 0.0
    np.testing.assert_allclose(G_o, MODEL.gravity_split(q0)[1], atol=1e-12)
    assert G_r[6] == 0.0 and G_o[6] == 0.0
    # G_t is the load of the cargo hanging at rest: gradient of H at theta_s = 0.
    np.testing.assert_allclose(G_t, MODEL.gravity(q0)[:6], atol=1e-12)
    # The cable load carries the cargo's whole weight plus both vehicles'.
    assert G_t[2] + G_t[5] == pytest.approx((PARAMS.m1 + PARAMS.m2 + PARAMS.mo) * PARAMS.g)
    # G_7 = m_o g d_p L sin(theta_s) / d, eq. (16) (which the paper prints correctly).
    geo = MODEL.geometry(q)
    assert G_r[6] + G_s[6] == pytest.approx(
        PARAMS.mo * PARAMS.g * geo.d_p * geo.L * math.sin(q[6]) / geo.d, abs=1e-12
    )


@pytest.mark.parametrize("q", CONFIGS[:10])
def test_mass_matrix_rate_minus_twice_coriolis_is_skew(q):
    rng = np.random.default_rng(11)
    qd = rng.normal(size=7)
    h = 1e-6
    Mdot = (MODEL.mass_matrix(q + h * qd) - MODEL.mass_matrix(q - h * qd)) / (2 * h)
    N = Mdot - 2 * MODEL.coriolis(q, qd)
    np.testing.assert_allclose(N, -N.T, atol=1e-6)
    M = MODEL.mass_matrix(q)
    np.testing.assert_allclose(M, M.T, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(M) > 0)


def test_energy_is_conserved_without_drag_and_inputs():
    q0 = np.array([-0.5, -0.4, 2.0, 0.3, 0.9, 2.2, 0.4])
    qd0 = np.array([0.3, -0.2, 0.5, -0.1, 0.4, 0.2, -0.6])

    def f(_t, s):
        return np.concatenate([s[7:], MODEL.forward_dynamics(s[:7], s[7:], np.zeros(7))])

    sol = solve_ivp(f, (0, 0.6), np.concatenate([q0, qd0]), rtol=1e-11, atol=1e-12)
    assert sol.success
    energies = [sum(MODEL.energy(s[:7], s[7:])) for s in sol.y.T]
    assert np.ptp(energies) < 1e-7 * abs(energies[0]) + 1e-8
    # and the motion was not trivial
    assert np.linalg.norm(sol.y[:7, -1] - q0) > 0.1


def test_drag_dissipates_energy():
    q0 = np.array([-0.5, -0.4, 2.0, 0.3, 0.9, 2.2, 0.4])
    qd0 = np.array([0.3, -0.2, 0.5, -0.1, 0.4, 0.2, -0.6])
    Fa = MODEL.drag_forces(q0, qd0, [0.2] * 3, [0.3] * 3, 0.1)
    assert qd0 @ Fa < 0


@pytest.mark.parametrize("q", CONFIGS[:20])
def test_zero_swing_puts_cargo_below_in_vertical_plane(q):
    q = q.copy()
    q[6] = 0.0
    xi1, xi2 = q[:3], q[3:6]
    xi_o = MODEL.cargo_position(q)
    normal = np.cross(xi2 - xi1, [0.0, 0.0, 1.0])  # normal of the vertical plane through Q1, Q2
    assert abs(normal @ (xi_o - xi1)) < 1e-9
    geo = MODEL.geometry(q)
    # below the line Q1Q2 at the foot of the perpendicular
    assert xi_o[2] < geo.xi_m[2]
    # and it is the lowest point the cables allow: any other theta_s is higher
    for th in np.linspace(-3.0, 3.0, 13):
        if abs(th) > 1e-3:
            assert MODEL.cargo_position(np.r_[q[:6], th])[2] > xi_o[2]


def test_swing_angle_sign_convention():
    # Q1 -> Q2 along +x (east): positive theta_s is right-handed about +x, cargo moves to +y.
    q = np.array([0.0, 0.0, 2.0, 1.5, 0.0, 2.0, 0.2])
    xi_o = MODEL.cargo_position(q)
    assert xi_o[1] > 0
    geo = MODEL.geometry(q)
    assert xi_o[1] == pytest.approx(geo.L * math.sin(0.2))
    assert xi_o[2] == pytest.approx(2.0 - geo.L * math.cos(0.2))


def test_virtual_point_and_cable_length():
    q = np.array([-1.0, -0.3, 1.54, -0.6, 1.0, 1.54, 0.0])
    geo = MODEL.geometry(q)
    d = math.sqrt(0.4**2 + 1.3**2)
    assert geo.d == pytest.approx(d)
    assert geo.d_p == pytest.approx(d)  # same height: the paper's minus sign would give 1.24 m
    assert geo.d_m == pytest.approx((1.68**2 - 1.71**2 + d**2) / (2 * d**2))
    assert pytest.approx(math.sqrt(1.68**2 - (geo.d_m * d) ** 2)) == geo.L


@pytest.mark.parametrize(
    "xi2, match",
    [
        ([3.5, 0.0, 2.0], "cannot reach"),  # d >= l1 + l2
        ([3.39, 0.0, 2.0], "cannot reach"),  # d == l1 + l2
        ([0.02, 0.0, 2.0], r"\|l1 - l2\|"),  # d <= |l1 - l2|
        ([0.0, 0.0, 3.0], "above the other"),  # d_p -> 0
        ([1e-5, 0.0, 3.0], "above the other"),
        ([3.3899999, 0.0, 2.0], "in line"),  # L -> 0
    ],
)
def test_singular_configurations_raise(xi2, match):
    q = np.array([0.0, 0.0, 2.0, *xi2, 0.0])
    for call in (MODEL.cargo_position, MODEL.jacobian, MODEL.gravity, MODEL.mass_matrix):
        with pytest.raises(ModelSingularityError, match=match):
            call(q)


def test_non_finite_input_raises_not_nan():
    with pytest.raises(ModelSingularityError):
        MODEL.cargo_position([0, 0, 2, np.nan, 1, 2, 0])
    with pytest.raises(ModelSingularityError):
        MODEL.cargo_position([0, 0, 2, 1, 1, 2, np.inf])


def test_generated_code_matches_symbolic_derivation():
    sympy = pytest.importorskip("sympy", reason="sympy is a test dependency")
    from groundstation.core import derivation

    s = derivation.derive()
    rng = np.random.default_rng(5)
    syms = s["q"] + s["qd"] + [s["l1"], s["l2"]]
    exprs = [*s["xi_o"], *s["P"], *s["Pdot"], *s["grad_zm"]]
    f = sympy.lambdify(syms, exprs, "math")
    for q in CONFIGS[:5]:
        qd = rng.normal(size=7)
        ref = np.array(f(*q, *qd, PARAMS.l1, PARAMS.l2), dtype=float)
        ours = np.concatenate(
            [
                MODEL.cargo_position(q),
                MODEL.jacobian(q).ravel(),
                MODEL.jacobian_rate(q, qd).ravel(),
                (
                    MODEL.gravity_split(q)[0]
                    - [0, 0, PARAMS.m1 * PARAMS.g, 0, 0, PARAMS.m2 * PARAMS.g, 0]
                )
                / (PARAMS.mo * PARAMS.g),
            ]
        )
        np.testing.assert_allclose(ours, ref, rtol=1e-10, atol=1e-10)


def test_generated_file_is_current():
    pytest.importorskip("sympy", reason="sympy is a test dependency")
    from pathlib import Path

    from groundstation.core import derivation

    committed = Path(derivation.__file__).with_name("_model_generated.py").read_text()
    assert committed == derivation.generate(), "run: python -m groundstation.core.derivation"


def test_swing_terms_agree_with_the_separate_evaluations():
    """The anti-swing controller's one-call path: P_o, G_t, w = d_p L / d and xi_o."""
    for q in random_configurations(10, seed=21):
        P, G_t, w, xi_o = MODEL.swing_terms(q)
        P2, G2 = MODEL.controller_terms(q)
        geo = MODEL.geometry(q)
        np.testing.assert_array_equal(P, P2)
        np.testing.assert_array_equal(G_t, G2)
        assert w == pytest.approx(geo.d_p * geo.L / geo.d, rel=1e-12)
        np.testing.assert_allclose(xi_o, geo.xi_o, atol=1e-12)
    with pytest.raises(ModelSingularityError):
        MODEL.swing_terms([0, 0, 0, 0, 0, 1.0, 0])
