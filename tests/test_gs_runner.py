"""The mission runner's phases and preflight against fake vehicles (no MAVLink, no processes).

The fakes track any target the runner gives the loop perfectly (a fake loop moves
each vehicle to its target), so what is tested is the runner's sequencing:
which targets it commands, in which phases, and what preflight refuses.
"""

from __future__ import annotations

import asyncio
import dataclasses
import socket
import time
from typing import Any

import numpy as np
import pytest

from groundstation.core.setpoint import ThrustModel
from groundstation.flight.config import FlightConfig, FlightSettings, LinksConfig
from groundstation.flight.runner import MissionRunner
from groundstation.flight.vehicle_link import AttitudeSample, StateSample, VehicleStatus
from groundstation.missions import load_mission

pytestmark = pytest.mark.timeout(60)

LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


class FakeVehicle:
    """Heartbeat status plus a position the fake loop moves; commands act at once."""

    def __init__(self, index: int, position, *, landed: str, params: dict[str, float]) -> None:
        self.index = index
        self.status = VehicleStatus(
            connected=True, health_ok=True, landed_state=landed, flight_mode="HOLD"
        )
        self.position = np.asarray(position, float)
        self.params = params
        self.takeoffs: list[float] = []
        self.origin_alt_m = 0.0
        self.takeoff_shortfall_m = 0.12  # the autopilot stops a little short of the target
        self.takeoff_offset = np.array([0.1, 0.0, 0.0])  # and drifts a little

    @property
    def state(self) -> StateSample:
        return StateSample(self.position.copy(), np.zeros(3), time.monotonic())

    @property
    def attitude(self) -> AttitudeSample:
        return AttitudeSample(LEVEL, time.monotonic())

    async def arm(self) -> None:
        self.status.armed = True

    async def disarm(self) -> None:
        self.status.armed = False

    async def takeoff(self, altitude_amsl_m: float) -> None:
        self.takeoffs.append(altitude_amsl_m)
        z = altitude_amsl_m - self.origin_alt_m - self.takeoff_shortfall_m
        self.position = self.position + self.takeoff_offset
        self.position[2] = z
        self.status.landed_state = "IN_AIR"

    async def set_mode(self, mode: str) -> None:
        self.status.flight_mode = mode

    async def land(self) -> None:
        self.status.flight_mode = "LAND"
        self.status.landed_state = "ON_GROUND"

    async def hold(self) -> None:
        self.status.flight_mode = "HOLD"

    async def get_param(self, name: str) -> float:
        return self.params[name]


class FakeSwing:
    calibrated = True
    latest = latest_ok = None

    async def wait_live(self, timeout_s: float) -> None:
        return None


class FakeLoop:
    """Stands in for ControlLoop: records targets and moves the vehicles onto them."""

    def __init__(self, vehicles: list[FakeVehicle]) -> None:
        self.vehicles = vehicles
        self.targets: list[tuple[float, np.ndarray, np.ndarray, str]] = []
        self.phase = "idle"
        self.enforce_limits = True
        self.controller = type("C", (), {"reset": lambda self: None})()
        self.target = None

    def set_target(self, xi1, xi2) -> None:
        xi1, xi2 = np.asarray(xi1, float), np.asarray(xi2, float)
        self.target = (xi1, xi2)
        self.targets.append((time.monotonic(), xi1, xi2, self.phase))
        self.vehicles[0].position, self.vehicles[1].position = xi1.copy(), xi2.copy()

    def restart_clock(self, t_mono=None) -> None:
        self.t_mission0 = time.monotonic() if t_mono is None else t_mono


PARAMS = {"MPC_THR_HOVER": 0.5, "THR_MDL_FAC": 0.3, "COM_OF_LOSS_T": 0.5}


def _runner(*, on_ground: bool, takeoff: str = "autopilot", params=None, landed=None, **fl):
    m = load_mission("indoor")
    m = dataclasses.replace(
        m, duration_s=0.1, start=dataclasses.replace(m.start, on_ground=on_ground)
    )
    settings = dict(
        takeoff=takeoff,
        hover_s=0.0,
        land=True,
        offboard_warmup_s=0.05,
        climb_speed_mps=4.0,
        takeoff_timeout_s=5.0,
        preflight_timeout_s=2.0,
    )
    settings.update(fl)
    config = FlightConfig(links=LinksConfig(truth=""), flight=FlightSettings(**settings))
    runner = MissionRunner(m, "pid", config=config, log_dir=None, view=False)
    x1, x2 = np.asarray(m.start.xi1, float), np.asarray(m.start.xi2, float)
    if on_ground:
        starts = [x1 * [1, 1, 0], x2 * [1, 1, 0]]
        state = "ON_GROUND"
    else:
        # In hover, half a metre off the start formation.
        starts = [x1 + [0.5, 0, 0], x2 + [0.5, 0, 0]]
        state = "IN_AIR"
    landed = landed or (state, state)
    runner.vehicles = [
        FakeVehicle(i, starts[i], landed=landed[i], params=dict(params or PARAMS)) for i in (0, 1)
    ]
    runner.swing = FakeSwing()
    fake = FakeLoop(runner.vehicles)

    def start_loop(xi1_d, xi2_d) -> None:
        runner.loop = fake
        fake.phase = runner.phase
        fake.set_target(xi1_d, xi2_d)
        runner._stop_loop = False

        async def spin():
            while not runner._stop_loop:
                fake.phase = runner.phase
                await asyncio.sleep(0.005)

        runner._loop_task = asyncio.create_task(spin())

    runner._start_loop = start_loop
    return runner, fake, (x1, x2)


def _max_step(fake: FakeLoop, phase: str) -> float:
    pts = [np.concatenate([a, b]) for _, a, b, ph in fake.targets if ph == phase]
    return max(float(np.max(np.abs(q - p))) for p, q in zip(pts, pts[1:], strict=False))


def test_autopilot_takeoff_then_ramps_to_the_start_formation():
    runner, fake, (x1, x2) = _runner(on_ground=True, takeoff="autopilot")

    async def main():
        await runner._preflight()
        await runner._fly()

    asyncio.run(asyncio.wait_for(main(), 20))
    assert runner.phases[:5] == ["preflight", "arm", "takeoff", "offboard", "transport"]
    # NAV_TAKEOFF to the formation's altitude (AMSL = z + origin 0).
    assert [v.takeoffs for v in runner.vehicles] == [[pytest.approx(x1[2])], [pytest.approx(x2[2])]]
    offboard = [(a, b) for _, a, b, ph in fake.targets if ph == "offboard"]
    # Held where the takeoff left them, then ramped onto xi_0 before the transport.
    first = offboard[0]
    np.testing.assert_allclose(first[0][:2], x1[:2] + [0.1, 0.0])
    np.testing.assert_allclose(first[0][2], x1[2] - 0.12)
    np.testing.assert_allclose(offboard[-1][0], x1)
    np.testing.assert_allclose(offboard[-1][1], x2)
    assert runner.phases[-2:] == ["land", "disarm"]


def test_hover_start_ramps_instead_of_jumping():
    runner, fake, (x1, x2) = _runner(on_ground=False, climb_speed_mps=1.0)

    async def main():
        await runner._preflight()
        await runner._fly()

    asyncio.run(asyncio.wait_for(main(), 20))
    assert runner.phases[:3] == ["preflight", "arm", "offboard"]
    offboard = [(a, b) for _, a, b, ph in fake.targets if ph == "offboard"]
    np.testing.assert_allclose(offboard[0][0], x1 + [0.5, 0, 0])  # starts where it is
    np.testing.assert_allclose(offboard[-1][0], x1)
    # 0.5 m at 1 m/s in steps of the 50 ms ramp tick: no step much larger than 5 cm.
    assert len(offboard) >= 5 and _max_step(fake, "offboard") < 0.12


@pytest.mark.parametrize(
    ("on_ground", "landed", "words"),
    [
        (True, ("ON_GROUND", "IN_AIR"), "landed states differ"),
        (False, ("ON_GROUND", "ON_GROUND"), "start.on_ground = false"),
        (True, ("IN_AIR", "IN_AIR"), "start.on_ground = true"),
    ],
)
def test_preflight_refuses_inconsistent_landed_states(on_ground, landed, words):
    from groundstation.flight.runner import PreflightError

    runner, _, _ = _runner(on_ground=on_ground, landed=landed)
    with pytest.raises(PreflightError, match=words):
        asyncio.run(runner._preflight())


def test_preflight_refuses_slow_offboard_loss_failsafe():
    from groundstation.flight.runner import PreflightError

    runner, _, _ = _runner(on_ground=False, params={**PARAMS, "COM_OF_LOSS_T": 2.0})
    with pytest.raises(PreflightError, match="vehicle 1: COM_OF_LOSS_T 2 s"):
        asyncio.run(runner._preflight())


def test_thrust_model_from_the_autopilot_replaces_a_wrong_mission_model():
    events: list[dict[str, Any]] = []
    runner, _, _ = _runner(on_ground=False, params={**PARAMS, "MPC_THR_HOVER": 0.35})
    runner._event = lambda event, **f: events.append({"event": event, **f})
    asyncio.run(runner._preflight())
    sysp = runner.mission.system
    want = ThrustModel.from_hover(0.35, sysp.m1 * sysp.g, 0.3)
    m1, m2 = runner.thrust_models
    assert m1.max_thrust_n == pytest.approx(want.max_thrust_n)
    # Hover thrust of the vehicle alone at MPC_THR_HOVER, as the emulator defines it.
    assert m1.thrust(0.35) == pytest.approx(sysp.m1 * sysp.g)
    warnings = [e for e in events if e["event"] == "warning" and "thrust model" in e["message"]]
    assert len(warnings) == 2 and "autopilot" in warnings[0]["details"]


def test_matching_thrust_model_keeps_the_missions():
    sysp = load_mission("indoor").system
    mission_model = load_mission("indoor").setpoint.thrust_models[0]
    hover = mission_model.command(sysp.m1 * sysp.g)
    runner, _, _ = _runner(
        on_ground=False, params={**PARAMS, "MPC_THR_HOVER": hover, "THR_MDL_FAC": 0.3}
    )
    asyncio.run(runner._preflight())
    assert runner.thrust_models[0] is runner.mission.setpoint.thrust_models[0]


def test_preflight_wait_ends_on_ctrl_c():
    from groundstation.flight.runner import PreflightError

    runner, _, _ = _runner(on_ground=False, preflight_timeout_s=30.0)
    runner.vehicles[1].status.health_ok = False  # would wait the whole 30 s

    async def main():
        asyncio.get_running_loop().call_later(0.2, runner.request_stop, "operator stop (SIGINT)")
        t0 = time.monotonic()
        with pytest.raises(PreflightError, match="stopped: operator stop"):
            await runner._preflight()
        return time.monotonic() - t0

    assert asyncio.run(main()) < 2.0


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


def test_log_writer_survives_a_bad_message_and_the_outbox_is_bounded():
    class Rec:
        def __init__(self):
            self.written = []

        def now_ns(self):
            return time.monotonic_ns()

        def record(self, topic, t_ns, msg):
            if msg.get("bad"):
                raise TypeError("cannot encode")
            self.written.append(topic)

    runner, _, _ = _runner(on_ground=False)
    runner.rec = Rec()
    runner._record("/a", {"x": 1})
    runner._record("/b", {"bad": True})
    runner._record("/a", {"x": 2})
    runner._write_outbox()
    assert runner.rec.written == ["/a", "/a"]
    assert runner.log_errors == {"/b": 1} and "cannot encode" in runner.log_last_error
    cap = runner._outbox.maxlen
    for k in range(cap + 10):
        runner._record("/c", {"k": k})
    assert len(runner._outbox) == cap and runner.log_dropped == 10


def test_dead_drainer_is_restarted_and_reported():
    events: list[dict[str, Any]] = []
    runner, _, _ = _runner(on_ground=False)
    runner.rec = object()
    runner._event = lambda event, **f: events.append({"event": event, **f})

    async def main():
        async def dies():
            raise RuntimeError("boom")

        runner._drain_task = asyncio.create_task(dies())
        await asyncio.sleep(0)
        await asyncio.sleep(0)
        runner._watch_drainer()
        restarted = runner._drain_task
        assert not restarted.done()
        restarted.cancel()

    asyncio.run(main())
    assert runner.log_errors["drainer"] == 1
    assert any(e["event"] == "fault" and "boom" in e["reason"] for e in events)
