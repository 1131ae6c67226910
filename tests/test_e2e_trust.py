"""Acceptance of issue 12 through the whole ground station: attacks while it flies.

The field (:class:`support.field.Field`, on loopback) is what a deployment runs: each
vehicle's signing router in front of the emulated PX4, the broker with users, the
ACL and TLS, the swing sensor, and ``groundstation fly`` with its own ground routers.
While the mission flies, attackers -- each a process of its own, on the network side,
without the keys -- send to the vehicle's router: unsigned arm/disarm (the in-air
force-disarm too), mode changes and a setpoint stream, frames signed with a wrong
key, and signed frames captured from the ground station's own traffic, replayed;
to the ground station's router: forged telemetry of the vehicle; to the broker:
anonymous and wrong-password clients; and, with the sensor's own password (a stolen
one), malformed, oversized, out-of-order and future samples. Each is refused and
counted -- by the router that got it, the broker, or the station's swing receiver --
and the vehicles fly on unaffected: the mission completes with both in OFFBOARD
throughout. A second flight has its ground station killed: the vehicles hold, and a
take-over from the network is refused.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import socket
import struct
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from support.field import Field, ModeObserver, Topology
from support.mavfakes import run_attack

from groundstation.flightlog.reader import iter_messages, read_log
from groundstation.missions import load_mission
from onboard.framing import MavFramer
from swing_sensor.broker import find_mosquitto
from twinlift.tables import dump_toml

pytestmark = [
    pytest.mark.timeout(240),
    pytest.mark.skipif(find_mosquitto() is None, reason="users, the ACL and TLS need mosquitto"),
]

OFFBOARD_MAIN = 6
AUTO_MAIN = 4
WRONG_KEY = "5a" * 32


def _mission(tmp: Path, duration_s: float) -> Path:
    raw = json.loads(json.dumps(load_mission("indoor").raw))
    raw["mission"]["duration_s"] = duration_s
    raw["mission"]["name"] = "trust"
    raw["flight"] = {"hover_s": 0.0, "land": False}
    # Not the subject here: a swing sample late under the machine's load flies on (the last
    # angle, rate 0) rather than ending the flight that carries the attacks.
    raw["policy"] = {"stale_swing": "continue", "stale_grace_s": 0.5}
    raw["emulator"] = {"telemetry": {"heartbeat_hz": 20.0}}
    path = tmp / "trust.toml"
    path.write_text(dump_toml(raw))
    return path


class LoopbackCapture:
    """What an eavesdropper on the network sees: UDP datagrams to ``port`` (AF_PACKET on lo)."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.datagrams: list[bytes] = []
        self.sock = socket.socket(socket.AF_PACKET, socket.SOCK_DGRAM, socket.htons(0x0800))
        self.sock.bind(("lo", 0))
        self.sock.settimeout(0.1)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                packet = self.sock.recv(65536)
            except OSError:
                continue
            ihl = (packet[0] & 0x0F) * 4
            if packet[9] != 17 or len(packet) < ihl + 8:
                continue
            dport = struct.unpack_from("!H", packet, ihl + 2)[0]
            if dport == self.port:
                self.datagrams.append(packet[ihl + 8 :])

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.sock.close()


def _frames(datagrams: list[bytes]) -> int:
    framer = MavFramer(datagram=True)
    return sum(len(framer.feed(d)) for d in datagrams)


async def _mqtt_attacks(field: Field) -> dict[str, Any]:
    """Anonymous, wrong password, the station's identity publishing, and bad samples."""
    import aiomqtt

    from swing_sensor.acl import GROUNDSTATION_USER, SENSOR_USER
    from swing_sensor.payload import SAMPLE_TOPIC

    broker = field.security.broker
    assert broker is not None and broker.ca_file is not None
    ctx = broker.address().tls.context()
    out: dict[str, Any] = {}
    for name, user, password in (
        ("anonymous", None, None),
        ("wrong_password", SENSOR_USER, "not-the-password"),
    ):
        try:
            async with aiomqtt.Client(
                broker.host, broker.port, username=user, password=password,
                tls_context=ctx, identifier=f"attacker-{name}",
            ) as c:  # fmt: skip
                await c.publish(SAMPLE_TOPIC, b'{"v":1}')
            out[name] = "connected"
        except aiomqtt.MqttError as e:
            out[name] = f"refused: {e}"
    gs_password = field.security.password_file(GROUNDSTATION_USER).read_text().strip()
    async with aiomqtt.Client(
        broker.host, broker.port, username=GROUNDSTATION_USER, password=gs_password,
        tls_context=ctx, identifier="attacker-gs",
    ) as c:  # fmt: skip
        # Denied by the ACL (the station only subscribes): dropped, never delivered.
        for _ in range(5):
            await c.publish(SAMPLE_TOPIC, b'{"v":1,"t":1,"seq":0}')
    # A stolen sensor password: bad samples into the live stream, counted by reason.
    password = field.security.password_file(SENSOR_USER).read_text().strip()
    now = time.time()
    bad = {
        "not_json": b"{not json",
        "oversized": b'{"v":1,"pad":"' + b"x" * 900 + b'"}',
        "too_deep": b"[" * 40 + b"]" * 40,
        "huge_number": b'{"v":1,"t":1,"seq":' + b"9" * 400 + b"}",
        "out_of_range": json.dumps(
            {"v": 1, "t": now, "seq": 10**9, "swing_angle": 3.0, "swing_rate": 0.0, "quality": "ok"}
        ).encode(),  # fmt: skip
        "out_of_order": json.dumps(
            {
                "v": 1,
                "t": now - 30.0,
                "seq": 0,
                "swing_angle": 0.5,
                "swing_rate": 0.0,
                "quality": "ok",
            }
        ).encode(),  # fmt: skip
        "future": json.dumps(
            {
                "v": 1,
                "t": now + 30.0,
                "seq": 10**9,
                "swing_angle": 0.5,
                "swing_rate": 0.0,
                "quality": "ok",
            }
        ).encode(),  # fmt: skip
    }
    async with aiomqtt.Client(
        broker.host, broker.port, username=SENSOR_USER, password=password,
        tls_context=ctx, identifier="attacker-stolen",
    ) as c:  # fmt: skip
        for payload in bad.values():
            await c.publish(SAMPLE_TOPIC, payload)
            await asyncio.sleep(0.05)
    out["bad"] = sorted(bad)
    return out


@pytest.fixture(scope="module")
def attacked(tmp_path_factory):
    """One flight of ``groundstation fly`` in the field, attacked while it transports."""
    tmp = tmp_path_factory.mktemp("trust")
    topo = Topology.loopback()
    field = Field(_mission(tmp, 16.0), tmp / "field", topo)
    result: dict[str, Any] = {}
    with field, ModeObserver(field.mirror_ports, ["127.0.0.1", "127.0.0.1"]) as obs:
        station = field.fly("--controller", "pid")
        t_off = obs.wait(lambda m, _s: m == OFFBOARD_MAIN, 90, "both in OFFBOARD")
        links = field.router_status(0)["network_links"]
        host, port = links[0]["local"].rsplit(":", 1)
        vehicle = (host, int(port))  # vehicle 1's router, its network side
        capture = LoopbackCapture(int(port)) if os.geteuid() == 0 else None
        time.sleep(1.0)
        sent: dict[str, int] = {}
        sent["force-disarm"] = run_attack("force-disarm", vehicle, "--count", "5")
        sent["disarm"] = run_attack("disarm", vehicle, "--count", "3")
        sent["mode-land"] = run_attack("mode-land", vehicle, "--count", "3")
        sent["set-mode-land"] = run_attack("set-mode-land", vehicle, "--count", "3")
        sent["setpoints"] = run_attack("setpoints", vehicle, "--count", "200")
        sent["wrong-key"] = run_attack(
            "setpoints", vehicle, "--count", "50", "--key-hex", WRONG_KEY
        )
        ground = ("127.0.0.1", field.ground_ports[0])  # the station's router for vehicle 1
        sent["telemetry"] = run_attack(
            "telemetry", ground, "--sysid", "1", "--compid", "1", "--count", "20"
        )
        sent["telemetry-wrong-key"] = run_attack(
            "telemetry", ground, "--sysid", "1", "--compid", "1", "--count", "10",
            "--key-hex", WRONG_KEY,
        )  # fmt: skip
        result["mqtt"] = asyncio.run(_mqtt_attacks(field))
        if capture is not None:
            capture.close()
            captured = capture.datagrams[:40]
            frames_file = tmp / "captured.hex"
            frames_file.write_text("".join(d.hex() + "\n" for d in captured))
            time.sleep(1.5)  # older than a second: a replay, not the network's duplicate
            sent["replay"] = run_attack("replay", vehicle, "--frames", str(frames_file))
            result["replayed_frames"] = _frames(captured)
        t_attacks = time.monotonic()
        assert station.finish(120) == 0, station.tail()
        result["doc"] = station.json()
        result["vehicle"] = field.router_status(0)
        result["modes"] = obs.modes
        result["window"] = (t_off, t_attacks)
    result["sent"] = sent
    return result


def test_the_mission_completes_with_both_vehicles_unaffected(attacked):
    doc = attacked["doc"]
    assert doc["outcome"] == "completed", doc
    t_off, t_end = attacked["window"]
    for sysid in (1, 2):
        during = [(m, armed) for t, m, _s, armed in attacked["modes"][sysid] if t_off <= t <= t_end]
        assert during and all(m == OFFBOARD_MAIN and armed for m, armed in during), during[-5:]


def test_unsigned_commands_and_setpoints_are_refused_and_counted(attacked):
    s = attacked["vehicle"]
    sent = attacked["sent"]
    unsigned = sum(sent[k] for k in ("force-disarm", "disarm", "mode-land", "set-mode-land"))
    unsigned += sent["setpoints"]
    rejected = s["signing"]["rejected_by_reason"]
    assert rejected["unsigned"] == unsigned, rejected
    assert rejected["bad_signature"] == sent["wrong-key"], rejected
    assert s["watchdog"]["trips"] == 0  # never held: the stream stayed the station's


def test_captured_signed_frames_replayed_are_refused(attacked):
    if "replay" not in attacked["sent"]:
        pytest.skip("capturing loopback traffic needs root (AF_PACKET)")
    assert attacked["replayed_frames"] > 0
    rejected = attacked["vehicle"]["signing"]["rejected_by_reason"]
    assert rejected["replayed"] == attacked["replayed_frames"], rejected


def test_forged_telemetry_is_refused_reported_and_never_flown(attacked):
    doc = attacked["doc"]
    log = read_log(doc["log"])
    health = [m for _, m in iter_messages(log, "/link/health")][-1]
    v1 = health["vehicles"][0]
    # Each round two datagrams: a heartbeat in LAND, disarmed; a position 5 m away.
    assert v1["rejected"]["unsigned"] == attacked["sent"]["telemetry"], v1
    assert v1["rejected"]["bad_signature"] == attacked["sent"]["telemetry-wrong-key"], v1
    events = [
        m.get("message") or m.get("reason", "") for _, m in iter_messages(log, "/mission/event")
    ]
    assert any("claiming vehicle 1's system id 1" in e for e in events), events
    # None of it reached MAVSDK: no jump in vehicle 1's telemetry, never seen disarmed.
    tel = [m for _, m in iter_messages(log, "/vehicle1/telemetry")]
    assert all(abs(m["position"][0]) < 3.0 for m in tel)
    assert not any("disarmed" in e or "implausible" in e for e in events)


def test_mqtt_attackers_are_refused_and_bad_samples_counted_by_reason(attacked):
    mqtt = attacked["mqtt"]
    assert mqtt["anonymous"].startswith("refused"), mqtt
    assert mqtt["wrong_password"].startswith("refused"), mqtt
    log = read_log(attacked["doc"]["log"])
    swing = [m for _, m in iter_messages(log, "/link/health")][-1]["swing"]
    rejected = swing["rejected"]
    for reason in ("not_json", "oversized", "too_deep", "huge_number", "out_of_range"):
        assert rejected.get(reason) == 1, (reason, rejected)
    for reason in ("out_of_order", "future"):
        assert rejected.get(reason, 0) >= 1, (reason, rejected)
    # The station's identity cannot publish (ACL): its samples never arrived ("invalid").
    assert "invalid" not in rejected, rejected
    assert swing["reader_faults"] == 0 and swing["secure"]


def test_take_over_after_the_ground_station_dies_is_refused(tmp_path):
    topo = Topology.loopback()
    field = Field(_mission(tmp_path, 30.0), tmp_path / "field", topo)
    with field, ModeObserver(field.mirror_ports, ["127.0.0.1", "127.0.0.1"]) as obs:
        station = field.fly("--controller", "pid")
        t_off = obs.wait(lambda m, _s: m == OFFBOARD_MAIN, 90, "both in OFFBOARD")
        while time.monotonic() < t_off + 1.0:
            time.sleep(0.05)
        os.killpg(station.pid, signal.SIGKILL)  # the ground station dies
        obs.wait(lambda m, _s: m == AUTO_MAIN, 5, "both holding after the station died")
        # Where the station's router listened, an attacker now listens: the vehicle's
        # router sends there; its datagrams say where to answer.
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        deadline = time.monotonic() + 10
        while True:
            try:
                sock.bind(("127.0.0.1", field.ground_ports[0]))
                break
            except OSError:  # the ground router is still on its way out
                assert time.monotonic() < deadline, "the station's router never went away"
                time.sleep(0.05)
        sock.settimeout(5)
        _data, vehicle = sock.recvfrom(65536)
        sock.close()
        t_attack = time.monotonic()
        sent = run_attack("takeover", vehicle, "--count", "300")
        sent_wrong = run_attack("takeover", vehicle, "--count", "100", "--key-hex", WRONG_KEY)
        time.sleep(0.5)
        s = field.router_status(0)
        assert s["watchdog"]["state"] == "locked" and s["watchdog"]["trips"] == 1, s["watchdog"]
        rejected = s["signing"]["rejected_by_reason"]
        assert rejected["unsigned"] >= sent and rejected["bad_signature"] >= sent_wrong, rejected
        # Vehicle 1 never went back to OFFBOARD: it holds.
        assert not obs.seen(1, lambda m, _s: m == OFFBOARD_MAIN, t_attack), obs.modes[1][-3:]
        assert obs.mode(1) == (AUTO_MAIN, 3)  # AUTO.LOITER
    with contextlib.suppress(Exception):
        station.kill()


def test_the_sims_stack_signs_and_its_broker_refuses_anonymous_clients(tmp_path):
    """``groundstation sim`` runs what the field runs: keys, and a broker with users and TLS."""
    import stat

    import aiomqtt

    from groundstation.flight.config import FlightConfig
    from sim_bridge.stack import EmulatedStack
    from swing_sensor.payload import SAMPLE_TOPIC

    stack = EmulatedStack(load_mission("indoor"), tmp_path)
    with stack:
        assert stack.security.secure_broker and stack.broker is not None
        derived = load_mission(stack.mission_path)
        links = FlightConfig.from_raw(derived.raw, derived.source).links
        assert links.signing and links.signing_problem() is None
        assert all(stat.S_IMODE(os.stat(k).st_mode) == 0o600 for k in links.keys)
        assert links.mqtt.startswith("mqtts://") and links.mqtt_password_file
        for name in ("router1", "router2"):
            assert "signing=on" in "\n".join(stack.child(name).output())
        address = links.broker_address()

        async def clients() -> tuple[str, int]:
            ctx = address.tls.context()
            try:
                async with aiomqtt.Client(
                    address.host, address.port, tls_context=ctx, identifier="anonymous"
                ):
                    refused = "connected"
            except aiomqtt.MqttError as e:
                refused = str(e)
            got = 0
            async with aiomqtt.Client(**address.client_options(ctx), identifier="gs") as c:
                await c.subscribe(SAMPLE_TOPIC)
                async with asyncio.timeout(10):
                    async for _m in c.messages:
                        got += 1
                        if got >= 5:
                            break
            return refused, got

        refused, got = asyncio.run(clients())
        assert "Not authorized" in refused, refused
        assert got == 5  # the sensor publishes with its own login, the station reads with its


def _children(pid: int) -> list[int]:
    """The child processes of ``pid`` (Linux: /proc/PID/task/*/children)."""
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(OSError):
            out += [int(c) for c in (task / "children").read_text().split()]
    return out


def test_a_dead_ground_router_is_restarted_and_the_flight_resumes(tmp_path):
    """No command reaches a vehicle whose ground router died: reported, restarted, resumed.

    Mid-way through a smooth move: the resume plans it again from where the vehicles held
    (its old clock ran on through the hold), and the log replays through a fresh
    controller exactly, re-plan included.
    """
    from groundstation.flightlog.replay import RERUN_TOLERANCE_N, rerun_controller

    path = _mission(tmp_path, 12.0)
    raw = load_mission(path).raw
    raw["policy"]["stale_telemetry"] = "resume"
    path.write_text(dump_toml(raw))
    field = Field(path, tmp_path / "field", Topology.loopback())
    with field, ModeObserver(field.mirror_ports, ["127.0.0.1", "127.0.0.1"]) as obs:
        station = field.fly("--controller", "pid", "--reference", "smooth")
        t_off = obs.wait(lambda m, _s: m == OFFBOARD_MAIN, 90, "both in OFFBOARD")
        while time.monotonic() < t_off + 1.5:
            time.sleep(0.05)
        routers = [
            pid
            for pid in _children(station.pid)
            if "--role" in Path(f"/proc/{pid}/cmdline").read_text()
        ]
        assert len(routers) == 2, routers
        # Frozen first, until vehicle 1's own router has held it (a kill alone races the
        # restart, 0.2-0.45 s, against that router's 0.3 s watchdog), then killed.
        os.kill(routers[0], signal.SIGSTOP)
        try:
            t_stop = time.monotonic()
            while not obs.seen(1, lambda m, _s: m != OFFBOARD_MAIN, t_stop):
                assert time.monotonic() < t_stop + 10, "vehicle 1 was never held"
                time.sleep(0.01)
        finally:
            os.kill(routers[0], signal.SIGKILL)
        assert station.finish(120) == 0, station.tail()
        doc = station.json()
    assert doc["outcome"] == "completed" and "recover" in doc["phases"], doc
    events = [m for _, m in iter_messages(read_log(doc["log"]), "/mission/event")]
    said = [e.get("reason") or e.get("message", "") for e in events]
    assert any("ground router gs-q" in s and "no command reaches vehicle" in s for s in said)
    assert any("restarted (pid" in s for s in said), said
    assert any(s.startswith("resumed transport") for s in said), said
    resumed = next(e for e in events if str(e.get("message", "")).startswith("resumed transport"))
    assert "re-planned from here" in resumed["message"], resumed["message"]
    rerun = rerun_controller(doc["log"])
    assert rerun.ticks > 500 and rerun.max_abs_difference_n <= RERUN_TOLERANCE_N, rerun
