"""IMU drivers: serial bytes in, swing-relevant IMU ticks out (pure, no I/O).

A driver implements :class:`ImuDecoder`; the service only sees
:class:`ImuTick`. To add another IMU, write a decoder for its protocol and
register it in :data:`DECODERS` (config key ``imu``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from swing_sensor.witmotion import Angle, AngularRate, FrameParser, FrameType, angle_about_y

__all__ = ["DECODERS", "ImuDecoder", "ImuTick", "WitMotionDecoder", "make_decoder"]

_RAW_LIMITS = (-32768, 32767)


@dataclass(frozen=True, slots=True)
class ImuTick:
    """One IMU output cycle, reduced to the rotation about the IMU's y axis.

    Attributes
    ----------
    t : float
        Time at which the bytes completing the tick were read (caller's clock).
    angle_y : float
        Angle about the IMU's y axis, rad.
    rate_y : float or None
        Angular rate about y, rad/s, or ``None`` if this tick carried none.
    saturated : bool
        A value used here sat at the sensor's full scale.
    """

    t: float
    angle_y: float
    rate_y: float | None
    saturated: bool


class ImuDecoder(Protocol):
    """What the service needs from an IMU driver."""

    name: str

    def feed(self, data: bytes, t: float) -> list[ImuTick]:
        """Consume serial bytes read at time ``t``; return the completed ticks."""
        ...

    def counters(self) -> dict[str, int]:
        """Monotonic counters for the status report."""
        ...

    def reset(self) -> None:
        """Forget partial input (after the port was reopened)."""
        ...


class WitMotionDecoder:
    """WitMotion standard protocol: a tick ends with its angle frame (0x53).

    The rate about y is the angular-rate frame (0x52) ``wy`` received since
    the previous angle frame; the angle about y is the angle frame's pitch, unfolded past
    +-90 deg with its roll (:func:`~swing_sensor.witmotion.angle_about_y`).
    """

    name = "witmotion"

    def __init__(self) -> None:
        self._parser = FrameParser()
        self._rate: AngularRate | None = None
        self._rate_saturated = False
        self._rate_missing = 0

    def feed(self, data: bytes, t: float) -> list[ImuTick]:
        ticks: list[ImuTick] = []
        for frame in self._parser.feed(data):
            if frame.type is FrameType.ANGULAR_RATE:
                self._rate = frame.payload  # type: ignore[assignment]
                self._rate_saturated = frame.raw[1] in _RAW_LIMITS
            elif frame.type is FrameType.ANGLE:
                angle: Angle = frame.payload  # type: ignore[assignment]
                rate = self._rate
                if rate is None:
                    self._rate_missing += 1
                ticks.append(
                    ImuTick(
                        t=t,
                        angle_y=angle_about_y(angle.roll, angle.pitch),
                        rate_y=None if rate is None else rate.wy,
                        saturated=rate is not None and self._rate_saturated,
                    )
                )
                # A rate frame belongs to one tick only.
                self._rate = None
        return ticks

    def counters(self) -> dict[str, int]:
        counters = self._parser.counters.as_dict()
        counters["rate_missing"] = self._rate_missing
        return counters

    def reset(self) -> None:
        counters = self._parser.counters
        self._parser = FrameParser(counters=counters)
        self._rate = None


DECODERS: dict[str, Callable[[], ImuDecoder]] = {"witmotion": WitMotionDecoder}


def make_decoder(name: str) -> ImuDecoder:
    """A fresh decoder for the IMU type ``name``.

    Raises
    ------
    KeyError
        If no driver of that name is registered (message lists the known ones).
    """
    try:
        factory = DECODERS[name]
    except KeyError:
        raise KeyError(f"unknown IMU {name!r}; known: {', '.join(sorted(DECODERS))}") from None
    return factory()
