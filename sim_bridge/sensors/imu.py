"""The cargo IMU: WitMotion frames from the world's swing state, on a pseudo-terminal.

Mounting: the IMU's +y axis lies along Q1->Q2, so the angle about its y axis
(the angle frame's pitch, the rate frame's wy) is the swing angle theta_s
plus mounting offset, bias and noise. At rest its z axis points up (as far as
the Q1->Q2 axis allows) and x completes a right-handed frame.
"""

from __future__ import annotations

import contextlib
import errno
import math
import os
import termios
import tty
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim_bridge.config import ImuConfig
from sim_bridge.errors import ImuPortError
from swing_sensor.witmotion import (
    encode_acceleration,
    encode_angle,
    encode_angular_rate,
    euler_in_range,
)

__all__ = ["ImuSample", "CargoImu", "PtySerialPort", "imu_orientation"]

Vector = Sequence[float] | NDArray[np.float64]  #: a 3-vector (ENU)


@dataclass(frozen=True)
class ImuSample:
    """What the IMU reports (IMU frame, SI units)."""

    accel: tuple[float, float, float]  # specific force, m/s^2
    rate: tuple[float, float, float]  # rad/s
    angle: tuple[float, float, float]  # roll, pitch, yaw, rad

    def frames(self) -> bytes:
        """The three WitMotion frames (0x51 acceleration, 0x52 rate, 0x53 angle): 33 bytes."""
        return (
            encode_acceleration(*self.accel)
            + encode_angular_rate(*self.rate)
            + encode_angle(*self.angle)
        )


def imu_orientation(p1: Vector, p2: Vector, theta_s: float) -> list[list[float]]:
    """Rotation IMU -> world (ENU, 3x3 rows) for vehicles at ``p1``, ``p2``, swing ``theta_s``."""
    ax, ay, az = (float(b) - float(a) for a, b in zip(p1, p2, strict=True))
    n = math.sqrt(ax * ax + ay * ay + az * az)
    y = (ax / n, ay / n, az / n) if n > 1e-9 else (0.0, 1.0, 0.0)
    # z0: "up" with its component along y removed.
    z0 = (-y[2] * y[0], -y[2] * y[1], 1.0 - y[2] * y[2])
    nz = math.sqrt(z0[0] ** 2 + z0[1] ** 2 + z0[2] ** 2)
    z0 = (z0[0] / nz, z0[1] / nz, z0[2] / nz) if nz > 1e-9 else (1.0, 0.0, 0.0)
    x0 = (y[1] * z0[2] - y[2] * z0[1], y[2] * z0[0] - y[0] * z0[2], y[0] * z0[1] - y[1] * z0[0])
    c, s = math.cos(theta_s), math.sin(theta_s)
    # Right-handed rotation about y by theta_s: x -> c x - s z, z -> s x + c z.
    x = tuple(c * x0[j] - s * z0[j] for j in range(3))
    z = tuple(s * x0[j] + c * z0[j] for j in range(3))
    return [[x[j], y[j], z[j]] for j in range(3)]


class CargoImu:
    """Computes IMU samples from the world's state (pure apart from the seeded noise).

    Parameters
    ----------
    config
        Noise, bias and mounting offset.
    rng
        Seeded generator.
    g
        Gravity of the world (m/s^2).
    """

    _BATCH = 1024

    def __init__(self, config: ImuConfig, rng: np.random.Generator, g: float = 9.8) -> None:
        self.config = config
        self._rng = rng
        self._g = g
        self._last: tuple[float, tuple[float, float, float]] | None = None
        c = config
        # Standard deviations of the 7 noisy channels: accel xyz, rate xyz, roll, pitch.
        self._std = np.array(
            [c.accel_noise_mps2] * 3
            + [math.radians(c.rate_noise_dps)] * 3
            + [math.radians(c.noise_deg)] * 2
        )
        self._noise: list[list[float]] = []
        self._k = 0
        self._pitch_offset = math.radians(c.mounting_offset_deg + c.bias_deg)
        self._rate_bias = math.radians(c.rate_bias_dps)

    def _next_noise(self) -> list[float]:
        # Drawn in batches: one generator call per ~10 s of samples instead of 8 per sample.
        if self._k >= len(self._noise):
            self._noise = (self._rng.standard_normal((self._BATCH, 8)) * self._std).tolist()
            self._k = 0
        n = self._noise[self._k]
        self._k += 1
        return n

    def sample(
        self,
        t: float,
        p1: Vector,
        p2: Vector,
        cargo_velocity: Vector,
        theta_s: float,
        theta_s_rate: float,
    ) -> ImuSample:
        """The IMU's reading at sim time ``t`` (acceleration from successive velocities)."""
        vx, vy, vz = (float(x) for x in cargo_velocity)
        v = (vx, vy, vz)
        a = (0.0, 0.0, 0.0)
        if self._last is not None and t > self._last[0]:
            dt = t - self._last[0]
            lv = self._last[1]
            a = ((v[0] - lv[0]) / dt, (v[1] - lv[1]) / dt, (v[2] - lv[2]) / dt)
        self._last = (t, v)
        R = imu_orientation(p1, p2, theta_s)
        n = self._next_noise()
        f = (a[0], a[1], a[2] + self._g)
        # Specific force in the IMU frame: R^T f (columns of R are the IMU axes).
        ax, ay, az = (R[0][j] * f[0] + R[1][j] * f[1] + R[2][j] * f[2] + n[j] for j in range(3))
        rate = (n[3], theta_s_rate + self._rate_bias + n[4], n[5])
        pitch = theta_s + self._pitch_offset + n[7]
        yaw = math.atan2(R[1][0], R[0][0])
        # As a real WitMotion reports them: pitch within +-90 deg, roll and yaw +-180 deg.
        return ImuSample((ax, ay, az), rate, euler_in_range(n[6], pitch, yaw))


class PtySerialPort:
    """A pseudo-terminal standing in for the IMU's TTL-USB adapter.

    The master side is raw and non-blocking: when nobody reads the slave and
    its buffer fills, stale bytes are flushed and the frame is dropped
    (counted), so a late reader gets fresh data and the emulator never blocks.

    Parameters
    ----------
    link
        Optional symlink to create to the slave (replaced if it is a symlink;
        an existing regular file is refused).
    """

    def __init__(self, link: str = "") -> None:
        self.link = link
        self.path = ""
        self.bytes_written = 0
        self.frames_dropped = 0
        self._master = -1
        self._slave = -1

    def __enter__(self) -> PtySerialPort:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        """Create the pty (and the symlink)."""
        try:
            self._master, self._slave = os.openpty()
            tty.setraw(self._master)
            tty.setraw(self._slave)
            os.set_blocking(self._master, False)
            self.path = os.ttyname(self._slave)
        except OSError as e:
            self.close()
            raise ImuPortError(f"cannot create the IMU pseudo-terminal: {e}") from e
        if self.link:
            try:
                if os.path.islink(self.link):
                    os.unlink(self.link)
                os.symlink(self.path, self.link)
            except OSError as e:
                self.close()
                raise ImuPortError(f"cannot create IMU symlink {self.link}: {e}") from e

    def write(self, data: bytes) -> bool:
        """Write ``data`` whole or not at all; False if dropped."""
        try:
            n = os.write(self._master, data)
        except BlockingIOError:
            n = 0
        except OSError as e:
            if e.errno not in (errno.EIO, errno.EAGAIN):
                raise
            n = 0
        if n < len(data):
            # Nobody is reading: discard what is queued for the reader.
            with contextlib.suppress(OSError):
                termios.tcflush(self._slave, termios.TCIFLUSH)
            if n == 0:
                self.frames_dropped += 1
                return False
        self.bytes_written += n
        return n == len(data)

    def close(self) -> None:
        """Close both ends and remove the symlink (if it still points at our pty)."""
        if self.link and self.path:
            with contextlib.suppress(OSError):
                if os.path.islink(self.link) and os.readlink(self.link) == self.path:
                    os.unlink(self.link)
        for fd in (self._master, self._slave):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = -1
