"""The swing sensor daemon: serial IMU in, swing samples and health out on MQTT.

Everything runs on one event loop:

* the serial reader (:class:`~swing_sensor.serial_io.SerialReader`) decodes
  every chunk the moment it arrives and, while connected, hands each sample
  straight to the MQTT connection (QoS 0, :class:`~swing_sensor.publisher.SamplePublisher`):
  no queue, no task switch;
* the broker session (:class:`~swing_sensor.session.BrokerSession`) connects
  (retained last will ``offline``), publishes a retained status (QoS 1) about
  once a second, and reconnects with exponential backoff (capped at 2 s) when
  the broker goes away.

While disconnected the serial side keeps running; samples are counted as
``samples_unsent`` and dropped, so after a reconnection only fresh samples
are published. Each outage is logged once when it starts and once when it ends.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

from swing_sensor.config import SensorConfig
from swing_sensor.estimator import SwingEstimator
from swing_sensor.imu import ImuDecoder, make_decoder
from swing_sensor.payload import SwingStatus
from swing_sensor.serial_io import SerialReader
from swing_sensor.session import BrokerSession

__all__ = ["ServiceCounters", "SwingService"]

log = logging.getLogger(__name__)


@dataclass(slots=True)
class ServiceCounters:
    """The sample counters of the status report (the parser's come from the decoder)."""

    samples: int = 0
    samples_published: int = 0
    samples_unsent: int = 0


class SwingService:
    """Runs the sensor until stopped.

    Parameters
    ----------
    config : SensorConfig
    clock : callable
        Wall clock for sample timestamps (Unix epoch s).
    decoder : ImuDecoder, optional
        The IMU driver; by default the one ``config.imu`` names.

    Attributes
    ----------
    mqtt_connected : asyncio.Event
        Set while connected to the broker (tests wait on it).
    serial_connected : asyncio.Event
        Set while the IMU's serial port is open.
    """

    def __init__(
        self,
        config: SensorConfig,
        *,
        clock: Callable[[], float] = time.time,
        decoder: ImuDecoder | None = None,
    ) -> None:
        self.config = config
        self._clock = clock
        self._decoder = make_decoder(config.imu) if decoder is None else decoder
        cal = config.calibration
        self._estimator = SwingEstimator(
            offset_rad=None if cal is None else cal.offset_rad, rate_hz=config.rate_hz
        )
        self._reader = SerialReader(
            config.port, config.baud, self._on_serial_data, self._on_serial_state, clock=clock
        )
        self._counters = ServiceCounters()
        sample_topic, status_topic = config.topics
        self._session = BrokerSession(
            config.broker_address(),
            sample_topic,
            status_topic,
            client_id=config.client_id,
            keepalive_s=config.keepalive_s,
            status_interval_s=config.status_interval_s,
            status=self.status,
            unsent=lambda: self._counters.samples_unsent,
        )
        self.mqtt_connected = self._session.connected
        self.serial_connected = asyncio.Event()
        #: Failures of the serial reader itself (bugs; each logged, then it is restarted).
        self.serial_reader_errors = 0
        self._rate_window = (time.monotonic(), 0)
        self._rate_hz = 0.0

    # -- serial side ---------------------------------------------------------------

    def _on_serial_data(self, data: bytes, t: float) -> int:
        """Decode and publish; returns the number of ticks (for the silence watchdog)."""
        ticks = self._decoder.feed(data, t)
        counters = self._counters
        for tick in ticks:
            sample = self._estimator.update(tick)
            counters.samples += 1
            publisher = self._session.publisher
            rc = None if publisher is None else publisher.offer(sample)
            if rc == 0:
                counters.samples_published += 1
                continue
            counters.samples_unsent += 1
            if rc is not None:
                # Lost connection: stop publishing, let the session reconnect.
                self._session.lost(rc)
        return len(ticks)

    def _on_serial_state(self, connected: bool) -> None:
        if connected:
            self._decoder.reset()
            self._estimator.mark_discontinuity()
            self.serial_connected.set()
        else:
            self.serial_connected.clear()

    # -- health ----------------------------------------------------------------------

    def status(self) -> SwingStatus:
        """The current health report."""
        now = time.monotonic()
        start, count = self._rate_window
        samples = self._counters.samples
        if now - start >= 0.5:
            self._rate_hz = (samples - count) / (now - start)
            self._rate_window = (now, samples)
        counters = dict(self._decoder.counters())
        counters.update(asdict(self._counters))
        counters["broker_reconnects"] = self._session.reconnects
        counters["broker_connect_failures"] = self._session.connect_failures
        counters["broker_session_errors"] = self._session.session_errors
        counters["ticks_missed"] = self._estimator.ticks_missed
        counters["serial_reconnects"] = self._reader.reconnects
        counters["serial_open_failures"] = self._reader.open_failures
        counters["processing_errors"] = self._reader.callback_errors
        counters["serial_reader_errors"] = self.serial_reader_errors
        cal = self.config.calibration
        return SwingStatus(
            state="online",
            t=self._clock(),
            serial_connected=self._reader.connected,
            port=self.config.port,
            rate_hz=round(self._rate_hz, 2),
            calibrated=cal is not None,
            offset_rad=None if cal is None else cal.offset_rad,
            calibration_date=None if cal is None else (cal.date or None),
            counters=counters,
        )

    # -- lifecycle -------------------------------------------------------------------

    async def run(self, stop: asyncio.Event) -> None:
        """Run until ``stop`` is set, then publish ``offline`` and return."""
        log.info(
            "swing sensor: %s at %d baud -> %s (%s), %s",
            self.config.port,
            self.config.baud,
            self._session.broker.url,
            self.config.topics[0],
            "calibrated" if self.config.calibration else "UNCALIBRATED",
        )
        serial_task = asyncio.create_task(self._serial(stop), name="swing-serial")
        relay = asyncio.create_task(self._relay_stop(stop), name="swing-stop")
        try:
            await self._session.run(stop)
        finally:
            stop.set()
            await serial_task
            relay.cancel()

    async def _serial(self, stop: asyncio.Event) -> None:
        """The serial reader, restarted if it ever fails (it handles port trouble itself:
        this is for bugs, which must not stop the samples without a word)."""
        delay = 0.1
        while not stop.is_set():
            try:
                await self._reader.run(stop)
                return
            except Exception:
                self.serial_reader_errors += 1
                if self.serial_reader_errors == 1:
                    log.exception("serial reader failed; restarting it")
                else:
                    log.error("serial reader failed again (%d so far)", self.serial_reader_errors)
                self.serial_connected.clear()
                with contextlib.suppress(asyncio.TimeoutError):  # not TimeoutError on 3.10
                    await asyncio.wait_for(stop.wait(), timeout=delay)
                delay = min(2 * delay, 2.0)

    async def _relay_stop(self, stop: asyncio.Event) -> None:
        # The session sleeps on its own wake-up event only; a stop must wake it too.
        await stop.wait()
        self._session.wake()
