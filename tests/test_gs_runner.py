"""The flight's parts against fake links (no MAVLink, no processes): preflight, phases, log, wiring.

Each part is driven through its public seam: :class:`Preflight` over fake vehicles,
:class:`PhaseSequencer` with a fake loop (``make_loop``) that moves each vehicle
onto the target it is given, so what is tested is the sequencing (which targets,
in which phases, what preflight refuses); :class:`LogPump` over recording sinks;
and :class:`MissionRunner` whole, with fake links (``links=``) and a real log.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import socket
import time
from collections import deque
from collections.abc import AsyncIterator
from typing import Any

import numpy as np
import pytest

from groundstation.core.setpoint import ThrustModel
from groundstation.flight.config import FlightConfig, FlightSettings, LinksConfig
from groundstation.flight.errors import PreflightError
from groundstation.flight.logpump import LogPump
from groundstation.flight.phases import FlightState, Outcome, Phase
from groundstation.flight.preflight import CheckStatus, Preflight, PreflightReport
from groundstation.flight.runner import MissionRunner
from groundstation.flight.sequencer import PhaseSequencer
from groundstation.flight.swing_link import SwingReading
from groundstation.flight.vehicle_link import (
    AttitudeSample,
    LandedState,
    StateSample,
    StatusEvent,
    VehicleStatus,
)
from groundstation.flightlog import schema as logschema
from groundstation.flightlog.reader import read_log
from groundstation.flightlog.recorder import FlightRecorder
from groundstation.flightlog.replay import RERUN_TOLERANCE_N
from groundstation.flightlog.sink import LogClock
from groundstation.missions import load_mission
from swing_sensor.payload import SwingSample
from twinlift.px4 import FlightMode

pytestmark = pytest.mark.timeout(60)

LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
PARAMS = {"MPC_THR_HOVER": 0.5, "THR_MDL_FAC": 0.3, "COM_OF_LOSS_T": 0.5}


class FakeMessages:
    """A vehicle's STATUSTEXT and NAMED_VALUE_INT (as VehicleMessages), none unless put there."""

    def __init__(self) -> None:
        self.texts: deque = deque()
        self.named: deque = deque()
        self.last_texts: deque = deque(maxlen=8)
        self.last_trip_text_t: float | None = None


class FakeVehicle:
    """Heartbeat status plus a position the fake loop moves; commands act at once."""

    def __init__(self, index: int, position, *, landed: str, params: dict[str, float]) -> None:
        self.index = index
        self.system_id = index + 1
        self.messages = FakeMessages()
        self.implausible: deque = deque()
        self.status = VehicleStatus(
            connected=True,
            health_ok=True,
            landed_state=LandedState(landed),
            flight_mode=FlightMode.HOLD,
        )
        self.position = np.asarray(position, float)
        self.params = params
        self.takeoffs: list[float] = []
        self.origin_alt_m = 0.0
        self.takeoff_shortfall_m = 0.12  # the autopilot stops a little short of the target
        self.takeoff_offset = np.array([0.1, 0.0, 0.0])  # and drifts a little
        self.sent: list[tuple[np.ndarray, float]] = []
        self.arrivals: deque[float] = deque()
        self.state_history: deque[StateSample] = deque()
        self.attitude_history: deque[AttitudeSample] = deque()
        self.status_events: deque[StatusEvent] = deque()

    @property
    def state(self) -> StateSample:
        return StateSample(self.position.copy(), np.zeros(3), time.monotonic())

    @property
    def attitude(self) -> AttitudeSample:
        return AttitudeSample(LEVEL, time.monotonic())

    def send_attitude_target(self, q, thrust, stamp_s=0.0) -> float:
        self.sent.append((np.asarray(q), thrust))
        return time.monotonic()

    async def arm(self) -> None:
        self.status.armed = True

    async def disarm(self) -> None:
        self.status.armed = False

    async def takeoff(self, altitude_amsl_m: float) -> None:
        self.takeoffs.append(altitude_amsl_m)
        z = altitude_amsl_m - self.origin_alt_m - self.takeoff_shortfall_m
        self.position = self.position + self.takeoff_offset
        self.position[2] = z
        self.status.landed_state = LandedState.IN_AIR

    async def set_mode(self, mode: FlightMode) -> None:
        self.status.flight_mode = mode

    async def land(self) -> None:
        self.status.flight_mode = FlightMode.LAND
        self.status.landed_state = LandedState.ON_GROUND

    async def hold(self) -> None:
        self.status.flight_mode = FlightMode.HOLD

    async def get_param(self, name: str) -> float:
        return self.params[name]


class FakeSwing:
    """A calibrated swing sensor whose newest sample is always fresh (cargo at rest)."""

    calibrated = True
    secure = True
    disconnects = reconnects = bad_payloads = 0

    def health(self) -> dict[str, Any]:
        return {"counts": {}}

    def describe(self) -> str:
        return "fake broker"

    def __init__(self) -> None:
        self.quality_counts: dict[str, int] = {"ok": 1}
        self.arrivals: deque[float] = deque()
        self.history: deque[SwingReading] = deque()
        self.events: deque = deque()

    @property
    def latest(self) -> SwingReading:
        sample = SwingSample(t=time.time(), seq=1, swing_angle=0.0, swing_rate=0.0, quality="ok")
        return SwingReading(sample, time.monotonic())

    latest_ok = latest

    async def wait_live(self, timeout_s: float) -> None:
        return None


class FakeLoop:
    """Stands in for ControlLoop: records targets (with the phase) and moves the vehicles there."""

    def __init__(self, vehicles: list[FakeVehicle]) -> None:
        self.vehicles = vehicles
        self.targets: list[tuple[float, np.ndarray, np.ndarray, str]] = []
        self.phase = "idle"
        self.enforce_limits = True
        self.restarts = 0
        self.references: list[tuple[Any, str]] = []
        self.controllers: list[Any] = []

    def set_target(self, xi1, xi2) -> None:
        xi1, xi2 = np.asarray(xi1, float), np.asarray(xi2, float)
        self.targets.append((time.monotonic(), xi1, xi2, self.phase))
        self.vehicles[0].position, self.vehicles[1].position = xi1.copy(), xi2.copy()

    def set_reference(self, reference) -> None:
        """A reference: recorded, and the vehicles moved to where it ends."""
        self.references.append((reference, self.phase))
        end = reference.sample(reference.end_time)
        self.vehicles[0].position, self.vehicles[1].position = end.xi1_d, end.xi2_d

    def restart(self, t_mono=None, *, controller=None, reference=None) -> float:
        self.restarts += 1
        self.controllers.append(controller)
        if reference is not None:
            self.set_reference(reference)
        return time.monotonic() if t_mono is None else t_mono

    async def run(self, *, until=None, duration_s=None):
        while until is None or not until(None):
            await asyncio.sleep(0.005)
        return None


class Events:
    """An event log that keeps every event (``event(kind, **fields)``)."""

    def __init__(self, state: FlightState | None = None) -> None:
        self.state = state
        self.events: list[dict[str, Any]] = []

    def event(self, kind: str, **fields: Any) -> None:
        if self.state is not None:
            fields.setdefault("phase", self.state.phase)
        self.events.append({"event": kind, **fields})

    def of(self, kind: str) -> list[dict[str, Any]]:
        return [e for e in self.events if e["event"] == kind]


def _mission(*, on_ground: bool):
    m = load_mission("indoor")
    return dataclasses.replace(
        m, duration_s=0.1, start=dataclasses.replace(m.start, on_ground=on_ground)
    )


def _config(**fl) -> FlightConfig:
    settings = dict(
        takeoff="autopilot",
        hover_s=0.0,
        land=True,
        offboard_warmup_s=0.05,
        climb_speed_mps=4.0,
        takeoff_timeout_s=5.0,
        preflight_timeout_s=2.0,
    )
    settings.update(fl)
    return FlightConfig(links=LinksConfig(truth=""), flight=FlightSettings(**settings))


def _vehicles(m, *, on_ground: bool, params=None, landed=None, offset=(0.5, 0.0, 0.0)):
    x1, x2 = np.asarray(m.start.xi1, float), np.asarray(m.start.xi2, float)
    if on_ground:
        starts = [x1 * [1, 1, 0], x2 * [1, 1, 0]]
        state = "ON_GROUND"
    else:
        # In hover, off the start formation by ``offset``.
        starts = [x1 + offset, x2 + offset]
        state = "IN_AIR"
    landed = landed or (state, state)
    return [
        FakeVehicle(i, starts[i], landed=landed[i], params=dict(params or PARAMS)) for i in (0, 1)
    ]


def _flight(*, on_ground: bool, params=None, landed=None, **fl):
    """Preflight and sequencer of one flight over fakes; the fake loop moves the vehicles."""
    m = _mission(on_ground=on_ground)
    config = _config(**fl)
    vehicles = _vehicles(m, on_ground=on_ground, params=params, landed=landed)
    state = FlightState()
    events = Events(state)
    fake = FakeLoop(vehicles)
    pre = Preflight(m, config.flight, vehicles, FakeSwing(), events, lambda: state.stop_requested)
    seq = PhaseSequencer(m, config, vehicles, events, state, lambda _report: fake)
    return pre, seq, fake, state, events, vehicles, (m.start.xi1, m.start.xi2)


async def _fly(pre: Preflight, seq: PhaseSequencer) -> None:
    seq.enter(Phase.PREFLIGHT)
    await seq.fly(await pre.run())


def _max_step(fake: FakeLoop, phase: str) -> float:
    pts = [np.concatenate([a, b]) for _, a, b, ph in fake.targets if ph == phase]
    return max(float(np.max(np.abs(q - p))) for p, q in zip(pts, pts[1:], strict=False))


# ------------------------------------------------------------------------------ phases


def test_autopilot_takeoff_then_ramps_to_the_start_formation():
    pre, seq, fake, state, _, vehicles, (x1, x2) = _flight(on_ground=True, takeoff="autopilot")
    asyncio.run(asyncio.wait_for(_fly(pre, seq), 20))
    assert state.phases[:5] == ["preflight", "arm", "takeoff", "offboard", "transport"]
    # NAV_TAKEOFF to the formation's altitude (AMSL = z + origin 0).
    assert [v.takeoffs for v in vehicles] == [[pytest.approx(x1[2])], [pytest.approx(x2[2])]]
    offboard = [(a, b) for _, a, b, ph in fake.targets if ph == "offboard"]
    # Held where the takeoff left them, then ramped onto xi_0 before the transport.
    first = offboard[0]
    np.testing.assert_allclose(first[0][:2], x1[:2] + [0.1, 0.0])
    np.testing.assert_allclose(first[0][2], x1[2] - 0.12)
    np.testing.assert_allclose(offboard[-1][0], x1)
    np.testing.assert_allclose(offboard[-1][1], x2)
    assert state.phases[-2:] == ["land", "disarm"]
    assert fake.restarts == 1  # a fresh controller at the transport
    assert not any(v.status.armed for v in vehicles)


def test_hover_start_ramps_instead_of_jumping():
    pre, seq, fake, state, events, _, (x1, x2) = _flight(on_ground=False, climb_speed_mps=1.0)
    asyncio.run(asyncio.wait_for(_fly(pre, seq), 20))
    assert state.phases[:3] == ["preflight", "arm", "offboard"]
    offboard = [(a, b) for _, a, b, ph in fake.targets if ph == "offboard"]
    np.testing.assert_allclose(offboard[0][0], x1 + [0.5, 0, 0])  # starts where it is
    np.testing.assert_allclose(offboard[-1][0], x1)
    # 0.5 m at 1 m/s in steps of the 50 ms ramp tick: no step much larger than 5 cm.
    assert len(offboard) >= 5 and _max_step(fake, "offboard") < 0.12
    phases = [e["phase"] for e in events.of("phase")]
    assert phases == state.phases  # every phase entered is logged, in its own phase
    assert events.of("phase")[1]["previous_phase"] == "preflight"


def test_vehicle_leaving_offboard_ends_the_flight_holding():
    pre, seq, fake, state, events, vehicles, _ = _flight(on_ground=False, takeoff_timeout_s=5.0)

    async def main():
        async def failsafe():  # vehicle 2's autopilot takes over once offboard is reached
            while not all(v.status.in_offboard for v in vehicles):
                await asyncio.sleep(0.005)
            await asyncio.sleep(0.05)
            vehicles[1].status.flight_mode = FlightMode.HOLD

        task = asyncio.create_task(failsafe())
        from groundstation.flight.sequencer import StopFlight

        with pytest.raises(StopFlight) as stop:
            await _fly(pre, seq)
        await task
        await seq.end_safely(stop.value)
        return stop.value

    stop = asyncio.run(asyncio.wait_for(main(), 20))
    assert stop.kind == "hover" and stop.action == "hold"
    assert stop.reason == "vehicle 2 left OFFBOARD (now HOLD)"
    assert state.phases[-1] == "hover_hold"
    assert events.of("policy")[-1]["reason"] == stop.reason
    assert events.events[-1]["message"] == "HOLD commanded; modes now ['HOLD', 'HOLD']"


# ------------------------------------------------------------------------------ preflight


@pytest.mark.parametrize(
    ("on_ground", "landed", "words"),
    [
        (True, ("ON_GROUND", "IN_AIR"), "landed states differ"),
        (False, ("ON_GROUND", "ON_GROUND"), "start.on_ground = false"),
        (True, ("IN_AIR", "IN_AIR"), "start.on_ground = true"),
    ],
)
def test_preflight_refuses_inconsistent_landed_states(on_ground, landed, words):
    pre, *_ = _flight(on_ground=on_ground, landed=landed)
    with pytest.raises(PreflightError, match=words) as err:
        asyncio.run(pre.run())
    report = err.value.report
    assert report is pre.report and not report.passed
    failed = report.failure
    assert failed is not None and failed.key == "start" and words in failed.message
    assert failed.measured["landed_states"] == list(landed)
    # Checked before: passed with what they measured; after: not run.
    assert report.check("vehicle2.health").status is CheckStatus.PASSED
    assert report.check("telemetry").measured["xi1"] == pytest.approx(
        list(pre.vehicles[0].position)
    )
    assert report.check("cables").status is CheckStatus.NOT_RUN


def test_preflight_refuses_slow_offboard_loss_failsafe():
    pre, *_ = _flight(on_ground=False, params={**PARAMS, "COM_OF_LOSS_T": 2.0})
    with pytest.raises(PreflightError, match="vehicle 1: COM_OF_LOSS_T 2 s"):
        asyncio.run(pre.run())
    check = pre.report.check("vehicle1.offboard_loss")
    assert check.status is CheckStatus.FAILED and check.measured == {"COM_OF_LOSS_T": 2.0}


def test_preflight_report_lists_every_check_with_what_it_measured():
    pre, *_, events, _vehicles_, _ = _flight(on_ground=False)
    report = asyncio.run(pre.run())
    assert report.passed and report.failure is None
    statuses = {c.key: c.status for c in report.checks}
    # PARAMS' hover thrust is not the mission's model: flown, with a warning.
    assert statuses.pop("vehicle1.thrust_model") is CheckStatus.WARNING
    assert statuses.pop("vehicle2.thrust_model") is CheckStatus.WARNING
    assert set(statuses.values()) == {CheckStatus.PASSED}, report.to_json()
    assert report.on_ground is False
    cables = report.check("cables").measured
    assert cables["min_m"] < cables["distance_m"] < cables["max_m"]
    assert cables["distance_m"] == report.distance_m
    assert report.params["vehicle2"] == PARAMS
    doc = report.to_json()
    assert doc["passed"] and [c["key"] for c in doc["checks"]][:2] == [
        "vehicle1.health",
        "vehicle2.health",
    ]
    passed = events.events[-1]
    assert passed["message"] == "preflight passed"
    assert passed["details"] == {"distance_m": report.distance_m, "params": report.params}


def test_thrust_model_from_the_autopilot_replaces_a_wrong_mission_model():
    pre, *_, events, _v, _ = _flight(on_ground=False, params={**PARAMS, "MPC_THR_HOVER": 0.35})
    report = asyncio.run(pre.run())
    sysp = pre.mission.system
    want = ThrustModel.from_hover(0.35, sysp.m1 * sysp.g, 0.3)
    m1, _m2 = report.flown_models()
    assert m1.max_thrust_n == pytest.approx(want.max_thrust_n)
    # Hover thrust of the vehicle alone at MPC_THR_HOVER, as the emulator defines it.
    assert m1.thrust(0.35) == pytest.approx(sysp.m1 * sysp.g)
    warnings = [e for e in events.of("warning") if "thrust model" in e["message"]]
    assert len(warnings) == 2 and "autopilot" in warnings[0]["details"]
    assert report.check("vehicle1.thrust_model").status is CheckStatus.WARNING


def test_matching_thrust_model_keeps_the_missions():
    sysp = load_mission("indoor").system
    mission_model = load_mission("indoor").setpoint.thrust_models[0]
    hover = mission_model.command(sysp.m1 * sysp.g)
    pre, *_ = _flight(
        on_ground=False, params={**PARAMS, "MPC_THR_HOVER": hover, "THR_MDL_FAC": 0.3}
    )
    report = asyncio.run(pre.run())
    assert report.flown_models()[0] is pre.mission.setpoint.thrust_models[0]


def test_preflight_wait_ends_on_ctrl_c():
    pre, _seq, _fake, state, *_ = _flight(on_ground=False, preflight_timeout_s=30.0)
    pre.vehicles[1].status.health_ok = False  # would wait the whole 30 s

    async def main():
        asyncio.get_running_loop().call_later(0.2, state.request_stop, "operator stop (SIGINT)")
        t0 = time.monotonic()
        with pytest.raises(PreflightError, match="stopped: operator stop"):
            await pre.run()
        return time.monotonic() - t0

    assert asyncio.run(main()) < 2.0
    assert pre.report.failure.key == "vehicle2.health"


# ------------------------------------------------------------------------------ the log pump


class ListSink:
    """A sink that keeps what it is given; refuses messages marked bad."""

    def __init__(self) -> None:
        self.clock = LogClock.start()
        self.dropped = 0
        self.error = None
        self.written: list[tuple[str, int, dict]] = []

    def record(self, topic, log_time_ns, message) -> None:
        if message.get("bad"):
            raise TypeError("cannot encode")
        self.written.append((topic, log_time_ns, dict(message)))

    def event(self, event, log_time_ns=None, **fields) -> None:
        self.record("/mission/event", log_time_ns, {"event": event, **fields})

    def close(self, reason="normal") -> None:
        pass


def test_log_pump_survives_a_bad_message_and_stamps_receive_times():
    sink = ListSink()
    pump = LogPump(sink, phase=lambda: "transport")
    pump.record("/a", {"x": 1})
    pump.record("/b", {"bad": True})
    t = time.monotonic() - 0.5
    pump.record("/a", {"x": 2}, t_mono=t)
    pump.event("info", message="hello")
    assert [(topic, m) for topic, _, m in sink.written] == [
        ("/a", {"x": 1}),
        ("/a", {"x": 2}),
        ("/mission/event", {"event": "info", "message": "hello", "phase": "transport"}),
    ]
    assert sink.written[1][1] == sink.clock.log_time_ns(t)  # a sample's receive time
    assert pump.errors == {"/b": 1} and "cannot encode" in pump.last_error
    assert pump.health() == {
        "log_errors": {"/b": 1},
        "log_last_error": pump.last_error,
        "log_dropped": 0,
        "log_writer_error": None,
    }


def test_one_queue_and_one_drop_counter_in_front_of_the_writer(tmp_path):
    # The writer thread only writes once an hour here: its queue, bounded at 5, fills up.
    with FlightRecorder(tmp_path / "q.mcap", max_queued=5, flush_interval_s=3600) as rec:
        pump = LogPump(rec)
        for k in range(8):
            pump.record("/swing/sample", {"swing_angle": 0.0, "seq": k})
        assert pump.dropped == rec.dropped == 3 and pump.errors == {}
        assert pump.health()["log_dropped"] == 3
    log = read_log(tmp_path / "q.mcap")
    np.testing.assert_array_equal(log.topic("/swing/sample").field("seq"), np.arange(5))
    assert log.metadata["twinlift.end"]["dropped"] == "3"


def test_log_pump_drains_the_links_with_names_and_pairs_attitudes():
    m = _mission(on_ground=False)
    vehicles = _vehicles(m, on_ground=False)
    swing = FakeSwing()
    sink = ListSink()
    pump = LogPump(sink, phase=lambda: "offboard")
    v = vehicles[0]
    v.status.flight_mode = FlightMode.OFFBOARD
    q1, q2 = np.array([1.0, 0, 0, 0]), np.array([0.0, 1, 0, 0])
    v.attitude_history.extend([AttitudeSample(q1, 1.0), AttitudeSample(q2, 2.0)])
    v.state_history.extend(StateSample(np.full(3, t), np.zeros(3), t) for t in (1.5, 2.5))
    v.status_events.append(StatusEvent(2.6, "flight_mode", "OFFBOARD"))
    swing.history.append(swing.latest)
    pump.attach(vehicles, swing)
    pump.drain()
    tel = [m for topic, _, m in sink.written if topic == "/vehicle1/telemetry"]
    assert [list(m["attitude"]) for m in tel] == [list(q1), list(q2)]
    assert tel[0]["flight_mode"] == "OFFBOARD" and tel[0]["landed_state"] == "IN_AIR"
    events = [m for topic, _, m in sink.written if topic == "/mission/event"]
    assert events == [
        {
            "event": "info",
            "message": "vehicle 1 flight_mode: OFFBOARD",
            "details": {"flight_mode": "OFFBOARD"},
            "phase": "offboard",
        }
    ]
    assert [t for t, _, _ in sink.written].count("/swing/sample") == 1
    assert not v.state_history and not swing.history  # drained


def test_dead_drainer_is_restarted_and_reported():
    sink = ListSink()
    pump = LogPump(sink)

    async def main():
        pump.start()
        pump._task.cancel()  # noqa: SLF001 - what a bug elsewhere could do to the task
        for _ in range(5):
            await asyncio.sleep(0)
        assert pump.running
        await pump.stop()
        assert not pump.running

    asyncio.run(main())
    assert pump.errors["drainer"] == 1
    faults = [m for _, _, m in sink.written if m.get("event") == "fault"]
    assert len(faults) == 1 and "log drainer ended (cancelled); restarted" in faults[0]["reason"]


# ------------------------------------------------------------------------------ the runner


def _fake_links(vehicles, swing):
    @contextlib.asynccontextmanager
    async def opener() -> AsyncIterator[tuple[list[FakeVehicle], FakeSwing]]:
        yield vehicles, swing

    return opener


def test_runner_flies_fake_links_and_logs_the_whole_flight(tmp_path):
    m = dataclasses.replace(_mission(on_ground=False), duration_s=0.3)
    # Hovering at the start formation: the real control loop flies them (they do not move).
    vehicles = _vehicles(m, on_ground=False, offset=(0.0, 0.0, 0.0))
    vehicles[0].state_history.append(StateSample(vehicles[0].position, np.zeros(3), 1.0))
    runner = MissionRunner(
        m,
        "pid",
        config=_config(),
        log_dir=tmp_path,
        view=False,
        links=_fake_links(vehicles, FakeSwing()),
    )
    result = asyncio.run(asyncio.wait_for(runner.run(), 30))
    assert result.outcome is Outcome.COMPLETED and result.ok, result.reason
    assert Phase.TRANSPORT == logschema.TRANSPORT_PHASE  # Table I starts where the runner says
    assert result.phases == [
        "preflight",
        "arm",
        "offboard",
        "transport",
        "hover",
        "land",
        "disarm",
    ]
    assert result.preflight is not None and result.preflight.passed
    assert result.stats.ticks > 10 and len(vehicles[0].sent) == len(vehicles[1].sent) > 10
    log = read_log(result.log_path)
    assert log.complete, log.note
    events = log.topic("/mission/event").messages
    assert [e["phase"] for e in events if e["event"] == "phase"] == result.phases
    end = events[-1]
    assert end["event"] == "end" and end["message"] == "completed"
    assert end["details"]["log_dropped"] == 0 and end["details"]["log_errors"] == {}
    assert end["details"]["swing_quality_counts"] == {"ok": 1}
    assert len(log.topic("/control/output")) == result.stats.ticks
    assert log.topic("/vehicle1/telemetry").messages[0]["flight_mode"] == "HOLD"
    assert log.info["controller"] == "pid" and '"truth": ""' in log.info["links"]


def test_runner_preflight_failure_is_logged_with_the_checklist(tmp_path):
    m = _mission(on_ground=False)
    vehicles = _vehicles(m, on_ground=False, params={**PARAMS, "COM_OF_LOSS_T": 2.0})
    runner = MissionRunner(
        m,
        "pid",
        config=_config(),
        log_dir=tmp_path,
        view=False,
        links=_fake_links(vehicles, FakeSwing()),
    )
    result = asyncio.run(asyncio.wait_for(runner.run(), 30))
    assert result.outcome is Outcome.PREFLIGHT_FAILED and not result.ok
    assert result.reason.startswith("vehicle 1: COM_OF_LOSS_T 2 s")
    assert result.preflight.failure.key == "vehicle1.offboard_loss"
    assert result.phases == ["preflight"] and not any(v.status.armed for v in vehicles)
    events = read_log(result.log_path).topic("/mission/event").messages
    assert any(
        e["event"] == "fault" and e["reason"] == f"preflight: {result.reason}" for e in events
    )
    assert events[-1]["message"] == f"preflight_failed: {result.reason}"


def test_busy_truth_port_is_a_preflight_failure_naming_the_key():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        m = load_mission("indoor")
        config = FlightConfig(links=LinksConfig(truth=f"udp://127.0.0.1:{port}"))
        runner = MissionRunner(m, "pid", config=config, log_dir=None, view=False)
        result = asyncio.run(runner.run())
    assert result.outcome == "preflight_failed"
    assert result.reason.startswith("links.truth") and str(port) in result.reason


def test_a_fresh_report_lists_every_check_not_run():
    report = PreflightReport()
    assert [c.status for c in report.checks] == [CheckStatus.NOT_RUN] * len(report.checks)
    assert not report.passed and report.flown_models() is None


# ------------------------------------------------------------------- the transport's reference


def _transport_flight(*, settle=(0.0, 0.0, 0.0), geofence_min=(-10.0, -10.0, -0.5), **kw):
    """A hover flight over fakes whose vehicles settle ``settle`` off every target."""
    from groundstation.flight.config import LimitsConfig
    from groundstation.flight.transport import TransportPlan

    pre, seq, fake, state, events, vehicles, start = _flight(on_ground=False)
    limits = LimitsConfig(geofence_min=geofence_min)
    config = dataclasses.replace(seq.config, limits=limits)
    plan = TransportPlan.for_flight(seq.mission, config, **kw)
    seq = PhaseSequencer(
        seq.mission, config, vehicles, events, state, lambda _r: fake, transport=plan
    )
    pre = Preflight(
        seq.mission, config.flight, vehicles, FakeSwing(), events, lambda: None, transport=plan
    )
    original = fake.set_target

    def settle_off(xi1, xi2):
        original(xi1, xi2)
        for v in vehicles:
            v.position = v.position + np.asarray(settle)

    fake.set_target = settle_off
    return pre, seq, fake, state, events, vehicles, start


def test_transport_flies_the_reference_planned_from_where_the_vehicles_are():
    settle = (0.03, -0.02, 0.01)  # within flight.waypoint_tolerance_m of the start
    pre, seq, fake, state, events, _v, (x1, x2) = _transport_flight(
        settle=settle, kind="smooth", controller="antiswing"
    )
    asyncio.run(asyncio.wait_for(_fly(pre, seq), 30))
    assert "transport" in state.phases
    # Preflight planned it from the mission's start and says what it measured.
    check = pre.report.check("reference")
    assert check.status is CheckStatus.PASSED and check.measured["kind"] == "smooth"
    assert check.measured["duration_s"] > 3.0
    # At the transport: a fresh controller following the reference planned from the
    # measured formation (not the mission's start), handed over with it at controller time 0.
    # (the loop started with a fresh controller holding where offboard began)
    held, *transport = [r for r, _phase in fake.references]
    assert type(held).__name__ == "Hold" and fake.controllers[0].name == "antiswing"
    (ref,) = transport
    assert ref.kind == "smooth"
    measured = np.concatenate([x1, x2]) + np.tile(settle, 2)
    np.testing.assert_allclose(ref.sample(0.0).xi_d, measured, atol=1e-12)
    # ... and held there while it was planned
    _, a, b, phase = fake.targets[-1]
    assert phase == "offboard" and np.concatenate([a, b]) == pytest.approx(measured)
    np.testing.assert_allclose(ref.sample(ref.end_time).xi_d[:3], seq.mission.target.xi1)
    fresh = fake.controllers[-1]
    assert fresh is not None and fresh.name == "antiswing" and fresh.reference is ref
    logged = next(e for e in events.of("phase") if e["phase"] == "transport")["reference"]
    assert logged["kind"] == "smooth" and logged["start"] == pytest.approx(list(measured))
    assert logged["description"] == ref.description and logged["duration_s"] == ref.end_time
    assert logged["parameters"]["max_swing_deg"] == 3.0
    assert logged["geofence"] == [[-10.0, -10.0, -0.5], [10.0, 10.0, 10.0]]


def test_a_reference_that_breaks_a_limit_is_refused_before_arming():
    # The target is 1.8 m up: a geofence whose maximum is below it refuses any reference.
    from groundstation.flight.config import LimitsConfig

    pre, seq, *_rest, vehicles, _s = _transport_flight(kind="smooth")
    limits = LimitsConfig(geofence_max=(10.0, 10.0, 1.7))
    plan = dataclasses.replace(pre.transport, geofence=(limits.geofence_min, limits.geofence_max))
    pre.transport = plan
    with pytest.raises(PreflightError, match="above the geofence maximum") as err:
        asyncio.run(pre.run())
    assert err.value.report.failure.key == "reference"
    assert "reference" in err.value.report.failure.message
    assert not any(v.status.armed for v in vehicles)


def test_a_reference_that_cannot_start_where_the_vehicles_are_ends_the_flight():
    # The mission's start is on the geofence's edge (x1 = -1.0): preflight's plan passes,
    # but the vehicles settle 5 cm outside it, so the transport's plan is refused.
    from groundstation.flight.sequencer import StopFlight

    pre, seq, fake, state, events, vehicles, _s = _transport_flight(
        settle=(-0.05, 0.0, 0.0), geofence_min=(-1.0, -10.0, -0.5), kind="smooth"
    )

    async def main():
        with pytest.raises(StopFlight) as stop:
            await _fly(pre, seq)
        await seq.end_safely(stop.value)
        return stop.value

    stop = asyncio.run(asyncio.wait_for(main(), 30))
    assert pre.report.check("reference").status is CheckStatus.PASSED
    assert stop.kind == "abort" and stop.action == "land"
    assert stop.reason.startswith("reference: ") and "below the geofence minimum" in stop.reason
    assert "transport" not in state.phases and state.phases[-1] == "abort"
    assert fake.references == [] and fake.restarts == 0


def test_step_flies_the_older_target_waypoints_as_holds():
    pre, seq, fake, state, events, _v, _s = _transport_flight()
    m = seq.mission
    wp = (np.asarray(m.start.xi1) + [0.5, 0, 0.1], np.asarray(m.start.xi2) + [0.5, 0, 0.1])
    mission = dataclasses.replace(m, target=dataclasses.replace(m.target, waypoints=(wp,)))
    seq.mission = pre.mission = mission
    seq.transport = pre.transport = dataclasses.replace(seq.transport, mission=mission)
    asyncio.run(asyncio.wait_for(_fly(pre, seq), 30))
    transport = [(a, b) for _, a, b, ph in fake.targets if ph == "transport"]
    np.testing.assert_allclose(transport[0][0], wp[0])
    np.testing.assert_allclose(transport[-1][0], m.target.xi1)
    assert [e["message"] for e in events.of("waypoint")] == ["waypoint 1"]
    assert fake.references[0][0].kind == "step"


def test_runner_log_of_an_antiswing_flight_reruns_exactly(tmp_path, capsys):
    """The re-run plans the logged reference again and reproduces every thrust vector."""
    from groundstation.flightlog.replay import logged_reference, rerun_controller

    m = dataclasses.replace(_mission(on_ground=False), duration_s=1.0)
    vehicles = _vehicles(m, on_ground=False, offset=(0.02, -0.01, 0.0))
    runner = MissionRunner(
        m,
        "antiswing",
        reference="smooth",
        config=_config(),
        log_dir=tmp_path,
        view=False,
        links=_fake_links(vehicles, FakeSwing()),
    )
    result = asyncio.run(asyncio.wait_for(runner.run(), 60))
    assert result.ok, result.reason
    assert result.reference == "smooth"
    log = read_log(result.log_path)
    assert log.info["reference"] == "smooth" and log.info["controller"] == "antiswing"
    ref = logged_reference(log)
    assert ref is not None and ref["start"] == pytest.approx(
        list(np.concatenate([vehicles[0].position, vehicles[1].position]))
    )
    outputs = log.topic("/control/output").messages
    transport = [o for o in outputs if o["mode"] == "lqr"]
    assert len(transport) == len(outputs) > 50
    assert all(o["degraded"] == "" and len(o["lead"]) == 6 for o in outputs)
    # The transport asks for a swing: the reference accelerates from t = 0.
    assert any(abs(o["theta_ref"]) > 1e-4 for o in outputs)
    r = rerun_controller(log)
    assert r.controller == "antiswing" and r.ticks == len(outputs)
    # designed in the flight's planner process: LAPACK's last bit may differ
    assert r.max_abs_difference_n <= RERUN_TOLERANCE_N
    from groundstation.cli import main

    assert main(["replay", str(result.log_path), "--rerun"]) == 0
    out = capsys.readouterr().out
    assert f"re-run through antiswing: {len(outputs)} ticks, outputs identical" in out


def test_the_reference_planner_process_prepares_what_a_thread_prepares():
    """The transport planned in the planner's own process equals the in-thread plan."""
    from groundstation.flight.transport import ReferencePlanner, TransportPlan

    m = load_mission("indoor")
    config = FlightConfig.from_raw(m.raw)
    plan = TransportPlan.for_flight(m, config, "smooth", "antiswing")
    start = np.array([-1.0, -0.3, 1.54, -0.6, 1.0, 1.54]) + 0.013

    async def both():
        planner = ReferencePlanner(processes=True)
        planner.start()
        try:
            away = await planner.prepare(plan, start)
        finally:
            planner.close()
        here = await ReferencePlanner(processes=False).prepare(plan, start)
        return planner, away, here

    planner, away, here = asyncio.run(both())
    assert planner.fallback is None
    assert away.reference.description == here.reference.description
    for t in (0.0, 1.0, 2.5, 4.0):
        np.testing.assert_array_equal(away.reference.sample(t).xi_d, here.reference.sample(t).xi_d)
    # The prepared controller came back with its designs: both command the same.
    from groundstation.core.controllers.base import SystemState

    assert away.controller is not None and here.controller is not None
    for k in range(5):
        t = 0.01 * k
        s = SystemState.from_arrays(start[:3], start[3:], np.zeros(3), np.zeros(3), 0.02, 0.0)
        np.testing.assert_allclose(
            away.controller.step(t, s).thrust_vectors,
            here.controller.step(t, s).thrust_vectors,
            rtol=0.0,
            atol=RERUN_TOLERANCE_N,
        )


def test_a_dead_planner_process_falls_back_to_a_thread_and_says_so():
    from groundstation.flight.transport import ReferencePlanner, TransportPlan

    m = load_mission("indoor")
    plan = TransportPlan.for_flight(m, FlightConfig.from_raw(m.raw), "smooth", "pid")
    start = np.array([-1.0, -0.3, 1.54, -0.6, 1.0, 1.54])

    async def run():
        planner = ReferencePlanner(processes=True)
        planner.start()
        pool = planner._pool
        assert pool is not None
        for p in list(pool._processes.values()):  # the worker dies (OOM killer, say)
            p.kill()
            p.join()
        try:
            return planner, await planner.prepare(plan, start)
        finally:
            planner.close()

    planner, prepared = asyncio.run(run())
    assert prepared.reference.kind == "smooth"
    assert planner.fallback is not None and "planning in a thread" in planner.fallback
