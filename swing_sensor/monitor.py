"""``swing-sensor monitor``: watch what the sensor publishes, judged as the ground station does.

Every message goes through :class:`~swing_sensor.receiver.SampleReceiver`
(the ground station's code): samples are printed with their age by the
sensor's own timestamp, rejections go to stderr with the rule that refused
them, and each status report is followed by a line of the stream's counters
and the clock relation. The monitor reconnects with backoff (0.1 s doubling to
2 s) when the broker goes away, saying so once per outage; an exception while
handling one message is reported and reading goes on. Nothing ends it but a
stop (Ctrl-C, SIGTERM) or ``count`` samples.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable
from typing import TextIO

import aiomqtt

from swing_sensor.mqtt_address import BrokerAddress
from swing_sensor.receiver import Received, SampleReceiver

__all__ = ["Monitor"]

log = logging.getLogger(__name__)

_BACKOFF_START_S = 0.1
_BACKOFF_CAP_S = 2.0


class Monitor:
    """Subscribe to the sensor's topics and print what arrives, until stopped.

    Parameters
    ----------
    broker
        The broker, with credentials and TLS.
    sample_topic, status_topic
        The sensor's topics.
    out, err
        Where samples and status go, and where rejections and outages go.
    count
        Stop after this many accepted samples (0: never).
    clock
        Arrival timestamps (the receiver's clock, default ``time.monotonic``).

    Attributes
    ----------
    receiver : SampleReceiver
        The validation state (counters by reason, the clock relation).
    accepted : int
        Samples accepted so far.
    connections, handling_errors : int
        Connections made; exceptions while handling a message (reported).
    """

    def __init__(
        self,
        broker: BrokerAddress,
        sample_topic: str,
        status_topic: str,
        *,
        out: TextIO,
        err: TextIO,
        count: int = 0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.broker = broker
        self.receiver = SampleReceiver(sample_topic, status_topic)
        self._out, self._err = out, err
        self._count = count
        self._clock = clock
        self.accepted = 0
        self.connections = 0
        self.handling_errors = 0
        self._tls_context = broker.tls.context() if broker.tls is not None else None

    async def run(self, stop: asyncio.Event) -> None:
        """Read until ``stop`` is set or ``count`` samples arrived; reconnect on every loss."""
        backoff = _BACKOFF_START_S
        down: str | None = None
        receiver = self.receiver
        while not stop.is_set():
            try:
                async with aiomqtt.Client(**self.broker.client_options(self._tls_context)) as c:
                    await c.subscribe(receiver.sample_topic)
                    await c.subscribe(receiver.status_topic, qos=1)
                    self.connections += 1
                    if down is not None:
                        self._say(f"broker {self.broker.url} back")
                    down = None
                    backoff = _BACKOFF_START_S
                    if await self._read(c, stop):
                        return
                    raise aiomqtt.MqttError("message stream ended")
            except aiomqtt.MqttError as exc:
                if down is None:
                    down = str(exc) or type(exc).__name__
                    self._say(
                        f"broker {self.broker.url} unavailable ({down}); reconnecting "
                        f"with backoff up to {_BACKOFF_CAP_S:g} s"
                    )
            with contextlib.suppress(asyncio.TimeoutError):  # not TimeoutError on Python 3.10
                await asyncio.wait_for(stop.wait(), timeout=backoff)
            backoff = min(2 * backoff, _BACKOFF_CAP_S)

    async def _read(self, client: aiomqtt.Client, stop: asyncio.Event) -> bool:
        """Handle messages until the stream fails (raises) or we are done (True)."""
        messages = aiter(client.messages)
        stopper = asyncio.ensure_future(stop.wait())
        try:
            while True:
                getter = asyncio.ensure_future(anext(messages))
                await asyncio.wait({getter, stopper}, return_when=asyncio.FIRST_COMPLETED)
                if not getter.done():
                    getter.cancel()
                    with contextlib.suppress(asyncio.CancelledError, aiomqtt.MqttError):
                        await getter
                    return True
                message = getter.result()  # MqttError when the connection is gone
                try:
                    self.handle(str(message.topic), message.payload)
                except Exception as exc:  # a bug here must not end the monitor
                    self.handling_errors += 1
                    self._say(f"could not handle a message on {message.topic}: {exc!r}")
                    if self.handling_errors == 1:
                        log.exception("monitor: handling a message failed")
                if self._count and self.accepted >= self._count:
                    return True
        finally:
            stopper.cancel()

    def handle(self, topic: str, payload: object) -> Received:
        """Validate and print one message (public for tests)."""
        got = self.receiver.receive(topic, payload, self._clock())
        if got.kind == "rejected":
            self._say(f"rejected ({got.reason}): {got.error}")
        elif got.kind == "status":
            print(f"status {got.status}", file=self._out, flush=True)
            print(self.summary(), file=self._out, flush=True)
        elif got.kind == "sample" and got.sample is not None and got.verdict is not None:
            s, v = got.sample, got.verdict
            flags = "".join(
                (
                    " STALE" if v.stale else "",
                    f" lost={v.lost}" if v.lost else "",
                    " restart" if v.restart else "",
                    " resync" if v.resync else "",
                )
            )
            print(
                f"{s.t:.3f} seq={s.seq} theta_s={s.swing_angle:+.5f} rad "
                f"rate={s.swing_rate:+.5f} rad/s {s.quality} age={v.age_s * 1e3:.1f} ms{flags}",
                file=self._out,
                flush=True,
            )
            self.accepted += 1
        return got

    def summary(self) -> str:
        """The stream's counters and the clock relation, one line."""
        counts = " ".join(f"{k}={v}" for k, v in self.receiver.counts().items())
        clock = self.receiver.stream.clock
        drift = clock.drift
        return (
            f"stream {counts} clock {'settled' if clock.settled else 'settling'}"
            f" steps={clock.steps}"
            + ("" if drift is None else f" drift={drift * 1e6:+.0f} ppm")
            + (" DRIFT BEYOND BOUND" if clock.drift_exceeded else "")
        )

    def _say(self, text: str) -> None:
        print(f"swing-sensor monitor: {text}", file=self._err, flush=True)
