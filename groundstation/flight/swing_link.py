"""The swing angle from the swing sensor's MQTT topics (aiomqtt 2.x), judged on receipt.

Every message goes through the sensor's own receiving side,
:class:`swing_sensor.receiver.SampleReceiver`: decoded with the size, depth and
number-length limits before parsing, checked against the physical ranges, then
against the stream (duplicates, out of order, sensor time going back, samples from
the future). A rejected message is counted by reason and remembered (topic, field,
rule); it never stops the link. Only accepted samples are kept, each with its time
on this station's clock from the sensor's own timestamp
(:attr:`SwingReading.t_mono` = the verdict's ``t_local``, see
:mod:`swing_sensor.clock`): the control loop judges the swing input's age by
that time, not by its arrival, so a broker that stalls and then delivers its
backlog does not make old samples look fresh.

Only samples of quality ``"ok"`` accepted while the sensor clock's relation is
settled are fresh input (:attr:`SwingLink.latest_ok`): until the clock settles
(1 s of samples after the start or :meth:`SwingLink.wait_live`, which preflight
calls and which starts the stream afresh) the swing input is stale. The
sensor restarting, its clock stepping (resync) or drifting faster than the model
allows are events for the log; so is every lost broker connection, retried with
exponential backoff while the link is open, and any exception while reading:
reported as a fault event, the reader reconnects and reads on.

The broker's address (``mqtt://`` or ``mqtts://``, username, password from a file
or the environment, CA and client certificate) comes from
:func:`swing_sensor.mqtt_address.broker_address`; the TLS context is made once,
when the link is built, so a bad file is an error at the start, not at every
reconnection.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import ssl
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING, Any

from groundstation.errors import GroundStationError
from swing_sensor.mqtt_address import BrokerAddress, broker_address
from swing_sensor.payload import SAMPLE_TOPIC, STATUS_TOPIC, SwingSample, SwingStatus
from swing_sensor.receiver import SampleReceiver, SampleStream
from twinlift.errors import ConfigError

if TYPE_CHECKING:
    import aiomqtt

__all__ = ["SwingLinkError", "SwingReading", "LinkChange", "LinkEvent", "SwingLink"]


class SwingLinkError(GroundStationError):
    """The swing sensor's broker cannot be reached, or no sample came in time."""


class LinkChange(StrEnum):
    """What happened to the swing link."""

    DISCONNECTED = "disconnected"
    RECONNECTED = "reconnected"
    #: An exception while reading (reported, the reader reconnects).
    FAULT = "fault"
    #: The sensor restarted (its ``seq`` started again).
    RESTART = "restart"
    #: The sensor's clock stepped; the stream re-anchored to its new timeline.
    RESYNC = "resync"
    #: The clocks drift apart faster than the clock model allows (ages read too old).
    DRIFT_EXCEEDED = "drift_exceeded"


@dataclass(frozen=True)
class LinkEvent:
    """A change of the swing link, for the log."""

    t_mono: float
    change: LinkChange
    message: str


@dataclass(frozen=True)
class SwingReading:
    """One accepted sample.

    ``t_mono`` is the sample's time on this station's monotonic clock, from the
    sensor's own timestamp (never later than ``t_arrival``): its age at ``now`` is
    ``now - t_mono``.
    """

    sample: SwingSample
    t_mono: float
    #: When it arrived (None: at ``t_mono``).
    t_arrival: float | None = None

    @property
    def arrival(self) -> float:
        """When it arrived here (monotonic)."""
        return self.t_mono if self.t_arrival is None else self.t_arrival


class SwingLink:
    """Async context manager subscribed to the swing sensor's sample and status topics.

    Parameters
    ----------
    broker
        The broker: a :class:`~swing_sensor.mqtt_address.BrokerAddress`, or an
        ``mqtt://``/``mqtts://`` URL (credentials then from the environment).
    sample_topic, status_topic
        The sensor's topics (defaults: ``swing_sensor.payload``).
    client_id
        MQTT client id (unique per broker).
    max_age_s
        ``limits.swing_max_age_s``: samples older than this on arrival are counted as stale.

    Attributes
    ----------
    latest : SwingReading or None
        The newest accepted sample (any quality).
    latest_ok : SwingReading or None
        The newest accepted sample of quality ``"ok"`` received while the clock
        relation was settled: the only kind the loop feeds as fresh.
    status : SwingStatus or None
        The newest valid status report (retained by the broker).
    history : deque of SwingReading
        Every accepted sample not yet taken by the recorder.
    received : int
        Samples accepted.
    bad_payloads : int
        Messages rejected (by the decoder or the stream); ``rejected`` by reason,
        ``last_error`` the latest, naming the topic and the rule.
    seq_gaps : int
        Samples lost (gaps in ``seq``).
    quality_counts : dict of str to int
        Accepted samples per quality (``ok``, ``degraded``, ``uncalibrated``).
    disconnects, reconnects, reader_faults : int
        Broker connections lost and re-established; exceptions while reading.
    events : deque of LinkEvent
        Outages, faults, sensor restarts, clock steps and drift, for the log.
    """

    def __init__(
        self,
        broker: BrokerAddress | str,
        *,
        sample_topic: str = SAMPLE_TOPIC,
        status_topic: str = STATUS_TOPIC,
        client_id: str | None = None,
        connect_timeout_s: float = 5.0,
        reconnect_min_s: float = 0.1,
        reconnect_max_s: float = 2.0,
        max_age_s: float = 0.05,
    ) -> None:
        if isinstance(broker, str):
            try:
                broker = broker_address(broker, key_prefix="links.")
            except ConfigError as e:
                raise SwingLinkError(str(e)) from None
        self.address = broker
        self.url = broker.url
        self.host, self.port = broker.host, broker.port
        # Made once: a CA or certificate that does not load fails here, not at a reconnection.
        self._tls: ssl.SSLContext | None = None
        if broker.tls is not None:
            try:
                self._tls = broker.tls.context("links.mqtt_")
            except ConfigError as e:
                raise SwingLinkError(str(e)) from None
        self.sample_topic = sample_topic
        self.status_topic = status_topic
        self.client_id = client_id
        self.connect_timeout_s = connect_timeout_s
        self.reconnect_min_s = reconnect_min_s
        self.reconnect_max_s = reconnect_max_s
        self.receiver = SampleReceiver(
            sample_topic, status_topic, SampleStream(max_age_s=max_age_s)
        )
        self.latest: SwingReading | None = None
        self.latest_ok: SwingReading | None = None
        self.quality_counts: dict[str, int] = {}
        self.disconnects = 0
        self.reconnects = 0
        self.reader_faults = 0
        self.events: collections.deque[LinkEvent] = collections.deque(maxlen=256)
        self.status: SwingStatus | None = None
        self.history: collections.deque[SwingReading] = collections.deque(maxlen=8192)
        #: Receive times of the latest samples (not drained: the loop aligns to them).
        self.arrivals: collections.deque[float] = collections.deque(maxlen=64)
        #: Called after each sample (a locked tick's wake-up).
        self.on_sample: Callable[[], None] | None = None
        self.received = 0
        self.bad_payloads = 0
        self.seq_gaps = 0
        self.last_error: str | None = None
        self.disconnected: str | None = None
        self._drift_reported = False
        self._client: aiomqtt.Client | None = None
        self._task: asyncio.Task[None] | None = None
        self._new_sample = asyncio.Event()

    # -- what it says about itself -------------------------------------------------------------

    @property
    def secure(self) -> bool:
        """Whether the broker connection is authenticated and encrypted (TLS + a user)."""
        return self.address.tls is not None and self.address.username is not None

    def describe(self) -> str:
        """The connection in words, for the log and the live view."""
        tls = "TLS" if self.address.tls is not None else "no TLS"
        user = f"user {self.address.username}" if self.address.username else "anonymous"
        warn = "" if self.secure else " (INSECURE: anyone on the network can feed the swing angle)"
        return f"{self.url} {tls}, {user}{warn}"

    @property
    def rejected(self) -> dict[str, int]:
        """Messages refused, by reason (decoder and stream rules)."""
        return dict(self.receiver.rejected)

    def health(self) -> dict[str, Any]:
        """The receiver's counters and the sensor clock's relation, for the log."""
        clock = self.receiver.stream.clock
        drift = clock.drift
        return {
            "url": self.url,
            "secure": self.secure,
            "counts": self.receiver.counts(),
            "rejected": self.rejected,
            "last_error": self.last_error,
            "clock_settled": clock.settled,
            "clock_offset_s": clock.offset,
            "clock_drift_ppm": None if drift is None else drift * 1e6,
            "clock_steps": clock.steps,
            "clock_drift_exceeded": clock.drift_exceeded,
            "disconnects": self.disconnects,
            "reconnects": self.reconnects,
            "reader_faults": self.reader_faults,
            "connected": self.disconnected is None and self._client is not None,
        }

    # -- the connection --------------------------------------------------------------------------

    async def _connect(self) -> aiomqtt.Client:
        """A new connected and subscribed client; the client is closed again on any failure."""
        import aiomqtt

        client = aiomqtt.Client(
            **self.address.client_options(self._tls),
            identifier=self.client_id,
            timeout=self.connect_timeout_s,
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

    def _event(self, change: LinkChange, message: str) -> None:
        self.events.append(LinkEvent(time.monotonic(), change, message))

    async def _reader(self) -> None:
        """Read messages; on a lost connection or any failure report it and reconnect, forever."""
        import aiomqtt

        while True:
            try:
                assert self._client is not None
                async for message in self._client.messages:
                    self._handle_safely(str(message.topic), message.payload)
                why = "message stream ended"
                fault = False
            except aiomqtt.MqttError as e:
                why, fault = str(e) or type(e).__name__, False
            except Exception as e:  # noqa: BLE001 - the reader must never end silently
                why, fault = f"{type(e).__name__}: {e}", True
                self.reader_faults += 1
            # Samples stop; the loop's staleness check turns that into the mission's policy.
            self.disconnects += 1
            self.disconnected = f"broker connection lost: {why}"
            if fault:
                self._event(LinkChange.FAULT, f"swing reader failed ({why}); reconnecting")
            else:
                self._event(LinkChange.DISCONNECTED, self.disconnected)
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
            self._event(LinkChange.RECONNECTED, f"reconnected to {self.url}")

    def _handle_safely(self, topic: str, payload: object) -> None:
        try:
            self.handle(topic, payload)
        except Exception as e:  # noqa: BLE001 - one message must not end the reader
            self.reader_faults += 1
            self.last_error = f"{topic}: {type(e).__name__}: {e}"
            self._event(LinkChange.FAULT, f"handling a message failed: {self.last_error}")

    # -- one message -------------------------------------------------------------------------------

    def handle(self, topic: str, payload: object, t_mono: float | None = None) -> None:
        """Judge and store one message (called by the reader; public for tests).

        Parameters
        ----------
        topic
            The MQTT topic it arrived on.
        payload
            Raw payload (bytes from aiomqtt).
        t_mono
            Arrival time; now if omitted.
        """
        arrival = time.monotonic() if t_mono is None else t_mono
        got = self.receiver.receive(topic, payload, arrival)
        if got.kind == "rejected":
            self.bad_payloads += 1
            self.last_error = got.error
            return
        if got.kind == "status":
            self.status = got.status
            return
        if got.kind != "sample" or got.sample is None or got.verdict is None:
            return
        sample, verdict = got.sample, got.verdict
        assert verdict.t_local is not None  # accepted samples carry it
        reading = SwingReading(sample, verdict.t_local, arrival)
        self.seq_gaps += verdict.lost
        if verdict.restart:
            self._event(LinkChange.RESTART, f"swing sensor restarted (seq {sample.seq})")
        if verdict.resync:
            self._event(
                LinkChange.RESYNC,
                f"swing sensor clock stepped: stream re-anchored at seq {sample.seq}",
            )
        clock = self.receiver.stream.clock
        if clock.drift_exceeded and not self._drift_reported:
            self._drift_reported = True
            drift = clock.drift or 0.0
            self._event(
                LinkChange.DRIFT_EXCEEDED,
                f"swing sensor clock drifts {drift * 1e6:.0f} ppm from this station's "
                f"(model: {clock.params.max_drift * 1e6:.0f} ppm): samples read older",
            )
        self.latest = reading
        self.quality_counts[sample.quality] = self.quality_counts.get(sample.quality, 0) + 1
        if sample.quality == "ok" and clock.settled:
            self.latest_ok = reading
        self.history.append(reading)
        self.arrivals.append(arrival)
        self.received += 1
        self._new_sample.set()
        hook = self.on_sample
        if hook is not None:
            hook()

    @property
    def calibrated(self) -> bool:
        """Whether the sensor is calibrated (its status, else the newest sample's quality)."""
        if self.status is not None and self.status.calibrated is not None:
            return bool(self.status.calibrated)
        return self.latest is not None and self.latest.sample.quality != "uncalibrated"

    def restart_stream(self) -> None:
        """Forget the stream and the clock relation (a new preflight): stale until it settles."""
        self.receiver.stream.reset()
        self.latest_ok = None
        self._drift_reported = False

    async def wait_live(self, timeout_s: float, *, min_samples: int = 10) -> None:
        """Start the stream afresh and wait for ``min_samples`` samples and a settled clock.

        Raises
        ------
        SwingLinkError
            Not within ``timeout_s``, with the last rejection if there was one.
        """
        self.restart_stream()
        clock = self.receiver.stream.clock
        deadline = time.monotonic() + timeout_s
        start = self.received
        while self.received - start < min_samples or not clock.settled:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                why = f"; last bad payload: {self.last_error}" if self.last_error else ""
                settled = "" if clock.settled else ", sensor clock not settled"
                raise SwingLinkError(
                    f"swing sensor not live: {self.received - start} samples on "
                    f"{self.sample_topic} at {self.url} within {timeout_s} s{settled}{why}"
                )
            self._new_sample.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._new_sample.wait(), remaining)
