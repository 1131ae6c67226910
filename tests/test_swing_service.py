"""The service end to end: emulated IMU on a pty -> MQTT broker -> subscriber."""

from __future__ import annotations

import asyncio
import logging
import math
import os
import signal
import subprocess
import time

import pytest
from swing_helpers import (
    SWING_SENSOR,
    damaged_stream,
    reference_ticks,
    requires_mosquitto,
    run,
    running_service,
    stream_ticks,
    subscribed,
    swing,
    wait_until,
)

from swing_sensor import cli
from swing_sensor import witmotion as wm
from swing_sensor.calibration import Calibration
from swing_sensor.config import SensorConfig
from swing_sensor.imu import WitMotionDecoder
from swing_sensor.payload import decode_status
from swing_sensor.pty_imu import PtyImu, tick_frames

pytest_plugins = ["swing_fixtures"]

ANGLE_LSB = math.pi / 32768
RATE_LSB = wm.RATE_FULL_SCALE / 32768


def config_for(imu: PtyImu, broker, **kw) -> SensorConfig:
    return SensorConfig(port=imu.device, broker=broker.url, client_id=f"swing-{os.getpid()}", **kw)


def test_angles_and_rates_arrive_scaled_and_signed(imu, broker):
    offset = math.radians(1.5)
    cal = Calibration(offset_rad=offset, date="2026-12-13T10:00:00Z")
    theta, theta_dot = swing(150, amplitude_deg=12.0, freq_hz=0.8)
    # A right-handed rotation about IMU +y (Q1 -> Q2) is a positive swing angle.
    theta += [0.2, -0.2]
    theta_dot += [0.0, 0.0]

    async def scenario():
        async with (
            subscribed(broker) as sub,
            running_service(config_for(imu, broker, calibration=cal)) as service,
        ):
            await asyncio.wait_for(service.mqtt_connected.wait(), 5)
            t0 = time.time()
            await stream_ticks(imu, [offset + a for a in theta], theta_dot)
            samples = await sub.wait_samples(len(theta))
            await wait_until(lambda: any(s.calibrated for s in sub.statuses), 3, "a status")
            return t0, samples, sub.statuses[-1]

    t0, samples, status = run(scenario())
    assert len(samples) == len(theta)
    assert [s.seq for s in samples] == list(range(len(theta)))
    for s, a, r in zip(samples, theta, theta_dot, strict=True):
        assert s.swing_angle == pytest.approx(a, abs=1.5 * ANGLE_LSB)
        assert s.swing_rate == pytest.approx(r, abs=RATE_LSB)
        assert s.quality == "ok"
    assert samples[-2].swing_angle > 0 > samples[-1].swing_angle
    ts = [s.t for s in samples]
    assert ts == sorted(ts) and t0 - 0.1 < ts[0] < ts[-1] < time.time()
    assert status.state == "online" and status.serial_connected
    assert status.offset_rad == offset and status.calibration_date == "2026-12-13T10:00:00Z"


def test_uncalibrated_samples_say_so(imu, broker):
    async def scenario():
        async with subscribed(broker) as sub, running_service(config_for(imu, broker)) as service:
            await asyncio.wait_for(service.mqtt_connected.wait(), 5)
            await stream_ticks(imu, [0.3] * 5, [0.1] * 5)
            return await sub.wait_samples(5)

    samples = run(scenario())
    assert {s.quality for s in samples} == {"uncalibrated"}
    assert samples[0].swing_angle == pytest.approx(0.3, abs=ANGLE_LSB)


def test_damaged_stream_produces_exactly_the_valid_samples(imu, broker):
    data, intact = damaged_stream(seed=3, ticks=300)
    # What a decoder finds in the whole stream at once: the parser's output does
    # not depend on read chunking, so the service must produce exactly this.
    sentinel = tick_frames(1.0, -1.0)
    expected = reference_ticks(data + sentinel)
    assert expected[-1][0] == pytest.approx(1.0, abs=ANGLE_LSB)
    assert len(intact) - 10 <= len(expected) <= len(intact) + 10

    async def scenario():
        async with (
            subscribed(broker) as sub,
            running_service(config_for(imu, broker, calibration=Calibration(0.0, "d"))) as service,
        ):
            await asyncio.wait_for(service.mqtt_connected.wait(), 5)
            for i in range(0, len(data), 97):  # about 100 Hz worth of bytes per write
                imu.write_all(data[i : i + 97])
                await asyncio.sleep(0.003)
            # A final intact tick: once its sample is in, every earlier one is too
            # (one connection, QoS 0, in order), so exact counting needs no waiting.
            imu.write_all(sentinel)
            await wait_until(
                lambda: sub.samples and abs(sub.samples[-1].swing_angle - 1.0) < 1e-3, 5, "sentinel"
            )
            return list(sub.samples), service.status()

    samples, status = run(scenario())
    assert len(samples) == len(expected)
    for s, (angle, rate) in zip(samples, expected, strict=True):
        assert s.swing_angle == pytest.approx(angle, abs=ANGLE_LSB)
        if rate is None:
            assert (s.swing_rate, s.quality) == (0.0, "degraded")
        else:
            assert s.swing_rate == pytest.approx(rate, abs=RATE_LSB)
            assert s.quality == "ok"
    c = status.counters
    assert c["checksum_failures"] > 0 and c["garbage_bytes"] > 0 and c["resyncs"] > 0
    assert c["samples"] == len(expected)


@requires_mosquitto
def test_broker_restart_mid_stream_is_survived(imu, mosquitto, caplog):
    caplog.set_level(logging.INFO, logger="swing_sensor")
    config = config_for(imu, mosquitto, calibration=Calibration(0.0, "d"))

    async def scenario():
        async with running_service(config) as service:
            await asyncio.wait_for(service.mqtt_connected.wait(), 5)
            angles, rates = swing(600, amplitude_deg=5.0)
            writer = asyncio.create_task(stream_ticks(imu, angles, rates))
            try:
                async with subscribed(mosquitto) as sub:
                    before = list(await sub.wait_samples(30))
                await asyncio.to_thread(mosquitto.stop)
                await wait_until(lambda: not service.mqtt_connected.is_set(), 3, "outage noticed")
                # Let a few reconnection attempts fail (backoff 0.1, 0.2, 0.4 s...).
                await wait_until(
                    lambda: service.status().counters["samples_unsent"] > 60, 3, "outage"
                )
                t_up = time.time()
                await asyncio.to_thread(mosquitto.start)
                await asyncio.wait_for(service.mqtt_connected.wait(), 5)
                async with subscribed(mosquitto) as sub:
                    after = list(await sub.wait_samples(30))
                    await wait_until(lambda: sub.statuses, 3, "status after restart")
                    statuses = list(sub.statuses)
                return before, t_up, after, statuses, service.status()
            finally:
                writer.cancel()

    before, t_up, after, statuses, status = run(scenario(), timeout=40)
    # Fresh samples only after the restart: nothing from the outage is replayed.
    assert min(s.t for s in after) >= t_up
    assert after[0].seq - before[-1].seq > 60
    assert [s.seq for s in after] == list(range(after[0].seq, after[0].seq + len(after)))
    assert statuses[-1].state == "online"  # republished: the broker lost its retained copy
    assert status.counters["broker_reconnects"] == 1
    assert status.counters["samples_unsent"] >= 60
    text = [r.getMessage() for r in caplog.records if r.name == "swing_sensor.session"]
    assert sum("unavailable" in m for m in text) == 1  # logged once, not per retry
    assert sum("back after" in m for m in text) == 1


def test_serial_port_unplugged_and_plugged_back(tmp_path, broker, caplog):
    caplog.set_level(logging.INFO, logger="swing_sensor")
    link = tmp_path / "ttyIMU"
    first = PtyImu(link=link)

    async def scenario():
        nonlocal first
        config = SensorConfig(port=str(link), broker=broker.url, calibration=Calibration(0.0, "d"))
        async with subscribed(broker) as sub, running_service(config) as service:
            await asyncio.wait_for(service.mqtt_connected.wait(), 5)
            await stream_ticks(first, [0.1] * 20, [0.0] * 20)
            await sub.wait_samples(20)
            first.close()  # unplugged
            await wait_until(lambda: not service.serial_connected.is_set(), 3, "port loss noticed")
            with PtyImu(link=link) as second:  # plugged back in, same path
                await asyncio.wait_for(service.serial_connected.wait(), 5)
                await stream_ticks(second, [-0.1] * 20, [0.0] * 20)
                samples = await sub.wait_samples(40)
                return samples, service.status()

    try:
        samples, status = run(scenario())
    finally:
        first.close()
    assert [s.swing_angle for s in samples[20:40]] == pytest.approx([-0.1] * 20, abs=ANGLE_LSB)
    assert status.counters["serial_reconnects"] == 1
    lost = [r for r in caplog.records if "reopening" in r.getMessage()]
    assert len(lost) == 1


def _wait_status(broker, state: str, timeout: float = 10.0):
    async def scenario():
        async with subscribed(broker) as sub:
            await wait_until(
                lambda: sub.statuses and sub.statuses[-1].state == state, timeout, f"status {state}"
            )
            return sub.statuses[-1]

    return run(scenario(), timeout=timeout + 5)


@pytest.fixture
def service_process(imu, broker, tmp_path):
    """Start ``swing-sensor run``; its output goes to files (a pipe nobody reads
    would block the daemon once full). Killed and reaped on teardown."""
    procs = []

    def start(*extra):
        n = len(procs)
        with (
            open(tmp_path / f"service{n}.out", "wb") as out,
            open(tmp_path / f"service{n}.err", "wb") as err,
        ):
            proc = subprocess.Popen(
                [*SWING_SENSOR, "run", "--port", imu.device, "--baud", "115200"]
                + ["--broker", broker.url, *extra],
                stdout=out,
                stderr=err,
            )
        procs.append(proc)
        return proc

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)


def test_cli_daemon_reports_online_then_offline_on_sigterm(imu, broker, service_process):
    proc = service_process()
    status = _wait_status(broker, "online")
    assert status.port == imu.device and status.calibrated is False

    async def samples():
        async with subscribed(broker) as sub:
            await stream_ticks(imu, [0.05] * 10, [0.0] * 10)
            return await sub.wait_samples(5)

    assert run(samples())[0].quality == "uncalibrated"
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=10) == 0
    assert _wait_status(broker, "offline").state == "offline"


def test_cli_daemon_killed_leaves_its_last_will(broker, service_process):
    proc = service_process()
    _wait_status(broker, "online")
    proc.kill()
    proc.wait(timeout=10)
    status = _wait_status(broker, "offline")
    assert status == decode_status(b'{"v":1,"state":"offline"}')


def test_daemon_keeps_running_while_broker_and_port_are_missing(tmp_path, caplog):
    caplog.set_level(logging.INFO, logger="swing_sensor")
    from twinlift.procs import free_tcp_port

    config = SensorConfig(
        port=str(tmp_path / "no-such-tty"), broker=f"mqtt://127.0.0.1:{free_tcp_port()}"
    )

    async def scenario():
        from swing_sensor.service import SwingService

        service = SwingService(config)
        stop = asyncio.Event()
        task = asyncio.create_task(service.run(stop))
        try:
            await wait_until(
                lambda: (
                    service.status().counters["broker_connect_failures"] >= 3
                    and service.status().counters["serial_open_failures"] >= 3
                ),
                10,
                "repeated failures",
            )
            return not task.done()
        finally:
            stop.set()
            await asyncio.wait_for(task, 5)

    assert run(scenario())
    messages = [r.getMessage() for r in caplog.records]
    assert sum("unavailable" in m for m in messages) == 1
    assert sum("cannot open serial port" in m for m in messages) == 1


def test_bad_config_exits_with_a_message_naming_the_key(tmp_path, capsys):
    bad = tmp_path / "s.toml"
    bad.write_text('baud = "fast"\n')
    assert cli.main(["run", "--config", str(bad)]) == 2
    assert f"{bad}: baud: must be an integer, got 'fast'" in capsys.readouterr().err


def test_monitor_command_prints_decoded_samples(imu, broker, service_process):
    service_process()
    _wait_status(broker, "online")
    monitor = subprocess.Popen(
        [*SWING_SENSOR, "monitor", "--broker", broker.url, "--count", "3"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:

        async def feed():
            # Until the monitor has its three samples (it subscribes at its own pace).
            while monitor.poll() is None:
                await stream_ticks(imu, [math.pi / 32] * 5, [0.0] * 5)

        run(feed(), timeout=20)
        out, err = monitor.communicate(timeout=10)
    finally:
        if monitor.poll() is None:
            monitor.kill()
            monitor.communicate(timeout=10)
    assert monitor.returncode == 0, err
    lines = [line for line in out.splitlines() if "theta_s=" in line]
    assert len(lines) == 3
    assert all("theta_s=+0.09817 rad" in line and "uncalibrated" in line for line in lines)
    assert "status SwingStatus(state='online'" in out


def test_a_processing_failure_is_counted_and_reading_goes_on(imu, broker, caplog):
    config = config_for(imu, broker, calibration=Calibration(0.0, "d"))
    poison = math.pi / 8  # ticks at this angle make the (patched) decoder fail

    poisoned = []

    class FlakyDecoder(WitMotionDecoder):
        def feed(self, data, t):
            ticks = super().feed(data, t)
            bad = [k for k in ticks if abs(k.angle_y - poison) < 1e-3]
            if bad:
                poisoned.extend(bad)
                raise RuntimeError("decoder bug")
            return ticks

    async def scenario():
        service_cm = running_service(config, decoder=FlakyDecoder())
        async with subscribed(broker) as sub, service_cm as service:
            await asyncio.wait_for(service.mqtt_connected.wait(), 5)
            await stream_ticks(imu, [poison] * 3, [0.0] * 3)
            await wait_until(lambda: len(poisoned) == 3, 5, "the bad ticks read")
            await stream_ticks(imu, [0.2] * 5 + [0.3], [0.0] * 6)
            await wait_until(
                lambda: sub.samples and abs(sub.samples[-1].swing_angle - 0.3) < 1e-3, 5, "last"
            )
            return list(sub.samples), service.status()

    samples, status = run(scenario())
    assert 1 <= status.counters["processing_errors"] <= 3
    logged = [r for r in caplog.records if "processing serial data failed" in r.getMessage()]
    assert len(logged) == 1
    angles = [s.swing_angle for s in samples]
    assert angles == pytest.approx([0.2] * 5 + [0.3], abs=ANGLE_LSB)


def test_a_failing_serial_reader_is_reported_and_restarted(imu, broker, caplog, monkeypatch):
    from swing_sensor.serial_io import SerialReader

    config = config_for(imu, broker, calibration=Calibration(0.0, "d"))
    original = SerialReader._read_until_lost
    calls = {"n": 0}

    async def fails_once(self, ser, stop):
        calls["n"] += 1
        if calls["n"] == 1:
            raise RuntimeError("a bug in the serial reader")
        return await original(self, ser, stop)

    monkeypatch.setattr(SerialReader, "_read_until_lost", fails_once)

    async def scenario():
        async with subscribed(broker) as sub:
            from swing_sensor.service import SwingService

            service = SwingService(config)
            stop = asyncio.Event()
            task = asyncio.create_task(service.run(stop))
            try:
                await asyncio.wait_for(service.mqtt_connected.wait(), 5)
                await wait_until(lambda: calls["n"] >= 2, 5, "the reader restarted")
                await asyncio.wait_for(service.serial_connected.wait(), 5)
                await stream_ticks(imu, [0.2] * 5, [0.0] * 5)
                await sub.wait_samples(5)
                return service.status()
            finally:
                stop.set()
                await asyncio.wait_for(task, 10)

    status = run(scenario())
    assert status.counters["serial_reader_errors"] == 1
    logged = [r for r in caplog.records if "serial reader failed" in r.getMessage()]
    assert len(logged) == 1 and logged[0].exc_info is not None


def _decode_publish(packet: bytes) -> tuple[int, bytes, bytes]:
    """(header byte, topic, payload) of an MQTT PUBLISH packet, QoS 0."""
    length, shift, i = 0, 0, 1
    while True:
        byte = packet[i]
        length |= (byte & 0x7F) << shift
        i += 1
        if not byte & 0x80:
            break
        shift += 7
    assert len(packet) == i + length, "remaining length disagrees with the packet"
    n = int.from_bytes(packet[i : i + 2], "big")
    return packet[0], packet[i + 2 : i + 2 + n], packet[i + 2 + n :]


# Remaining length = 23 + size: one byte up to 127, two up to 16383, three beyond.
@pytest.mark.parametrize("size", [0, 100, 104, 105, 16360, 16361, 70000])
def test_direct_publish_packets_are_well_formed(size):
    from swing_sensor.publisher import publish_packet

    topic, payload = (
        b"twinlift/swing/sample",
        bytes(range(256)) * (size // 256) + b"x" * (size % 256),
    )
    assert _decode_publish(publish_packet(topic, payload)) == (0x30, topic, payload)


class _FakeSocket:
    def __init__(self, behaviour):
        self.behaviour = behaviour
        self.sent = []

    def send(self, data):
        if self.behaviour == "full":
            raise BlockingIOError
        if self.behaviour == "partial":
            return len(data) // 2
        if self.behaviour == "broken":
            raise BrokenPipeError
        self.sent.append(bytes(data))
        return len(data)


class _FakePaho:
    def __init__(self, sock):
        self.sock = sock
        self.queued = []

    def socket(self):
        return self.sock

    def want_write(self):
        return bool(self.queued)

    def publish(self, topic, payload, qos):
        self.queued.append(payload)
        return type("Info", (), {"rc": 0})()


@pytest.mark.parametrize(
    ("behaviour", "queued_before", "rc", "direct", "queued"),
    [
        ("ok", False, 0, 1, 0),  # the normal case: straight onto the socket
        ("ok", True, 0, 0, 2),  # paho has output pending: queue behind it, in order
        ("full", False, 0, 0, 1),  # nothing went out: paho queues it
        ("partial", False, 7, 0, 0),  # half a packet on the wire: reconnect
        ("broken", False, 7, 0, 0),
    ],
)
def test_direct_publish_keeps_order_and_reports_failures(
    behaviour, queued_before, rc, direct, queued
):
    from swing_sensor.publisher import SamplePublisher

    paho = _FakePaho(_FakeSocket(behaviour))
    if queued_before:
        paho.queued.append(b"earlier")
    client = type("Client", (), {"_client": paho})()
    publisher = SamplePublisher(client, "twinlift/swing/sample")
    assert publisher.publish(b"sample") == rc
    assert len(paho.sock.sent) == direct and len(paho.queued) == queued
    paho.sock = None
    assert publisher.publish(b"sample") == 4  # no connection


def test_offer_drops_fresh_samples_only_while_the_socket_stays_behind():
    from swing_sensor.payload import SwingSample
    from swing_sensor.publisher import MAX_BEHIND, SamplePublisher

    paho = _FakePaho(_FakeSocket("ok"))
    paho.queued.append(b"earlier")  # paho cannot write: the socket is behind
    publisher = SamplePublisher(type("Client", (), {"_client": paho})(), "twinlift/swing/sample")
    sample = SwingSample(t=1.0, seq=0, swing_angle=0.1, swing_rate=0.0, quality="ok")
    assert [publisher.offer(sample) for _ in range(MAX_BEHIND)] == [0] * MAX_BEHIND  # queued
    assert publisher.offer(sample) is None  # a backlog, not fresh data: dropped
    paho.queued.clear()  # the socket caught up
    assert publisher.offer(sample) == 0
    assert publisher.behind == 0 and len(paho.sock.sent) == 1


def test_an_aiomqtt_without_paho_is_a_swing_sensor_error():
    from swing_sensor.errors import SwingSensorError
    from swing_sensor.publisher import SamplePublisher

    with pytest.raises(SwingSensorError, match="unsupported aiomqtt"):
        SamplePublisher(object(), "t")  # type: ignore[arg-type]
