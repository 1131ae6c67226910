"""The signing router in-process, in both roles, with a synthetic clock (issue 12).

Frames go in by hand on recording links, so every byte and counter can be
checked exactly: what the network side lets in, what it signs, sequence numbers
on the signed hop, the ground role between MAVSDK and the vehicle, two routers
back to back, the TIMESYNC probe, and the watchdog at 20 % loss.
"""

from __future__ import annotations

import random
from collections.abc import Callable
from typing import Any

import pytest
from pymavlink.dialects.v20 import all as mavlink

from onboard.config import Role, RouterConfig, SigningConfig
from onboard.endpoints import DataCallback, EndpointSpec, Link, StateCallback, UdpLink, UdpProtocol
from onboard.endpoints import parse_endpoint as endpoint
from onboard.framing import MavFramer
from onboard.hop import INSECURE_TEXT
from onboard.router import Router
from onboard.signing import FrameSigner, SigningClock, unix_to_ticks
from onboard.watchdog import WatchdogConfig, WatchdogState
from twinlift.px4 import FlightMode

pytestmark = pytest.mark.timeout(60)

KEY = bytes(range(7, 39))
WRONG = bytes(range(50, 82))
NOW = 1_760_000_000.0
OFFBOARD = FlightMode.OFFBOARD.custom_mode
HOLD = FlightMode.HOLD.custom_mode
VEHICLE = 1
GCS = 245


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class RecordingLink(Link):
    """Never opens; bytes go in with :meth:`deliver`, sends are recorded."""

    def __init__(
        self, spec: EndpointSpec, on_data: DataCallback, on_state: StateCallback, **_: object
    ) -> None:
        super().__init__(spec, on_data, on_state)
        self.sent: list[bytes] = []
        self.accepted_senders = 0

    async def open(self) -> None:
        pass

    def send(self, data: bytes) -> bool:
        self.sent.append(data)
        return True

    def close(self) -> None:
        pass

    def accept_sender(self) -> None:
        self.accepted_senders += 1


def make_router(
    role: Role,
    clock: Clock,
    *,
    key: bytes | None = KEY,
    sign_local: bool = False,
    watchdog: WatchdogConfig | None = None,
) -> tuple[Router, RecordingLink, RecordingLink]:
    """A router on recording links: (router, local link, network link)."""
    local, network = (
        ("udpin:127.0.0.1:0", "udpout:127.0.0.1:9")
        if role is Role.VEHICLE
        else ("udpout:127.0.0.1:9", "udpin:127.0.0.1:0")
    )
    cfg = RouterConfig(
        role=role,
        local=endpoint(local, side=role.local_side),
        network=(endpoint(network, side=role.network_side),),
        watchdog=watchdog or WatchdogConfig(setpoint_timeout_s=0.3),
        signing=SigningConfig(insecure=key is None, sign_local=sign_local),
    )
    links: list[RecordingLink] = []

    def make(spec: EndpointSpec, on_data: Any, on_state: Any, **kw: object) -> RecordingLink:
        links.append(RecordingLink(spec, on_data, on_state))
        return links[-1]

    router = Router(cfg, clock=clock, wall_clock=lambda: NOW, link_factory=make, key=key)
    return router, links[0], links[1]


class Sender:
    """pymavlink encoder for one (sysid, compid), optionally signing like our routers."""

    def __init__(
        self,
        sysid: int,
        compid: int,
        key: bytes | None = None,
        link_id: int = 5,
        clock: Callable[[], float] = lambda: 0.0,
    ) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.signer = (
            FrameSigner(key, link_id, SigningClock(clock, NOW), resequence=False)
            if key is not None
            else None
        )

    def pack(self, msg: Any) -> bytes:
        raw = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        if self.signer is None:
            return raw
        return self.signer.sign(raw)


def heartbeat(kind: str, mode: int = 0) -> Any:
    if kind == "gcs":
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
        )
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR,
        mavlink.MAV_AUTOPILOT_PX4,
        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
        mode,
        mavlink.MAV_STATE_ACTIVE,
        3,
    )


def setpoint(value: float, t_ms: int = 0) -> Any:
    return mavlink.MAVLink_set_attitude_target_message(
        t_ms, VEHICLE, 1, 7, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, value
    )


def force_disarm() -> Any:
    return mavlink.MAVLink_command_long_message(
        VEHICLE, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0.0, 21196.0, 0, 0, 0, 0, 0
    )


def decoded(data: list[bytes]) -> list[Any]:
    framer = MavFramer(datagram=True)
    return [f.msg for d in data for f in framer.feed(d)]


def frames(data: list[bytes]) -> list[bytes]:
    framer = MavFramer(datagram=True)
    return [f.raw for d in data for f in framer.feed(d)]


def verified_by_pymavlink(data: list[bytes], key: bytes = KEY) -> list[Any]:
    rx = mavlink.MAVLink(None)
    rx.signing.secret_key = key
    out = [rx.decode(bytearray(raw)) for raw in frames(data)]
    assert rx.signing.badsig_count == 0
    return out


# -- vehicle role --------------------------------------------------------------------------


def test_vehicle_role_admits_only_signed_fresh_frames_and_counts_the_rest() -> None:
    clock = Clock()
    router, fc, gcs = make_router(Role.VEHICLE, clock)
    good = Sender(GCS, 190, KEY, clock=clock)
    plain = Sender(GCS, 190)
    wrong = Sender(GCS, 190, WRONG, clock=clock)
    genuine = [good.pack(setpoint(0.5 + 0.01 * i)) for i in range(3)]
    for raw in genuine:
        gcs.deliver(raw)
    gcs.deliver(plain.pack(force_disarm()))
    gcs.deliver(plain.pack(setpoint(0.9)))
    gcs.deliver(wrong.pack(force_disarm()))
    gcs.deliver(genuine[2])  # within a second: the network's duplicate
    clock.t += 2.0
    genuine.append(good.pack(setpoint(0.9)))
    gcs.deliver(genuine[3])
    gcs.deliver(genuine[0])  # captured, replayed two seconds later
    # The flight controller got exactly the genuine frames, as their original bytes.
    assert frames(fc.sent) == genuine
    signing = router.status()["signing"]
    assert signing["rejected_by_reason"] == {
        "unsigned": 2,
        "bad_signature": 1,
        "replayed": 1,
        "duplicate": 1,
        "late": 0,
    }
    assert signing["rejected"] == 4 and signing["accepted"] == 4
    assert signing["last_rejected"]["reason"] == "replayed"
    assert signing["last_rejected"]["source"] == f"{GCS}/190"
    # Forged frames move no traffic counter: the loss figures stay the hop's.
    assert router.from_network.frames == 4
    assert router.from_network.sources[(GCS, 190)].seq_gaps == 0
    assert gcs.accepted_senders == 4  # a udpin peer would follow only those datagrams


def test_vehicle_role_signs_what_it_sends_with_a_gap_free_sequence() -> None:
    clock = Clock()
    router, fc, gcs = make_router(Role.VEHICLE, clock)
    px4 = Sender(VEHICLE, 1)
    sent = []
    for i in range(20):
        sent.append(px4.pack(mavlink.MAVLink_attitude_message(i, 0.1 * i, 0, 0, 0, 0, 0)))
        if i == 10:
            px4.mav.seq += 3  # lost on the serial line: the router's local counters see it
    for raw in sent:
        fc.deliver(raw)
    out = verified_by_pymavlink(gcs.sent)
    assert [m.time_boot_ms for m in out] == list(range(20))
    assert [m.get_seq() for m in out] == list(range(20))  # the hop's own numbering
    assert router.from_local.sources[(VEHICLE, 1)].lost == 3
    # The router's own frames go out signed too.
    router.reporter.report(4, "hello")
    text = verified_by_pymavlink(gcs.sent[-1:])
    assert text[0].get_type() == "STATUSTEXT" and text[0].get_srcComponent() == 191


def test_unsigned_take_over_after_the_ground_station_died_is_refused() -> None:
    clock = Clock()
    router, fc, gcs = make_router(Role.VEHICLE, clock)
    px4, good, attacker = Sender(VEHICLE, 1), Sender(GCS, 190, KEY, clock=clock), Sender(GCS, 190)

    def tick(sender: Sender, i: int) -> None:
        clock.t += 0.01
        if i % 100 == 0:
            gcs.deliver(sender.pack(heartbeat("gcs")))
        gcs.deliver(sender.pack(setpoint(0.4 + 1e-3 * (i % 100), int(clock.t * 1000))))
        router.gate.poll()

    for i in range(100):
        tick(good, i)
    fc.deliver(px4.pack(heartbeat("px4", OFFBOARD)))
    for i in range(100):
        tick(good, i)
    assert router.gate.watchdog.state is WatchdogState.WATCHING
    clock.t += 0.5  # the ground station dies
    router.gate.poll()
    fc.deliver(px4.pack(heartbeat("px4", HOLD)))
    assert router.gate.watchdog.state is WatchdogState.LOCKED
    fc.sent.clear()
    for i in range(200):  # the attacker streams afresh as 245 and asks for OFFBOARD
        tick(attacker, i)
    request = mavlink.MAVLink_command_long_message(
        VEHICLE, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 129.0, 6.0, 0, 0, 0, 0, 0
    )
    gcs.deliver(attacker.pack(request))
    assert router.gate.watchdog.state is WatchdogState.LOCKED
    sent_to_fc = [m for m in decoded(fc.sent) if m.get_srcComponent() != 191]
    assert sent_to_fc == []
    assert router.status()["signing"]["rejected_by_reason"]["unsigned"] == 203


def test_sign_local_signs_what_goes_to_the_flight_controller() -> None:
    # PX4 was given the key with SETUP_SIGNING: it refuses unsigned frames, the
    # router's failsafe command included.
    clock = Clock()
    router, fc, gcs = make_router(Role.VEHICLE, clock, sign_local=True)
    px4, good = Sender(VEHICLE, 1), Sender(GCS, 190, KEY, clock=clock)
    gcs.deliver(good.pack(heartbeat("gcs")))
    for i in range(50):
        clock.t += 0.01
        gcs.deliver(good.pack(setpoint(0.5 + 0.001 * i)))
    fc.deliver(px4.pack(heartbeat("px4", OFFBOARD)))
    clock.t += 0.5
    router.gate.poll()  # silence: the failsafe goes out
    out = verified_by_pymavlink(fc.sent)
    assert {m.get_signed() for m in out} == {True}
    commands = [m for m in out if m.get_type() == "COMMAND_LONG"]
    assert commands and commands[0].command == mavlink.MAV_CMD_DO_SET_MODE
    assert {f[-13] for f in frames(fc.sent)} == {router.config.link_id + 1}


def test_insecure_router_says_so_loudly() -> None:
    clock = Clock()
    router, fc, gcs = make_router(Role.VEHICLE, clock, key=None)

    async def start_and_stop() -> None:
        async with router:
            pass

    import asyncio

    asyncio.run(start_and_stop())
    event = router.status()["events"][0]
    assert event["severity"] == 2 and event["text"] == INSECURE_TEXT
    texts = "".join(m.text for m in decoded(gcs.sent) if m.get_type() == "STATUSTEXT")
    assert INSECURE_TEXT in texts  # in MAVLink 2 chunks
    assert router.status()["signing"]["insecure"] is True
    assert "signing OFF" in router.summary()
    assert dict(router.named_values())["obr_sign"] == 0
    # Unsigned traffic passes, byte for byte, both ways.
    raw = Sender(GCS, 190).pack(setpoint(0.5))
    gcs.deliver(raw)
    assert fc.sent[-1] == raw


# -- ground role ----------------------------------------------------------------------------


def test_ground_role_signs_mavsdk_and_verifies_the_vehicle() -> None:
    clock = Clock()
    router, mavsdk, wifi = make_router(Role.GROUND, clock)
    vehicle = Sender(VEHICLE, 1, KEY, link_id=1, clock=clock)
    forger = Sender(VEHICLE, 1)  # "the vehicle" without the key: forged telemetry
    hb = vehicle.pack(heartbeat("px4", HOLD))
    wifi.deliver(hb)
    pos = vehicle.pack(mavlink.MAVLink_local_position_ned_message(1, 1.0, 2.0, -3.0, 0, 0, 0))
    wifi.deliver(pos)
    wifi.deliver(forger.pack(mavlink.MAVLink_local_position_ned_message(2, 9, 9, 9, 0, 0, 0)))
    assert frames(mavsdk.sent) == [hb, pos]  # to MAVSDK: as they came, signed (MAVSDK accepts)
    assert router.status()["signing"]["rejected_by_reason"]["unsigned"] == 1
    assert router.vehicle.sysid == VEHICLE
    assert router.status()["vehicle_sysid"] == VEHICLE
    # MAVSDK's frames go out signed; MAVSDK's shared sequence is not counted as loss.
    mavsdk_enc = Sender(GCS, 190)
    for i in range(10):
        mavsdk.deliver(mavsdk_enc.pack(setpoint(0.5 + 0.01 * i)))
        mavsdk_enc.mav.seq = (mavsdk_enc.mav.seq + 1) % 256  # the other vehicle's frame
    out = verified_by_pymavlink(wifi.sent)
    assert [m.get_seq() for m in out] == list(range(10))
    assert router.from_local.seq_gaps == 0
    # The router speaks to MAVSDK (its local side), as the vehicle's component 240.
    mavsdk.sent.clear()
    router.reporter.report(4, "ground")
    (text,) = decoded(mavsdk.sent)
    assert text.get_srcSystem() == VEHICLE and text.get_srcComponent() == 240
    assert not text.get_signed()


class BackToBack:
    """MAVSDK -> ground router -> (the WiFi, by hand) -> vehicle router -> PX4, and back."""

    def __init__(self, loss: float = 0.0, seed: int = 0, gs_key: bytes | None = KEY) -> None:
        self.clock = Clock()
        self.vehicle, self.fc, self.v_net = make_router(
            Role.VEHICLE,
            self.clock,
            key=KEY if gs_key is not None else None,
            watchdog=WatchdogConfig(setpoint_timeout_s=0.3, heartbeat_timeout_s=2.5),
        )
        self.ground, self.mavsdk, self.g_net = make_router(Role.GROUND, self.clock, key=gs_key)
        self.rng = random.Random(seed)
        self.loss = loss
        self.dropped = 0

    def carry(self) -> None:
        """Move what each router sent over the hop to the other, losing some."""
        for src, dst in ((self.g_net, self.v_net), (self.v_net, self.g_net)):
            pending, src.sent[:] = list(src.sent), []
            for data in pending:
                if self.rng.random() < self.loss:
                    self.dropped += 1
                    continue
                dst.deliver(data)


def test_back_to_back_mavsdk_sequence_gaps_are_not_loss() -> None:
    b = BackToBack()
    mavsdk = Sender(GCS, 190)
    for i in range(300):
        b.mavsdk.deliver(mavsdk.pack(setpoint(0.5 + 0.001 * i)))
        mavsdk.mav.seq = (mavsdk.mav.seq + 1) % 256  # MAVSDK's next frame: the other vehicle
        b.carry()
    assert len(decoded(b.fc.sent)) == 300
    src = b.vehicle.from_network.sources[(GCS, 190)]
    assert (src.frames, src.seq_gaps, src.lost) == (300, 0, 0)


def test_back_to_back_loss_counters_read_the_hop() -> None:
    b = BackToBack(loss=0.2, seed=11)
    mavsdk = Sender(GCS, 190)
    for i in range(2000):
        b.mavsdk.deliver(mavsdk.pack(setpoint(0.5 + 0.0001 * i)))
        mavsdk.mav.seq = (mavsdk.mav.seq + 1) % 256
        b.carry()
    src = b.vehicle.from_network.sources[(GCS, 190)]
    # Gaps measure exactly what the hop lost (the last frames may hide a trailing gap).
    assert src.frames + src.lost == pytest.approx(2000, abs=3)
    assert src.lost == pytest.approx(b.dropped, abs=3)
    assert 0.15 < src.lost / 2000 < 0.25


def _fly(
    b: BackToBack, seconds: float, px4: Sender, on_tick: Callable[[int], None] = print
) -> None:
    mavsdk = Sender(GCS, 190)
    for i in range(round(seconds * 100)):
        b.clock.t = round(b.clock.t + 0.01, 6)
        if i % 100 == 0:
            b.mavsdk.deliver(mavsdk.pack(heartbeat("gcs")))
            b.fc.deliver(px4.pack(heartbeat("px4", px4.mode)))  # type: ignore[attr-defined]
        b.mavsdk.deliver(mavsdk.pack(setpoint(0.5 + 0.001 * (i % 200), int(b.clock.t * 1000))))
        b.carry()
        b.vehicle.gate.poll()
        if on_tick is not None:
            on_tick(i)


def test_signed_stream_rides_out_20_percent_loss_without_a_false_trip() -> None:
    b = BackToBack(loss=0.2, seed=3)
    px4 = Sender(VEHICLE, 1)
    px4.mode = HOLD  # type: ignore[attr-defined]
    _fly(b, 1.0, px4)
    px4.mode = OFFBOARD  # type: ignore[attr-defined]
    _fly(b, 120.0, px4)  # two minutes at 20 % loss, both ways
    wd = b.vehicle.gate.watchdog
    assert wd.state is WatchdogState.WATCHING, wd.last_trip_reason
    assert wd.trips == 0
    assert b.dropped > 0.15 * 12_000  # the setpoints, heartbeats, and what the vehicle sends
    # The same flight unsigned, same losses: the 1 Hz heartbeat check trips falsely.
    unsigned = BackToBack(loss=0.2, seed=3, gs_key=None)
    px4 = Sender(VEHICLE, 1)
    px4.mode = HOLD  # type: ignore[attr-defined]
    _fly(unsigned, 1.0, px4)
    px4.mode = OFFBOARD  # type: ignore[attr-defined]
    _fly(unsigned, 120.0, px4)
    assert "heartbeat" in unsigned.vehicle.gate.watchdog.last_trip_reason


def test_timesync_probe_measures_the_hop_round_trip() -> None:
    b = BackToBack()
    px4 = Sender(VEHICLE, 1)
    b.fc.deliver(px4.pack(heartbeat("px4", HOLD)))
    b.carry()  # the ground router learns the vehicle's sysid
    assert b.ground.vehicle.sysid == VEHICLE
    for router in (b.vehicle, b.ground):
        assert router.probe_now()
        b.clock.t += 0.004  # 4 ms over the WiFi and back
        b.carry()  # the other router answers, at once and signed
        b.carry()
        assert router.probe.status()["rtt_ms_last"] == pytest.approx(4.0, abs=1e-3)
    # Neither the requests nor the answers reached PX4 or MAVSDK.
    assert not [m for m in decoded(b.fc.sent) if m.get_type() == "TIMESYNC"]
    assert not [m for m in decoded(b.mavsdk.sent) if m.get_type() == "TIMESYNC"]
    assert dict(b.vehicle.named_values())["obr_rtt"] == 4000


def test_timesync_of_others_passes_through() -> None:
    b = BackToBack()
    mavsdk = Sender(GCS, 190)
    # MAVSDK asks PX4 (target 1/1): not the router's business.
    ts = mavlink.MAVLink_timesync_message(0, 123)
    b.mavsdk.deliver(mavsdk.pack(ts))
    b.carry()
    (msg,) = decoded(b.fc.sent)
    assert msg.get_type() == "TIMESYNC" and msg.ts1 == 123


def test_udpin_follows_only_senders_the_router_vouched_for() -> None:
    link = UdpLink(endpoint("udpin:127.0.0.1:0", side="fc"), lambda *a: None, lambda *a: None)
    link.peer_needs_proof = True

    class Transport:
        sent: list[tuple[bytes, Any]] = []

        def get_write_buffer_size(self) -> int:
            return 0

        def sendto(self, data: bytes, addr: Any) -> None:
            self.sent.append((data, addr))

        def close(self) -> None:
            pass

    transport = Transport()
    UdpProtocol(link).connection_made(transport)  # type: ignore[arg-type]
    link._received(b"genuine", ("10.0.0.2", 14540))
    link.accept_sender()
    link._received(b"forged", ("10.6.6.6", 666))  # nobody vouches for it
    assert link.send(b"x")
    assert transport.sent[-1][1] == ("10.0.0.2", 14540)


def test_insecure_ground_station_against_a_signing_vehicle_gets_nothing_through() -> None:
    b = BackToBack(gs_key=None)
    b.vehicle, b.fc, b.v_net = make_router(Role.VEHICLE, b.clock)  # the vehicle signs
    mavsdk = Sender(GCS, 190)
    b.mavsdk.deliver(mavsdk.pack(force_disarm()))
    b.carry()
    assert decoded(b.fc.sent) == []
    assert b.vehicle.status()["signing"]["rejected_by_reason"]["unsigned"] == 1


def test_ticks_of_the_signing_clock_follow_the_router_clock() -> None:
    clock = Clock()
    router, fc, gcs = make_router(Role.VEHICLE, clock)
    px4 = Sender(VEHICLE, 1)
    fc.deliver(px4.pack(heartbeat("px4")))
    clock.t += 1.0
    fc.deliver(px4.pack(heartbeat("px4")))
    a, b_ = frames(gcs.sent)
    ta = int.from_bytes(a[-12:-6], "little")
    tb = int.from_bytes(b_[-12:-6], "little")
    assert ta == unix_to_ticks(NOW)
    assert tb - ta == 100_000


def test_a_probe_answered_twice_is_consumed_twice_and_timed_once() -> None:
    # Two network endpoints (the laptop's router and an observer) may both answer.
    from onboard.framing import MavFramer
    from onboard.linkprobe import TIMESYNC, LinkProbe, timesync_payload
    from onboard.messages import encode_v2

    probe = LinkProbe(compid=191, peer_compid=240)
    request = probe.request(1_000_000, VEHICLE)
    assert request == timesync_payload(0, 1_000_000, VEHICLE, 240)

    def answer(by: int, tc1: int) -> Any:
        raw = encode_v2(TIMESYNC, timesync_payload(tc1, 1_000_000, VEHICLE, 191), 0, VEHICLE, by)
        (frame,) = MavFramer(datagram=True).feed(raw)
        return frame

    assert probe.handle(answer(240, 5), 3_000_000, VEHICLE) == b""
    assert probe.handle(answer(250, 6), 9_000_000, VEHICLE) == b""
    assert probe.answered == 1 and list(probe.rtts_s) == [0.002]
    # A request addressed to us is answered, mirrored; one for PX4 is not ours.
    ask = encode_v2(TIMESYNC, timesync_payload(0, 42, VEHICLE, 191), 0, VEHICLE, 240)
    (frame,) = MavFramer(datagram=True).feed(ask)
    assert probe.handle(frame, 77, VEHICLE) == timesync_payload(77, 42, VEHICLE, 240)
    other = encode_v2(TIMESYNC, timesync_payload(0, 43, VEHICLE, 1), 0, 245, 190)
    (frame,) = MavFramer(datagram=True).feed(other)
    assert probe.handle(frame, 78, VEHICLE) is None


def test_ground_role_drops_another_vehicles_signed_traffic() -> None:
    # One key for the fleet: vehicle 2's genuine telemetry, replayed to vehicle 1's
    # ground router, must not reach MAVSDK's connection for vehicle 1.
    clock = Clock()
    router, mavsdk, wifi = make_router(Role.GROUND, clock)
    v1 = Sender(VEHICLE, 1, KEY, link_id=1, clock=clock)
    v2 = Sender(2, 1, KEY, link_id=1, clock=clock)
    wifi.deliver(v1.pack(heartbeat("px4", HOLD)))
    wifi.deliver(v2.pack(heartbeat("px4", HOLD)))
    wifi.deliver(v2.pack(mavlink.MAVLink_local_position_ned_message(2, 9, 9, 9, 0, 0, 0)))
    assert [m.get_srcSystem() for m in decoded(mavsdk.sent)] == [VEHICLE]
    status = router.status()
    assert status["from_network"]["foreign"] == 2
    assert status["signing"]["rejected"] == 0  # good signatures: not an attack on the key
