"""Table I metric definitions on synthetic signals with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from groundstation.core.metrics import anti_swing_time, format_table, table_one

T = np.arange(0, 25.0 + 1e-9, 0.01)


def test_decaying_swing():
    # 15 deg * exp(-t/4) * cos(2 pi t / 1.5): the envelope reaches 5 deg at 4 ln 3 = 4.39 s,
    # the last time |theta| >= 5 deg is the last peak before that.
    theta = np.radians(15.0 * np.exp(-T / 4.0) * np.cos(2 * math.pi * T / 1.5))
    xi = np.zeros((T.size, 3))
    r = table_one(T, theta, xi, xi, [0, 0, 0], [0, 0, 0])
    assert r.theta_max_deg == pytest.approx(15.0)
    peaks = T[np.abs(np.degrees(theta)) >= 5.0]
    assert r.t_s == pytest.approx(peaks[-1] + 0.01)
    assert 3.0 < r.t_s < 4.4
    assert r.theta_mean_deg == pytest.approx(np.mean(np.abs(np.degrees(theta))))


def test_anti_swing_time_edge_cases():
    t = np.arange(10.0)
    assert anti_swing_time(t, np.radians([1.0] * 10)) == 0.0  # never above threshold
    assert anti_swing_time(t, np.radians([1.0] * 9 + [6.0])) is None  # never settles
    assert anti_swing_time(t, np.radians([6, 6, 1, 1, 6, 1, 1, 1, 1, 1])) == 5.0
    assert anti_swing_time(t, np.radians([-7, 1, 1, 1, 1, 1, 1, 1, 1, 1])) == 1.0  # |theta|
    assert anti_swing_time([], []) is None


def test_tracking_errors_in_window_and_final():
    xi1 = np.zeros((T.size, 3))
    xi1[:, 0] = np.where(T < 6.0, 5.0, 0.1)  # large before the window, 0.1 inside it
    xi1[:, 1] = -0.2
    xi1[T > 17.0, 2] = 9.0  # after the window: ignored by the mean, seen by the final error
    xi2 = np.tile([1.0, 1.0, 1.0], (T.size, 1))
    r = table_one(T, np.zeros(T.size), xi1, xi2, [0, 0, 0], [1.0, 0.5, 1.3])
    assert r.e_xi1 == pytest.approx((0.1, 0.2, 0.0))
    assert r.e_xi2 == pytest.approx((0.0, 0.5, 0.3))
    assert r.final_error_m[0] == pytest.approx(math.sqrt(0.1**2 + 0.2**2 + 81))
    assert r.final_error_m[1] == pytest.approx(math.hypot(0.5, 0.3))


def test_short_record_has_no_window_and_json_nulls():
    t = np.arange(0, 5, 0.01)
    r = table_one(
        t, np.zeros(t.size), np.zeros((t.size, 3)), np.zeros((t.size, 3)), [0, 0, 0], [0, 0, 0]
    )
    assert all(math.isnan(v) for v in r.e_xi1)
    assert r.to_json()["e_xi1"] == [None, None, None]


def test_separate_swing_timebase_and_shape_errors():
    ts = np.arange(0, 20, 0.005)
    theta = np.radians(np.where(ts < 3.0, 8.0, 1.0))
    r = table_one(
        T, theta, np.zeros((T.size, 3)), np.zeros((T.size, 3)), [0] * 3, [0] * 3, swing_t=ts
    )
    assert r.t_s == pytest.approx(3.0)
    with pytest.raises(ValueError):
        table_one(T, theta, np.zeros((T.size, 3)), np.zeros((T.size, 3)), [0] * 3, [0] * 3)


def test_format_table_lists_rows():
    t = np.arange(0, 20, 0.01)
    r = table_one(
        t, np.zeros(t.size), np.zeros((t.size, 3)), np.zeros((t.size, 3)), [0] * 3, [0] * 3
    )
    text = format_table({"a": r, "b": r})
    assert text.count("\n") == 3 and "a " in text and "0.00" in text


def test_arrival_needs_both_positions_and_the_swing_settled_from_then_on():
    from groundstation.core.metrics import arrival_time

    t = np.arange(0, 10.0, 0.01)
    xi = np.zeros((t.size, 3))
    xi[:, 0] = np.where(t < 4.0, 1.0, 0.04)  # within 5 cm from 4 s
    theta = np.radians(np.where(t < 6.0, 3.0, 1.0))  # within 2 deg from 6 s
    assert arrival_time(t, theta, xi, np.zeros_like(xi), [0, 0, 0], [0, 0, 0]) == pytest.approx(6.0)
    late = xi.copy()
    late[-1, 0] = 0.2  # leaves the tolerance at the end: not arrived
    assert arrival_time(t, theta, late, xi, [0, 0, 0], [0, 0, 0]) is None
    assert arrival_time(t, np.zeros(t.size), np.zeros_like(xi), xi * 0, [0, 0, 0], [0, 0, 0]) == 0.0


def test_flight_metrics_on_synthetic_signals():
    from groundstation.core.metrics import flight_metrics

    t = np.arange(0, 10.0, 0.01)
    theta = np.radians(np.where((t > 1.0) & (t < 2.5), 6.0, 0.5))  # 1.5 s above 5 deg
    xi1 = np.zeros((t.size, 3))
    xi2 = np.ones((t.size, 3))
    xi_d = np.tile([0.0, 0.0, 0.03, 1.0, 1.0, 1.04], (t.size, 1))  # 3 cm and 4 cm off
    u = np.tile([0.0, 0.0, 18.0, 0.0, 0.0, 18.0], (t.size, 1))
    u[t < 1.0, 0] = 2.0  # 2 N more for the first second
    m = flight_metrics(
        t,
        theta,
        xi1,
        xi2,
        [0, 0, 0],
        [1, 1, 1],
        xi_d,
        cable_tensions=np.column_stack([np.full(t.size, 2.0), np.linspace(3, 1.5, t.size)]),
        tilt_deg=np.full((t.size, 2), 4.0),
        thrust=np.full((t.size, 2), 0.52),
        thrust_vectors=u,
    )
    assert m.time_above_5_deg_s == pytest.approx(1.49, abs=0.02)
    assert m.rms_tracking_m == pytest.approx((0.03, 0.04))
    assert m.min_tension_n == pytest.approx(1.5)
    assert m.peak_tilt_deg == 4.0 and m.peak_thrust == 0.52
    assert m.control_effort_n == pytest.approx(2.0 * math.sqrt(0.1), rel=1e-3)
    assert m.arrival_s == pytest.approx(2.5)
    assert m.to_json()["arrival_s"] == pytest.approx(2.5)
