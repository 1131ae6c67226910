"""Control loop: deadline schedule, input freshness, limits, policy, one tick end to end (fakes)."""

from __future__ import annotations

import asyncio
import json
import math
import statistics
import time
from dataclasses import dataclass, field

import numpy as np
import pytest

from groundstation.core.controllers.base import ControlOutput
from groundstation.core.setpoint import SetpointLimits, ThrustModel
from groundstation.flight.config import LimitsConfig, PolicyAction, PolicyConfig
from groundstation.flight.judgement import PolicyTracker, check_limits, judge_inputs
from groundstation.flight.loop import ControlLoop
from groundstation.flight.schedule import (
    DeadlineSchedule,
    TickTiming,
    aligned_start,
    arrival_phase,
    sleep_until,
)
from groundstation.flight.swing_link import SwingReading
from groundstation.flight.vehicle_link import AttitudeSample, StateSample
from groundstation.flightlog.encoding import encode_message
from swing_sensor.payload import SwingSample

pytestmark = pytest.mark.timeout(60)


# ------------------------------------------------------------------------------ schedule


def test_schedule_is_anchored_and_counts_missed_deadlines():
    s = DeadlineSchedule(0.01, t0=100.0)
    assert s.tick(100.0002).missed == 0
    assert s.next_deadline == pytest.approx(100.01)
    # Woke 35 ms late for deadline 100.01: deadlines 100.01, .02, .03 are lost, .04 is served.
    late = s.tick(100.045)
    assert late.missed == 3 and late.tick == 4
    assert late.deadline == pytest.approx(100.04)
    assert s.next_deadline == pytest.approx(100.05)  # no drift: still on the t0 + k*period grid
    assert s.missed_total == 3
    for k in range(5, 1000):
        s.tick(100.0 + k * 0.01 + 0.0003)
    assert s.next_deadline == pytest.approx(100.0 + 1000 * 0.01)
    assert s.missed_total == 3
    with pytest.raises(ValueError):
        DeadlineSchedule(0.0, 0.0)


def test_sleep_until_wakes_close_to_deadline():
    async def main():
        lateness = []
        t = time.monotonic() + 0.01
        for _ in range(60):
            wake = await sleep_until(t)
            lateness.append(wake - t)
            t += 0.005
        return lateness

    lateness = asyncio.run(main())
    assert min(lateness) >= 0.0  # never early
    # Loose bound on a busy 2-core machine; the benchmark measures the real figure.
    assert statistics.median(lateness) < 0.002


# ------------------------------------------------------------------------------ judgement


def test_judge_inputs_ages_stale_and_missing():
    j = judge_inputs(
        10.0,
        {"telemetry1": 9.99, "telemetry2": 9.9, "swing": None},
        {"telemetry1": 0.05, "telemetry2": 0.05, "swing": 0.05},
    )
    assert j.ages["telemetry1"] == pytest.approx(0.01)
    assert j.ages["telemetry2"] == pytest.approx(0.1)
    assert math.isinf(j.ages["swing"])
    assert j.stale == ("telemetry2", "swing") and j.missing == ("swing",)


def test_check_limits_names_each_breach():
    lim = LimitsConfig(
        geofence_min=(-1, -1, 0), geofence_max=(1, 1, 2), max_tilt_deg=20, max_swing_deg=10
    )
    level = np.array([1.0, 0, 0, 0])
    assert check_limits((np.zeros(3) + 0.5, np.zeros(3) + 0.5), (level, level), 0.0, lim) == []
    tilted = np.array([math.cos(math.radians(15)), math.sin(math.radians(15)), 0, 0])  # 30 deg roll
    reasons = check_limits(
        (np.array([0, 0, 2.5]), np.zeros(3) + 0.5), (level, tilted), math.radians(-12), lim
    )
    assert len(reasons) == 3
    assert "geofence: quadrotor 1" in reasons[0]
    assert "quadrotor 2 tilted 30.0" in reasons[1]
    assert "max swing" in reasons[2]


def test_policy_waits_for_grace_then_most_severe_wins():
    pt = PolicyTracker(PolicyConfig(stale_swing="hover", saturation="abort", stale_grace_s=0.2))
    kw = {"stale_telemetry_since": None, "saturated": False, "stall_s": 0.0}
    # The swing sample went stale at t = 0 (sample time + limit).
    assert pt.decide(0.0, stale_swing_since=0.0, **kw).action == "continue"
    assert pt.decide(0.15, stale_swing_since=0.0, **kw).action == "continue"
    d = pt.decide(0.21, stale_swing_since=0.0, **kw)
    assert (d.action, d.reason) == ("hover", "stale swing sensor")
    # A fresh sample resets the grace.
    assert pt.decide(0.3, stale_swing_since=None, **kw).action == "continue"
    assert pt.decide(0.4, stale_swing_since=0.35, **kw).action == "continue"
    # A newer sample that is stale too does not restart the grace.
    assert pt.decide(0.56, stale_swing_since=0.5, **kw).action == "hover"
    # A stall acts at once; limits too; abort beats hover.
    d = pt.decide(
        0.6, stale_swing_since=None, stale_telemetry_since=None, saturated=False, stall_s=0.3
    )
    assert d.action == "continue"  # missed_deadline defaults to continue
    d = pt.decide(
        0.6,
        stale_swing_since=None,
        stale_telemetry_since=None,
        saturated=False,
        stall_s=0.0,
        limit_reasons=["max swing"],
    )
    assert (d.action, d.reason) == ("abort", "max swing")
    assert d.action is PolicyAction.ABORT  # an enum that reads as the same word


def test_stall_is_measured_from_the_deadline_pending_before_the_skip():
    s = DeadlineSchedule(0.01, t0=100.0)
    s.tick(100.0)
    # Stopped for 0.5 s: the tick skips to the deadline just before the wake-up.
    late = s.tick(100.51)
    assert late.missed == 50 and late.lateness == pytest.approx(0.0, abs=1e-9)
    assert late.stall_s == pytest.approx(0.5)
    assert s.tick(100.5205).stall_s == pytest.approx(0.0005)


def test_stall_longer_than_grace_calls_the_missed_deadline_policy():
    now = time.monotonic()
    loop, v, records = _loop(now, policy=PolicyConfig(missed_deadline="hover"))
    s = DeadlineSchedule(0.01, t0=now - 0.5)
    timing = s.tick(now)  # 0.5 s after the pending deadline, under a period after the skip
    assert timing.lateness < 0.01
    r = loop.step(timing)
    assert r.decision.action == "hover" and "stalled 0.500" in r.decision.reason
    assert r.sent_at is None and [len(x.sent) for x in v] == [0, 0]
    assert loop.stats.max_lateness_s == pytest.approx(0.5)
    timing_msg = [m for t, m in records if t == "/control/timing"][-1]
    assert timing_msg["stall_s"] == pytest.approx(0.5) and timing_msg["missed"] == 50


def test_stale_inputs_after_a_stall_do_not_fly_for_another_grace():
    now = time.monotonic()
    # Telemetry 2 s old (the process was stopped): stale since 1.95 s ago, far past the grace.
    loop, v, _ = _loop(now, telemetry_age=2.0)
    r = loop.step(_timing(now))
    assert (r.decision.action, r.decision.reason) == ("hover", "stale telemetry")
    assert [len(x.sent) for x in v] == [0, 0]


# ------------------------------------------------------------------------------ one tick


@dataclass
class FakeVehicle:
    state: StateSample | None
    attitude: AttitudeSample | None
    arrivals: list[float] = field(default_factory=list)

    def __post_init__(self):
        self.sent: list[tuple[np.ndarray, float]] = []

    def send_attitude_target(self, q, thrust, stamp_s=0.0):
        self.sent.append((np.asarray(q), thrust))
        return time.monotonic()


@dataclass
class FakeSwing:
    latest: SwingReading | None
    latest_ok: SwingReading | None
    arrivals: list[float] = field(default_factory=list)


class HoverController:
    """Pushes each vehicle straight up with a fixed force: checks the plumbing, not control."""

    name = "fake"

    def __init__(self):
        self.seen = []

    def reset(self):
        self.seen.clear()

    def set_reference(self, reference):
        self.reference = reference

    def step(self, t, state):
        self.seen.append((t, state))
        return ControlOutput(
            np.array([0.0, 0.0, 20.0, 0.0, 0.0, 20.0]), {"G_t": np.ones(6), "x": 1}
        )


def _loop(now, *, swing_age=0.0, telemetry_age=0.0, policy=None):
    level = np.array([1.0, 0.0, 0.0, 0.0])
    v = [
        FakeVehicle(
            StateSample(np.array([0.0, -0.75, 1.5 + i]), np.zeros(3), now - telemetry_age),
            AttitudeSample(level, now),
        )
        for i in range(2)
    ]
    v[1].state = StateSample(np.array([0.0, 0.75, 1.5]), np.zeros(3), now - telemetry_age)
    sample = SwingSample(t=time.time(), seq=1, swing_angle=0.05, swing_rate=-0.1, quality="ok")
    reading = SwingReading(sample, now - swing_age)
    swing = FakeSwing(reading, reading)
    records = []
    loop = ControlLoop(
        v,
        swing,
        HoverController(),
        thrust_models=(ThrustModel(40.0, 0.0), ThrustModel(40.0, 0.0)),
        setpoint_limits=(SetpointLimits(), SetpointLimits()),
        yaw_enu=(0.0, math.pi / 2),
        limits=LimitsConfig(),
        policy=policy or PolicyConfig(),
        record=lambda topic, msg: records.append((topic, msg)),
    )
    loop.set_target([1, 0, 2], [1, 1.5, 2])
    return loop, v, records


def _timing(now, lateness=0.0):
    return TickTiming(
        tick=1, deadline=now - lateness, wake=now, lateness=lateness, missed=0, period=0.01
    )


def test_tick_sends_one_setpoint_per_vehicle_and_records_every_channel():
    now = time.monotonic()
    loop, v, records = _loop(now)
    r = loop.step(_timing(now))
    assert r.decision.action == "continue"
    assert [len(x.sent) for x in v] == [1, 1]
    q, thrust = v[0].sent[0]
    assert thrust == pytest.approx(0.5)  # 20 N of a linear 40 N curve
    # The link gets ENU/FLU (it converts at the MAVLink edge): straight up at yaw 0 is level.
    np.testing.assert_allclose(q, [1, 0, 0, 0], atol=1e-9)
    state = loop.controller.seen[0][1]
    assert state.swing_angle == pytest.approx(0.05) and state.swing_rate == pytest.approx(-0.1)
    topics = [t for t, _ in records]
    assert topics == ["/control/input", "/control/output", "/control/timing"]
    # As the recorder writes them (numpy converted, NaN -> null).
    enc = {t: json.loads(encode_message(t, m)) for t, m in records}
    out = enc["/control/output"]
    assert out["G_t"] == [1.0] * 6 and out["internals"] == {"x": 1}
    assert [sp["vehicle"] for sp in out["setpoints"]] == [1, 2]
    assert enc["/control/input"]["xi1_d"] == [1.0, 0.0, 2.0]
    assert enc["/control/timing"]["missed_deadlines"] == 0
    assert 0 <= r.latency_s < 0.05


def test_stale_telemetry_becomes_hover_after_grace_and_nothing_is_sent():
    now = time.monotonic()
    loop, v, records = _loop(now, telemetry_age=0.1)
    # Stale since 50 ms ago: still within the grace, so it flies (and counts).
    assert loop.step(_timing(now)).decision.action == "continue"
    assert loop.stats.stale["telemetry1"] == 1
    r = loop.step(_timing(now + 0.16))
    assert (r.decision.action, r.decision.reason) == ("hover", "stale telemetry")
    assert r.sent_at is None and [len(x.sent) for x in v] == [1, 1]


def test_breached_swing_limit_aborts_at_once():
    now = time.monotonic()
    loop, v, _ = _loop(now)
    loop.swing.latest = loop.swing.latest_ok = SwingReading(
        SwingSample(
            t=time.time(), seq=2, swing_angle=math.radians(60), swing_rate=0.0, quality="ok"
        ),
        now,
    )
    r = loop.step(_timing(now))
    assert r.decision.action == "abort" and "max swing" in r.decision.reason
    assert [len(x.sent) for x in v] == [0, 0]


def test_run_ticks_at_rate_until_told():
    now = time.monotonic()
    loop, v, _ = _loop(now)
    loop.limits = LimitsConfig(telemetry_max_age_s=10.0, swing_max_age_s=10.0)

    async def main():
        return await loop.run(duration_s=0.25)

    asyncio.run(main())
    n = len(v[0].sent)
    assert 20 <= n <= 27  # 100 Hz for 0.25 s
    assert loop.stats.ticks == n


def test_aligned_start_puts_ticks_just_after_the_inputs_arrive():
    rng = np.random.default_rng(7)
    period = 0.01
    # Telemetry arrives at phase 3 ms (+-0.1 ms), the swing at phase 9.5 ms, both at 100 Hz.
    tel = [100.0 + k * period + 0.003 + rng.normal(0, 1e-4) for k in range(40)]
    swing = [100.0 + k * period + 0.0095 + rng.normal(0, 1e-4) for k in range(40)]
    earliest = 101.0004
    t0 = aligned_start(earliest, period, [tel, tel, swing])
    assert earliest <= t0 < earliest + period
    # Two inputs at 3 ms outweigh one at 9.5 ms: just after 3 ms (margin plus spread).
    assert 0.0032 < (t0 % period) < 0.0040
    # The phase wraps around the period boundary correctly.
    wrap = [100.0 + k * period + 0.0099 + rng.normal(0, 2e-4) for k in range(40)]
    phase, spread = arrival_phase(wrap, period)
    assert (
        min(abs(phase - 0.0099), abs(phase - 0.0099 + period), abs(phase + period - 0.0099)) < 2e-4
    )
    assert spread < 5e-4
    # Inputs at another rate, too few samples, or no phase: the schedule starts at `earliest`.
    assert arrival_phase([100.0 + k * 0.004 for k in range(40)], period) is None
    assert arrival_phase(tel[:5], period) is None
    assert aligned_start(earliest, period, [[], rng.uniform(100, 101, 40).tolist()]) == earliest


def test_loop_follows_the_inputs_phase_in_small_steps():
    now = time.monotonic()
    loop, v, _ = _loop(now)
    period = loop.period
    s = DeadlineSchedule(period, t0=50.0)
    for k in range(5):
        s.tick(50.0 + k * period)
    # Inputs arrive at phase 4 ms of the grid: the schedule should move 4 ms + margin later.
    arrivals = [50.0 + k * period + 0.004 for k in range(-40, 0)]
    for x in v:
        x.arrivals = arrivals
    loop.swing.arrivals = []
    err = loop.phase_error(s)
    assert 0.0042 < err < 0.0046
    # Already aligned: inside the dead band, nothing to do.
    s.shift(err)
    assert loop.phase_error(s) == 0.0
    assert s.next_deadline == pytest.approx(50.0 + 5 * period + err)


def test_stale_swing_feeds_zero_rate_and_degraded_samples_count_as_stale():
    now = time.monotonic()
    loop, v, records = _loop(now, swing_age=0.1, policy=PolicyConfig(stale_swing="continue"))
    r = loop.step(_timing(now))
    assert r.decision.action == "continue"
    # Stale: the last angle, but a zero rate (never a frozen nonzero rate).
    assert r.state.swing_angle == pytest.approx(0.05) and r.state.swing_rate == 0.0
    # Fresh but degraded samples: not fed as fresh; the last ok sample's age counts.
    ok = loop.swing.latest_ok
    loop.swing.latest = SwingReading(
        SwingSample(t=time.time(), seq=9, swing_angle=0.3, swing_rate=2.0, quality="degraded"),
        now + 0.01,
    )
    r = loop.step(_timing(now + 0.01))
    assert loop.stats.last_ages["swing"] == pytest.approx(0.11)
    assert r.state.swing_angle == pytest.approx(ok.sample.swing_angle) and r.state.swing_rate == 0
    assert loop.stats.swing_not_ok == 1 and loop.stats.stale["swing"] == 2
    # A fresh ok sample flies its own rate again.
    loop.swing.latest = loop.swing.latest_ok = SwingReading(
        SwingSample(t=time.time(), seq=10, swing_angle=0.1, swing_rate=-0.2, quality="ok"),
        now + 0.02,
    )
    r = loop.step(_timing(now + 0.02))
    assert r.state.swing_rate == pytest.approx(-0.2)


def test_stale_swing_hovers_by_default_after_the_grace():
    now = time.monotonic()
    loop, v, _ = _loop(now, swing_age=0.3)
    r = loop.step(_timing(now))
    assert (r.decision.action, r.decision.reason) == ("hover", "stale swing sensor")


def test_controller_dt_after_missed_deadlines_is_counted_and_recorded():
    now = time.monotonic()
    loop, v, records = _loop(now, policy=PolicyConfig(stale_grace_s=1.0))
    loop.restart_clock(now)
    s = DeadlineSchedule(0.01, t0=now)
    loop.step(s.tick(now))
    timing = s.tick(now + 0.0805)  # 7 deadlines lost
    loop.step(timing)
    assert timing.missed == 7 and loop.stats.long_dt_ticks == 1
    msg = [m for t, m in records if t == "/control/timing"][-1]
    assert msg["controller_dt_s"] == pytest.approx(0.0805)


def test_restart_hands_the_loop_to_a_fresh_controller_already_following_its_reference():
    from groundstation.core.references import Hold

    now = time.monotonic()
    loop, _v, records = _loop(now)
    old = loop.controller
    loop.step(_timing(now))
    fresh = HoverController()
    ref = Hold([2, 0, 2], [2, 1.5, 2])
    fresh.set_reference(ref)
    calls = []
    fresh.set_reference = calls.append  # the loop must not set it again (designs are slow)
    t0 = loop.restart(now + 0.01, controller=fresh, reference=ref)
    assert t0 == now + 0.01 and loop.controller is fresh and loop.reference is ref
    assert calls == [] and old.seen  # the old one is left as it was, not reset
    np.testing.assert_allclose(loop.target[0], [2, 0, 2])
    loop.step(_timing(now + 0.02))
    assert [round(t, 9) for t, _ in fresh.seen] == [0.01]  # controller time restarts at 0
    assert records[-3][1]["xi1_d"].tolist() == [2.0, 0.0, 2.0]
    with pytest.raises(ValueError, match="needs the reference"):
        loop.restart(controller=HoverController())
    # Without a controller: the loop's own is reset and given the reference.
    loop.restart(reference=Hold([3, 0, 2], [3, 1.5, 2]))
    assert loop.controller is fresh and fresh.seen == [] and calls[-1].end_time == 0.0
