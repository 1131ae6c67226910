"""The router between a ground station and the emulated PX4 (``sim-bridge``), as in the stack."""

from __future__ import annotations

import json
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import support.emulator as sim_testing  # noqa: E402
from pymavlink.dialects.v20 import all as mavlink
from support.mavfakes import (
    LOOPBACK,
    FakeGroundStation,
    Received,
    RouterProcess,
    key_file,
    wait_until,
)

from twinlift.px4 import FlightMode, describe_custom_mode, is_offboard

TIMEOUT = 0.3
pytestmark = pytest.mark.timeout(90)


def _autopilot_heartbeat(m) -> bool:
    return m.get_type() == "HEARTBEAT" and m.autopilot == mavlink.MAV_AUTOPILOT_PX4


def _mode_at(gcs: FakeGroundStation, since: float, predicate, timeout: float = 5.0) -> Received:
    return gcs.wait_for(
        "HEARTBEAT",
        lambda m: _autopilot_heartbeat(m) and predicate(m.custom_mode),
        timeout=timeout,
        since=since,
    )


@pytest.fixture
def status_path(tmp_path: Path) -> Path:
    return tmp_path / "status.json"


def _trip_status(path: Path) -> dict:
    def read() -> dict | None:
        try:
            s = json.loads(path.read_text())
        except (OSError, ValueError):
            return None
        return s if s["watchdog"]["trips"] >= 1 else None

    return wait_until(read, 5, "router status with a trip")


@pytest.fixture
def signing(tmp_path: Path) -> tuple[Path, bytes]:
    return key_file(tmp_path / "q1.key")


@pytest.fixture
def stack(
    status_path: Path, signing: tuple[Path, bytes]
) -> Iterator[tuple[FakeGroundStation, RouterProcess, object]]:
    """Signing ground station <-> signing router <-> emulated vehicle 1, in OFFBOARD, live."""
    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as vehicle2_sink,
        FakeGroundStation(key=signing[1]) as gcs,
        RouterProcess(
            [
                "--fc", f"udpin:{LOOPBACK}:0",
                "--gcs", f"udpout:{LOOPBACK}:{gcs.port}",
                "--key", str(signing[0]),
                "--watchdog-timeout", str(TIMEOUT),
                "--status-file", str(status_path), "--status-interval", "0.1",
            ]
        ) as router,
    ):  # fmt: skip
        vehicle2_sink.bind((LOOPBACK, 0))
        with sim_testing.EmulatorProcess(
            "indoor",
            ["--hover", "--no-imu"],
            gcs_ports=[router.fc_port, vehicle2_sink.getsockname()[1]],
        ) as emulator:
            hb = gcs.wait_for("HEARTBEAT", _autopilot_heartbeat, timeout=15)
            gcs.target_sysid = hb.msg.get_srcSystem()
            gcs.plan.mode = "live"
            wait_until(lambda: len(gcs.messages("HEARTBEAT")) > 1, 5, "link up")
            t = time.monotonic()
            gcs.enter_offboard()
            _mode_at(gcs, t, is_offboard)
            time.sleep(0.5)  # a healthy stream: the vehicle stays in OFFBOARD
            assert is_offboard(gcs.messages("HEARTBEAT")[-1].msg.custom_mode)
            yield gcs, router, emulator


def _is_hold(mode: int) -> bool:
    return FlightMode.from_custom_mode(mode) is FlightMode.HOLD


@pytest.mark.parametrize("failure", ["frozen", "silent"])
def test_emulated_vehicle_ends_in_hold(stack, failure: str, status_path: Path) -> None:
    gcs, router, _ = stack
    t = time.monotonic()
    gcs.plan.mode = failure
    hold = _mode_at(gcs, t, lambda mode: not is_offboard(mode))
    assert _is_hold(hold.msg.custom_mode), describe_custom_mode(hold.msg.custom_mode)
    # The acceptance bound on the router's own clock: timeout + 50 ms.
    measured = _trip_status(status_path)["watchdog"]["last_trip_latency_s"]
    assert TIMEOUT < measured <= TIMEOUT + 0.05, f"router measured {measured:.4f} s"
    # End to end (router, emulator step, heartbeat, three processes): looser.
    assert hold.t - gcs.plan.last_changed_t <= TIMEOUT + 0.05 + 0.4
    text = gcs.wait_for("STATUSTEXT", lambda m: "watchdog" in m.text, timeout=2)
    assert failure in text.msg.text
    # And it stays there: no late setpoint puts it back into OFFBOARD.
    time.sleep(1.0)
    later = [r for r in gcs.messages("HEARTBEAT", since=hold.t) if _autopilot_heartbeat(r.msg)]
    assert later and all(_is_hold(r.msg.custom_mode) for r in later)


def test_restarted_ground_station_takes_over_the_emulated_vehicle(
    stack, signing: tuple[Path, bytes]
) -> None:
    gcs, router, _ = stack
    t = time.monotonic()
    gcs.plan.mode = "frozen"
    _mode_at(gcs, t, lambda mode: not is_offboard(mode))
    port, sysid = gcs.port, gcs.target_sysid
    gcs.close()
    with FakeGroundStation(port=port, target_sysid=sysid, key=signing[1]) as gcs2:
        gcs2.wait_for("HEARTBEAT", _autopilot_heartbeat, timeout=5)
        gcs2.plan.mode = "live"
        t = time.monotonic()
        gcs2.enter_offboard()  # refused until the new stream is live, then accepted
        back = _mode_at(gcs2, t, is_offboard)
        time.sleep(0.8)
        later = [r for r in gcs2.messages("HEARTBEAT", since=back.t) if _autopilot_heartbeat(r.msg)]
        assert later and all(is_offboard(r.msg.custom_mode) for r in later)
