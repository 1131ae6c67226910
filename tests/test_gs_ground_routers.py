"""The ground station's signing routers, as processes: start, signed hop, status, death and restart.

A fake PX4 behind a vehicle-role router sends to the ground router the flight app
started (:class:`GroundRouters`); a socket on MAVSDK's port stands in for MAVSDK.
"""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import time

import pytest
from pymavlink.dialects.v20 import all as mavlink
from support.mavfakes import FakeAutopilot, RouterProcess, key_file

from groundstation.flight.config import FlightConfigError, LinksConfig
from groundstation.flight.ground_routers import GroundRouters
from groundstation.flight.link_health import LinkHealth
from groundstation.flight.setpoint_wire import SetpointSocket

pytestmark = pytest.mark.timeout(90)


def _links(keys=None, insecure=False) -> LinksConfig:
    return LinksConfig(
        vehicles=("udpin://127.0.0.1:0", "udpin://127.0.0.1:0"),
        keys=keys,
        insecure=insecure,
        router_status_interval_s=0.2,
    )


class FakeMavsdk:
    """A socket on MAVSDK's port: counts the heartbeats of system ``sysid`` it receives."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.setblocking(False)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.heartbeats = 0

    def drain(self) -> int:
        while True:
            try:
                data = self.sock.recv(65536)
            except BlockingIOError:
                return self.heartbeats
            for m in self.parser.parse_buffer(data) or []:
                if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                    self.heartbeats += 1

    def close(self) -> None:
        self.sock.close()


async def _until(pred, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, what
        await asyncio.sleep(0.02)


def test_signing_is_refused_without_keys_before_anything_starts():
    with pytest.raises(FlightConfigError, match="links.keys"):
        GroundRouters(_links())


def test_signed_hop_status_and_a_dead_router_restarted_on_its_port(tmp_path):
    k1, _ = key_file(tmp_path / "q1.key")
    k2, _ = key_file(tmp_path / "q2.key")

    async def main() -> None:
        async with GroundRouters(_links(keys=(str(k1), str(k2))), tmp_path / "gs") as routers:
            assert routers.signing and "signed" in routers.describe()
            r1 = routers.routers[0]
            assert r1.ready is not None and r1.ready.signing and r1.ready.role == "ground"
            port = r1.ready.network_ports[0]
            assert port > 0 and r1.network == f"udpin://127.0.0.1:{port}"
            mavsdk = FakeMavsdk(r1.spec.mavsdk_port)
            vehicle = RouterProcess(
                ["--fc", "udpin:127.0.0.1:0", "--gcs", f"udpout:127.0.0.1:{port}",
                 "--key", str(k1), "--sysid", "1", "--status-interval", "0.2"]
            )  # fmt: skip
            with vehicle, FakeAutopilot(vehicle.fc_port, sysid=1) as fc:
                await _until(lambda: mavsdk.drain() >= 3, 10, "heartbeats through both routers")
                await _until(
                    lambda: r1.status is not None and r1.status["from_network"]["frames"] > 10,
                    5,
                    "the ground router's status",
                )
                h = LinkHealth(0, 1)
                notes = h.router_status(time.monotonic(), r1.status)
                assert h.ground_signing and h.rejected.get("unsigned") == 0
                # Whom the ground router talks to: the vehicle router's network socket.
                assert h.peer is not None and h.peer.startswith("127.0.0.1:")
                assert any(f"speaks from {h.peer}" in n.message for n in notes)
                pid = r1.pid
                os.kill(pid, signal.SIGKILL)
                await _until(lambda: r1.restarts == 1 and r1.ready is not None, 15, "restart")
                assert r1.pid != pid and r1.network == f"udpin://127.0.0.1:{port}"
                kinds = [e.kind for e in routers.events]
                assert kinds == ["fault", "info"], list(routers.events)
                assert "no command reaches vehicle 1" in routers.events[0].message
                # The vehicle's router accepts the new one: frames flow again.
                before = mavsdk.drain()
                await _until(lambda: mavsdk.drain() >= before + 3, 10, "heartbeats after restart")
                # The loop's own setpoints go to the router's local socket (a new one after
                # the restart), are signed, verified and reach the autopilot.
                assert r1.setpoint_address() is not None
                out = SetpointSocket(r1.setpoint_address, 245, 1)
                await _until(
                    lambda: (
                        out.send((1.0, 0.0, 0.0, 0.0), 0.25)
                        and any(
                            m.msg.get_type() == "SET_ATTITUDE_TARGET" and m.msg.thrust == 0.25
                            for m in list(fc.received)
                        )
                    ),
                    10,
                    "a setpoint from the loop's socket at the autopilot",
                )
                out.close()
            mavsdk.close()
        assert not any(r.alive for r in routers.routers)
        assert not (tmp_path / "gs" / "gs-q1.json").with_suffix(".json.tmp").exists()

    asyncio.run(main())


def test_insecure_routers_say_so(tmp_path):
    async def main() -> None:
        async with GroundRouters(_links(insecure=True)) as routers:
            assert not routers.signing and "INSECURE" in routers.describe()
            assert all(r.ready is not None and not r.ready.signing for r in routers.routers)
            assert all("--insecure" in r.argv() for r in routers.routers)
            workdir = routers.workdir
        assert not workdir.exists()  # a temporary directory of its own, removed

    asyncio.run(main())
