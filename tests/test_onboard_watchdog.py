"""The setpoint watchdog state machine, driven with a synthetic clock."""

from __future__ import annotations

import math

import pytest

from onboard.watchdog import (
    CommandFailsafe,
    Failsafe,
    ModeRequestDecision,
    Report,
    SetpointWatchdog,
    WatchdogConfig,
    WatchdogState,
    setpoint_key,
)
from twinlift.px4 import FlightMode

OFFBOARD = FlightMode.OFFBOARD.custom_mode
HOLD = FlightMode.HOLD.custom_mode
LAND = FlightMode.LAND.custom_mode
GCS = 245
DT = 0.01
TIMEOUT_DEFAULT = WatchdogConfig().setpoint_timeout_s


def key(thrust: float, t_ms: int = 0):
    return setpoint_key([("time_boot_ms", t_ms), ("q", [1.0, 0, 0, 0]), ("thrust", thrust)])


class Sim:
    """A watchdog plus a clock, a live GCS and a flight controller that obeys.

    ``signed``: the ground station's frames are authenticated (the router verified
    their signatures), as with the shipped configuration.
    """

    def __init__(self, start: float | None = None, signed: bool = True, **cfg) -> None:
        self.wd = SetpointWatchdog(WatchdogConfig(**cfg), now=start)
        self.signed = signed
        self.t = 0.0
        self.n = 0
        self.commands: list[tuple[float, CommandFailsafe]] = []
        self.reports: list[Report] = []
        self.forwarded = 0
        self.blocked = 0

    def collect(self) -> None:
        for a in self.wd.drain():
            if isinstance(a, CommandFailsafe):
                self.commands.append((self.t, a))
            else:
                self.reports.append(a)

    def step(self, setpoint: str | None = "live", heartbeat: bool = True) -> None:
        """Advance DT: maybe a setpoint (live/frozen), heartbeat every second, poll."""
        self.t = round(self.t + DT, 9)
        if heartbeat and self.n % 100 == 0:
            self.wd.on_gcs_heartbeat(self.t, GCS)
        if setpoint is not None:
            if setpoint == "live":
                self.n += 1
            ok = self.wd.on_setpoint(
                self.t,
                GCS,
                key(0.5 + 1e-3 * self.n, int(self.t * 1000)),
                authenticated=self.signed,
            )
            if ok:
                self.forwarded += 1
            else:
                self.blocked += 1
        self.wd.poll(self.t)
        self.collect()

    def run(self, duration: float, **kw) -> None:
        for _ in range(round(duration / DT)):
            self.step(**kw)

    def fc_mode(self, mode: int) -> None:
        self.wd.on_fc_heartbeat(self.t, mode)
        self.collect()

    def offboard_flight(self) -> None:
        self.run(0.5)
        self.fc_mode(OFFBOARD)
        self.run(1.0)
        assert self.wd.state is WatchdogState.WATCHING
        assert not self.commands


@pytest.mark.parametrize("timeout", [0.1, 0.3, 0.5])
@pytest.mark.parametrize("failure", ["silent", "frozen"])
def test_trips_just_after_the_timeout(timeout: float, failure: str) -> None:
    sim = Sim(setpoint_timeout_s=timeout)
    sim.offboard_flight()
    t_last = sim.t
    sim.run(timeout + 0.2, setpoint=None if failure == "silent" else "frozen")
    t_cmd, cmd = sim.commands[0]
    assert timeout < t_cmd - t_last <= timeout + DT + 1e-9
    assert cmd.mode is FlightMode.HOLD
    assert (cmd.main, cmd.sub) == (4, 3)  # AUTO.LOITER on the wire
    assert sim.wd.state is WatchdogState.TRIPPED
    assert failure in sim.wd.last_trip_reason
    assert any(r.severity == 2 for r in sim.reports)


def test_frozen_setpoints_after_the_trip_are_not_forwarded() -> None:
    sim = Sim()
    sim.offboard_flight()
    sim.run(0.4, setpoint="frozen")
    blocked_before = sim.blocked
    forwarded_before = sim.forwarded
    sim.run(0.5, setpoint="frozen")
    assert sim.forwarded == forwarded_before
    assert sim.blocked == blocked_before + 50


def test_live_stream_never_trips() -> None:
    sim = Sim()
    sim.offboard_flight()
    sim.run(5.0)
    assert sim.commands == []
    assert sim.wd.trips == 0


def test_heartbeat_loss_trips_an_unsigned_stream_even_with_live_setpoints() -> None:
    sim = Sim(signed=False, heartbeat_timeout_s=1.5)
    sim.offboard_flight()
    sim.run(3.0, heartbeat=False)
    t_cmd, _ = sim.commands[0]
    assert "heartbeat" in sim.wd.last_trip_reason
    # Last heartbeat was at t=1.01 (n=100); trip within one tick after 1.5 s.
    assert 1.5 < t_cmd - 1.01 <= 1.5 + DT + 1e-9


def test_failsafe_is_retried_until_the_mode_changes_then_locked() -> None:
    sim = Sim(retry_interval_s=0.1)
    sim.offboard_flight()
    sim.run(1.0, setpoint=None)  # FC ignores the command for a while
    attempts = [c.attempt for _, c in sim.commands]
    assert attempts == list(range(1, len(attempts) + 1))
    assert 6 <= len(attempts) <= 8
    sim.fc_mode(HOLD)
    assert sim.wd.state is WatchdogState.LOCKED
    n = len(sim.commands)
    sim.run(1.0, setpoint=None)
    assert len(sim.commands) == n


def test_land_failsafe() -> None:
    sim = Sim(failsafe=Failsafe.LAND)
    sim.offboard_flight()
    sim.run(0.5, setpoint=None)
    _, cmd = sim.commands[0]
    assert cmd.mode is FlightMode.LAND
    assert (cmd.main, cmd.sub) == (4, 6)  # AUTO.LAND on the wire


def _tripped_and_held() -> Sim:
    sim = Sim()
    sim.offboard_flight()
    sim.run(0.5, setpoint="frozen")
    sim.fc_mode(HOLD)
    assert sim.wd.state is WatchdogState.LOCKED
    return sim


def test_take_over_needs_a_fresh_stream_and_an_offboard_request() -> None:
    sim = _tripped_and_held()
    # The frozen stream goes on: a request for offboard is refused.
    sim.run(0.2, setpoint="frozen")
    assert sim.wd.on_offboard_request(sim.t, GCS, authenticated=True) is ModeRequestDecision.REFUSE
    # A fresh stream alone unlocks nothing.
    forwarded = sim.forwarded
    sim.run(0.5)
    assert sim.wd.state is WatchdogState.LOCKED
    assert sim.forwarded == forwarded
    # Fresh stream + request: forwarded with the newest setpoint first.
    assert (
        sim.wd.on_offboard_request(sim.t, GCS, authenticated=True)
        is ModeRequestDecision.FORWARD_PRIMED
    )
    assert sim.wd.state is WatchdogState.IDLE
    forwarded = sim.forwarded
    sim.run(0.1)
    assert sim.forwarded == forwarded + 10
    sim.fc_mode(OFFBOARD)
    sim.run(1.0)
    assert sim.wd.state is WatchdogState.WATCHING
    assert sim.wd.trips == 1


def test_take_over_refused_without_ground_station_heartbeat() -> None:
    sim = _tripped_and_held()
    sim.run(3.0, heartbeat=False)
    assert sim.wd.on_offboard_request(sim.t, GCS, authenticated=True) is ModeRequestDecision.REFUSE
    sim.collect()
    assert "heartbeat" in sim.reports[-1].text


def test_too_few_fresh_setpoints_do_not_unlock() -> None:
    sim = _tripped_and_held()
    sim.run(0.02)  # two changed setpoints, three needed
    assert sim.wd.on_offboard_request(sim.t, GCS, authenticated=True) is ModeRequestDecision.REFUSE
    sim.run(0.01)
    assert (
        sim.wd.on_offboard_request(sim.t, GCS, authenticated=True)
        is ModeRequestDecision.FORWARD_PRIMED
    )


def test_offboard_reentered_while_locked_without_stream_trips_again() -> None:
    sim = _tripped_and_held()
    sim.run(0.5, setpoint=None)
    sim.fc_mode(OFFBOARD)
    assert sim.wd.state is WatchdogState.TRIPPED
    assert sim.wd.trips == 2


def test_two_frozen_streams_alternating_count_as_frozen() -> None:
    # Attitude and position targets, or two components, each frozen.
    sim = Sim(start=0.0)
    sim.offboard_flight()
    t_frozen = sim.t
    for i in range(300):
        sim.t = round(sim.t + DT, 9)
        if i % 2:
            sim.wd.on_setpoint(sim.t, GCS, key(0.1), compid=190, msgid=82, authenticated=True)
        else:
            sim.wd.on_setpoint(sim.t, GCS, key(0.2), compid=191, msgid=84, authenticated=True)
        sim.wd.poll(sim.t)
        sim.collect()
        if sim.commands:
            break
    assert sim.wd.trips == 1
    assert "frozen" in sim.wd.last_trip_reason
    assert sim.t - t_frozen <= TIMEOUT_DEFAULT + 3 * DT


def test_start_grace_counts_from_the_first_offboard_heartbeat() -> None:
    # A router restarted in flight; PX4's 1 Hz heartbeat says OFFBOARD only
    # 1.2 s later, more than a timeout after the router started.
    sim = Sim(start=0.0)
    sim.t = 1.2
    sim.fc_mode(OFFBOARD)
    assert sim.wd.state is WatchdogState.WATCHING, sim.wd.last_trip_reason
    assert sim.commands == []
    # The ground station shows up within one timeout of that: no trip.
    sim.t = 1.4
    sim.run(1.0)
    assert sim.wd.state is WatchdogState.WATCHING
    assert sim.commands == []


def test_start_grace_is_one_timeout_from_the_first_offboard_heartbeat() -> None:
    sim = Sim(start=0.0)
    sim.t = 1.2
    sim.fc_mode(OFFBOARD)
    sim.run(TIMEOUT_DEFAULT - 0.02, setpoint=None, heartbeat=False)
    assert sim.commands == []
    sim.run(0.04, setpoint=None, heartbeat=False)
    assert sim.wd.state is WatchdogState.TRIPPED
    assert "silent" in sim.wd.last_trip_reason
    assert sim.wd.trip_reference_t == 1.2


def test_not_in_offboard_nothing_is_watched() -> None:
    sim = Sim()
    sim.run(0.2)
    sim.run(2.0, setpoint=None, heartbeat=False)
    assert sim.commands == []
    assert sim.wd.state is WatchdogState.IDLE


def test_disabled_watchdog_forwards_everything_and_never_commands() -> None:
    sim = Sim(enabled=False)
    sim.run(0.2)
    sim.fc_mode(OFFBOARD)
    sim.run(1.0, setpoint="frozen")
    assert sim.commands == []
    assert sim.blocked == 0


def test_setpoint_key_ignores_time_and_handles_nan() -> None:
    a = setpoint_key([("time_boot_ms", 1), ("thrust", math.nan), ("q", [1.0, 0.0])])
    b = setpoint_key([("time_boot_ms", 2), ("thrust", math.nan), ("q", [1.0, 0.0])])
    c = setpoint_key([("time_boot_ms", 2), ("thrust", 0.5), ("q", [1.0, 0.0])])
    assert a == b
    assert a != c


def test_router_restarted_in_flight_gives_the_running_stream_one_timeout() -> None:
    sim = Sim(start=0.0)
    sim.fc_mode(OFFBOARD)  # first heartbeat seen: already in OFFBOARD
    assert sim.wd.state is WatchdogState.WATCHING
    sim.run(0.2, setpoint=None, heartbeat=False)  # the stream shows up within the timeout
    sim.run(3.0)
    assert sim.commands == []


def test_router_restarted_in_flight_without_a_stream_trips_after_one_timeout() -> None:
    sim = Sim(start=0.0)
    sim.fc_mode(OFFBOARD)
    sim.run(1.0, setpoint=None, heartbeat=False)
    t_cmd, _ = sim.commands[0]
    assert TIMEOUT_DEFAULT < t_cmd <= TIMEOUT_DEFAULT + DT + 1e-9


def test_without_a_start_time_nothing_seen_is_infinitely_old() -> None:
    sim = Sim()
    sim.fc_mode(OFFBOARD)
    assert sim.wd.state is WatchdogState.TRIPPED
    assert sim.commands


def _two_stations(sim: Sim, a: str | None, b: str | None, duration: float) -> tuple[int, int]:
    """Interleave station A (GCS) and B (sysid 255); return (A forwarded, B forwarded)."""
    fwd_a = fwd_b = 0
    for i in range(round(duration / DT)):
        sim.t = round(sim.t + DT, 9)
        sim.n += 1
        if i % 50 == 0:
            sim.wd.on_gcs_heartbeat(sim.t, GCS)
            sim.wd.on_gcs_heartbeat(sim.t, 255)
        for sysid, plan, base in ((GCS, a, 0.5), (255, b, 0.7)):
            if plan is None:
                continue
            thrust = base + (1e-3 * sim.n if plan == "live" else 0.0)
            ok = sim.wd.on_setpoint(
                sim.t, sysid, key(thrust, int(sim.t * 1000)), authenticated=True
            )
            if ok and sysid == GCS:
                fwd_a += 1
            elif ok:
                fwd_b += 1
        sim.wd.poll(sim.t)
        sim.collect()
    return fwd_a, fwd_b


def test_two_frozen_stations_interleaved_still_trip() -> None:
    sim = Sim()
    sim.offboard_flight()
    _two_stations(sim, "frozen", "frozen", 1.0)
    assert sim.wd.trips == 1
    assert "frozen" in sim.wd.last_trip_reason


def test_frozen_station_is_withheld_while_another_flies_the_vehicle() -> None:
    sim = Sim()
    sim.offboard_flight()
    _two_stations(sim, "live", "live", 0.2)
    fwd_a, fwd_b = _two_stations(sim, "frozen", "live", 1.0)
    assert sim.commands == []
    assert fwd_b == 100
    # A's repeats pass only until they are older than the timeout.
    assert fwd_a == pytest.approx(TIMEOUT_DEFAULT / DT, abs=1)


def test_take_over_needs_the_requesters_own_fresh_stream() -> None:
    sim = _tripped_and_held()
    _two_stations(sim, "frozen", None, 0.5)
    # Station B has sent nothing: refused even though A is still sending.
    sim.wd.on_gcs_heartbeat(sim.t, 255)
    assert sim.wd.on_offboard_request(sim.t, 255, authenticated=True) is ModeRequestDecision.REFUSE
    _two_stations(sim, "frozen", "live", 0.2)
    assert sim.wd.on_offboard_request(sim.t, GCS, authenticated=True) is ModeRequestDecision.REFUSE
    assert (
        sim.wd.on_offboard_request(sim.t, 255, authenticated=True)
        is ModeRequestDecision.FORWARD_PRIMED
    )


# -- authentication (issue 12) ----------------------------------------------------------


def test_signed_live_stream_is_the_stations_heartbeat() -> None:
    # At 20 % loss two 1 Hz heartbeats in a row go missing 4 % of the time: a signed,
    # changing stream from the same station keeps it alive on its own.
    sim = Sim(heartbeat_timeout_s=1.5)
    sim.offboard_flight()
    sim.run(10.0, heartbeat=False)
    assert sim.commands == []
    assert sim.wd.state is WatchdogState.WATCHING


def test_signed_frozen_stream_does_not_count_as_a_heartbeat() -> None:
    sim = Sim(heartbeat_timeout_s=1.5, setpoint_timeout_s=5.0)
    sim.offboard_flight()
    sim.run(3.0, setpoint="frozen", heartbeat=False)
    assert sim.wd.trips == 1
    assert "heartbeat" in sim.wd.last_trip_reason


def test_unsigned_stream_never_takes_over() -> None:
    sim = Sim(signed=False)
    sim.offboard_flight()
    sim.run(0.5, setpoint="frozen")
    sim.fc_mode(HOLD)
    sim.run(1.0)  # a fresh, live stream, heartbeats alive: all unsigned
    for authenticated in (False, True):
        decision = sim.wd.on_offboard_request(sim.t, GCS, authenticated=authenticated)
        assert decision is ModeRequestDecision.REFUSE
    sim.collect()
    assert "signed" in sim.reports[-1].text
    assert sim.wd.state is WatchdogState.LOCKED


def test_one_unsigned_setpoint_in_a_fresh_run_spoils_the_take_over() -> None:
    sim = _tripped_and_held()
    sim.run(0.1)
    sim.t = round(sim.t + DT, 9)
    sim.n += 1
    sim.wd.on_setpoint(sim.t, GCS, key(0.9, 1), authenticated=False)  # injected, unsigned
    assert sim.wd.on_offboard_request(sim.t, GCS, authenticated=True) is (
        ModeRequestDecision.REFUSE
    )
    sim.run(0.1)  # the run goes on, still tainted until it restarts
    assert sim.wd.on_offboard_request(sim.t, GCS, authenticated=True) is (
        ModeRequestDecision.REFUSE
    )
    sim.run(0.5, setpoint=None)  # a pause longer than the timeout: the next run is fresh
    sim.run(0.1)
    assert sim.wd.on_offboard_request(sim.t, GCS, authenticated=True) is (
        ModeRequestDecision.FORWARD_PRIMED
    )


def test_a_stream_from_another_sysid_never_unlocks() -> None:
    sim = _tripped_and_held()
    for _ in range(50):  # station 255 streams, signed and fresh; 245 asks
        sim.t = round(sim.t + DT, 9)
        sim.n += 1
        sim.wd.on_gcs_heartbeat(sim.t, GCS)
        sim.wd.on_setpoint(sim.t, 255, key(0.3 + 1e-3 * sim.n), authenticated=True)
    assert sim.wd.on_offboard_request(sim.t, GCS, authenticated=True) is (
        ModeRequestDecision.REFUSE
    )
    assert sim.wd.state is WatchdogState.LOCKED
