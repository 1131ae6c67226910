"""The swing sensor's MQTT connection, kept up for as long as the service runs.

:class:`BrokerSession` connects with the retained last will ``offline``,
publishes the retained status (QoS 1) about once a second, and reconnects with
exponential backoff (0.1 s doubling to 2 s) when the broker goes away. While
connected it offers a :class:`~swing_sensor.publisher.SamplePublisher` for the
samples, which the serial side uses directly. Each outage is logged once when it
starts and once when it ends; a clean stop publishes ``offline`` itself (the
will covers crashes only).

With an ``mqtts://`` broker the TLS context is made once, when the session is
created: a CA or certificate file that does not load is a configuration error
at start, not a retry forever. A refused certificate or password is an outage
like any other (the broker may be fixed while the sensor runs). An unexpected
exception while connected is logged with its traceback, counted
(``session_errors``) and followed by a reconnection: it never ends the
session silently.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
import time
from collections.abc import Callable

import aiomqtt

from swing_sensor.mqtt_address import BrokerAddress
from swing_sensor.payload import SwingStatus, encode_status, offline_status
from swing_sensor.publisher import SamplePublisher

__all__ = ["BrokerSession"]

log = logging.getLogger(__name__)

_BACKOFF_START_S = 0.1
_BACKOFF_CAP_S = 2.0


class BrokerSession:
    """Connection, status reports and reconnection to the broker.

    Parameters
    ----------
    broker
        Where the broker is, with credentials.
    sample_topic, status_topic
        The sensor's topics.
    client_id, keepalive_s, status_interval_s
        From the sensor's configuration.
    status
        The current health report (published every ``status_interval_s``).
    unsent
        How many samples were not sent so far (for the outage's log line).

    Attributes
    ----------
    connected : asyncio.Event
        Set while connected.
    publisher : SamplePublisher or None
        Where samples go while connected.
    reconnects : int
        Connections after the first.
    connect_failures : int
        Failed connection attempts and lost connections.
    session_errors : int
        Unexpected exceptions while connected (each logged, then a reconnection).

    Raises
    ------
    ConfigError
        If a TLS file of ``broker`` does not load.
    """

    def __init__(
        self,
        broker: BrokerAddress,
        sample_topic: str,
        status_topic: str,
        *,
        client_id: str,
        keepalive_s: int,
        status_interval_s: float,
        status: Callable[[], SwingStatus],
        unsent: Callable[[], int],
    ) -> None:
        self.broker = broker
        self._sample_topic = sample_topic
        self._status_topic = status_topic
        self._client_id = client_id
        self._keepalive_s = keepalive_s
        self._status_interval_s = status_interval_s
        self._status = status
        self._unsent = unsent
        self.connected = asyncio.Event()
        self.publisher: SamplePublisher | None = None
        self.reconnects = 0
        self.connect_failures = 0
        self.session_errors = 0
        self._publish_error: int | None = None
        self._wake = asyncio.Event()
        self._tls_context = broker.tls.context() if broker.tls is not None else None

    def lost(self, rc: int) -> None:
        """A sample could not be published (MQTT error ``rc``): reconnect."""
        self.publisher = None
        self._publish_error = rc
        self._wake.set()

    def wake(self) -> None:
        """Wake the session's loop (a stop was asked for)."""
        self._wake.set()

    def _client(self) -> aiomqtt.Client:
        will = aiomqtt.Will(self._status_topic, encode_status(offline_status()), qos=1, retain=True)
        return aiomqtt.Client(
            **self.broker.client_options(self._tls_context),
            identifier=self._client_id,
            will=will,
            keepalive=self._keepalive_s,
            timeout=2.0,
            clean_session=True,
            # Small 100 Hz messages: Nagle would hold one behind an unacknowledged
            # other (the status) for up to a delayed-ACK time, ~40 ms.
            socket_options=((socket.IPPROTO_TCP, socket.TCP_NODELAY, 1),),
        )

    async def run(self, stop: asyncio.Event) -> None:
        """Stay connected until ``stop`` is set, then publish ``offline`` and return."""
        backoff = _BACKOFF_START_S
        down_since: float | None = None
        unsent_at_outage = 0
        ever_connected = False
        url = self.broker.url
        while not stop.is_set():
            try:
                async with self._client() as client:
                    self._publish_error = None
                    self.publisher = SamplePublisher(client, self._sample_topic)
                    self.connected.set()
                    if ever_connected:
                        self.reconnects += 1
                    ever_connected = True
                    if down_since is not None:
                        log.info(
                            "broker %s back after %.1f s; %d samples were not sent",
                            url,
                            time.monotonic() - down_since,
                            self._unsent() - unsent_at_outage,
                        )
                        down_since = None
                    else:
                        log.info("connected to broker %s", url)
                    backoff = _BACKOFF_START_S
                    try:
                        await self._pump(client, stop)
                    finally:
                        self.publisher = None
                    # Clean stop: say so explicitly (the will covers crashes only).
                    self.connected.clear()
                    offline = encode_status(offline_status())
                    with contextlib.suppress(aiomqtt.MqttError):
                        await client.publish(self._status_topic, offline, qos=1, retain=True)
                    return
            except aiomqtt.MqttError as exc:
                self.connected.clear()
                self.connect_failures += 1
                if down_since is None:
                    down_since = time.monotonic()
                    unsent_at_outage = self._unsent()
                    log.warning(
                        "broker %s unavailable (%s); reconnecting with backoff up to %.0f s",
                        url,
                        exc,
                        _BACKOFF_CAP_S,
                    )
            except Exception:
                # A bug must not end the session: say so (with the traceback the
                # first time), count it, and start afresh with a new connection.
                self.connected.clear()
                self.publisher = None
                self.session_errors += 1
                if down_since is None:
                    down_since = time.monotonic()
                    unsent_at_outage = self._unsent()
                if self.session_errors == 1:
                    log.exception("broker session to %s failed; reconnecting", url)
                else:
                    log.error(
                        "broker session to %s failed again (%d so far); reconnecting",
                        url,
                        self.session_errors,
                    )
            # asyncio.TimeoutError is TimeoutError only since Python 3.11.
            with contextlib.suppress(asyncio.TimeoutError, TimeoutError):
                await asyncio.wait_for(stop.wait(), timeout=backoff)
            backoff = min(backoff * 2, _BACKOFF_CAP_S)

    async def _pump(self, client: aiomqtt.Client, stop: asyncio.Event) -> None:
        loop = asyncio.get_running_loop()
        interval = self._status_interval_s
        status_task: asyncio.Task[None] | None = None
        timer: asyncio.TimerHandle | None = None
        next_status = loop.time()
        # aiomqtt's message iterator raises when the connection drops: notice
        # a dead broker at once, even while no samples flow.
        watcher = asyncio.create_task(self._watch(client))
        watcher.add_done_callback(lambda _task: self._wake.set())
        try:
            while not stop.is_set():
                if watcher.done():
                    watcher.result()
                    raise aiomqtt.MqttError("connection closed")
                now = loop.time()
                if now >= next_status:
                    if status_task is not None and status_task.done():
                        status_task.result()  # raises MqttError if the last one failed
                    if status_task is None or status_task.done():
                        # In a task: waiting for its PUBACK must not delay samples.
                        status_task = asyncio.create_task(
                            client.publish(
                                self._status_topic,
                                encode_status(self._status()),
                                qos=1,
                                retain=True,
                            )
                        )
                    next_status = now + interval
                    # One timer per status period wakes the loop; cheaper than
                    # a timeout (a task) on every wait at 100 Hz.
                    timer = loop.call_at(next_status, self._wake.set)
                if self._publish_error is not None:
                    raise aiomqtt.MqttCodeError(self._publish_error, "Could not publish sample")
                self._wake.clear()
                await self._wake.wait()
        finally:
            watcher.cancel()
            if timer is not None:
                timer.cancel()
            if status_task is not None and not status_task.done():
                status_task.cancel()
                with contextlib.suppress(asyncio.CancelledError, aiomqtt.MqttError):
                    await status_task

    @staticmethod
    async def _watch(client: aiomqtt.Client) -> None:
        async for _message in client.messages:
            pass  # nothing is subscribed; this only waits for a disconnection
