"""The signed hop end to end: fake MAVSDK -> ground router -> (WiFi) -> vehicle router -> fake PX4.

Both routers are processes, wired as ``groundstation sim`` will wire them in
phase 2 (the vehicle router sends to the ground router's ``udpin``; the ground
router sends to MAVSDK's). The fake MAVSDK cannot sign and numbers its frames
like MAVSDK talking to two vehicles. On loopback, then through the userspace
impairment relay: 20 % loss both ways with 20 +- 10 ms jitter and duplicates,
and a 2 s blackout.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import pytest
from support.impair import Impairment, ImpairmentRelay
from support.mavfakes import (
    LOOPBACK,
    FakeAutopilot,
    FakeGroundStation,
    RouterProcess,
    key_file,
    wait_until,
)

from twinlift.px4 import FlightMode

pytestmark = pytest.mark.timeout(120)

OFFBOARD = FlightMode.OFFBOARD.custom_mode
HOLD = FlightMode.HOLD.custom_mode


def _status(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _wait_status(path: Path, predicate: Any, what: str, timeout: float = 10) -> dict[str, Any]:
    def check() -> dict[str, Any] | None:
        s = _status(path)
        return s if s is not None and predicate(s) else None

    return wait_until(check, timeout, what)


class Chain:
    """The whole chain, started in order; ``relay`` between the routers if impaired."""

    def __init__(self, tmp: Path, impairment: Impairment | None) -> None:
        self.key_path, key = key_file(tmp / "q1.key")
        self.vehicle_status = tmp / "vehicle.json"
        self.ground_status = tmp / "ground.json"
        self._stack = ExitStack()
        enter = self._stack.enter_context
        self.mavsdk = enter(FakeGroundStation())  # unsigned, like MAVSDK
        self.mavsdk.seq_stride = 2  # the other vehicle takes every other sequence number
        common = ["--key", str(self.key_path), "--status-interval", "0.1"]
        self.ground = enter(
            RouterProcess(
                [
                    "--role", "ground",
                    "--local", f"udpout:{LOOPBACK}:{self.mavsdk.port}",
                    "--network", f"udpin:{LOOPBACK}:0",
                    "--status-file", str(self.ground_status), *common,
                ]
            )
        )  # fmt: skip
        target = (LOOPBACK, self.ground.network_port)
        self.relay = (
            enter(ImpairmentRelay((LOOPBACK, 0), target, impairment)) if impairment else None
        )
        to = self.relay.address if self.relay else target
        self.vehicle = enter(
            RouterProcess(
                [
                    "--fc", f"udpin:{LOOPBACK}:0",
                    "--gcs", f"udpout:{to[0]}:{to[1]}",
                    "--watchdog-timeout", "0.3",
                    "--status-file", str(self.vehicle_status), *common,
                ]
            )
        )  # fmt: skip
        assert self.vehicle.signing == "on" and self.ground.signing == "on"
        self.fc = enter(FakeAutopilot(self.vehicle.fc_port))
        del key

    def close(self) -> None:
        self._stack.close()

    def fly_offboard(self) -> None:
        self.mavsdk.wait_for("HEARTBEAT", timeout=10)  # PX4's, through both routers
        self.mavsdk.plan.mode = "live"
        self.fc.wait_for("SET_ATTITUDE_TARGET", timeout=10)
        self.mavsdk.request_offboard()
        wait_until(lambda: self.fc.mode == OFFBOARD, 10, "OFFBOARD through both routers")
        _wait_status(self.vehicle_status, lambda s: s["watchdog"]["state"] == "watching", "watch")


@pytest.fixture
def clean(tmp_path: Path) -> Iterator[Chain]:
    chain = Chain(tmp_path, None)
    yield chain
    chain.close()


def test_mavsdk_flies_px4_through_both_signing_routers(clean: Chain) -> None:
    chain = clean
    chain.fly_offboard()
    t = time.monotonic()
    wait_until(lambda: time.monotonic() - t > 2.0, 3, "two seconds of offboard flight")
    assert chain.fc.mode == OFFBOARD
    # What PX4 got from MAVSDK was signed by the ground router, and nothing was refused.
    from_mavsdk = [r for r in chain.fc.messages("SET_ATTITUDE_TARGET", since=t)]
    assert from_mavsdk and all(r.raw[2] & 0x01 for r in from_mavsdk)
    v = _wait_status(
        chain.vehicle_status, lambda s: s["link"]["rtt_ms_last"] is not None, "a vehicle RTT"
    )
    g = _wait_status(
        chain.ground_status, lambda s: s["link"]["rtt_ms_last"] is not None, "a ground RTT"
    )
    for s in (v, g):
        assert s["signing"]["rejected"] == 0, s["signing"]
        assert 0 < s["link"]["rtt_ms_last"] < 50
    # MAVSDK's every-other sequence numbers are not loss on the hop: the ground router
    # re-sequences, and it does not count gaps on its MAVSDK side.
    src = v["from_network"]["sources"]["245/190"]
    assert src["frames"] > 150 and src["seq_gaps"] == 0
    assert g["from_local"]["seq_gaps"] == 0 and g["from_local"]["sequence_tracked"] is False
    # The ground router knows the vehicle; its own reports reach MAVSDK as component 240.
    assert g["vehicle_sysid"] == 1 and g["role"] == "ground"
    # A frozen MAVSDK loop still ends in the vehicle's failsafe.
    chain.mavsdk.plan.mode = "frozen"
    wait_until(lambda: chain.fc.mode == HOLD, 3, "hold after a freeze")


def test_the_chain_rides_out_20_percent_loss_jitter_and_duplicates(tmp_path: Path) -> None:
    imp = Impairment(loss=0.2, delay_s=0.02, jitter_s=0.01, duplicate=0.05, seed=12)
    chain = Chain(tmp_path, imp)
    try:
        chain.fly_offboard()
        t = time.monotonic()
        wait_until(lambda: time.monotonic() - t > 10.0, 12, "ten seconds at 20 % loss")
        assert chain.fc.mode == OFFBOARD
        chain.mavsdk.plan.mode = "silent"
        chain.mavsdk.plan.heartbeat = False
        wait_until(lambda: chain.fc.mode == HOLD, 3, "hold once MAVSDK stops")
        relay = chain.relay
        assert relay is not None
        # ground -> vehicle: MAVSDK's setpoints and heartbeats, and the probes (1 Hz).
        v = _wait_status(
            chain.vehicle_status,
            lambda s: (
                s["watchdog"]["trips"] >= 1
                and s["signing"]["rejected_by_reason"]["duplicate"]
                == relay.stats_dict()["down"]["duplicated"]
            ),
            "the trip, and every duplicate counted as one",
        )
        down = relay.stats_dict()["down"]
        assert v["watchdog"]["trips"] == 1  # the stop at the end, not the loss
        assert "silent" in v["watchdog"]["last_trip_reason"]
        assert v["signing"]["rejected"] == 0  # no false alarm of an attack
        # The vehicle router's loss figure is the hop's.
        src = v["from_network"]["sources"]["245/190"]
        measured = src["lost"] / (src["frames"] + src["lost"])
        actual = down["lost"] / down["received"]
        assert measured == pytest.approx(actual, abs=0.03), (src, down)
        assert 0.15 < measured < 0.25
    finally:
        chain.close()


def test_after_a_2_s_blackout_the_vehicle_holds_and_the_ground_station_takes_over(
    tmp_path: Path,
) -> None:
    chain = Chain(tmp_path, Impairment())
    try:
        chain.fly_offboard()
        relay = chain.relay
        assert relay is not None
        t = time.monotonic()
        relay.blackout(2.0)
        wait_until(lambda: chain.fc.mode == HOLD, 3, "hold in the blackout")
        held = time.monotonic() - t
        assert held < 1.0
        v = _wait_status(chain.vehicle_status, lambda s: s["watchdog"]["trips"] == 1, "a trip")
        assert "silent" in v["watchdog"]["last_trip_reason"]
        wait_until(lambda: time.monotonic() - t > 2.2, 3, "the blackout to end")
        # MAVSDK streamed on; it asks again (the policy "resume"), signed by its router.
        wait_until(
            lambda: (
                chain.fc.messages("HEARTBEAT", since=t + 2.0)
                or chain.mavsdk.messages("HEARTBEAT", since=t + 2.0)
            ),
            3,
            "traffic after the blackout",
        )
        chain.mavsdk.request_offboard()
        wait_until(lambda: chain.fc.mode == OFFBOARD, 5, "the take-over after the blackout")
        v = _wait_status(
            chain.vehicle_status, lambda s: s["watchdog"]["state"] == "watching", "watching"
        )
        assert v["signing"]["rejected"] == 0
    finally:
        chain.close()


def test_real_mavsdk_4_talks_to_the_vehicle_through_the_ground_router(tmp_path: Path) -> None:
    """MAVSDK 4 cannot sign, but takes the vehicle's signed frames; its own go out signed."""
    mavsdk = pytest.importorskip("mavsdk")
    from mavsdk import Autopilot, ComponentType, Configuration, Mavsdk

    from twinlift.procs import free_udp_port

    key_path, _ = key_file(tmp_path / "q1.key")
    port = free_udp_port()
    common = ["--key", str(key_path)]
    with (
        RouterProcess(
            ["--role", "ground", "--local", f"udpout:{LOOPBACK}:{port}",
             "--network", f"udpin:{LOOPBACK}:0", *common]
        ) as ground,
        RouterProcess(
            ["--fc", f"udpin:{LOOPBACK}:0", "--gcs", f"udpout:{LOOPBACK}:{ground.network_port}",
             *common]
        ) as vehicle,
        FakeAutopilot(vehicle.fc_port) as fc,
    ):  # fmt: skip
        mavsdk.log_subscribe(lambda *_a: True)
        m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            m.add_any_connection_with_handle(f"udpin://{LOOPBACK}:{port}")

            def connected_px4() -> Any:
                return [
                    s
                    for s in m.get_systems()
                    if s.is_connected() and s.autopilot_type() == Autopilot.PX4
                ]

            (system,) = wait_until(connected_px4, 15, "MAVSDK to see a connected PX4")
            assert system.get_system_id() == 1
            beat = fc.wait_for("HEARTBEAT", lambda msg: msg.type == 6, timeout=10)  # MAV_TYPE_GCS
            assert beat.raw[2] & 0x01, "MAVSDK's heartbeat reached PX4 unsigned"
            assert beat.msg.get_srcSystem() == 245
        finally:
            m.destroy()
