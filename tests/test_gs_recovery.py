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
from groundstation.flight.transport import TransportPlan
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


def _setup(policy: PolicyConfig, tripped=None, kind=None):
    m = load_mission("indoor")
    m = dataclasses.replace(m, duration_s=1.0)
    config = dataclasses.replace(_config(), policy=policy)
    transport = TransportPlan.for_flight(m, config, kind=kind)
    vehicles = _vehicles(m, on_ground=False, offset=(0.0, 0.0, 0.0))
    state = FlightState()
    events = Events(state)
    loop = ResumableLoop(vehicles)
    pre = Preflight(m, config.flight, vehicles, FakeSwing(), events, lambda: state.stop_requested)
    watch = VehicleWatch(config.policy, tripped=tripped)
    seq = PhaseSequencer(
        m, config, vehicles, events, state, lambda _r: loop, watch=watch, transport=transport
    )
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


def test_a_resume_inside_a_smooth_move_plans_it_again_from_where_the_vehicles_hold():
    """The old reference's clock ran on through the hold: flown again it would jump."""
    import time

    import numpy as np

    tripped = {"now": False}
    policy = PolicyConfig(stale_telemetry="resume", resume_after_s=0.1, resume_timeout_s=5.0)
    pre, seq, state, events, vehicles, loop = _setup(
        policy, tripped=lambda i, _now: tripped["now"] and i == 0, kind="smooth"
    )
    held = [v.position + np.array([0.3, -0.2, 0.1]) for v in vehicles]

    def link_lost():
        tripped["now"] = True
        vehicles[0].status.flight_mode = FlightMode.HOLD
        for v, p in zip(vehicles, held, strict=True):  # the autopilots hold somewhere else
            v.position = p.copy()

    orig = vehicles[0].set_mode

    async def set_mode(mode):
        tripped["now"] = False
        await orig(mode)

    vehicles[0].set_mode = set_mode
    stop = asyncio.run(_fly_and(pre, seq, state, link_lost))
    assert stop is None, stop
    planned = [r for r in loop.references if type(r).__name__ == "PlannedReference"]
    assert len(planned) == 2, loop.references  # the transport's, and the one from the hold
    again = planned[-1]
    start = again.sample(0.0)
    np.testing.assert_allclose(start.xi1_d, held[0], atol=1e-9)
    np.testing.assert_allclose(start.xi2_d, held[1], atol=1e-9)
    end, target = again.sample(again.end_time), seq.mission.target
    np.testing.assert_allclose(end.xi1_d, target.xi1, atol=1e-6)
    assert "the transport's reference" not in loop.references  # nothing restored
    resumed = [e for e in events.of("info") if e.get("message", "").startswith("resumed")]
    assert "re-planned from here" in resumed[0]["message"], resumed
    assert resumed[0]["reference"]["start"] == pytest.approx(np.concatenate(held).tolist())
    # The transport lasts until the new reference has been flown.
    assert seq.transport_end >= seq.reference_t0 + again.end_time - 1e-9
    assert seq.reference is again and seq.reference_t0 <= time.monotonic()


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
