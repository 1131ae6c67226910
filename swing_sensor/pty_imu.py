"""An emulated WitMotion IMU on a pseudo-terminal (tests, benchmarks, demos).

The service opens :attr:`PtyImu.device` exactly as it opens ``/dev/ttyUSB0``;
whatever is written here arrives there. Frames come from the same encoder the
emulator uses (:mod:`swing_sensor.witmotion`).
"""

from __future__ import annotations

import contextlib
import os
import select
import time
import tty
from pathlib import Path
from types import TracebackType

from swing_sensor.witmotion import GRAVITY, encode_acceleration, encode_angle, encode_angular_rate

__all__ = ["PtyImu", "tick_frames"]


def tick_frames(angle_y: float, rate_y: float, *, roll: float = 0.0, yaw: float = 0.0) -> bytes:
    """One IMU output cycle: acceleration, angular rate and angle frames (0x51, 0x52, 0x53)."""
    return (
        encode_acceleration(0.0, 0.0, GRAVITY)
        + encode_angular_rate(0.0, rate_y, 0.0)
        + encode_angle(roll, angle_y, yaw)
    )


class PtyImu:
    """A pseudo-terminal pair standing in for the IMU's USB serial adapter.

    Parameters
    ----------
    link : path, optional
        Also make this symlink point at the device, so that a test can
        "unplug" the IMU (:meth:`close`) and "plug in" a new one at the same path.

    Attributes
    ----------
    device : str
        Path to open (the link if given, else ``/dev/pts/N``).
    dropped : int
        Bytes not written because nobody read them (buffer full).
    """

    def __init__(self, link: str | os.PathLike[str] | None = None) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._master)
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.pts = os.ttyname(self._slave)
        self._link = Path(link) if link is not None else None
        if self._link is not None:
            tmp = self._link.with_name(self._link.name + ".new")
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            tmp.symlink_to(self.pts)
            os.replace(tmp, self._link)
        self.device = str(self._link) if self._link is not None else self.pts
        self.dropped = 0
        self.closed = False

    def write(self, data: bytes) -> int:
        """Write raw bytes; returns how many went out (never blocks)."""
        try:
            n = os.write(self._master, data)
        except BlockingIOError:
            n = 0
        self.dropped += len(data) - n
        return n

    def write_all(self, data: bytes, timeout: float = 5.0) -> None:
        """Write all of ``data``, waiting while the reader drains the buffer.

        Raises
        ------
        TimeoutError
            If the reader does not take the bytes within ``timeout`` s.
        """
        deadline = time.monotonic() + timeout
        view = memoryview(data)
        while view:
            try:
                view = view[os.write(self._master, view) :]
                continue
            except BlockingIOError:
                pass
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError(f"nobody reads {self.device}: {len(view)} bytes not written")
            select.select([], [self._master], [], min(remaining, 0.05))

    def write_tick(self, angle_y: float, rate_y: float) -> int:
        """Write one IMU cycle with ``angle_y`` (rad) and ``rate_y`` (rad/s) about y."""
        return self.write(tick_frames(angle_y, rate_y))

    def close(self) -> None:
        """Close both ends: to a reader, the device is gone."""
        if self.closed:
            return
        self.closed = True
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    def __enter__(self) -> PtyImu:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
