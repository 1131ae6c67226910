"""The swing sensor's MQTT wire format, version 1, defined once.

The ground station imports this module to decode and validate what the
sensor publishes, and records :data:`SAMPLE_SCHEMA` alongside the samples in
MCAP. Dependency-light on purpose: stdlib only (and :mod:`swing_sensor.errors`).

Topics (``PREFIX`` defaults to ``twinlift/swing``, configurable):

``PREFIX/sample`` (:data:`SAMPLE_TOPIC`), QoS 0, not retained, one message per IMU tick (100 Hz)::

    {"v": 1, "t": 1765621800.123456, "seq": 42,
     "swing_angle": 0.0123, "swing_rate": -0.0456, "quality": "ok"}

``v``
    Format version, ``1``. A receiver rejects any other version.
``t``
    Sensor timestamp: Unix epoch seconds (``CLOCK_REALTIME`` of the Pi) at
    which the serial bytes completing the IMU's angle frame were read. Comparable
    across machines only as far as their clocks are synchronised (chrony/NTP).
``seq``
    Sample counter, starting at 0 when the service starts, +1 per sample
    produced (published or not): a gap means samples were lost.
``swing_angle``
    theta_s, rad: the IMU angle about its y axis minus the calibrated zero
    offset, wrapped to [-pi, pi). theta_s > 0 is a right-handed rotation of
    the cargo about the axis from quadrotor 1 to quadrotor 2.
``swing_rate``
    d(theta_s)/dt, rad/s: the IMU angular rate about its y axis.
``quality``
    ``"ok"``: calibrated, angle and rate from the same IMU tick, no
    saturation. ``"degraded"``: this tick had no rate frame (rate reported as 0),
    or the rate hit full scale. ``"uncalibrated"``: no zero offset has been
    calibrated, the angle is the raw IMU angle (reported whatever else is
    wrong: it is the sensor's state, not the sample's). A flight needs ``"ok"``.

``PREFIX/status`` (:data:`STATUS_TOPIC`), QoS 1, retained, about once a second
and on every (re)connection; the broker publishes the last will
``{"v": 1, "state": "offline"}`` if the service vanishes. See :class:`SwingStatus`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any, Literal

from swing_sensor.errors import SwingSensorError

__all__ = [
    "DEFAULT_PREFIX",
    "PAYLOAD_VERSION",
    "QUALITIES",
    "SAMPLE_SCHEMA",
    "SAMPLE_TOPIC",
    "STATES",
    "STATUS_SCHEMA",
    "STATUS_TOPIC",
    "PayloadError",
    "SwingSample",
    "SwingStatus",
    "decode_sample",
    "decode_status",
    "encode_sample",
    "encode_status",
    "offline_status",
    "topics",
]

PAYLOAD_VERSION = 1
DEFAULT_PREFIX = "twinlift/swing"
SAMPLE_TOPIC = f"{DEFAULT_PREFIX}/sample"
STATUS_TOPIC = f"{DEFAULT_PREFIX}/status"

Quality = Literal["ok", "degraded", "uncalibrated"]
QUALITIES: tuple[str, ...] = ("ok", "degraded", "uncalibrated")
State = Literal["online", "offline"]
STATES: tuple[str, ...] = ("online", "offline")


class PayloadError(SwingSensorError, ValueError):
    """A payload is not a valid swing-sensor message; the message names the field."""


def topics(prefix: str = DEFAULT_PREFIX) -> tuple[str, str]:
    """The ``(sample, status)`` topics under ``prefix``.

    Raises
    ------
    PayloadError
        If ``prefix`` is empty, has wildcards or a leading/trailing slash.
    """
    if not prefix or any(c in prefix for c in "+#\0") or prefix.startswith("/"):
        raise PayloadError(f"topic prefix {prefix!r} must be a non-empty topic without wildcards")
    if prefix.endswith("/"):
        raise PayloadError(f"topic prefix {prefix!r} must not end with '/'")
    return f"{prefix}/sample", f"{prefix}/status"


SAMPLE_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": "https://twinlift.invalid/schemas/swing_sample/1",
    "title": "twinlift.swing.Sample",
    "description": "Spatial swing angle of the cargo, one IMU tick (swing_sensor.payload v1)",
    "type": "object",
    "properties": {
        "v": {"const": PAYLOAD_VERSION, "description": "format version"},
        "t": {"type": "number", "description": "sensor timestamp, Unix epoch s"},
        "seq": {"type": "integer", "minimum": 0, "description": "sample counter"},
        "swing_angle": {"type": "number", "description": "theta_s, rad"},
        "swing_rate": {"type": "number", "description": "d theta_s / dt, rad/s"},
        "quality": {"enum": list(QUALITIES)},
    },
    "required": ["v", "t", "seq", "swing_angle", "swing_rate", "quality"],
    "additionalProperties": False,
}


@dataclass(frozen=True, slots=True)
class SwingSample:
    """One swing-angle measurement (see the module docstring for the fields)."""

    t: float
    seq: int
    swing_angle: float
    swing_rate: float
    quality: Quality
    v: int = PAYLOAD_VERSION

    def __post_init__(self) -> None:
        _check_sample_fields(
            {
                "v": self.v,
                "t": self.t,
                "seq": self.seq,
                "swing_angle": self.swing_angle,
                "swing_rate": self.swing_rate,
                "quality": self.quality,
            }
        )


def _is_number(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def _require_finite(d: dict[str, Any], name: str, where: str) -> float:
    x = d[name]
    if not _is_number(x):
        raise PayloadError(f"{where}: field {name!r} must be a number, got {x!r}")
    x = float(x)
    if not math.isfinite(x):
        raise PayloadError(f"{where}: field {name!r} must be finite, got {x!r}")
    return x


def _check_version(d: dict[str, Any], where: str) -> None:
    if "v" not in d:
        raise PayloadError(f"{where}: missing field 'v' (format version)")
    v = d["v"]
    if not isinstance(v, int) or isinstance(v, bool) or v != PAYLOAD_VERSION:
        raise PayloadError(
            f"{where}: field 'v' is {v!r}, this receiver understands version {PAYLOAD_VERSION}"
        )


def _check_sample_fields(d: dict[str, Any]) -> None:
    where = "swing sample"
    _check_version(d, where)
    for name in SAMPLE_SCHEMA["required"]:
        if name not in d:
            raise PayloadError(f"{where}: missing field {name!r}")
    extra = sorted(set(d) - set(SAMPLE_SCHEMA["properties"]))
    if extra:
        raise PayloadError(f"{where}: unknown field {extra[0]!r}")
    for name in ("t", "swing_angle", "swing_rate"):
        _require_finite(d, name, where)
    seq = d["seq"]
    if not isinstance(seq, int) or isinstance(seq, bool) or seq < 0:
        raise PayloadError(f"{where}: field 'seq' must be an integer >= 0, got {seq!r}")
    if d["quality"] not in QUALITIES:
        raise PayloadError(
            f"{where}: field 'quality' must be one of {QUALITIES}, got {d['quality']!r}"
        )


def _parse_object(payload: bytes | bytearray | str, where: str) -> dict[str, Any]:
    try:
        obj = json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PayloadError(f"{where}: not JSON ({exc})") from None
    if not isinstance(obj, dict):
        raise PayloadError(f"{where}: expected a JSON object, got {type(obj).__name__}")
    return obj


def encode_sample(sample: SwingSample) -> bytes:
    """Serialise ``sample`` as compact JSON (UTF-8)."""
    return b'{"v":%d,"t":%.6f,"seq":%d,"swing_angle":%s,"swing_rate":%s,"quality":"%s"}' % (
        sample.v,
        sample.t,
        sample.seq,
        repr(float(sample.swing_angle)).encode(),
        repr(float(sample.swing_rate)).encode(),
        sample.quality.encode(),
    )


def decode_sample(payload: bytes | bytearray | str) -> SwingSample:
    """Parse and validate one sample message.

    Raises
    ------
    PayloadError
        If the payload is not JSON, has the wrong version, misses a field or
        a field has the wrong type or value; the message names the field.
    """
    d = _parse_object(payload, "swing sample")
    _check_sample_fields(d)
    return SwingSample(
        t=float(d["t"]),
        seq=d["seq"],
        swing_angle=float(d["swing_angle"]),
        swing_rate=float(d["swing_rate"]),
        quality=d["quality"],
        v=d["v"],
    )


STATUS_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": "https://twinlift.invalid/schemas/swing_status/1",
    "title": "twinlift.swing.Status",
    "description": "Health of the swing sensor service (swing_sensor.payload v1)",
    "type": "object",
    "properties": {
        "v": {"const": PAYLOAD_VERSION},
        "state": {"enum": list(STATES)},
        "t": {"type": "number", "description": "Unix epoch s"},
        "serial_connected": {"type": "boolean"},
        "port": {"type": "string"},
        "rate_hz": {"type": "number", "description": "samples/s over the last interval"},
        "calibrated": {"type": "boolean"},
        "offset_rad": {"type": "number"},
        "calibration_date": {"type": ["string", "null"]},
        "counters": {"type": "object", "additionalProperties": {"type": "integer", "minimum": 0}},
    },
    "required": ["v", "state"],
    "additionalProperties": False,
}


@dataclass(frozen=True, slots=True)
class SwingStatus:
    """Health report on the retained status topic.

    Only ``v`` and ``state`` are required: the last will is
    ``{"v": 1, "state": "offline"}``.

    Attributes
    ----------
    state : {"online", "offline"}
    t : float or None
        Unix epoch s when the report was made.
    serial_connected : bool or None
        Whether the IMU's serial port is open.
    port : str or None
        The serial device.
    rate_hz : float or None
        Samples produced per second over the last reporting interval.
    calibrated : bool or None
        Whether a zero offset was calibrated.
    offset_rad : float or None
        The zero offset subtracted from the IMU angle about y.
    calibration_date : str or None
        ISO 8601 UTC time of the calibration.
    counters : dict of str to int
        Parser and service counters (``frames``, ``checksum_failures``,
        ``garbage_bytes``, ``resyncs``, ``unknown_types``, ``samples``,
        ``samples_published``, ``samples_unsent``, ``rate_missing``,
        ``ticks_missed``, ``serial_reconnects``, ``serial_open_failures``,
        ``broker_reconnects``, ``broker_connect_failures``, ``processing_errors``).
    """

    state: State
    t: float | None = None
    serial_connected: bool | None = None
    port: str | None = None
    rate_hz: float | None = None
    calibrated: bool | None = None
    offset_rad: float | None = None
    calibration_date: str | None = None
    counters: dict[str, int] = field(default_factory=dict)
    v: int = PAYLOAD_VERSION


def offline_status() -> SwingStatus:
    """The last-will status."""
    return SwingStatus(state="offline")


def encode_status(status: SwingStatus) -> bytes:
    """Serialise ``status`` as JSON, leaving out fields that are ``None``."""
    d: dict[str, Any] = {"v": status.v, "state": status.state}
    for name in (
        "t",
        "serial_connected",
        "port",
        "rate_hz",
        "calibrated",
        "offset_rad",
        "calibration_date",
    ):
        value = getattr(status, name)
        if value is not None:
            d[name] = value
    if status.counters:
        d["counters"] = dict(status.counters)
    return json.dumps(d, separators=(",", ":")).encode()


def decode_status(payload: bytes | bytearray | str) -> SwingStatus:
    """Parse and validate one status message.

    Raises
    ------
    PayloadError
        Naming the offending field.
    """
    where = "swing status"
    d = _parse_object(payload, where)
    _check_version(d, where)
    extra = sorted(set(d) - set(STATUS_SCHEMA["properties"]))
    if extra:
        raise PayloadError(f"{where}: unknown field {extra[0]!r}")
    if d.get("state") not in STATES:
        raise PayloadError(
            f"{where}: field 'state' must be one of {STATES}, got {d.get('state')!r}"
        )
    for name in ("t", "rate_hz", "offset_rad"):
        if name in d:
            _require_finite(d, name, where)
    for name in ("serial_connected", "calibrated"):
        if name in d and not isinstance(d[name], bool):
            raise PayloadError(f"{where}: field {name!r} must be a boolean, got {d[name]!r}")
    for name in ("port", "calibration_date"):
        if d.get(name) is not None and not isinstance(d[name], str):
            raise PayloadError(f"{where}: field {name!r} must be a string, got {d[name]!r}")
    counters = d.get("counters", {})
    if not isinstance(counters, dict):
        raise PayloadError(f"{where}: field 'counters' must be an object")
    for key, value in counters.items():
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise PayloadError(f"{where}: field 'counters.{key}' must be an integer >= 0")
    return SwingStatus(
        state=d["state"],
        t=float(d["t"]) if "t" in d else None,
        serial_connected=d.get("serial_connected"),
        port=d.get("port"),
        rate_hz=float(d["rate_hz"]) if "rate_hz" in d else None,
        calibrated=d.get("calibrated"),
        offset_rad=float(d["offset_rad"]) if "offset_rad" in d else None,
        calibration_date=d.get("calibration_date"),
        counters=dict(counters),
        v=d["v"],
    )
