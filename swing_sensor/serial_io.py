"""Thin asyncio adapter around the IMU's serial port (pyserial, POSIX).

The port is opened non-blocking and watched with ``loop.add_reader``: no
reader thread, and bytes are handed on the moment they arrive. If the port
disappears (USB adapter unplugged), fails, or goes silent, it is closed and
reopened with backoff, forever, until stopped. "Silent" means no decoded
IMU tick, not no byte: a wrong baud rate, line noise or an IMU with its angle
output switched off deliver bytes but never a tick, and are treated like a
dead port (logged once as "bytes but no IMU ticks").
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import time
from collections.abc import Callable
from typing import Any

import serial

from swing_sensor.errors import SerialPortError

__all__ = ["SerialReader", "open_serial"]

log = logging.getLogger(__name__)

# Returns how many IMU ticks the bytes completed (the silence watchdog's food).
DataCallback = Callable[[bytes, float], int]
StateCallback = Callable[[bool], None]


def open_serial(port: str, baud: int) -> serial.Serial:
    """Open ``port`` raw, non-blocking and exclusively (a second reader is an error).

    Raises
    ------
    SerialPortError
        Naming the port and the reason.
    """
    try:
        ser = serial.Serial(port, baudrate=baud, timeout=0, exclusive=True)
        # Bytes buffered before we opened are old: only fresh samples count.
        ser.reset_input_buffer()
        return ser
    except (serial.SerialException, OSError, ValueError) as exc:
        raise SerialPortError(f"cannot open serial port {port} at {baud} baud: {exc}") from None


class SerialReader:
    """Feed every chunk read from the port to ``on_data(data, t_read)``.

    Parameters
    ----------
    port, baud : str, int
    on_data : callable
        Called in the event loop with the bytes and ``clock()`` at read time;
        returns the number of IMU ticks they completed.
    on_state : callable, optional
        Called with ``True`` when the port opens and ``False`` when it is lost.
    silence_s : float
        Reopen the port after this long without a decoded IMU tick.
    retry_cap_s : float
        Longest wait between attempts to open the port. The wait doubles from
        50 ms after each failure, also after a port that opened and failed at
        once; it starts afresh only after a session that delivered a tick or
        stayed up longer than ``silence_s``.
    clock : callable
        Timestamp source for ``on_data`` (default ``time.time``).
    """

    def __init__(
        self,
        port: str,
        baud: int,
        on_data: DataCallback,
        on_state: StateCallback | None = None,
        *,
        silence_s: float = 2.0,
        retry_cap_s: float = 2.0,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.port = port
        self.baud = baud
        self._on_data = on_data
        self._on_state = on_state or (lambda _connected: None)
        self._silence_s = silence_s
        self._retry_cap_s = retry_cap_s
        self._clock = clock
        self.connected = False
        self.reconnects = 0
        self.open_failures = 0
        self.callback_errors = 0
        self._last_tick = 0.0
        self._bytes_since_tick = 0
        self._ticks_this_session = 0
        self._down = False
        self._noise_logged = False

    async def run(self, stop: asyncio.Event) -> None:
        """Read until ``stop`` is set; never raises for port trouble."""
        delay = 0.05
        opened_before = False
        while not stop.is_set():
            try:
                ser = open_serial(self.port, self.baud)
            except SerialPortError as exc:
                self.open_failures += 1
                self._report_down(f"{exc}; retrying every <= {self._retry_cap_s:g} s")
                await _wait(stop, delay)
                delay = min(delay * 2, self._retry_cap_s)
                continue
            if opened_before:
                self.reconnects += 1
            opened_before = True
            opened_at = time.monotonic()
            try:
                reason = await self._read_until_lost(ser, stop)
            finally:
                with contextlib.suppress(Exception):
                    ser.close()
                if self.connected:
                    self.connected = False
                    self._on_state(False)
            # A port that opens and fails at once must not be reopened every
            # 50 ms forever: reset the backoff only after a useful session.
            if self._ticks_this_session or time.monotonic() - opened_at > self._silence_s:
                delay = 0.05
            if reason:
                self._report_down(f"serial port {self.port}: {reason}; reopening")
                await _wait(stop, delay)
                delay = min(delay * 2, self._retry_cap_s)

    def _report_down(self, message: str) -> None:
        # Log an outage once, not once per retry.
        if not self._down:
            log.warning("%s", message)
            self._down = True

    async def _read_until_lost(self, ser: serial.Serial, stop: asyncio.Event) -> str | None:
        loop = asyncio.get_running_loop()
        fd = ser.fileno()
        lost: asyncio.Future[str] = loop.create_future()

        def readable() -> None:
            try:
                data = os.read(fd, 4096)
            except BlockingIOError:
                return
            except OSError as exc:
                if not lost.done():
                    lost.set_result(f"read failed ({exc.strerror or exc})")
                return
            if not data:
                if not lost.done():
                    lost.set_result("end of file (device gone?)")
                return
            try:
                ticks = self._on_data(data, self._clock())
            except Exception:
                # A bug in processing must not stop reading; say so once.
                ticks = 0
                self.callback_errors += 1
                if self.callback_errors == 1:
                    log.exception("processing serial data failed (further failures only counted)")
            if not ticks:
                self._bytes_since_tick += len(data)
                return
            self._last_tick = time.monotonic()
            self._bytes_since_tick = 0
            self._ticks_this_session += ticks
            if self._down:
                log.info("serial port %s: receiving IMU ticks again", self.port)
                self._down = False
                self._noise_logged = False

        self._last_tick = time.monotonic()
        self._bytes_since_tick = 0
        self._ticks_this_session = 0
        loop.add_reader(fd, readable)
        self.connected = True
        self._on_state(True)
        stopper = asyncio.ensure_future(stop.wait())
        waiters: set[asyncio.Future[Any]] = {lost, stopper}  # a str and a bool result
        try:
            while True:
                done, _ = await asyncio.wait(
                    waiters,
                    timeout=self._silence_s / 4,
                    return_when=asyncio.FIRST_COMPLETED,
                )
                if stopper in done:
                    return None
                if lost in done:
                    return lost.result()
                if time.monotonic() - self._last_tick > self._silence_s:
                    if not self._bytes_since_tick:
                        return f"no data for {self._silence_s:g} s"
                    reason = (
                        f"bytes but no IMU ticks for {self._silence_s:g} s "
                        f"({self._bytes_since_tick} bytes: wrong baud rate, line noise, "
                        f"or the IMU's angle output is off?)"
                    )
                    if not self._noise_logged:
                        # Once per outage, however often the port is reopened.
                        self._noise_logged = True
                        log.warning("serial port %s: %s; reopening", self.port, reason)
                        self._down = True
                    return reason
        finally:
            loop.remove_reader(fd)
            stopper.cancel()


async def _wait(stop: asyncio.Event, seconds: float) -> None:
    # asyncio.TimeoutError is TimeoutError only since Python 3.11 (the Pi may run 3.10).
    with contextlib.suppress(asyncio.TimeoutError):
        await asyncio.wait_for(stop.wait(), timeout=seconds)


async def collect(
    port: str,
    baud: int,
    feed: Callable[[bytes, float], int],
    duration_s: float,
    *,
    first_data_timeout_s: float = 3.0,
    clock: Callable[[], float] = time.time,
) -> None:
    """Read ``port`` for ``duration_s`` after the first tick, handing bytes to ``feed``.

    ``feed(data, t)`` returns how many IMU ticks the bytes completed; the
    clock starts at the first one, so the port's opening delay does not count.

    Raises
    ------
    SerialPortError
        If the port cannot be opened or read, or no tick arrives within
        ``first_data_timeout_s``.
    """
    loop = asyncio.get_running_loop()
    ser = open_serial(port, baud)
    done: asyncio.Future[str | None] = loop.create_future()
    started = loop.create_future()
    fd = ser.fileno()

    def readable() -> None:
        try:
            data = os.read(fd, 4096)
        except BlockingIOError:
            return
        except OSError as exc:
            if not done.done():
                done.set_result(f"read failed ({exc.strerror or exc})")
            return
        if not data:
            if not done.done():
                done.set_result("end of file (device gone?)")
            return
        if feed(data, clock()) and not started.done():
            started.set_result(None)

    loop.add_reader(fd, readable)
    try:
        await asyncio.wait(
            {started, done}, timeout=first_data_timeout_s, return_when=asyncio.FIRST_COMPLETED
        )
        if done.done():
            raise SerialPortError(f"serial port {port}: {done.result()}")
        if not started.done():
            raise SerialPortError(
                f"no IMU data on {port} within {first_data_timeout_s:g} s "
                f"(wrong port or baud rate, or the IMU is not streaming?)"
            )
        with contextlib.suppress(asyncio.TimeoutError):  # not TimeoutError on Python 3.10
            await asyncio.wait_for(asyncio.shield(done), timeout=duration_s)
        if done.done() and done.result():
            raise SerialPortError(f"serial port {port}: {done.result()}")
    finally:
        loop.remove_reader(fd)
        ser.close()
