"""References: continuous derivatives, the limits, and shaping that cancels the swing mode."""

from __future__ import annotations

import math

import numpy as np
import pytest

from groundstation.core.linear import linearize, stiffness, swing_frequency, swing_response
from groundstation.core.model import DualLiftModel, ModelParams
from groundstation.core.references import (
    KINDS,
    PROFILE_PEAKS,
    Envelope,
    Hold,
    PiecewisePolynomial,
    ReferenceError,
    ReferenceSpec,
    Shaper,
    Waypoint,
    check_reference,
    plan_reference,
    point_to_point,
    shift_and_sum,
    through_waypoints,
)
from groundstation.errors import MissionError
from groundstation.missions import load_mission, mission_reference

MISSION = load_mission("indoor")
MODEL = DualLiftModel(MISSION.system)
START = np.r_[MISSION.start.xi1, MISSION.start.xi2]
TARGET = np.r_[MISSION.target.xi1, MISSION.target.xi2]
ENVELOPE = Envelope(
    max_tilt_deg=17.5,
    max_thrust_n=(32.0, 32.0),
    min_tension_n=0.42,
    max_speed_mps=1.0,
    max_accel_mps2=1.0,
    max_swing_deg=3.0,
)


def samples(ref, t):
    """(N, 5, 6): xi_d, v_d, a_d, j_d, s_d at the times ``t``, through ``sample``."""
    return np.array([np.stack(ref.sample(float(x))) for x in t])


def assert_derivatives_consistent(ref, t0, t1, upto=3, dt=1e-4, rtol=2e-3):
    """Each derivative the reference returns is the numerical derivative of the one before."""
    t = np.arange(t0, t1, dt)
    s = samples(ref, t)
    scale = np.abs(s).max(axis=(0, 2)) + 1e-9
    for k in range(upto):
        fd = np.gradient(s[:, k], dt, axis=0)[2:-2]
        err = np.abs(fd - s[2:-2, k + 1]).max()
        assert err <= rtol * scale[k + 1] + 1e-6, (k, err, scale[k + 1])


def assert_continuous(ref, times, upto=3, eps=1e-7):
    """No jump in xi_d .. (derivative ``upto - 1``) across each of ``times``."""
    for t in times:
        a, b = np.stack(ref.sample(t - eps)), np.stack(ref.sample(t + eps))
        for k in range(upto):
            assert np.abs(a[k] - b[k]).max() < 1e-4, (t, k, a[k], b[k])


# -- the profiles and the piecewise evaluator ---------------------------------------------------
@pytest.mark.parametrize("profile", ["minimum_jerk", "minimum_snap"])
def test_point_to_point_is_rest_to_rest_and_consistent(profile):
    T = 4.0
    ref = point_to_point(START, TARGET, T, profile)
    np.testing.assert_allclose(ref.sample(0.0).xi_d, START)
    np.testing.assert_allclose(ref.sample(T).xi_d, TARGET, atol=1e-12)
    np.testing.assert_allclose(ref.sample(-1.0).xi_d, START)
    np.testing.assert_allclose(ref.sample(T + 1.0).xi_d, TARGET, atol=1e-12)
    assert_derivatives_consistent(ref, 0.0, T, upto=4)
    # position, velocity and acceleration are continuous at both ends; minimum snap's jerk too
    assert_continuous(ref, [0.0, T], upto=4 if profile == "minimum_snap" else 3)
    # the peaks the durations are computed from
    s = ref.sample_many(np.linspace(0, T, 20001))
    dist = np.linalg.norm((TARGET - START)[:3])
    c_v, c_a, _ = PROFILE_PEAKS[profile]
    assert np.linalg.norm(s[:, 1, :3], axis=1).max() == pytest.approx(c_v * dist / T, rel=1e-4)
    assert np.linalg.norm(s[:, 2, :3], axis=1).max() == pytest.approx(c_a * dist / T**2, rel=1e-4)


def test_sample_many_matches_sample():
    ref = point_to_point(START, TARGET, 3.0)
    t = np.linspace(-0.5, 3.5, 401)
    np.testing.assert_allclose(ref.sample_many(t), samples(ref, t), atol=1e-12)


def test_bad_piecewise_references_are_refused():
    with pytest.raises(ReferenceError):
        PiecewisePolynomial([0.0, 0.0], np.zeros((1, 2, 6)))
    with pytest.raises(ReferenceError):
        point_to_point(START, TARGET, 0.0)
    with pytest.raises(ReferenceError):
        point_to_point(START, TARGET, 1.0, "minimum_crackle")


# -- input shaping -------------------------------------------------------------------------
@pytest.mark.parametrize("kind, tolerated", [("zv", 0.0318), ("zvd", 0.1436), ("zvdd", 0.2402)])
def test_shaper_band_is_computed_not_tabulated(kind, tolerated):
    s = Shaper.design(kind, omega=2.5)
    assert sum(s.amplitudes) == pytest.approx(1.0)
    assert s.residual(2.5) < 1e-12
    assert s.tolerated_error(0.05) == pytest.approx(tolerated, abs=2e-3)


def test_shift_and_sum_is_the_convolution_and_stays_continuous():
    base = point_to_point(START, TARGET, 2.0, "minimum_snap")
    shaper = Shaper.design("zvd", 2.51)
    shaped = shift_and_sum(base, shaper.times, shaper.amplitudes)
    t = np.linspace(-0.2, shaped.end_time + 0.2, 3001)
    direct = sum(
        a * base.sample_many(t - d) for d, a in zip(shaper.times, shaper.amplitudes, strict=True)
    )
    np.testing.assert_allclose(shaped.sample_many(t), direct, atol=1e-9)
    assert_derivatives_consistent(shaped, 0.0, shaped.end_time, upto=3)
    assert_continuous(shaped, list(shaped.breaks), upto=4)


def _residual_amplitude(ref, omega_true):
    """Swing amplitude left after the reference ends (linear model, vehicles following)."""
    lin = linearize(MODEL, ref.first)
    scale = omega_true / lin.omega_held
    end = ref.end_time
    t = np.arange(0.0, end + 3 * 2 * math.pi / omega_true, 0.002)
    s = ref.sample_many(t)
    # a plant whose swing frequency is scale x the model's: time runs scale x faster
    theta = swing_response(MODEL, t * scale, s[:, 0], s[:, 2] / scale**2)
    return float(np.abs(theta[t > end]).max())


def test_shaping_cancels_the_swing_mode_on_the_linear_model():
    omega = swing_frequency(MODEL, START)
    base = point_to_point(START, TARGET, 2.0, "minimum_jerk")
    unshaped = _residual_amplitude(base, omega)
    assert math.degrees(unshaped) > 1.0, "the base move must leave a swing to cancel"
    for kind in ("zv", "zvd", "zvdd"):
        s = Shaper.design(kind, omega)
        shaped = shift_and_sum(base, s.times, s.amplitudes)
        assert _residual_amplitude(shaped, omega) < 1e-3 * unshaped, kind
    # robust to the stated frequency error: ZVD leaves at most 5 % at +-14 %
    s = Shaper.design("zvd", omega)
    shaped = shift_and_sum(base, s.times, s.amplitudes)
    for err in (-0.14, 0.14):
        left = _residual_amplitude(shaped, omega * (1 + err))
        ref = _residual_amplitude(base, omega * (1 + err))
        assert left <= 0.05 * ref * 1.02, (err, left / ref)


# -- the model's swing frequency (not hard-coded) -------------------------------------------------
def test_swing_frequency_comes_from_the_linearised_model():
    lin = linearize(MODEL, TARGET)
    geo = MODEL.geometry(np.r_[TARGET, 0.0])
    p = MISSION.system
    assert lin.omega_held == pytest.approx(math.sqrt(p.g * geo.d_p / (geo.d * geo.L)), rel=1e-12)
    # the stiffness is the derived G's gradient: K_thth = m_o g d_p L / d, no cross terms
    K = stiffness(MODEL, np.r_[TARGET, 0.0])
    assert K[6, 6] == pytest.approx(lin.k_theta, rel=1e-6)
    assert np.abs(K[6, :6]).max() < 1e-6 and np.abs(K[:6, 6]).max() < 1e-6
    # free vehicles recoil: the free mode is faster
    assert lin.omega_free > lin.omega_held
    # other cables, another frequency
    long = DualLiftModel(ModelParams(l1=2.0, l2=2.0))
    assert swing_frequency(long, TARGET) < lin.omega_held


# -- waypoints -------------------------------------------------------------------------------
def test_waypoints_pass_through_their_formations_smoothly():
    mid = np.r_[0.0, -0.5, 1.7, 0.4, 0.8, 1.7]
    ref = through_waypoints(np.array([START, mid, TARGET]), [0.0, 3.0, 7.0])
    np.testing.assert_allclose(ref.sample(3.0).xi_d, mid, atol=1e-9)
    np.testing.assert_allclose(ref.sample(7.0).xi_d, TARGET, atol=1e-9)
    assert_derivatives_consistent(ref, 0.0, 7.0, upto=3)
    assert_continuous(ref, [0.0, 3.0, 7.0], upto=4)  # jerk continuous at the ends too


# -- planning and the limits -----------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS)
def test_every_kind_plans_within_the_envelope(kind):
    spec = ReferenceSpec(kind=kind, waypoints=(Waypoint((0.0, -0.5, 1.7), (0.4, 0.8, 1.7)),))
    ref = plan_reference(spec, MODEL, START, TARGET, ENVELOPE)
    assert ref.kind == kind
    np.testing.assert_allclose(ref.sample(ref.end_time + 1.0).xi_d, TARGET, atol=1e-9)
    r = ref.report
    assert r.peak_speed_mps <= 1.0 + 1e-6 and r.peak_accel_mps2 <= 1.0 + 1e-6
    assert r.peak_tilt_deg <= 17.5 + 1e-6 and r.min_tension_n >= 0.42
    if kind == "smooth":
        # the binding limit is met, not exceeded: the quasi-static swing here
        assert r.peak_swing_deg == pytest.approx(3.0, rel=0.02)
    if kind == "step":
        assert isinstance(ref.path, Hold)


def test_shaped_reference_is_tuned_to_the_model_and_predicts_the_limit():
    ref = plan_reference(ReferenceSpec(kind="shaped"), MODEL, START, TARGET, ENVELOPE)
    omega = swing_frequency(MODEL, START)
    assert ref.shaper is not None and ref.shaper.omega == pytest.approx(omega, rel=0.03)
    from groundstation.core.references.plan import predicted_swing_deg

    assert predicted_swing_deg(ref.path, MODEL) <= 3.0 + 1e-6


def test_a_shaper_that_cannot_tolerate_the_stated_error_is_refused():
    spec = ReferenceSpec(kind="shaped", shaper="zv", frequency_error=0.10)
    with pytest.raises(ReferenceError, match=r"zv shaper tolerates \+-3\.2 %"):
        plan_reference(spec, MODEL, START, TARGET, ENVELOPE)


def test_a_given_duration_is_flown_and_checked():
    ok = plan_reference(
        ReferenceSpec(kind="smooth", duration_s=8.0), MODEL, START, TARGET, ENVELOPE
    )
    assert ok.end_time == pytest.approx(8.0)
    with pytest.raises(ReferenceError, match=r"at t = \d+\.\d\d s.*max_speed_mps"):
        plan_reference(ReferenceSpec(kind="smooth", duration_s=1.0), MODEL, START, TARGET, ENVELOPE)


@pytest.mark.parametrize(
    "envelope, target, words",
    [
        ({"geofence_max": (0.5, 10.0, 10.0), "geofence_min": (-9, -9, -1)}, None, "geofence"),
        ({"max_tilt_deg": 1.0}, None, "must tilt"),
        ({"min_tension_n": 3.0}, None, "go slack"),
        ({}, np.r_[1.0, -0.7, 1.8, 4.5, 0.6, 1.8], "not reachable"),
    ],
)
def test_violations_name_the_time(envelope, target, words):
    env = Envelope(**{**ENVELOPE.__dict__, **envelope})
    with pytest.raises(ReferenceError, match=rf"at t = \d+\.\d\d s.*{words}"):
        plan_reference(
            ReferenceSpec(kind="smooth", duration_s=6.0),
            MODEL,
            START,
            TARGET if target is None else target,
            env,
        )


def test_a_waypoint_too_early_is_named():
    wp = Waypoint((0.0, -0.5, 1.7), (0.4, 0.8, 1.7), t_s=0.8)
    with pytest.raises(ReferenceError, match="between the start and waypoint 0"):
        plan_reference(
            ReferenceSpec(kind="waypoints", waypoints=(wp,)), MODEL, START, TARGET, ENVELOPE
        )


def test_check_reference_takes_any_reference():
    report = check_reference(Hold(TARGET[:3], TARGET[3:]), MODEL, ENVELOPE)
    assert report.duration_s == 0.0 and report.peak_speed_mps == 0.0


# -- the mission's [reference] ------------------------------------------------------------------
def test_builtin_missions_default_to_the_papers_step():
    for name in ("indoor", "outdoor"):
        m = load_mission(name)
        assert m.reference.spec.kind == "step"
        assert isinstance(mission_reference(m).path, Hold)


@pytest.mark.parametrize(
    "table, key, words",
    [
        ({"kind": "smoth"}, "reference.kind", "did you mean 'smooth'"),
        ({"shaper": {"kind": "zvdd2"}}, "reference.shaper.kind", "must be one of"),
        ({"max_swing_deg": -1}, "reference.max_swing_deg", "positive"),
        (
            {"waypoints": [{"xi1": [0, 0, 1], "xi2": [1, 0, 1], "t_s": 1, "speed_mps": 1}]},
            "reference.waypoints[0].speed_mps",
            "not both",
        ),
        ({"kind": "shaped", "shaper": {"kind": "zv"}}, "reference", "zv shaper tolerates"),
        ({"profil": "minimum_snap"}, "reference.profil", "did you mean 'profile'"),
    ],
)
def test_a_wrong_reference_table_names_the_key(table, key, words):
    with pytest.raises(MissionError) as exc:
        MISSION.with_tables(reference=table)
    assert exc.value.key == key and words in str(exc.value)


def test_start_swing_is_read_and_checked():
    st = dict(MISSION.table("start"))
    m = MISSION.with_tables(start={**st, "theta_s_deg": 20.0})
    assert m.start.theta_s_deg == 20.0
    with pytest.raises(MissionError, match="start.theta_s_deg"):
        MISSION.with_tables(start={**st, "theta_s_deg": 80.0})


def test_mission_reference_overrides_the_kind_and_the_start():
    shaped = mission_reference(MISSION, "shaped")
    assert shaped.kind == "shaped" and shaped.end_time > 0
    moved = mission_reference(MISSION, "smooth", start=START + np.r_[0.1, 0, 0, 0.1, 0, 0])
    np.testing.assert_allclose(moved.sample(0.0).xi_d, START + np.r_[0.1, 0, 0, 0.1, 0, 0])
    with pytest.raises(MissionError, match="geofence"):
        mission_reference(MISSION, "smooth", geofence=((-9, -9, -1), (0.5, 9, 9)))


def test_the_older_target_waypoints_keep_working_and_are_never_skipped():
    """step flies them as holds (flight app); waypoints passes through them; smooth refuses."""
    tg = dict(MISSION.table("target"))
    mid = {"xi1": [0.0, -0.5, 1.7], "xi2": [0.4, 0.8, 1.7]}
    m = MISSION.with_tables(target={**tg, "waypoints": [mid]})
    assert len(m.target.waypoints) == 1
    through = mission_reference(m, "waypoints")
    assert [name for _, name in through.marks] == ["waypoint 0", "the target"]
    t_mid = through.marks[0][0]
    np.testing.assert_allclose(through.sample(t_mid).xi_d, mid["xi1"] + mid["xi2"], atol=1e-9)
    assert mission_reference(m, "step").kind == "step"  # the flight app's holds
    for kind in ("smooth", "shaped"):
        with pytest.raises(MissionError, match="would skip the 1 waypoint") as exc:
            mission_reference(m, kind)
        assert exc.value.key == "target.waypoints"
    # ... and a mission file asking for it is refused when it loads
    with pytest.raises(MissionError, match="would skip"):
        m.with_tables(reference={"kind": "smooth"})
    # [[reference.waypoints]] win over the target's
    own = m.with_tables(reference={"kind": "waypoints", "waypoints": [{**mid, "t_s": 3.0}]})
    assert mission_reference(own).marks[0][0] == pytest.approx(3.0)
