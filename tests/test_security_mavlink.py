"""Acceptance of issue 12, MAVLink side: attacks from a process of their own on the network side.

A signing router sits between a fake PX4 (or the emulator) and a signing
ground station, as in the shipped configuration. An attacker -- another
process, on the same network, without the key -- sends to the router's
network side: unsigned arm/disarm (the in-air force-disarm too), mode
changes, a setpoint stream; captured signed frames, replayed; frames signed
with a wrong key; a take-over after the ground station died. Each is dropped,
counted under its reason, and the flight controller is unaffected.
"""

from __future__ import annotations

import json
import socket
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import support.emulator as sim_testing
from pymavlink.dialects.v20 import all as mavlink
from support.mavfakes import (
    LOOPBACK,
    FakeAutopilot,
    FakeGroundStation,
    RouterProcess,
    key_file,
    run_attack,
    wait_until,
)

from onboard.signing import (
    LINK_WINDOW_S,
    START_GRACE_S,
    TICKS_PER_SECOND,
    signature_timestamp,
    unix_to_ticks,
)
from twinlift.px4 import FlightMode, is_offboard

pytestmark = pytest.mark.timeout(120)

OFFBOARD = FlightMode.OFFBOARD.custom_mode
HOLD = FlightMode.HOLD.custom_mode
ROUTER_COMPID = 191
WRONG_KEY = "5a" * 32


def _status(path: Path) -> dict[str, Any]:
    def read() -> dict[str, Any] | None:
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError):
            return None

    return wait_until(read, 5, f"status file {path}")


def _wait_status(path: Path, predicate: Any, what: str) -> dict[str, Any]:
    def check() -> dict[str, Any] | None:
        s = _status(path)
        return s if predicate(s) else None

    return wait_until(check, 10, what)


def _rejected(path: Path, reason: str, n: int) -> dict[str, Any]:
    """The status once ``n`` frames were rejected for ``reason`` (exactly ``n``, checked)."""
    s = _wait_status(
        path, lambda s: s["signing"]["rejected_by_reason"][reason] >= n, f"{n} {reason}"
    )
    assert s["signing"]["rejected_by_reason"][reason] == n
    return s


def _router(status: Path, key: Path, gcs_port: int) -> RouterProcess:
    return RouterProcess(
        [
            "--fc", f"udpin:{LOOPBACK}:0",
            "--gcs", f"udpout:{LOOPBACK}:{gcs_port}",
            "--key", str(key),
            "--watchdog-timeout", "0.3",
            "--status-file", str(status), "--status-interval", "0.1",
        ]
    )  # fmt: skip


def _network_side(gcs: FakeGroundStation) -> tuple[str, int]:
    """Where an attacker reaches the router: the source of its datagrams to the GCS."""
    peer: tuple[str, int] = wait_until(lambda: gcs.peer, 5, "the router's network address")
    return peer


def _wait_signed_before(captured: list[bytes], age_s: float) -> None:
    """Wait until every captured frame was signed more than ``age_s`` ago."""
    newest = max(signature_timestamp(raw) for raw in captured)
    ticks = age_s * TICKS_PER_SECOND
    wait_until(lambda: unix_to_ticks(time.time()) - newest > ticks, age_s + 2, "time to pass")


def _not_the_router(fc: FakeAutopilot, since: float, mtype: str | None = None) -> list[Any]:
    """What reached the flight controller from anyone but the router itself."""
    return [r for r in fc.messages(mtype, since) if r.msg.get_srcComponent() != ROUTER_COMPID]


class Flight:
    """A signing ground station flying a fake PX4 in OFFBOARD through a signing router."""

    def __init__(self, gcs: FakeGroundStation, router: RouterProcess, fc: FakeAutopilot) -> None:
        self.gcs, self.router, self.fc = gcs, router, fc

    def gcs_frames_at_fc(self, since: float) -> list[Any]:
        return [r for r in _not_the_router(self.fc, since) if r.msg.get_srcSystem() == 245]


@pytest.fixture
def keys(tmp_path: Path) -> tuple[Path, bytes]:
    return key_file(tmp_path / "fleet.key")


@pytest.fixture
def status(tmp_path: Path) -> Path:
    return tmp_path / "status.json"


@pytest.fixture
def flight(status: Path, keys: tuple[Path, bytes]) -> Iterator[Flight]:
    path, key = keys
    with (
        FakeGroundStation(key=key) as gcs,
        _router(status, path, gcs.port) as router,
        FakeAutopilot(router.fc_port) as fc,
    ):
        gcs.wait_for("HEARTBEAT", timeout=5)
        gcs.plan.mode = "live"
        fc.wait_for("SET_ATTITUDE_TARGET", timeout=5)
        gcs.request_offboard()
        wait_until(lambda: fc.mode == OFFBOARD, 5, "OFFBOARD")
        _wait_status(status, lambda s: s["watchdog"]["state"] == "watching", "watching")
        yield Flight(gcs, router, fc)


def _unaffected(flight: Flight, since: float) -> None:
    fc = flight.fc
    assert fc.armed, "the vehicle was disarmed"
    assert fc.mode == OFFBOARD, FlightMode.from_custom_mode(fc.mode)
    commands = [
        r
        for r in _not_the_router(fc, since)
        if r.msg.get_type() in ("COMMAND_LONG", "COMMAND_INT", "SET_MODE")
    ]
    assert commands == []


@pytest.mark.parametrize(
    ("attack", "rounds"),
    [
        ("force-disarm", 5),
        ("force-disarm-int", 5),
        ("disarm", 3),
        ("mode-land", 3),
        ("set-mode-land", 3),
    ],
)
def test_unsigned_commands_are_dropped_and_counted(
    flight: Flight, status: Path, attack: str, rounds: int
) -> None:
    since = time.monotonic()
    to = _network_side(flight.gcs)
    sent = run_attack(attack, to, "--count", str(rounds))
    assert sent == rounds
    s = _rejected(status, "unsigned", rounds)
    assert s["signing"]["last_rejected"]["source"] == "245/190"  # it claimed to be the GCS
    _unaffected(flight, since)
    assert s["watchdog"]["state"] == "watching" and s["watchdog"]["trips"] == 0


def test_unsigned_arm_is_dropped(flight: Flight, status: Path) -> None:
    flight.fc.armed = False  # on the ground, disarmed
    since = time.monotonic()
    run_attack("arm", _network_side(flight.gcs), "--count", "3")
    _rejected(status, "unsigned", 3)
    assert not flight.fc.armed
    assert _not_the_router(flight.fc, since, "COMMAND_LONG") == []


def test_unsigned_setpoint_stream_never_reaches_the_fc(flight: Flight, status: Path) -> None:
    since = time.monotonic()
    run_attack("setpoints", _network_side(flight.gcs), "--count", "200")
    _rejected(status, "unsigned", 200)
    setpoints = [r.msg for r in _not_the_router(flight.fc, since, "SET_ATTITUDE_TARGET")]
    assert setpoints, "the ground station's stream goes on"
    assert all(m.thrust >= 0.5 for m in setpoints)  # the attacker's are ~0: none got through
    _unaffected(flight, since)


def test_frames_signed_with_a_wrong_key(flight: Flight, status: Path) -> None:
    since = time.monotonic()
    to = _network_side(flight.gcs)
    run_attack("force-disarm", to, "--count", "3", "--key-hex", WRONG_KEY)
    run_attack("setpoints", to, "--count", "50", "--key-hex", WRONG_KEY)
    _rejected(status, "bad_signature", 53)
    _unaffected(flight, since)
    setpoints = [r.msg for r in _not_the_router(flight.fc, since, "SET_ATTITUDE_TARGET")]
    assert all(m.thrust >= 0.5 for m in setpoints)


def test_replayed_signed_frames_are_refused(
    flight: Flight, status: Path, tmp_path: Path, keys: tuple[Path, bytes]
) -> None:
    # Captured on the network: the ground station's signed traffic (as the FC got it, byte
    # for byte), and a signed command of its own -- here a disarm, the one that matters.
    gcs, fc = flight.gcs, flight.fc
    t_capture = time.monotonic()
    wait_until(lambda: len(flight.gcs_frames_at_fc(t_capture)) >= 50, 5, "traffic to capture")
    captured = [r.raw for r in flight.gcs_frames_at_fc(t_capture)][:50]
    assert all(raw[2] & 0x01 for raw in captured)  # signed, as sent by the GCS
    disarm = gcs.pack(
        mavlink.MAVLink_command_long_message(
            1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0
        )
    )
    captured.append(disarm)  # captured on its way, never delivered
    capture = tmp_path / "captured.hex"
    capture.write_text("".join(raw.hex() + "\n" for raw in captured))
    # Later than the link's own duplicates and reordering could explain.
    _wait_signed_before(captured, LINK_WINDOW_S + 0.2)
    since = time.monotonic()
    frames_before = len(fc.received)
    to = _network_side(gcs)
    run_attack("replay", to, "--frames", str(capture))
    s = _rejected(status, "replayed", len(captured))
    assert s["signing"]["rejected_by_reason"]["duplicate"] == 0
    assert s["signing"]["rejected_by_reason"]["late"] == 0
    _unaffected(flight, since)
    # The FC got no copy of anything captured.
    later = {r.raw for r in fc.received[frames_before:]}
    assert later.isdisjoint(captured)


def test_replays_are_refused_across_a_router_restart(
    status: Path, tmp_path: Path, keys: tuple[Path, bytes]
) -> None:
    path, key = keys
    with FakeGroundStation(key=key) as gcs:
        with _router(status, path, gcs.port) as router, FakeAutopilot(router.fc_port) as fc:
            gcs.wait_for("HEARTBEAT", timeout=5)
            gcs.plan.mode = "live"
            wait_until(lambda: len(fc.messages("SET_ATTITUDE_TARGET")) >= 20, 5, "a stream")
            captured = [r.raw for r in fc.messages("SET_ATTITUDE_TARGET")][:20]
            gcs.plan.mode = "silent"
            gcs.plan.heartbeat = False
        # systemd restarts the router; the attacker replays what it captured before. (Frames
        # signed within START_GRACE_S of the new start would pass as a new stream: wait.)
        capture = tmp_path / "before-restart.hex"
        capture.write_text("".join(raw.hex() + "\n" for raw in captured))
        _wait_signed_before(captured, START_GRACE_S + 0.2)
        second = tmp_path / "second.json"
        t_second = time.monotonic()
        with _router(second, path, gcs.port) as router, FakeAutopilot(router.fc_port) as fc:
            wait_until(lambda: gcs.messages("HEARTBEAT", since=t_second), 5, "the new router")
            # The router has never seen this stream: only its start tells a replay.
            run_attack("replay", _network_side(gcs), "--frames", str(capture))
            _rejected(second, "replayed", 20)
            assert fc.messages("SET_ATTITUDE_TARGET") == []


def test_take_over_after_the_ground_station_died_is_refused(
    flight: Flight, status: Path, keys: tuple[Path, bytes]
) -> None:
    gcs, fc = flight.gcs, flight.fc
    to = _network_side(gcs)
    port = gcs.port
    gcs.close()  # the ground station dies
    wait_until(lambda: fc.mode == HOLD, 3, "hold after the ground station died")
    _wait_status(status, lambda s: s["watchdog"]["state"] == "locked", "locked")
    since = time.monotonic()
    # Unsigned and with a wrong key, claiming the ground station's sysid: a fresh stream,
    # heartbeats and OFFBOARD requests for 1.5 s each.
    n = run_attack("takeover", to, "--count", "150")
    m = run_attack("takeover", to, "--count", "150", "--key-hex", WRONG_KEY)
    _rejected(status, "unsigned", n)
    s = _rejected(status, "bad_signature", m)
    assert fc.mode == HOLD
    assert _not_the_router(fc, since) == []  # not one frame reached the FC
    assert s["watchdog"]["state"] == "locked"
    # The real ground station, restarted (with the key), still can.
    with FakeGroundStation(port=port, key=keys[1]) as gcs2:
        gcs2.wait_for("HEARTBEAT", timeout=5)
        gcs2.plan.mode = "live"
        wait_until(lambda: len(gcs2.messages("HEARTBEAT")) > 3, 5, "a few heartbeats")
        gcs2.request_offboard()
        wait_until(lambda: fc.mode == OFFBOARD, 3, "the genuine take-over")


# -- against the emulator ---------------------------------------------------------------------


def _px4_heartbeats(gcs: FakeGroundStation, since: float) -> list[Any]:
    return [
        r.msg
        for r in gcs.messages("HEARTBEAT", since)
        if r.msg.autopilot == mavlink.MAV_AUTOPILOT_PX4
    ]


def _altitude(gcs: FakeGroundStation) -> float:
    return -gcs.messages("LOCAL_POSITION_NED")[-1].msg.z


def test_unsigned_force_disarm_leaves_the_emulated_vehicle_armed_and_flying(
    status: Path, keys: tuple[Path, bytes]
) -> None:
    path, key = keys
    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as vehicle2_sink,
        FakeGroundStation(key=key) as gcs,
        _router(status, path, gcs.port) as router,
    ):
        vehicle2_sink.bind((LOOPBACK, 0))
        with sim_testing.EmulatorProcess(
            "indoor",
            ["--hover", "--no-imu"],
            gcs_ports=[router.fc_port, vehicle2_sink.getsockname()[1]],
        ):
            gcs.wait_for(
                "HEARTBEAT", lambda m: m.autopilot == mavlink.MAV_AUTOPILOT_PX4, timeout=15
            )
            wait_until(lambda: len(gcs.messages("LOCAL_POSITION_NED")) > 10, 5, "telemetry")
            start_alt = _altitude(gcs)
            assert start_alt > 1.0  # hovering
            to = _network_side(gcs)
            since = time.monotonic()
            run_attack("force-disarm", to, "--count", "10", "--rate", "20")
            _rejected(status, "unsigned", 10)
            # Two seconds on: still armed, in HOLD, at the same height.
            wait_until(lambda: time.monotonic() - since > 2.0, 3, "two seconds")
            beats = _px4_heartbeats(gcs, since)
            assert beats and all(b.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED for b in beats)
            assert not any(is_offboard(b.custom_mode) for b in beats)
            assert abs(_altitude(gcs) - start_alt) < 0.2
            # The same command signed with the fleet key is obeyed: the check above is real.
            gcs.send(
                mavlink.MAVLink_command_long_message(
                    1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0
                )
            )
            t = time.monotonic()
            gcs.wait_for(
                "HEARTBEAT",
                lambda m: (
                    m.autopilot == mavlink.MAV_AUTOPILOT_PX4
                    and not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
                ),
                timeout=5,
                since=t,
            )
