"""The swing sensor's exception hierarchy, rooted in :class:`SwingSensorError`.

``PayloadError`` (wire format, :mod:`swing_sensor.payload`) and ``WitMotionError``
(frame codec, :mod:`swing_sensor.witmotion`) are defined next to the code they
guard and derive from :class:`SwingSensorError` and ``ValueError``. This module
needs the standard library alone (and :mod:`twinlift.errors`), so the ground
station and the emulator import those two modules without the sensor's
dependencies.
"""

from __future__ import annotations

from twinlift.errors import ConfigError as TwinLiftConfigError
from twinlift.errors import TwinLiftError

__all__ = [
    "BrokerError",
    "CalibrationError",
    "ConfigError",
    "NotStillError",
    "SerialPortError",
    "SwingSensorError",
]


class SwingSensorError(TwinLiftError):
    """Base class of the swing sensor's own errors."""


class ConfigError(SwingSensorError, TwinLiftConfigError):
    """A configuration value is wrong: ``key`` (``"calibration.offset_rad"``), ``message``
    and ``source`` (a file path, ``"[swing_sensor]"``)."""


class CalibrationError(SwingSensorError):
    """Calibration could not produce an offset."""


class NotStillError(CalibrationError):
    """The cargo was moving while calibrating; the offset was not written."""


class RateMissingError(NotStillError):
    """Most ticks carried no angular rate: stillness cannot be checked, refused."""


class SerialPortError(SwingSensorError):
    """The IMU's serial port cannot be opened or read."""


class BrokerError(SwingSensorError):
    """A broker process could not be started or did not come up."""
