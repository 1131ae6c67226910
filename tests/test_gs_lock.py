"""Ticks locked to the inputs and inputs predicted to the tick (groundstation.flight.lock)."""

from __future__ import annotations

import asyncio
import json
import math
import time
from dataclasses import dataclass, field

import numpy as np
import pytest

from groundstation.core.controllers.base import ControlOutput
from groundstation.core.setpoint import SetpointLimits, ThrustModel
from groundstation.errors import MissionError
from groundstation.flight.config import LimitsConfig, PolicyConfig
from groundstation.flight.lock import InputLock, predict_inputs
from groundstation.flight.loop import ControlLoop
from groundstation.flight.schedule import TickTiming
from groundstation.flight.swing_link import SwingReading
from groundstation.flight.vehicle_link import AttitudeSample, StateSample
from groundstation.flightlog.encoding import encode_message
from groundstation.missions import load_mission
from swing_sensor.payload import SwingSample
from twinlift.tables import dump_toml


@dataclass
class Source:
    arrivals: list[float] = field(default_factory=list)


# ------------------------------------------------------------------------------ prediction


def test_positions_follow_the_velocities_and_theta_its_rate():
    p = predict_inputs(
        10.0,
        ((np.zeros(3), np.array([1.0, 0.0, -2.0]), 9.99), (np.ones(3), np.zeros(3), 9.995)),
        (0.1, 0.5, 9.98),
        max_s=0.05,
        fresh=(True, True, True),
    )
    np.testing.assert_allclose(p.positions[0], [0.01, 0.0, -0.02])
    np.testing.assert_allclose(p.positions[1], [1.0, 1.0, 1.0])
    assert p.swing_angle == pytest.approx(0.1 + 0.5 * 0.02)
    assert p.amounts == pytest.approx({"telemetry1": 0.01, "telemetry2": 0.005, "swing": 0.02})


def test_stale_inputs_are_not_predicted_and_predictions_are_capped():
    p = predict_inputs(
        10.0,
        ((np.zeros(3), np.ones(3), 9.0), (np.zeros(3), np.ones(3), 9.9)),
        (0.1, 0.5, 9.0),
        max_s=0.05,
        fresh=(False, True, False),
    )
    np.testing.assert_allclose(p.positions[0], 0.0)
    np.testing.assert_allclose(p.positions[1], 0.05)  # 0.1 s old, at most 0.05 s predicted
    assert p.swing_angle == 0.1
    assert p.amounts == {"telemetry1": 0.0, "telemetry2": 0.05, "swing": 0.0}


# ------------------------------------------------------------------------------ the lock


def test_a_locked_tick_wakes_on_the_arrival_not_the_deadline():
    v1, v2, sw = Source(), Source(), Source()
    lock = InputLock("telemetry", (v1, v2, sw))
    notify = lock.notifier()

    async def main():
        since = time.monotonic()
        deadline = since + 30.0
        loop = asyncio.get_running_loop()

        def arrive(src):
            src.arrivals.append(time.monotonic())
            notify()

        loop.call_soon(arrive, v1)  # one vehicle is not enough
        loop.call_later(0.02, arrive, v2)
        locked = await lock.wait(since, deadline, time.monotonic)
        return locked, time.monotonic() < deadline, v2.arrivals[0] <= time.monotonic()

    assert asyncio.run(main()) == (True, True, True)


def test_a_late_input_leaves_the_tick_to_its_deadline():
    v1, v2, sw = Source(), Source([0.0]), Source()
    lock = InputLock("all", (v1, v2, sw))

    async def main():
        deadline = time.monotonic() + 0.02
        locked = await lock.wait(0.5, deadline, time.monotonic)
        return locked, time.monotonic() >= deadline

    assert asyncio.run(main()) == (False, True)


def test_unknown_lock_is_refused():
    with pytest.raises(ValueError, match="lock must be one of"):
        InputLock("vehicle3", (Source(), Source(), Source()))


# ------------------------------------------------------------------------------ in the loop


@dataclass
class FakeVehicle:
    state: StateSample
    attitude: AttitudeSample
    arrivals: list[float] = field(default_factory=list)
    on_sample: object = None

    def send_attitude_target(self, q, thrust, stamp_s=0.0):
        return time.monotonic()


@dataclass
class FakeSwing:
    latest: SwingReading
    latest_ok: SwingReading
    arrivals: list[float] = field(default_factory=list)
    on_sample: object = None


class Recorder:
    name = "fake"

    def __init__(self):
        self.seen = []

    def reset(self):
        pass

    def set_reference(self, reference):
        pass

    def step(self, t, state):
        self.seen.append(state)
        return ControlOutput(np.array([0.0, 0.0, 20.0, 0.0, 0.0, 20.0]), {})


def _loop(now, **kw):
    level = np.array([1.0, 0.0, 0.0, 0.0])
    vel = np.array([0.5, 0.0, 0.0])
    v = [
        FakeVehicle(
            StateSample(np.array([0.0, y, 1.5]), vel, now - 0.004), AttitudeSample(level, now)
        )
        for y in (-0.75, 0.75)
    ]
    sample = SwingSample(t=time.time(), seq=1, swing_angle=0.05, swing_rate=-0.1, quality="ok")
    reading = SwingReading(sample, now - 0.008)
    records = []
    loop = ControlLoop(
        v,
        FakeSwing(reading, reading),
        Recorder(),
        thrust_models=(ThrustModel(40.0, 0.0), ThrustModel(40.0, 0.0)),
        setpoint_limits=(SetpointLimits(), SetpointLimits()),
        yaw_enu=(0.0, math.pi / 2),
        limits=LimitsConfig(),
        policy=PolicyConfig(),
        record=lambda topic, msg: records.append((topic, msg)),
        **kw,
    )
    loop.set_target([0, -0.75, 1.5], [0, 0.75, 1.5])
    return loop, v, records


def test_the_tick_feeds_inputs_predicted_to_its_time_and_logs_by_how_much():
    now = time.monotonic()
    loop, _, records = _loop(now, predict=True)
    loop.step(TickTiming(1, now, now, 0.0, 0, 0.01))
    state = loop.controller.seen[0]
    np.testing.assert_allclose(state.xi1, [0.5 * 0.004, -0.75, 1.5])
    assert state.swing_angle == pytest.approx(0.05 - 0.1 * 0.008)
    timing = json.loads(encode_message("/control/timing", records[-1][1]))
    assert timing["prediction_s"] == pytest.approx(
        {"telemetry1": 0.004, "telemetry2": 0.004, "swing": 0.008}
    )
    assert timing["locked"] is None  # not locked


def test_without_prediction_the_samples_go_in_as_they_are():
    now = time.monotonic()
    loop, _, records = _loop(now)
    loop.step(TickTiming(1, now, now, 0.0, 0, 0.01))
    np.testing.assert_allclose(loop.controller.seen[0].xi1, [0.0, -0.75, 1.5])
    assert records[-1][1]["prediction_s"] is None


def test_a_locked_loop_hooks_into_the_links_and_runs_on_their_samples():
    now = time.monotonic()
    loop, v, records = _loop(now, lock="telemetry")
    assert all(x.on_sample is not None for x in v)

    async def main():
        aio = asyncio.get_running_loop()
        done = []

        def publish():
            # Both vehicles' samples of one period, then the next period's in 10 ms.
            t = time.monotonic()
            for x in v:
                x.state = StateSample(x.state.position, x.state.velocity, t)
                x.arrivals.append(t)
                x.on_sample()
            if not done:
                aio.call_later(0.01, publish)

        aio.call_soon(publish)
        try:
            return await loop.run(until=lambda r: r.timing.tick >= 20)
        finally:
            done.append(True)

    asyncio.run(main())
    timing = [m for t, m in records if t == "/control/timing"]
    assert loop.stats.locked_ticks + loop.stats.deadline_ticks == len(timing)
    assert loop.stats.locked_ticks >= 1
    assert {m["locked"] for m in timing} <= {True, False}


def test_lock_and_predict_are_mission_settings(tmp_path):
    base = load_mission("indoor")
    assert (base.control.lock, base.control.predict) == ("telemetry", True)
    raw = json.loads(json.dumps(base.raw))
    raw["control"].update({"lock": "swing", "predict": False})
    path = tmp_path / "m.toml"
    path.write_text(dump_toml(raw))
    m = load_mission(path)
    assert (m.control.lock, m.control.predict) == ("swing", False)
    raw["control"]["lock"] = "vehicle3"
    path.write_text(dump_toml(raw))
    with pytest.raises(MissionError, match="lock"):
        load_mission(path)
