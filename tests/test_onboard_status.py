"""Status outputs of the router: JSON over MQTT, NAMED_VALUE_INT, and a missing broker."""

from __future__ import annotations

import asyncio
import json
import random
import socket

import aiomqtt
import pytest
from pymavlink.dialects.v20 import all as mavlink
from support.mavfakes import LOOPBACK, MavSocket, RouterProcess, wait_until

from onboard.status import status_topic
from swing_sensor.broker import Broker, find_mosquitto

pytestmark = pytest.mark.timeout(60)


def _attitude(mav: mavlink.MAVLink, i: int) -> bytes:
    frame = bytes(mavlink.MAVLink_attitude_message(i, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav))
    mav.seq = (mav.seq + 1) % 256
    return frame


async def _status_messages(url: str, topic: str, want, timeout: float) -> dict:
    host, port = url.removeprefix("mqtt://").rsplit(":", 1)
    async with aiomqtt.Client(host, int(port)) as client:
        await client.subscribe(topic, qos=1)
        async with asyncio.timeout(timeout):
            async for message in client.messages:
                status = json.loads(message.payload)
                if want(status):
                    return status
    raise AssertionError("unreachable")


def test_status_json_over_mqtt() -> None:
    with (
        Broker() as broker,
        MavSocket(245, 190) as gcs,
        RouterProcess(
            [
                "--fc", f"udpin:{LOOPBACK}:0",
                "--gcs", f"udpout:{LOOPBACK}:{gcs.port}",
                "--name", "q1",
                "--status-mqtt", broker.url,
                "--status-interval", "0.2",
                "--insecure",
            ]
        ) as router,
        MavSocket(1, 1, (LOOPBACK, router.fc_port)) as fc,
    ):  # fmt: skip
        for i in range(25):
            fc.send_raw(_attitude(fc.mav, i))
        fc.send_raw(b"\xfd\x05\x00not a frame")
        status = asyncio.run(
            _status_messages(
                broker.url,
                status_topic("q1"),
                lambda s: s["from_local"]["frames"] == 25 and s["from_local"]["malformed"] == 1,
                timeout=10,
            )
        )
        assert status["name"] == "q1"
        assert status["vehicle_sysid"] == 0  # no autopilot heartbeat seen
        assert status["watchdog"]["state"] == "idle"
        assert status["from_local"]["sources"]["1/1"]["frames"] == 25
        # --insecure is in the status, and the ground station hears it, again and again.
        assert status["signing"]["insecure"] is True
        assert status["signing"]["enabled"] is False
        # The same counters go to the ground station as NAMED_VALUE_INT.
        gcs.wait_for("NAMED_VALUE_INT", lambda m: m.name == "obr_up" and m.value == 25, timeout=5)
        gcs.wait_for("NAMED_VALUE_INT", lambda m: m.name == "obr_bad" and m.value == 1, timeout=5)
        gcs.wait_for("NAMED_VALUE_INT", lambda m: m.name == "obr_sign" and m.value == 0, timeout=5)
        assert len(gcs.messages("STATUSTEXT")) >= 2  # reminded at every status interval


def test_missing_broker_does_not_affect_forwarding() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOOPBACK, 0))
        dead = s.getsockname()[1]  # bound, never listening: connections are refused
        with (
            MavSocket(245, 190) as gcs,
            RouterProcess(
                [
                    "--fc", f"udpin:{LOOPBACK}:0",
                    "--gcs", f"udpout:{LOOPBACK}:{gcs.port}",
                    "--status-mqtt", f"mqtt://{LOOPBACK}:{dead}",
                    "--status-interval", "0.2",
                    "--insecure",
                ]
            ) as router,
            MavSocket(1, 1, (LOOPBACK, router.fc_port)) as fc,
        ):  # fmt: skip
            rng = random.Random(0)
            frames = [_attitude(fc.mav, rng.randrange(1000)) for _ in range(10)]
            for f in frames:
                fc.send_raw(f)
            wait_until(
                lambda: [r.raw for r in gcs.messages("ATTITUDE")] == frames, 5, "forwarded frames"
            )
            wait_until(lambda: "MQTT status broker" in router.log(), 5, "broker warning in the log")
            assert router.running


@pytest.mark.skipif(find_mosquitto() is None, reason="users, the ACL and TLS need mosquitto")
def test_status_to_the_ground_stations_broker_with_its_login_and_tls(tmp_path) -> None:
    """The shipped broker refuses anonymous clients: the router logs in as its identity."""
    from swing_sensor.acl import (
        GROUNDSTATION_USER,
        identities,
        make_passwords,
        render_acl,
        router_user,
    )

    idents = identities(routers=["q1"])
    passwords, files = make_passwords(tmp_path, [i.username for i in idents])
    with (
        Broker("mosquitto", users=passwords, acl=render_acl(idents), tls=True) as broker,
        MavSocket(245, 190) as gcs,
        RouterProcess(
            [
                "--fc", f"udpin:{LOOPBACK}:0",
                "--gcs", f"udpout:{LOOPBACK}:{gcs.port}",
                "--name", "q1", "--insecure", "--status-interval", "0.2",
                "--status-mqtt", broker.url,
                "--status-mqtt-username", router_user("q1"),
                "--status-mqtt-password-file", str(files[router_user("q1")]),
                "--status-mqtt-ca-file", str(broker.ca_file),
            ]
        ),
    ):  # fmt: skip
        address = broker.address(GROUNDSTATION_USER, passwords[GROUNDSTATION_USER])

        async def read() -> dict:
            async with aiomqtt.Client(**address.client_options(), identifier="gs") as client:
                await client.subscribe(status_topic("q1"), qos=1)
                async with asyncio.timeout(10):
                    async for message in client.messages:
                        return json.loads(message.payload)
            raise AssertionError("unreachable")

        assert asyncio.run(read())["name"] == "q1"


def test_a_bad_status_broker_file_is_refused_at_start(tmp_path) -> None:
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-m", "onboard.cli", "router", "--fc", f"udpin:{LOOPBACK}:0",
         "--gcs", f"udpout:{LOOPBACK}:9", "--insecure",
         "--status-mqtt", "mqtts://127.0.0.1:8883",
         "--status-mqtt-ca-file", str(tmp_path / "missing.crt")],
        capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    assert out.returncode == 2, out
    assert "--status-mqtt-ca-file: cannot load" in out.stderr, out.stderr
