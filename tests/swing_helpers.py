"""Helpers for the swing sensor and broker tests (async scenarios, streaming, waiting).

Fixtures are in ``swing_fixtures`` (loaded with ``pytest_plugins``); these are
plain functions and context managers, imported by the test modules.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import random
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from pathlib import Path
from typing import Any, TypeVar

import aiomqtt
import pytest

from swing_sensor import witmotion as wm
from swing_sensor.broker import Broker, find_mosquitto
from swing_sensor.config import SensorConfig
from swing_sensor.mqtt_address import BrokerAddress
from swing_sensor.payload import SwingSample, SwingStatus, decode_sample, decode_status
from swing_sensor.pty_imu import PtyImu, tick_frames
from swing_sensor.receiver import Received, SampleReceiver
from swing_sensor.service import SwingService

T = TypeVar("T")

# The console script as installed by `bash .ci/setup` (else the module).
_SCRIPT = Path(sys.executable).with_name("swing-sensor")
SWING_SENSOR: list[str] = (
    [str(_SCRIPT)] if _SCRIPT.exists() else [sys.executable, "-m", "swing_sensor.cli"]
)

requires_mosquitto = pytest.mark.skipif(
    find_mosquitto() is None, reason="mosquitto not installed (bash .ci/setup installs it)"
)


def run(coro: Awaitable[T], timeout: float = 30.0) -> T:
    """Run ``coro`` in a fresh event loop, failing the test after ``timeout`` s."""

    async def bounded() -> T:
        return await asyncio.wait_for(coro, timeout)

    return asyncio.run(bounded())


async def wait_until(
    predicate: Callable[[], bool], timeout: float, what: str, poll: float = 0.01
) -> None:
    """Poll ``predicate`` until true; fail naming ``what`` after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        await asyncio.sleep(poll)


class Subscriber:
    """Collects decoded samples and statuses from a broker, in a background task."""

    def __init__(self, client: aiomqtt.Client, sample_topic: str, status_topic: str) -> None:
        self.client = client
        self.samples: list[SwingSample] = []
        self.statuses: list[SwingStatus] = []
        self.bad: list[str] = []
        self._sample_topic = sample_topic
        self._status_topic = status_topic

    async def collect(self) -> None:
        async for message in self.client.messages:
            payload = bytes(message.payload)  # type: ignore[arg-type]
            if message.topic.matches(self._status_topic):
                self.statuses.append(decode_status(payload))
            elif message.topic.matches(self._sample_topic):
                self.samples.append(decode_sample(payload))
            else:
                self.bad.append(str(message.topic))

    async def wait_samples(self, n: int, timeout: float = 5.0) -> list[SwingSample]:
        await wait_until(lambda: len(self.samples) >= n, timeout, f"{n} samples")
        return self.samples


@contextlib.asynccontextmanager
async def subscribed(
    broker: Broker, prefix: str = "twinlift/swing", **client_kw: Any
) -> AsyncIterator[Subscriber]:
    """A subscriber to ``PREFIX/sample`` and ``PREFIX/status`` on ``broker``."""
    sample_topic, status_topic = f"{prefix}/sample", f"{prefix}/status"
    async with aiomqtt.Client(broker.host, broker.port, **client_kw) as client:
        await client.subscribe(sample_topic)
        await client.subscribe(status_topic, qos=1)
        sub = Subscriber(client, sample_topic, status_topic)
        task = asyncio.create_task(sub.collect())
        try:
            yield sub
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, aiomqtt.MqttError):
                await task


@contextlib.asynccontextmanager
async def running_service(config: SensorConfig, **kw: Any) -> AsyncIterator[SwingService]:
    """A :class:`SwingService` (``kw``: its keyword arguments) running in the background;
    stopped on exit."""
    service = SwingService(config, **kw)
    stop = asyncio.Event()
    task = asyncio.create_task(service.run(stop))
    try:
        await asyncio.wait_for(service.serial_connected.wait(), 5.0)
        yield service
    finally:
        stop.set()
        await asyncio.wait_for(task, 10.0)


async def stream_ticks(
    imu: PtyImu,
    angles: list[float],
    rates: list[float],
    rate_hz: float = 100.0,
) -> None:
    """Write IMU ticks at ``rate_hz`` (paced by deadline, not by sleeping a fixed time).

    Every byte goes out: a tick the pty cannot take fails the test instead of
    silently vanishing (the reader is expected to keep up).
    """
    period = 1.0 / rate_hz
    start = time.monotonic()
    for k, (a, r) in enumerate(zip(angles, rates, strict=True)):
        data = tick_frames(a, r)
        written = imu.write(data)
        assert written == len(data), f"pty full: tick {k} lost {len(data) - written} bytes"
        delay = start + (k + 1) * period - time.monotonic()
        await asyncio.sleep(max(0.0, delay))


def swing(n: int, amplitude_deg: float, freq_hz: float = 0.5, rate_hz: float = 100.0, phase=0.0):
    """A sinusoidal swing: angles (rad) and rates (rad/s) for ``n`` ticks."""
    a = math.radians(amplitude_deg)
    w = 2.0 * math.pi * freq_hz
    ts = [k / rate_hz for k in range(n)]
    return [a * math.sin(w * t + phase) for t in ts], [a * w * math.cos(w * t + phase) for t in ts]


def armed_fragment(real: bytes, n: int, rng: random.Random) -> bytes:
    """An ``n``-byte fragment (2 <= n <= 10) of a frame header that, followed by
    ``real``, forms a checksum-valid 11-byte window: the parser's worst case."""
    head = bytes((wm.HEADER, rng.choice([0x51, 0x52, 0x53]))) + rng.randbytes(n - 2)
    # The last fragment byte makes the straddling window's checksum pass.
    last = (real[10 - n] - sum(head) - sum(real[: 10 - n])) & 0xFF
    return head + bytes((last,))


def damaged_stream(
    seed: int, ticks: int, traps: float = 0.03
) -> tuple[bytes, list[tuple[float, float | None]]]:
    """IMU ticks with corrupt, truncated, garbage, shuffled and trap frames.

    Returns the bytes and the (angle, rate or None) every intact angle frame
    would produce under the decoder's rule (a rate frame counts for the next
    angle frame only). A checksum cannot catch every damaged window, so tests
    compare the service with a whole-stream reference decode, and use this
    list only to check that the reference is close to it.
    """
    rng = random.Random(seed)
    frames = []  # (bytes, kind, value)
    for _ in range(ticks):
        a = math.radians(rng.uniform(-40, 40))
        r = rng.uniform(-3, 3)
        tick = [
            (wm.encode_acceleration(0, 0, wm.GRAVITY), "acc", None),
            (wm.encode_angular_rate(0.0, r, 0.0), "rate", r),
            (wm.encode_angle(0.0, a, 0.0), "angle", a),
        ]
        if rng.random() < 0.15:
            rng.shuffle(tick)
        frames += tick
    stream = bytearray()
    expected: list[tuple[float, float | None]] = []
    rate = None
    for data, kind, value in frames:
        roll = rng.random()
        if roll < 0.08:
            bad = bytearray(data)
            bad[rng.randrange(2, 11)] ^= 1 << rng.randrange(8)
            stream += bad
        elif roll < 0.16:
            stream += data[: rng.randrange(1, 11)]
        else:
            if roll < 0.22:
                stream += bytes(
                    rng.choice([0x00, 0xAA, 0x55, 0x52]) for _ in range(rng.randrange(1, 6))
                )
            elif roll < 0.22 + traps:
                stream += armed_fragment(data, rng.randrange(2, 11), rng)
            stream += data
            if kind == "rate":
                rate = value
            elif kind == "angle":
                expected.append((value, rate))
                rate = None
    return bytes(stream), expected


def reference_ticks(data: bytes) -> list[tuple[float, float | None]]:
    """(angle_y, rate_y) of every tick a fresh decoder finds in the whole of ``data``."""
    from swing_sensor.imu import WitMotionDecoder

    return [(k.angle_y, k.rate_y) for k in WitMotionDecoder().feed(data, 0.0)]


# -- clients in processes of their own (security acceptance tests) ---------------------------

_PUBLISHER = r"""
import asyncio, json, os, sys, time
import aiomqtt
from swing_sensor.mqtt_address import BrokerAddress, TlsSettings
from swing_sensor.payload import SwingSample, encode_sample

spec = json.loads(sys.stdin.read())
tls = TlsSettings(spec["ca_file"]) if spec.get("ca_file") else None
password = os.environ.get("TWINLIFT_MQTT_PASSWORD")  # never on the command line
address = BrokerAddress(spec["host"], spec["port"], spec.get("username"), password, tls)


async def main():
    last = None
    try:
        async with aiomqtt.Client(**address.client_options(), timeout=5) as client:
            for step in spec["steps"]:
                if "sample" in step:
                    s = step["sample"]
                    t = time.time() + s.get("dt", 0.0)
                    sample = SwingSample(t=t, seq=s["seq"], swing_angle=s.get("angle", 0.01),
                                         swing_rate=0.0, quality="ok")
                    last = payload = encode_sample(sample)
                elif "repeat_last" in step:
                    payload = last
                else:
                    payload = bytes.fromhex(step["hex"])
                await client.publish(step["topic"], payload, qos=step.get("qos", 1),
                                     retain=step.get("retain", False))
                if step.get("sleep"):
                    await asyncio.sleep(step["sleep"])
        print(json.dumps({"outcome": "published"}))
    except aiomqtt.MqttError as exc:
        print(json.dumps({"outcome": "refused", "error": str(exc)}))


asyncio.run(main())
"""


def publish_from_process(
    address: BrokerAddress, steps: list[dict[str, Any]], *, password: str | None = None
) -> dict[str, Any]:
    """Publish ``steps`` (QoS 1 unless told) from a process of its own; its outcome.

    A step is ``{"topic", "hex"}`` (raw bytes), ``{"topic", "sample": {"seq", "dt"}}``
    (a valid sample stamped ``time.time() + dt`` when sent) or ``{"topic",
    "repeat_last": True}``, with an optional ``"sleep"`` after it. The outcome is
    ``{"outcome": "published"}`` (every PUBACK came: the broker took them, which
    says nothing about the ACL) or ``{"outcome": "refused", "error": ...}``.
    """
    spec = {
        "host": address.host,
        "port": address.port,
        "username": address.username,
        "ca_file": None if address.tls is None else address.tls.ca_file,
        "steps": steps,
    }
    env = dict(os.environ)
    env.pop("TWINLIFT_MQTT_PASSWORD", None)
    if password is not None:
        env["TWINLIFT_MQTT_PASSWORD"] = password
    r = subprocess.run(
        [sys.executable, "-c", _PUBLISHER],
        input=json.dumps(spec),  # on stdin: steps may exceed an argument's 128 KiB
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def hex_steps(topic: str, *payloads: bytes) -> list[dict[str, Any]]:
    """Raw publishes of ``payloads`` on ``topic``."""
    return [{"topic": topic, "hex": p.hex()} for p in payloads]


class GroundStationView:
    """What a subscriber sees: every raw message, and each judged by a SampleReceiver."""

    def __init__(self, client: aiomqtt.Client, receiver: SampleReceiver) -> None:
        self.client = client
        self.receiver = receiver
        self.raw: list[tuple[str, bytes, float]] = []  # topic, payload, arrival (monotonic)
        self.received: list[Received] = []

    async def collect(self) -> None:
        async for message in self.client.messages:
            now = time.monotonic()
            payload = bytes(message.payload)  # type: ignore[arg-type]
            self.raw.append((str(message.topic), payload, now))
            self.received.append(self.receiver.receive(str(message.topic), payload, now))

    def payloads(self, topic: str | None = None) -> list[bytes]:
        return [p for t, p, _ in self.raw if topic is None or t == topic]

    async def wait_for(self, payload: bytes, timeout: float = 10.0) -> None:
        await wait_until(lambda: payload in self.payloads(), timeout, f"message {payload!r}")


@contextlib.asynccontextmanager
async def ground_station_view(
    address: BrokerAddress, topics: list[str], receiver: SampleReceiver | None = None
) -> AsyncIterator[GroundStationView]:
    """A subscriber to ``topics`` with ``address``'s identity, collecting in the background."""
    async with aiomqtt.Client(**address.client_options()) as client:
        for topic in topics:
            await client.subscribe(topic, qos=1)
        view = GroundStationView(client, receiver or SampleReceiver())
        task = asyncio.create_task(view.collect())
        try:
            yield view
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, aiomqtt.MqttError):
                await task
