"""The router process between fake flight controllers and ground stations on loopback."""

from __future__ import annotations

import json
import random
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import all as mavlink
from support.mavfakes import (
    LOOPBACK,
    FakeAutopilot,
    FakeGroundStation,
    MavSocket,
    RouterProcess,
    key_file,
    wait_until,
)

from twinlift.px4 import FlightMode

TIMEOUT = 0.3
SLACK = 0.05  # the acceptance bound: trip within timeout + 50 ms, as the router measures it
# Seen from another process on 2 busy cores, scheduling adds to that; the tight
# wall-clock figures are the benchmark's (bench/bench_onboard_latency.py).
E2E_SLACK = 0.25
ROUTER_COMPID = 191
OFFBOARD = FlightMode.OFFBOARD.custom_mode
HOLD = FlightMode.HOLD.custom_mode

pytestmark = pytest.mark.timeout(60)


def _router(
    gcs_ports: list[int], status: Path, *extra: str, key: Path | None = None
) -> RouterProcess:
    """A router process; signing with ``key``, else ``--insecure`` (forwarding byte for byte)."""
    args = ["--fc", f"udpin:{LOOPBACK}:0", "--status-file", str(status), "--status-interval", "0.1"]
    for port in gcs_ports:
        args += ["--gcs", f"udpout:{LOOPBACK}:{port}"]
    args += ["--key", str(key)] if key is not None else ["--insecure"]
    return RouterProcess([*args, *extra])


def _status(path: Path) -> dict:
    def read() -> dict | None:
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError):
            return None

    return wait_until(read, 5, f"status file {path}")


def _wait_status(path: Path, predicate, what: str) -> dict:
    def check() -> dict | None:
        s = _status(path)
        return s if predicate(s) else None

    return wait_until(check, 5, what)


def _not_router(datagram: bytes) -> bool:
    # The router's own STATUSTEXT / NAMED_VALUE_INT come from component 191.
    return not (datagram[0] == 0xFD and datagram[6] == ROUTER_COMPID)


def _sample_frames(mav: mavlink.MAVLink, rng: random.Random, n: int) -> list[bytes]:
    frames = []
    for i in range(n):
        kind = i % 4
        if kind == 0:
            msg = mavlink.MAVLink_attitude_message(i, *(rng.uniform(-1, 1) for _ in range(6)))
        elif kind == 1:
            msg = mavlink.MAVLink_statustext_message(6, f"frame {i} {rng.random()}".encode())
        elif kind == 2:
            msg = mavlink.MAVLink_local_position_ned_message(
                i, *(rng.uniform(-5, 5) for _ in range(6))
            )
        else:
            msg = mavlink.MAVLink_param_value_message(b"MPC_Z_P", rng.random(), 9, 10, i)
        frames.append(bytes(msg.pack(mav, force_mavlink1=(i % 17 == 16))))
        mav.seq = (mav.seq + 1) % 256
    return frames


def _router_commands(fc: FakeAutopilot) -> list:
    return [r for r in fc.mode_commands if r.msg.get_header().srcComponent == ROUTER_COMPID]


@pytest.fixture
def status_path(tmp_path: Path) -> Path:
    return tmp_path / "status.json"


@pytest.fixture
def signing(tmp_path: Path) -> tuple[Path, bytes]:
    """A key file (as ``onboard keygen`` writes it) and its key."""
    return key_file(tmp_path / "q1.key")


def test_traffic_passes_both_ways_byte_for_byte(status_path: Path) -> None:
    rng = random.Random(11)
    with (
        MavSocket(245, 190) as gcs,
        _router([gcs.port], status_path, "--no-watchdog") as router,
        MavSocket(1, 1, (LOOPBACK, router.fc_port)) as fc,
    ):
        signed = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        signed.signing.secret_key = bytes(32)
        signed.signing.sign_outgoing = True
        up = _sample_frames(fc.mav, rng, 60) + _sample_frames(signed, rng, 5)
        datagrams = [*up, up[0] + up[1] + up[2]]  # one datagram may carry several frames
        for d in datagrams:
            fc.send_raw(d)
            time.sleep(0.001)  # pace like a 1 kHz link; the kernel buffer is not the test
        wait_until(
            lambda: len([d for d in gcs.datagrams if _not_router(d)]) >= len(datagrams),
            5,
            "FC traffic at the GCS",
        )
        assert [d for d in gcs.datagrams if _not_router(d)] == datagrams

        down = _sample_frames(gcs.mav, rng, 60)
        for d in down:
            gcs.send_raw(d)
            time.sleep(0.001)
        wait_until(lambda: len(fc.datagrams) >= len(down), 5, "GCS traffic at the FC")
        assert fc.datagrams == down

        s = _wait_status(
            status_path,
            lambda s: s["from_network"]["frames"] == len(down),
            "counters",
        )
        assert s["from_local"]["frames"] == len(up) + 3
        assert s["from_local"]["bytes"] == sum(len(d) for d in datagrams)
        assert s["from_local"]["malformed"] == 0
        assert s["from_network"]["malformed"] == 0
        assert s["from_local"]["sources"]["1/1"]["frames"] == len(up) + 3


def test_malformed_frames_are_dropped_and_counted(status_path: Path) -> None:
    rng = random.Random(5)
    with (
        MavSocket(245, 190) as gcs,
        _router([gcs.port], status_path) as router,
        MavSocket(1, 1, (LOOPBACK, router.fc_port)) as fc,
    ):
        good = _sample_frames(fc.mav, rng, 4)
        bad_crc = bytearray(_sample_frames(fc.mav, rng, 1)[0])
        bad_crc[-2] ^= 0x5A
        fc.send_raw(good[0])
        fc.send_raw(bytes(bad_crc))
        fc.send_raw(b"\x00garbage\xff" * 3)
        fc.send_raw(good[1] + bytes(bad_crc) + good[2])
        fc.send_raw(good[3][:-4])  # truncated
        wait_until(lambda: len([d for d in gcs.datagrams if _not_router(d)]) >= 2, 5, "good frames")
        s = _wait_status(
            status_path, lambda s: s["from_local"]["malformed"] >= 4, "malformed count"
        )
        assert [d for d in gcs.datagrams if _not_router(d)] == [good[0], good[1] + good[2]]
        assert s["from_local"]["malformed_by_reason"] == {
            "bad_crc": 2,
            "garbage": 1,
            "truncated": 1,
        }
        assert s["from_local"]["frames"] == 3

        # And the other way.
        g = _sample_frames(gcs.mav, rng, 2)
        gcs.send_raw(g[0] + b"\xfd\x09\x00junk" + g[1])
        wait_until(lambda: fc.datagrams, 5, "GCS frames at the FC")
        assert fc.datagrams == [g[0] + g[1]]
        s = _wait_status(
            status_path, lambda s: s["from_network"]["malformed"] == 1, "malformed count down"
        )
        # The router keeps running.
        assert router.running


def test_odd_but_valid_commands_pass_and_the_router_survives(status_path: Path) -> None:
    with (
        MavSocket(245, 190) as gcs,
        _router([gcs.port], status_path) as router,
        MavSocket(1, 1, (LOOPBACK, router.fc_port)) as fc,
    ):
        fc.send_raw(_sample_frames(fc.mav, random.Random(0), 1)[0])
        gcs.wait_for("ATTITUDE", timeout=5)
        nan = float("nan")
        odd = [
            gcs.pack(
                mavlink.MAVLink_command_long_message(
                    1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, nan, float("inf"), nan, 0, 0, 0, 0
                )
            ),
            gcs.pack(
                mavlink.MAVLink_set_attitude_target_message(
                    0, 1, 1, 7, [nan] * 4, nan, nan, nan, nan
                )
            ),
            gcs.pack(mavlink.MAVLink_set_mode_message(1, 255, 0xFFFFFFFF)),
        ]
        for frame in odd:
            gcs.send_raw(frame)
        wait_until(lambda: len(fc.datagrams) >= len(odd), 5, "odd frames at the FC")
        assert fc.datagrams == odd
        s = _wait_status(status_path, lambda s: s["from_network"]["frames"] == 3, "counted")
        assert s["internal_errors"] == 0


def test_sequence_gaps_are_counted_per_source(status_path: Path) -> None:
    rng = random.Random(2)
    with (
        MavSocket(245, 190) as gcs,
        _router([gcs.port], status_path) as router,
        MavSocket(1, 1, (LOOPBACK, router.fc_port)) as fc,
    ):
        for _ in range(5):
            fc.send_raw(_sample_frames(fc.mav, rng, 1)[0])
        fc.mav.seq += 7  # seven frames "lost on the link"
        for _ in range(5):
            fc.send_raw(_sample_frames(fc.mav, rng, 1)[0])
        s = _wait_status(status_path, lambda s: s["from_local"]["frames"] == 10, "10 frames")
        assert s["from_local"]["seq_gaps"] == 1
        assert s["from_local"]["lost"] == 7


def test_two_ground_stations(status_path: Path) -> None:
    rng = random.Random(3)
    with (
        MavSocket(245, 190) as gcs,
        MavSocket(255, 190) as observer,
        _router([gcs.port, observer.port], status_path, "--no-watchdog") as router,
        MavSocket(1, 1, (LOOPBACK, router.fc_port)) as fc,
    ):
        up = _sample_frames(fc.mav, rng, 10)
        for d in up:
            fc.send_raw(d)
        for sock in (gcs, observer):
            wait_until(lambda s=sock: len(s.datagrams) >= 10, 5, "traffic at both GCS")
            assert [d for d in sock.datagrams if _not_router(d)] == up
        a = _sample_frames(gcs.mav, rng, 1)[0]
        b = _sample_frames(observer.mav, rng, 1)[0]
        gcs.send_raw(a)
        wait_until(lambda: len(fc.datagrams) >= 1, 5, "GCS frame at the FC")
        observer.send_raw(b)
        wait_until(lambda: len(fc.datagrams) >= 2, 5, "observer frame at the FC")
        assert fc.datagrams == [a, b]


@pytest.fixture
def offboard_flight(
    status_path: Path, signing: tuple[Path, bytes]
) -> Iterator[tuple[FakeGroundStation, RouterProcess, FakeAutopilot]]:
    """A live, signing ground station flying a fake PX4 in OFFBOARD through a signing router."""
    path, key = signing
    with (
        FakeGroundStation(key=key) as gcs,
        _router([gcs.port], status_path, "--watchdog-timeout", str(TIMEOUT), key=path) as router,
        FakeAutopilot(router.fc_port) as fc,
    ):
        gcs.wait_for("HEARTBEAT", timeout=5)  # the router forwards the FC; the GCS learns it
        gcs.plan.mode = "live"
        fc.wait_for("SET_ATTITUDE_TARGET", timeout=5)
        gcs.request_offboard()
        wait_until(lambda: fc.mode == OFFBOARD, 5, "OFFBOARD at the fake FC")
        _wait_status(status_path, lambda s: s["watchdog"]["state"] == "watching", "watching")
        time.sleep(0.5)  # half a second of healthy offboard flight: no trip
        assert fc.mode == OFFBOARD
        yield gcs, router, fc


@pytest.mark.parametrize("failure", ["silent", "frozen"])
def test_watchdog_fires_within_timeout_and_vehicle_holds(
    offboard_flight: tuple[FakeGroundStation, RouterProcess, FakeAutopilot],
    failure: str,
    status_path: Path,
) -> None:
    gcs, router, fc = offboard_flight
    gcs.plan.mode = failure
    command = wait_until(lambda: _router_commands(fc), 3, "failsafe DO_SET_MODE")[0]
    # The acceptance bound, on the router's own clock: last changed setpoint
    # (silent: last setpoint) received -> failsafe command sent.
    s = _wait_status(status_path, lambda s: s["watchdog"]["trips"] == 1, "one trip")
    measured = s["watchdog"]["last_trip_latency_s"]
    assert TIMEOUT < measured <= TIMEOUT + SLACK, f"router measured {measured:.4f} s"
    # End to end, across three processes: looser.
    latency = command.t - gcs.plan.last_changed_t
    assert TIMEOUT - 0.02 < latency <= TIMEOUT + E2E_SLACK, f"watchdog fired after {latency:.3f} s"
    assert command.msg.get_header().srcComponent == ROUTER_COMPID
    mode = FlightMode.from_main_sub(int(command.msg.param2), int(command.msg.param3))
    assert mode is FlightMode.HOLD
    assert fc.mode == HOLD
    s = _wait_status(status_path, lambda s: s["watchdog"]["state"] == "locked", "locked")
    assert failure in s["watchdog"]["last_trip_reason"]
    text = gcs.wait_for("STATUSTEXT", lambda m: "watchdog" in m.text, timeout=2)
    assert text.msg.severity == mavlink.MAV_SEVERITY_CRITICAL
    # The long text arrives in MAVLink 2 chunks sharing an id.
    chunk_id = text.msg.id
    assert chunk_id != 0
    full = "".join(r.msg.text for r in gcs.messages("STATUSTEXT") if r.msg.id == chunk_id)
    assert full.endswith(f"for more than {TIMEOUT:g} s; commanding hold"), full
    # Late setpoints (the frozen re-sends) never reach the FC after the trip.
    time.sleep(0.3)
    late = fc.messages("SET_ATTITUDE_TARGET", since=command.t + 0.01)
    assert late == []
    if failure == "frozen":
        assert _status(status_path)["from_network"]["blocked"] > 10


def test_heartbeat_loss_trips_an_unsigned_stream(status_path: Path) -> None:
    # Signed, the live stream itself is the sign of life (test_onboard_signing_router.py).
    hb_timeout = 1.5  # the lowest the config allows
    with (
        FakeGroundStation() as gcs,
        _router([gcs.port], status_path, "--heartbeat-timeout", str(hb_timeout)) as router,
        FakeAutopilot(router.fc_port) as fc,
    ):
        gcs.plan.heartbeat_period_s = 0.1
        gcs.wait_for("HEARTBEAT", timeout=5)
        gcs.plan.mode = "live"
        fc.wait_for("SET_ATTITUDE_TARGET", timeout=5)
        gcs.request_offboard()
        wait_until(lambda: fc.mode == OFFBOARD, 5, "OFFBOARD")
        time.sleep(hb_timeout + 0.5)  # heartbeats every 0.1 s: no trip
        assert fc.mode == OFFBOARD
        assert _router_commands(fc) == []
        gcs.plan.heartbeat = False  # setpoints go on, live
        command = wait_until(lambda: _router_commands(fc), 5, "failsafe DO_SET_MODE")[0]
        wait_until(lambda: fc.mode == HOLD, 3, "hold after heartbeat loss")
        s = _wait_status(status_path, lambda s: s["watchdog"]["trips"] == 1, "one trip")
        assert "heartbeat" in s["watchdog"]["last_trip_reason"]
        measured = s["watchdog"]["last_trip_latency_s"]
        assert hb_timeout < measured <= hb_timeout + SLACK, f"router measured {measured:.4f} s"
        latency = command.t - gcs.plan.last_heartbeat_t
        assert hb_timeout < latency <= hb_timeout + E2E_SLACK, f"fired after {latency:.3f} s"


def test_restarted_ground_station_takes_over(
    offboard_flight: tuple[FakeGroundStation, RouterProcess, FakeAutopilot],
    status_path: Path,
    signing: tuple[Path, bytes],
) -> None:
    gcs, router, fc = offboard_flight
    gcs.plan.mode = "frozen"
    wait_until(lambda: fc.mode == HOLD, 3, "hold")
    # The frozen ground station asks for offboard again: refused.
    t_refused = time.monotonic()
    gcs.request_offboard()
    gcs.wait_for("STATUSTEXT", lambda m: b"refused" in m.text.encode(), timeout=2)
    offboard_cmds = lambda since: [  # noqa: E731
        r
        for r in fc.messages("COMMAND_LONG", since=since)
        if int(r.msg.param2) == FlightMode.OFFBOARD.main
    ]
    assert offboard_cmds(t_refused) == []
    assert fc.mode == HOLD

    # The ground station restarts on the same port with a fresh stream.
    port = gcs.port
    gcs.close()
    with FakeGroundStation(port=port, key=signing[1]) as gcs2:
        gcs2.wait_for("HEARTBEAT", timeout=5)
        gcs2.plan.mode = "live"
        time.sleep(0.2)
        assert fc.messages("SET_ATTITUDE_TARGET", since=t_refused) == []  # still locked
        t_request = time.monotonic()
        gcs2.request_offboard()
        wait_until(lambda: fc.mode == OFFBOARD, 3, "OFFBOARD again")
        # The router primed the FC with the newest setpoint before the request.
        first = fc.messages(since=t_request)
        types = [r.msg.get_type() for r in first if r.msg.get_type() != "HEARTBEAT"]
        assert types[:2] == ["SET_ATTITUDE_TARGET", "COMMAND_LONG"]
        time.sleep(0.6)
        assert fc.mode == OFFBOARD
        assert len(fc.messages("SET_ATTITUDE_TARGET", since=t_request)) > 30
        s = _wait_status(status_path, lambda s: s["watchdog"]["state"] == "watching", "watching")
        assert s["watchdog"]["trips"] == 1


def test_router_restarted_in_flight_keeps_a_healthy_stream_flying(
    offboard_flight: tuple[FakeGroundStation, RouterProcess, FakeAutopilot],
    tmp_path: Path,
    signing: tuple[Path, bytes],
) -> None:
    gcs, router, fc = offboard_flight
    assert router.stop() == 0  # systemd restarts a crashed router (Restart=always)
    status = tmp_path / "second.json"
    args = ("--watchdog-timeout", str(TIMEOUT))
    with _router([gcs.port], status, *args, key=signing[0]) as second:
        fc.peer = (LOOPBACK, second.fc_port)  # (on a serial link the port stays the same)
        t = time.monotonic()
        fc.wait_for("SET_ATTITUDE_TARGET", timeout=5, since=t)
        time.sleep(1.0)
        assert fc.mode == OFFBOARD
        assert _router_commands(fc) == []
        s = _wait_status(status, lambda s: s["watchdog"]["state"] == "watching", "watching")
        assert s["watchdog"]["trips"] == 0


def test_sigterm_exits_cleanly(status_path: Path) -> None:
    with MavSocket(245, 190) as gcs, _router([gcs.port], status_path) as router:
        assert router.stop() == 0
        assert "stopping" in router.log()
