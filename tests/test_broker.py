"""Brokers: mosquitto with and without password/ACL, and the embedded amqtt fallback."""

from __future__ import annotations

import asyncio
import logging
import socket

import aiomqtt
import pytest
from swing_helpers import (
    requires_mosquitto,
    run,
    running_service,
    stream_ticks,
    subscribed,
    wait_until,
)

from swing_sensor.broker import Broker, find_mosquitto, probe
from swing_sensor.calibration import Calibration
from swing_sensor.config import SensorConfig
from swing_sensor.errors import BrokerError
from swing_sensor.mqtt_address import BrokerAddress, TlsSettings

pytest_plugins = ["swing_fixtures"]

ACL = """\
user cargo
topic write twinlift/swing/#
topic read twinlift/swing/#

user gs
topic read twinlift/#
"""
USERS = {"cargo": "pi-secret", "gs": "laptop-secret"}


async def round_trip(broker: Broker, topic: str = "t/x", **kw) -> bytes:
    """Publish and receive one message; ``kw``: aiomqtt options (``client_options()`` too)."""
    kw.setdefault("hostname", broker.host)
    kw.setdefault("port", broker.port)
    async with aiomqtt.Client(**kw) as client:
        await client.subscribe(topic)
        await client.publish(topic, b"ping")
        async for message in client.messages:
            return bytes(message.payload)
    raise AssertionError("no message")


@requires_mosquitto
def test_mosquitto_anonymous_round_trip_and_restart_on_the_same_port(mosquitto):
    assert mosquitto.kind == "mosquitto" and mosquitto.url == f"mqtt://127.0.0.1:{mosquitto.port}"
    assert run(round_trip(mosquitto)) == b"ping"
    port = mosquitto.port
    mosquitto.restart()
    assert mosquitto.port == port and mosquitto.running
    assert run(round_trip(mosquitto)) == b"ping"
    mosquitto.stop()
    assert not probe(mosquitto.host, port)


@requires_mosquitto
def test_mosquitto_with_passwords_refuses_strangers():
    with Broker("mosquitto", users=USERS, acl=ACL) as broker:
        assert run(round_trip(broker, "twinlift/swing/x", username="cargo", password="pi-secret"))
        for creds in ({"username": "cargo", "password": "wrong"}, {}):
            with pytest.raises(aiomqtt.MqttCodeError, match="Not authorized"):
                run(round_trip(broker, "twinlift/swing/x", **creds))


@requires_mosquitto
def test_acl_drops_publishes_outside_the_granted_topics():
    with Broker("mosquitto", users=USERS, acl=ACL) as broker:

        async def scenario():
            gs = {"username": "gs", "password": "laptop-secret"}
            async with aiomqtt.Client(broker.host, broker.port, **gs) as reader:
                await reader.subscribe("twinlift/#")
                async with aiomqtt.Client(
                    broker.host, broker.port, username="cargo", password="pi-secret"
                ) as cargo:
                    await cargo.publish("twinlift/vehicles/1/setpoint", b"denied")
                    await cargo.publish("twinlift/swing/sample", b"allowed")
                got = []
                async for message in reader.messages:
                    got.append((str(message.topic), bytes(message.payload)))
                    if message.payload == b"allowed":
                        return got
            return got

        # Same publisher connection, in order: had "denied" passed, it came first.
        assert run(scenario()) == [("twinlift/swing/sample", b"allowed")]


@requires_mosquitto
def test_service_publishes_through_an_authenticated_broker(imu, caplog):
    caplog.set_level(logging.INFO, logger="swing_sensor")
    with Broker("mosquitto", users=USERS, acl=ACL) as broker:
        good = SensorConfig(
            port=imu.device,
            broker=f"mqtt://cargo:pi-secret@127.0.0.1:{broker.port}",
            calibration=Calibration(0.0, "d"),
        )

        async def scenario():
            gs = {"username": "gs", "password": "laptop-secret"}
            async with subscribed(broker, **gs) as sub, running_service(good) as service:
                await asyncio.wait_for(service.mqtt_connected.wait(), 5)
                await stream_ticks(imu, [0.25] * 10, [0.5] * 10)
                return await sub.wait_samples(10)

        samples = run(scenario())
        assert samples[0].swing_angle == pytest.approx(0.25, abs=1e-4)

        bad = SensorConfig(port=imu.device, broker=broker.url, username="cargo", password="nope")

        async def refused():
            async with running_service(bad) as service:
                await wait_until(
                    lambda: service.status().counters["broker_connect_failures"] >= 3, 10, "retries"
                )
                return service.mqtt_connected.is_set()

        assert run(refused()) is False
    warnings = [r.getMessage() for r in caplog.records if "unavailable" in r.getMessage()]
    assert len(warnings) == 1 and "Not authorized" in warnings[0]


def test_fallback_to_the_embedded_broker_when_mosquitto_is_missing(imu, monkeypatch):
    monkeypatch.setenv("TWINLIFT_MOSQUITTO", "")  # as on a machine without mosquitto
    assert find_mosquitto() is None
    with pytest.raises(BrokerError, match="apt install mosquitto"):
        Broker("mosquitto")
    with Broker("auto") as broker:
        assert broker.kind == "amqtt"
        assert run(round_trip(broker)) == b"ping"
        config = SensorConfig(port=imu.device, broker=broker.url, calibration=Calibration(0.0, "d"))

        async def scenario():
            async with subscribed(broker) as sub, running_service(config) as service:
                await asyncio.wait_for(service.mqtt_connected.wait(), 10)
                await stream_ticks(imu, [-0.3] * 20, [0.2] * 20)
                await wait_until(lambda: sub.statuses, 5, "retained status")
                return await sub.wait_samples(20), sub.statuses[-1]

        samples, status = run(scenario())
        assert [s.seq for s in samples] == list(range(20))
        assert samples[-1].swing_angle == pytest.approx(-0.3, abs=1e-4)
        assert status.state == "online"
        broker.restart()  # the fallback supports the same restart as mosquitto
        assert run(round_trip(broker)) == b"ping"


def test_embedded_broker_is_anonymous_only():
    with pytest.raises(BrokerError, match="anonymous"):
        Broker("amqtt", users=USERS)
    with pytest.raises(BrokerError, match="kind"):
        Broker("rabbitmq")  # type: ignore[arg-type]


@requires_mosquitto
def test_a_taken_port_is_a_clear_error():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        broker = Broker("mosquitto", port=port, start_timeout=5)
        with pytest.raises(BrokerError, match=f"port {port}"):
            broker.start()
        broker.close()


def test_mosquitto_lookup_honours_the_override(monkeypatch, tmp_path):
    fake = tmp_path / "mosquitto"
    fake.write_text("#!/bin/sh\n")
    fake.chmod(0o755)
    monkeypatch.setenv("TWINLIFT_MOSQUITTO", str(fake))
    assert find_mosquitto() == str(fake)
    monkeypatch.delenv("TWINLIFT_MOSQUITTO")
    monkeypatch.setenv("PATH", str(tmp_path))
    assert find_mosquitto() == str(fake)


# -- TLS, client certificates, the ACL --------------------------------------------------------


@requires_mosquitto
def test_tls_broker_serves_clients_with_its_ca_and_refuses_the_rest(tmp_path):
    from swing_sensor.pki import make_throwaway_pki

    other = make_throwaway_pki(tmp_path / "other")  # a CA the broker never saw
    with Broker("mosquitto", tls=True) as broker:
        assert broker.url == f"mqtts://127.0.0.1:{broker.port}" and broker.ca_file.exists()
        good = broker.address()
        assert run(round_trip(broker, **good.client_options())) == b"ping"
        wrong = BrokerAddress(broker.host, broker.port, tls=TlsSettings(str(other.ca_file)))
        with pytest.raises(aiomqtt.MqttError, match="CERTIFICATE_VERIFY_FAILED"):
            run(round_trip(broker, **wrong.client_options()))
        # Plain MQTT on the TLS port gets no CONNACK.
        assert not probe(broker.host, broker.port)


@requires_mosquitto
def test_a_broker_can_require_client_certificates(tmp_path):
    from swing_sensor.broker import ServerTls
    from swing_sensor.pki import make_throwaway_pki

    pki = make_throwaway_pki(tmp_path / "pki", clients=["twinlift-swing"])
    tls = ServerTls(pki.ca_file, pki.server_cert, pki.server_key, require_client_certificate=True)
    cert, key = pki.clients["twinlift-swing"]
    with Broker("mosquitto", tls=tls) as broker:
        with_cert = TlsSettings(str(pki.ca_file), str(cert), str(key))
        address = BrokerAddress(broker.host, broker.port, tls=with_cert)
        assert run(round_trip(broker, **address.client_options())) == b"ping"
        with pytest.raises(aiomqtt.MqttError):
            run(round_trip(broker, **broker.address().client_options()))


def test_the_embedded_broker_refuses_tls_and_addresses_need_a_started_broker():
    with pytest.raises(BrokerError, match="need mosquitto"):
        Broker("amqtt", tls=True)
    if find_mosquitto() is not None:
        with pytest.raises(BrokerError, match="start the broker first"):
            Broker("mosquitto", tls=True).address()


def test_the_acl_grants_each_identity_its_topics_only():
    import onboard.status
    from swing_sensor.acl import (
        GROUNDSTATION_USER,
        SENSOR_USER,
        identities,
        render_acl,
        router_topics,
        router_user,
    )

    # The router topics are onboard's own (swing_sensor may not import onboard).
    for name in ("q1", "router2"):
        assert router_topics(name) == (
            onboard.status.status_topic(name),
            onboard.status.event_topic(name),
        )
    ids = {i.username: i for i in identities(routers=["q1"])}
    assert set(ids) == {SENSOR_USER, router_user("q1"), GROUNDSTATION_USER}
    assert ids[SENSOR_USER].write == ("twinlift/swing/sample", "twinlift/swing/status")
    assert ids[SENSOR_USER].read == () and ids[GROUNDSTATION_USER].write == ()
    assert set(ids[GROUNDSTATION_USER].read) == {
        "twinlift/swing/sample",
        "twinlift/swing/status",
        *router_topics("q1"),
    }
    text = render_acl(identities(routers=["q1"]))
    assert "#" not in "".join(line for line in text.splitlines() if not line.startswith("#"))
    assert "pattern" not in text and "readwrite" not in text


def test_generated_passwords_are_private_files(tmp_path):
    from swing_sensor.acl import make_passwords

    passwords, files = make_passwords(tmp_path, ["a", "b"])
    assert passwords["a"] != passwords["b"] and len(passwords["a"]) >= 32
    for user, path in files.items():
        assert path.read_text() == passwords[user] + "\n"
        assert path.stat().st_mode & 0o777 == 0o600
