"""The router core in-process with a synthetic clock, and the links' send paths.

Covers what the cross-process tests cannot pin down exactly: which heartbeats
move the watchdog, setpoint streams keyed by (sysid, compid, msgid), the trip
latency the router measures, non-blocking serial writes that never leave half
a frame, the UDP send-queue cap, and the systemd unit.
"""

from __future__ import annotations

import asyncio
import configparser
import os
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import all as mavlink
from support.mavfakes import pty_pair

from onboard.config import RouterConfig
from onboard.endpoints import (
    DataCallback,
    EndpointSpec,
    Link,
    SerialLink,
    StateCallback,
    UdpLink,
    UdpProtocol,
    parse_endpoint,
)
from onboard.framing import MavFramer
from onboard.router import Router
from onboard.signing import unix_to_ticks
from onboard.watchdog import WatchdogConfig, WatchdogState
from twinlift.px4 import FlightMode

pytestmark = pytest.mark.timeout(30)

OFFBOARD = FlightMode.OFFBOARD.custom_mode
TIMEOUT = 0.3
VEHICLE = 1
GCS = 245
DEPLOY = Path(__file__).resolve().parents[1] / "onboard" / "deploy"


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class RecordingLink(Link):
    """A link that never opens: bytes go in with :meth:`deliver`, sends are recorded."""

    def __init__(
        self, spec: EndpointSpec, on_data: DataCallback, on_state: StateCallback, **_: object
    ) -> None:
        super().__init__(spec, on_data, on_state)
        self.sent: list[bytes] = []

    async def open(self) -> None:
        pass

    def send(self, data: bytes) -> bool:
        self.sent.append(data)
        return True

    def close(self) -> None:
        pass


class Core:
    """A Router on recording links and a synthetic clock: frames go in by hand.

    The ground station signs with the router's key (the shipped configuration).
    """

    def __init__(self) -> None:
        self.clock = Clock()
        self.key = os.urandom(32)
        cfg = RouterConfig(
            local=parse_endpoint("udpin:127.0.0.1:0", side="fc"),
            network=(parse_endpoint("udpout:127.0.0.1:9", side="gcs"),),
            watchdog=WatchdogConfig(setpoint_timeout_s=TIMEOUT),
        )
        links: list[RecordingLink] = []

        def make(spec: EndpointSpec, on_data, on_state, **kw: object) -> RecordingLink:
            links.append(RecordingLink(spec, on_data, on_state))
            return links[-1]

        self.router = Router(cfg, clock=self.clock, link_factory=make, key=self.key)
        self.fc_link, self.gcs_link = links
        self.to_fc = self.fc_link.sent
        self.fc = {c: mavlink.MAVLink(None, srcSystem=VEHICLE, srcComponent=c) for c in (1, 154)}
        self.gcs = {c: mavlink.MAVLink(None, srcSystem=GCS, srcComponent=c) for c in (190, 191)}
        for mav in self.gcs.values():
            mav.signing.secret_key = self.key
            mav.signing.sign_outgoing = True
            mav.signing.timestamp = unix_to_ticks(time.time())

    @staticmethod
    def _pack(mav: mavlink.MAVLink, msg) -> bytes:
        data = bytes(msg.pack(mav))
        mav.seq = (mav.seq + 1) % 256
        return data

    def advance(self, dt: float) -> None:
        before = self.clock.t
        self.clock.t = round(self.clock.t + dt, 9)
        if int(self.clock.t) != int(before):
            self.gcs_heartbeat()  # 1 Hz, as MAVSDK
        self.router.gate.poll()  # what the event-loop timer does at a deadline

    def fc_heartbeat(self, custom_mode: int, compid: int = 1, **kw) -> None:
        msg = mavlink.MAVLink_heartbeat_message(
            kw.get("type", mavlink.MAV_TYPE_QUADROTOR),
            kw.get("autopilot", mavlink.MAV_AUTOPILOT_PX4),
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            custom_mode,
            mavlink.MAV_STATE_ACTIVE,
            3,
        )
        self.fc_link.deliver(self._pack(self.fc[compid], msg))

    def gcs_heartbeat(self, compid: int = 190) -> None:
        msg = mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
        )
        self.gcs_link.deliver(self._pack(self.gcs[compid], msg))

    def setpoint(self, value: float, kind: str = "attitude", compid: int = 190) -> None:
        t_ms = int(self.clock.t * 1000)
        if kind == "attitude":
            msg = mavlink.MAVLink_set_attitude_target_message(
                t_ms, VEHICLE, 1, 0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, value
            )
        else:
            msg = mavlink.MAVLink_set_position_target_local_ned_message(
                t_ms, VEHICLE, 1, 1, 0, 0.0, 0.0, value, 0, 0, 0, 0, 0, 0, 0, 0
            )
        self.gcs_link.deliver(self._pack(self.gcs[compid], msg))

    def failsafe_commands(self) -> list:
        framer = MavFramer(datagram=True)
        return [
            f.msg
            for data in self.to_fc
            for f in framer.feed(data)
            if f.msgid == mavlink.MAVLINK_MSG_ID_COMMAND_LONG and f.compid == 191
        ]

    def offboard_flight(self) -> None:
        """One second of a live stream, then OFFBOARD, then one more healthy second."""
        self.gcs_heartbeat()
        for i in range(100):
            self.advance(0.01)
            self.setpoint(0.5 + 1e-3 * i)
        self.fc_heartbeat(OFFBOARD)
        for i in range(100):
            self.advance(0.01)
            self.setpoint(0.6 + 1e-3 * i)
        assert self.router.gate.watchdog.state is WatchdogState.WATCHING


def test_other_components_heartbeats_do_not_move_the_watchdog() -> None:
    core = Core()
    core.offboard_flight()
    # A gimbal on the vehicle's sysid reports custom_mode 0: not the autopilot.
    core.fc_heartbeat(0, compid=154, type=mavlink.MAV_TYPE_GIMBAL)
    assert core.router.gate.watchdog.state is WatchdogState.WATCHING
    assert core.router.vehicle.autopilot == (VEHICLE, 1)
    core.advance(TIMEOUT + 0.01)  # silence
    assert core.router.gate.watchdog.state is WatchdogState.TRIPPED
    (cmd,) = core.failsafe_commands()
    assert (cmd.target_system, cmd.target_component) == (VEHICLE, 1)


@pytest.mark.parametrize("alternation", ["msgid", "compid"])
def test_two_frozen_setpoint_streams_alternating_trip(alternation: str) -> None:
    core = Core()
    core.offboard_flight()
    t_frozen = core.clock.t
    for i in range(300):  # 3 s of two frozen streams interleaved at 100 Hz
        core.advance(0.01)
        if alternation == "msgid":
            core.setpoint(0.7, "attitude" if i % 2 else "position")
        else:
            core.setpoint(0.7 if i % 2 else 0.8, compid=190 if i % 2 else 191)
        if core.router.gate.watchdog.trips:
            break
    assert core.router.gate.watchdog.trips == 1, "two frozen streams were taken for a live one"
    assert "frozen" in core.router.gate.watchdog.last_trip_reason
    # Each stream's first frozen value is a change (new stream, new value): the
    # last change is two steps after the freeze.
    assert TIMEOUT < round(core.clock.t - t_frozen, 6) <= TIMEOUT + 0.035  # 10 ms steps


def test_one_live_stream_among_frozen_ones_keeps_watching() -> None:
    core = Core()
    core.offboard_flight()
    for i in range(200):
        core.advance(0.01)
        core.setpoint(0.7 + 1e-3 * i, "attitude")  # live
        core.setpoint(0.2, "position")  # frozen
    assert core.router.gate.watchdog.state is WatchdogState.WATCHING
    assert core.router.gate.watchdog.trips == 0


def test_router_publishes_its_trip_latency() -> None:
    core = Core()
    core.offboard_flight()
    t_last_change = core.clock.t
    core.advance(TIMEOUT - 0.01)
    assert core.router.status()["watchdog"]["last_trip_latency_s"] is None
    core.advance(0.017)
    wd = core.router.status()["watchdog"]
    assert wd["trips"] == 1
    assert wd["last_trip_latency_s"] == pytest.approx(core.clock.t - t_last_change, abs=1e-6)


def _frames(data: list[bytes]) -> list:
    framer = MavFramer(datagram=True)
    return [f.msg for d in data for f in framer.feed(d)]


def test_the_ack_of_the_routers_own_failsafe_is_not_forwarded() -> None:
    core = Core()
    core.offboard_flight()
    core.advance(TIMEOUT + 0.01)  # silence: the router commands hold
    assert core.failsafe_commands()
    core.gcs_link.sent.clear()
    for compid in (191, 190):  # the router's command, then a ground station's
        ack = mavlink.MAVLink_command_ack_message(
            mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_DENIED, 0, 0, VEHICLE, compid
        )
        core.fc_link.deliver(Core._pack(core.fc[1], ack))
    acks = [m for m in _frames(core.gcs_link.sent) if m.get_type() == "COMMAND_ACK"]
    assert [a.target_component for a in acks] == [190]
    # The refused failsafe is reported to the ground stations and in the status.
    texts = [m.text for m in _frames(core.gcs_link.sent) if m.get_type() == "STATUSTEXT"]
    assert any("failsafe command rejected" in t for t in texts), texts
    events = core.router.status()["events"]
    assert events[-1]["text"] == f"failsafe command rejected (result {mavlink.MAV_RESULT_DENIED})"
    assert events[-1]["severity"] == 2


def test_named_values_and_status_come_from_the_parts() -> None:
    core = Core()
    core.offboard_flight()
    core.advance(TIMEOUT + 0.01)
    values = dict(core.router.named_values())
    assert values["obr_wdg"] == 2  # tripped
    assert values["obr_trips"] == 1
    assert values["obr_down"] == core.router.from_network.frames > 200
    status = core.router.status()
    assert status["vehicle_sysid"] == VEHICLE
    assert status["watchdog"]["state"] == "tripped"
    assert status["watchdog"]["fc_mode"] == "OFFBOARD"
    assert "silent" in status["watchdog"]["last_trip_reason"]


# -- links ---------------------------------------------------------------------


def test_serial_writes_never_block_nor_leave_half_a_frame() -> None:
    mav = mavlink.MAVLink(None, srcSystem=GCS, srcComponent=190)
    frames = []
    for i in range(4000):
        msg = mavlink.MAVLink_statustext_message(6, f"filler {i:05d} ".encode() * 3)
        frames.append(Core._pack(mav, msg))

    async def scenario(master: int, path: str) -> tuple[list[bytes], bytes, int]:
        link = SerialLink(parse_endpoint(f"serial:{path}:115200", side="fc"), None, None)  # type: ignore[arg-type]
        await link.open()
        assert link.up
        loop = asyncio.get_running_loop()
        accepted: list[bytes] = []
        t0 = loop.time()
        refused = 0
        for f in frames:  # nobody reads the pty: its buffer fills up
            if link.send(f):
                accepted.append(f)
            else:
                refused += 1
            if loop.time() - t0 > 1.0:
                break
        elapsed = loop.time() - t0
        assert refused > 0, "the pty buffer never filled; the test proves nothing"
        assert elapsed < 1.0, (
            f"{len(accepted) + refused} sends took {elapsed:.2f} s: writes blocked"
        )
        want = sum(map(len, accepted))
        got = bytearray()
        deadline = loop.time() + 10
        while len(got) < want and loop.time() < deadline:
            try:
                got += os.read(master, 65536)
            except BlockingIOError:
                await asyncio.sleep(0.001)  # let the link's writer finish its pending rest
        short = link.send_errors
        link.close()
        return accepted, bytes(got), short

    with pty_pair() as (master, path):
        os.set_blocking(master, False)
        accepted, got, _ = asyncio.run(scenario(master, path))
    framer = MavFramer(datagram=False)
    parsed = framer.feed(got)
    assert framer.malformed_total == 0, dict(framer.malformed)
    assert [f.raw for f in parsed] == accepted


class _FullTransport:
    def __init__(self, queued: int) -> None:
        self.queued = queued
        self.sent: list[bytes] = []

    def get_write_buffer_size(self) -> int:
        return self.queued

    def sendto(self, data: bytes, addr) -> None:
        self.sent.append(data)


def test_udp_sends_are_dropped_beyond_the_queue_cap_and_icmp_errors_counted() -> None:
    link = UdpLink(parse_endpoint("udpout:127.0.0.1:9", side="gcs"), None, None)  # type: ignore[arg-type]
    transport = _FullTransport(0)
    protocol = UdpProtocol(link)
    protocol.connection_made(transport)
    assert link.send(b"x" * 100)
    transport.queued = UdpLink.max_buffer - 50  # the socket would block: asyncio queues
    assert not link.send(b"x" * 100)
    assert transport.sent == [b"x" * 100]
    protocol.error_received(ConnectionRefusedError())
    assert link.send_errors == 1


def test_systemd_unit_never_stops_restarting() -> None:
    units = list(DEPLOY.glob("*.service"))
    assert units
    for unit in units:
        parser = configparser.ConfigParser(strict=False, interpolation=None)
        parser.optionxform = str  # type: ignore[assignment,method-assign]
        parser.read(unit)
        assert parser["Unit"].get("StartLimitIntervalSec") == "0", unit
        assert parser["Service"].get("Restart") == "always", unit
