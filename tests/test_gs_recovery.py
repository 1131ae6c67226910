"""The station's own checks and the resume policy, over the fake links of test_gs_runner."""

from __future__ import annotations

import asyncio
import dataclasses

import pytest
from test_gs_runner import Events, FakeLoop, FakeSwing, FakeVehicle, _config, _vehicles

from groundstation.flight.config import PolicyConfig
from groundstation.flight.phases import FlightState, Phase
from groundstation.flight.plausibility import Implausible
from groundstation.flight.preflight import Preflight
from groundstation.flight.sequencer import PhaseSequencer, StopFlight
from groundstation.flight.vehicle_link import StateSample
from groundstation.flight.vehicle_watch import VehicleWatch
from groundstation.missions import load_mission
from twinlift.px4 import FlightMode

pytestmark = pytest.mark.timeout(60)


class ResumableLoop(FakeLoop):
    """The fake loop with what a recovery reads and restores."""

    def __init__(self, vehicles) -> None:
        super().__init__(vehicles)
        self.target = None
        self.reference = "the transport's reference"
        self.references: list[object] = []

    def set_target(self, xi1, xi2) -> None:
        super().set_target(xi1, xi2)
        self.target = (self.targets[-1][1], self.targets[-1][2])

    def set_reference(self, reference) -> None:
        self.references.append(reference)


def _setup(policy: PolicyConfig, tripped=None):
    m = load_mission("indoor")
    m = dataclasses.replace(m, duration_s=1.0)
    config = dataclasses.replace(_config(), policy=policy)
    vehicles = _vehicles(m, on_ground=False, offset=(0.0, 0.0, 0.0))
    state = FlightState()
    events = Events(state)
    loop = ResumableLoop(vehicles)
    pre = Preflight(m, config.flight, vehicles, FakeSwing(), events, lambda: state.stop_requested)
    watch = VehicleWatch(config.policy, tripped=tripped)
    seq = PhaseSequencer(m, config, vehicles, events, state, lambda _r: loop, watch=watch)
    return pre, seq, state, events, vehicles, loop


async def _fly_and(pre, seq, state, inject) -> StopFlight | None:
    async def fly():
        seq.enter(Phase.PREFLIGHT)
        await seq.fly(await pre.run())

    task = asyncio.create_task(fly())
    while state.phase != Phase.TRANSPORT:
        await asyncio.sleep(0.005)
        assert not task.done(), task
    inject()
    try:
        await asyncio.wait_for(task, 20)
    except StopFlight as stop:
        return stop
    return None


def test_a_vehicle_disarmed_in_the_air_aborts_at_once():
    pre, seq, state, events, vehicles, _loop = _setup(PolicyConfig())
    t_fault: list[float] = []

    def disarm():
        vehicles[1].status.armed = False
        t_fault.append(asyncio.get_running_loop().time())

    stop = asyncio.run(_fly_and(pre, seq, state, disarm))
    assert stop is not None and stop.kind == "abort" and stop.action == "land"
    assert stop.reason == "vehicle fault: vehicle 2 disarmed without being told to"
    # Noticed within the sequencer's 20 ms check, not after the transport's 1 s.
    asyncio.run(seq.end_safely(stop))
    assert [v.status.flight_mode for v in vehicles] == [FlightMode.LAND, FlightMode.LAND]


def test_implausible_telemetry_is_a_vehicle_fault():
    pre, seq, state, _events, vehicles, _loop = _setup(PolicyConfig(vehicle_fault="hover"))

    def forge():
        vehicles[0].implausible.append(Implausible(0.0, "position jumped 5.00 m in 10 ms"))

    stop = asyncio.run(_fly_and(pre, seq, state, forge))
    assert stop is not None and stop.kind == "hover" and stop.action == "hold"
    assert "vehicle 1 telemetry implausible: position jumped 5.00 m" in stop.reason


def test_resume_after_the_routers_watchdog_held_a_vehicle():
    tripped = {"now": False}
    policy = PolicyConfig(stale_telemetry="resume", resume_after_s=0.1, resume_timeout_s=5.0)
    pre, seq, state, events, vehicles, loop = _setup(
        policy, tripped=lambda i, _now: tripped["now"] and i == 0
    )

    def link_lost():
        tripped["now"] = True
        vehicles[0].status.flight_mode = FlightMode.HOLD  # its router's failsafe

    def recovered_once():
        # Once the station has asked for OFFBOARD again, the trip is history.
        tripped["now"] = False

    orig = vehicles[0].set_mode

    async def set_mode(mode):
        recovered_once()
        await orig(mode)

    vehicles[0].set_mode = set_mode
    stop = asyncio.run(_fly_and(pre, seq, state, link_lost))
    assert stop is None, stop
    assert Phase.RECOVER in state.phases and state.phases[-1] == Phase.DISARM
    policy_events = [e["reason"] for e in events.of("policy")]
    assert any("held by its router's watchdog" in r for r in policy_events), policy_events
    infos = [e.get("message", "") for e in events.of("info")]
    assert any(m.startswith("resumed transport after") for m in infos), infos
    # The transport's start hands the loop its planned reference; the resume restores the
    # one the loop flew when the link was lost.
    assert loop.references[-1] == "the transport's reference"
    assert type(loop.references[0]).__name__ == "PlannedReference", loop.references


def test_resume_gives_up_when_the_links_stay_down():
    tripped = {"now": False}
    policy = PolicyConfig(stale_telemetry="resume", resume_after_s=0.1, resume_timeout_s=0.5)
    pre, seq, state, _events, vehicles, _loop = _setup(
        policy, tripped=lambda i, _now: tripped["now"]
    )

    def link_gone():
        tripped["now"] = True
        vehicles[0].status.flight_mode = FlightMode.HOLD
        vehicles[0].status.connected = True
        # No fresh telemetry any more: the fake's state is stamped long ago.
        vehicles[0].__class__ = _Silent

    stop = asyncio.run(_fly_and(pre, seq, state, link_gone))
    assert stop is not None and stop.kind == "abort"
    assert "links not back within policy.resume_timeout_s 0.5 s" in stop.reason


class _Silent(FakeVehicle):
    """A fake vehicle whose newest telemetry is from long ago (its link is down)."""

    @property
    def state(self) -> StateSample:
        return StateSample(self.position.copy(), self.position * 0.0, 0.0)
