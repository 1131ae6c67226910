"""The swing angle from the swing sensor's MQTT topics (aiomqtt 2.x).

Every message is validated with the sensor's own payload definition
(``swing_sensor.payload``); a bad payload is counted and remembered (with
the topic and the reason) and never stops the link. The newest valid sample
is kept with its receive time on ``time.monotonic()``, so the control loop
knows its age; every sample is also queued for the recorder.

Only samples of quality ``"ok"`` are fresh input (:attr:`SwingLink.latest_ok`):
degraded or uncalibrated ones are kept and recorded but age like silence.
A lost broker connection is reported (:attr:`SwingLink.events`) and retried
with exponential backoff for as long as the link is open; meanwhile the loop
sees the swing input go stale and applies the mission's policy.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import time
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING

from groundstation.errors import GroundStationError
from groundstation.flight.config import parse_host_port
from swing_sensor.payload import (
    SAMPLE_TOPIC,
    STATUS_TOPIC,
    PayloadError,
    SwingSample,
    SwingStatus,
    decode_sample,
    decode_status,
)

if TYPE_CHECKING:
    import aiomqtt

__all__ = ["SwingLinkError", "SwingReading", "LinkChange", "LinkEvent", "SwingLink"]


class SwingLinkError(GroundStationError):
    """The swing sensor's broker cannot be reached, or no sample came in time."""


class LinkChange(StrEnum):
    """What happened to the broker connection."""

    DISCONNECTED = "disconnected"
    RECONNECTED = "reconnected"


@dataclass(frozen=True)
class LinkEvent:
    """A change of the broker connection, for the log."""

    t_mono: float
    change: LinkChange
    message: str


@dataclass(frozen=True)
class SwingReading:
    """One valid sample and when it arrived here (``time.monotonic``)."""

    sample: SwingSample
    t_mono: float


class SwingLink:
    """Async context manager subscribed to the swing sensor's sample and status topics.

    Parameters
    ----------
    url
        ``mqtt://HOST:PORT`` of the broker.
    sample_topic, status_topic
        The sensor's topics (defaults: ``swing_sensor.payload``).
    client_id
        MQTT client id (unique per broker).

    Attributes
    ----------
    latest : SwingReading or None
        The newest valid sample.
    status : SwingStatus or None
        The newest valid status report (retained by the broker).
    history : deque of SwingReading
        Every valid sample not yet taken by the recorder.
    bad_payloads : int
        Messages rejected by the payload definition; ``last_error`` says why.
    seq_gaps : int
        Samples lost between consecutive ``seq`` numbers.
    latest_ok : SwingReading or None
        The newest sample of quality ``"ok"``: the only kind the loop feeds as fresh.
    quality_counts : dict of str to int
        Valid samples per quality (``ok``, ``degraded``, ``uncalibrated``).
    disconnects, reconnects : int
        Broker connections lost and re-established.
    events : deque of LinkEvent
        Broker connections lost and re-established, for the log.
    """

    def __init__(
        self,
        url: str,
        *,
        sample_topic: str = SAMPLE_TOPIC,
        status_topic: str = STATUS_TOPIC,
        client_id: str | None = None,
        connect_timeout_s: float = 5.0,
        reconnect_min_s: float = 0.1,
        reconnect_max_s: float = 2.0,
    ) -> None:
        self.host, self.port = parse_host_port(url, "links.mqtt")
        self.url = url
        self.sample_topic = sample_topic
        self.status_topic = status_topic
        self.client_id = client_id
        self.connect_timeout_s = connect_timeout_s
        self.reconnect_min_s = reconnect_min_s
        self.reconnect_max_s = reconnect_max_s
        self.latest: SwingReading | None = None
        self.latest_ok: SwingReading | None = None
        self.quality_counts: dict[str, int] = {}
        self.disconnects = 0
        self.reconnects = 0
        self.events: collections.deque[LinkEvent] = collections.deque(maxlen=256)
        self.status: SwingStatus | None = None
        self.history: collections.deque[SwingReading] = collections.deque(maxlen=8192)
        #: Receive times of the latest samples (not drained: the loop aligns to them).
        self.arrivals: collections.deque[float] = collections.deque(maxlen=64)
        self.received = 0
        self.bad_payloads = 0
        self.seq_gaps = 0
        self.last_error: str | None = None
        self.disconnected: str | None = None
        self._client: aiomqtt.Client | None = None
        self._task: asyncio.Task[None] | None = None
        self._new_sample = asyncio.Event()

    async def _connect(self) -> aiomqtt.Client:
        """A new connected and subscribed client; the client is closed again on any failure."""
        import aiomqtt

        client = aiomqtt.Client(
            self.host, self.port, identifier=self.client_id, timeout=self.connect_timeout_s
        )
        try:
            await asyncio.wait_for(client.__aenter__(), self.connect_timeout_s)
        except (aiomqtt.MqttError, OSError, TimeoutError) as e:
            raise SwingLinkError(
                f"cannot connect to the swing sensor's broker {self.url}: {e}"
            ) from e
        try:
            await client.subscribe(self.sample_topic, qos=0)
            await client.subscribe(self.status_topic, qos=1)
        except BaseException as e:
            with contextlib.suppress(Exception):
                await client.__aexit__(None, None, None)
            if isinstance(e, aiomqtt.MqttError | OSError | TimeoutError):
                raise SwingLinkError(
                    f"cannot subscribe to {self.sample_topic} at {self.url}: {e}"
                ) from e
            raise
        return client

    async def __aenter__(self) -> SwingLink:
        self._client = await self._connect()
        self._task = asyncio.create_task(self._reader(), name="swing-link")
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._task
        await self._close_client()

    async def _close_client(self) -> None:
        client, self._client = self._client, None
        if client is not None:
            with contextlib.suppress(Exception):
                await client.__aexit__(None, None, None)

    async def _reader(self) -> None:
        """Read messages; on a lost connection report it and reconnect with backoff, forever."""
        import aiomqtt

        while True:
            try:
                assert self._client is not None
                async for message in self._client.messages:
                    self.handle(str(message.topic), message.payload)
                why = "message stream ended"
            except aiomqtt.MqttError as e:
                why = str(e) or type(e).__name__
            # Samples stop; the loop's staleness check turns that into the mission's policy.
            self.disconnects += 1
            self.disconnected = f"broker connection lost: {why}"
            self.events.append(
                LinkEvent(time.monotonic(), LinkChange.DISCONNECTED, self.disconnected)
            )
            await self._close_client()
            delay = self.reconnect_min_s
            while self._client is None:
                await asyncio.sleep(delay)
                try:
                    self._client = await self._connect()
                except SwingLinkError as e:
                    self.last_error = str(e)
                    delay = min(2.0 * delay, self.reconnect_max_s)
            self.reconnects += 1
            self.disconnected = None
            self.events.append(
                LinkEvent(time.monotonic(), LinkChange.RECONNECTED, f"reconnected to {self.url}")
            )

    def handle(self, topic: str, payload: object, t_mono: float | None = None) -> None:
        """Validate and store one message (called by the reader; public for tests).

        Parameters
        ----------
        topic
            The MQTT topic it arrived on.
        payload
            Raw payload (bytes from aiomqtt).
        t_mono
            Receive time; now if omitted.
        """
        t_mono = time.monotonic() if t_mono is None else t_mono
        if not isinstance(payload, bytes | bytearray | str):
            self._reject(topic, f"payload of type {type(payload).__name__}")
            return
        try:
            if topic == self.sample_topic:
                sample = decode_sample(payload)
            elif topic == self.status_topic:
                self.status = decode_status(payload)
                return
            else:
                return
        except PayloadError as e:
            self._reject(topic, str(e))
            return
        prev = self.latest
        if prev is not None and sample.seq > prev.sample.seq + 1:
            self.seq_gaps += sample.seq - prev.sample.seq - 1
        reading = SwingReading(sample, t_mono)
        self.latest = reading
        self.quality_counts[sample.quality] = self.quality_counts.get(sample.quality, 0) + 1
        if sample.quality == "ok":
            self.latest_ok = reading
        self.history.append(reading)
        self.arrivals.append(t_mono)
        self.received += 1
        self._new_sample.set()

    def _reject(self, topic: str, why: str) -> None:
        self.bad_payloads += 1
        self.last_error = f"{topic}: {why}"

    @property
    def calibrated(self) -> bool:
        """Whether the sensor is calibrated (its status, else the newest sample's quality)."""
        if self.status is not None and self.status.calibrated is not None:
            return bool(self.status.calibrated)
        return self.latest is not None and self.latest.sample.quality != "uncalibrated"

    async def wait_live(self, timeout_s: float, *, min_samples: int = 10) -> None:
        """Wait until ``min_samples`` valid samples arrived; :class:`SwingLinkError` otherwise."""
        deadline = time.monotonic() + timeout_s
        start = self.received
        while self.received - start < min_samples:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                why = f"; last bad payload: {self.last_error}" if self.last_error else ""
                raise SwingLinkError(
                    f"swing sensor not live: {self.received - start} samples on "
                    f"{self.sample_topic} at {self.url} within {timeout_s} s{why}"
                )
            self._new_sample.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._new_sample.wait(), remaining)
