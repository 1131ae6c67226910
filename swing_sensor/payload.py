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

Receiving (:func:`decode_sample`, :func:`decode_status`) never trusts the
sender: the size is checked before parsing (:data:`MAX_SAMPLE_BYTES`,
:data:`MAX_STATUS_BYTES`), then the nesting depth (a sample is a flat object,
a status has one nested object; one level more is parsed so that the error
names the field, anything deeper is refused unparsed), every number literal is bounded
(:data:`MAX_INT_DIGITS`, :data:`MAX_NUMBER_CHARS`: no huge integer reaches
``int()`` or ``float()``), duplicate keys are refused, and the values must be
physical: ``|swing_angle| <= pi/2`` (:data:`MAX_SWING_ANGLE`), ``|swing_rate|``
within the IMU's full scale (:data:`MAX_SWING_RATE`), ``0 <= t <`` :data:`MAX_SENSOR_TIME`.
Whatever the bytes, the only exception is :class:`PayloadError`, whose
``reason`` says which rule refused them (for counters). Order, duplicates,
freshness and the sensor's clock are the stream's business:
:mod:`swing_sensor.receiver` and :mod:`swing_sensor.clock`.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from typing import Any, Literal

from swing_sensor.errors import SwingSensorError

__all__ = [
    "DEFAULT_PREFIX",
    "MAX_INT_DIGITS",
    "MAX_NUMBER_CHARS",
    "MAX_SAMPLE_BYTES",
    "MAX_SENSOR_TIME",
    "MAX_STATUS_BYTES",
    "MAX_SWING_ANGLE",
    "MAX_SWING_RATE",
    "PAYLOAD_VERSION",
    "QUALITIES",
    "SAMPLE_SCHEMA",
    "SAMPLE_TOPIC",
    "STATES",
    "STATUS_SCHEMA",
    "STATUS_TOPIC",
    "PayloadError",
    "RejectReason",
    "SwingSample",
    "SwingStatus",
    "check_sample_ranges",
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

#: Largest sample accepted, bytes. The encoder's largest is under 200 (every
#: field at its longest); the limit leaves room for another encoder's spacing.
MAX_SAMPLE_BYTES = 512
#: Largest status accepted, bytes (the service's is under 1.5 kB).
MAX_STATUS_BYTES = 4096
#: Digits of the longest integer literal accepted: 2**63 - 1 has 19. A longer
#: one never reaches ``int()`` (quadratic, and beyond 4300 digits a ValueError)
#: or ``float()`` (OverflowError beyond about 309 digits).
MAX_INT_DIGITS = 19
#: Characters of the longest non-integer number literal (``repr`` of a float: at most 24).
MAX_NUMBER_CHARS = 32
#: |theta_s| beyond 90 degrees puts the cargo above its cables' attachment line.
MAX_SWING_ANGLE = math.pi / 2.0
#: The IMU's full scale (WitMotion 0x52: 2000 deg/s): it cannot report a faster rate.
MAX_SWING_RATE = math.radians(2000.0)
#: 2**33 s after the Unix epoch (year 2242): beyond it ``t`` is not seconds (milliseconds?).
MAX_SENSOR_TIME = float(2**33)
_MAX_SEQ = 2**63 - 1
_MAX_COUNTERS = 64
_MAX_STRING = 256

RejectReason = Literal[
    "oversized", "not_json", "too_deep", "huge_number", "version", "invalid", "out_of_range"
]


class PayloadError(SwingSensorError, ValueError):
    """A payload is not a valid swing-sensor message; the message names the field.

    Parameters
    ----------
    message
        What is wrong, naming the message kind and the field.
    reason
        Which rule refused it, for counting: ``oversized`` (before parsing),
        ``not_json``, ``too_deep`` (nesting), ``huge_number`` (a number literal
        too long to convert), ``version``, ``invalid`` (missing, unknown,
        duplicated or mistyped field) or ``out_of_range`` (not physical).
    """

    def __init__(self, message: str, reason: RejectReason = "invalid") -> None:
        super().__init__(message)
        self.reason: RejectReason = reason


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
        "t": {
            "type": "number",
            "minimum": 0,
            "exclusiveMaximum": MAX_SENSOR_TIME,
            "description": "sensor timestamp, Unix epoch s",
        },
        "seq": {"type": "integer", "minimum": 0, "maximum": _MAX_SEQ, "description": "counter"},
        "swing_angle": {
            "type": "number",
            "minimum": -MAX_SWING_ANGLE,
            "maximum": MAX_SWING_ANGLE,
            "description": "theta_s, rad",
        },
        "swing_rate": {
            "type": "number",
            "minimum": -MAX_SWING_RATE,
            "maximum": MAX_SWING_RATE,
            "description": "d theta_s / dt, rad/s",
        },
        "quality": {"enum": list(QUALITIES)},
    },
    "required": ["v", "t", "seq", "swing_angle", "swing_rate", "quality"],
    "additionalProperties": False,
}


@dataclass(frozen=True, slots=True)
class SwingSample:
    """One swing-angle measurement (see the module docstring for the fields).

    The constructor checks types and finiteness (the sensor builds samples);
    the physical ranges are the receiver's check (:func:`check_sample_ranges`).
    """

    t: float
    seq: int
    swing_angle: float
    swing_rate: float
    quality: Quality
    v: int = PAYLOAD_VERSION

    def __post_init__(self) -> None:
        # The fields are the dataclass's own: their values are what needs checking.
        _check_sample_values(
            {
                "v": self.v,
                "t": self.t,
                "seq": self.seq,
                "swing_angle": self.swing_angle,
                "swing_rate": self.swing_rate,
                "quality": self.quality,
            }
        )
        # Checked numbers (an int from JSON, say) are stored as floats.
        for name in ("t", "swing_angle", "swing_rate"):
            value = getattr(self, name)
            if type(value) is not float:
                object.__setattr__(self, name, float(value))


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
        raise PayloadError(f"{where}: missing field 'v' (format version)", "version")
    v = d["v"]
    if not isinstance(v, int) or isinstance(v, bool) or v != PAYLOAD_VERSION:
        raise PayloadError(
            f"{where}: field 'v' is {v!r}, this receiver understands version {PAYLOAD_VERSION}",
            "version",
        )


def _check_sample_keys(d: dict[str, Any]) -> None:
    where = "swing sample"
    _check_version(d, where)
    for name in SAMPLE_SCHEMA["required"]:
        if name not in d:
            raise PayloadError(f"{where}: missing field {name!r}")
    extra = sorted(set(d) - set(SAMPLE_SCHEMA["properties"]))
    if extra:
        raise PayloadError(f"{where}: unknown field {extra[0]!r}")


def _check_sample_values(d: dict[str, Any]) -> None:
    where = "swing sample"
    _check_version(d, where)
    for name in ("t", "swing_angle", "swing_rate"):
        _require_finite(d, name, where)
    seq = d["seq"]
    if not isinstance(seq, int) or isinstance(seq, bool) or seq < 0:
        raise PayloadError(f"{where}: field 'seq' must be an integer >= 0, got {seq!r}")
    if d["quality"] not in QUALITIES:
        raise PayloadError(
            f"{where}: field 'quality' must be one of {QUALITIES}, got {d['quality']!r}"
        )


def check_sample_ranges(sample: SwingSample) -> SwingSample:
    """``sample`` if its values are physical; the receiver's check after decoding.

    Raises
    ------
    PayloadError
        With ``reason="out_of_range"``, naming the field, its value and the range.
    """
    where = "swing sample"
    if not -MAX_SWING_ANGLE <= sample.swing_angle <= MAX_SWING_ANGLE:
        raise PayloadError(
            f"{where}: field 'swing_angle' is {sample.swing_angle!r} rad, outside "
            f"[-{MAX_SWING_ANGLE:.6f}, {MAX_SWING_ANGLE:.6f}] rad (+-90 deg)",
            "out_of_range",
        )
    if not -MAX_SWING_RATE <= sample.swing_rate <= MAX_SWING_RATE:
        raise PayloadError(
            f"{where}: field 'swing_rate' is {sample.swing_rate!r} rad/s, beyond the IMU's "
            f"full scale +-{MAX_SWING_RATE:.4f} rad/s (2000 deg/s)",
            "out_of_range",
        )
    if not 0.0 <= sample.t < MAX_SENSOR_TIME:
        raise PayloadError(
            f"{where}: field 't' is {sample.t!r}, outside [0, {MAX_SENSOR_TIME:.0f}) "
            "(Unix epoch seconds, not milliseconds)",
            "out_of_range",
        )
    if sample.seq > _MAX_SEQ:
        raise PayloadError(f"{where}: field 'seq' is beyond 2**63 - 1", "out_of_range")
    return sample


# -- parsing untrusted bytes ------------------------------------------------------------

# A JSON string literal: what the depth scan must skip (brackets inside strings).
_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"', re.DOTALL)


def _bounded_int(text: str) -> int:
    digits = len(text) - (text[0] == "-")
    if digits > MAX_INT_DIGITS:
        raise PayloadError(
            f"integer literal of {digits} digits (at most {MAX_INT_DIGITS} accepted)",
            "huge_number",
        )
    return int(text)


def _bounded_float(text: str) -> float:
    if len(text) > MAX_NUMBER_CHARS:
        raise PayloadError(
            f"number literal of {len(text)} characters (at most {MAX_NUMBER_CHARS} accepted)",
            "huge_number",
        )
    return float(text)


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    # json keeps the last of duplicated keys, other parsers the first: refuse the ambiguity.
    d = dict(pairs)
    if len(d) != len(pairs):
        seen: set[str] = set()
        for key, _ in pairs:
            if key in seen:
                raise PayloadError(f"duplicate field {key!r}")
            seen.add(key)
    return d


# One decoder for every message: building it per call costs more than the parse.
_DECODER = json.JSONDecoder(
    parse_int=_bounded_int, parse_float=_bounded_float, object_pairs_hook=_unique_keys
)


def _too_deep(text: str, max_depth: int) -> bool:
    """Whether ``text`` nests objects/arrays deeper than ``max_depth`` (strings skipped)."""
    if text.count("{") + text.count("[") <= max_depth:
        return False  # the usual case, decided without a scan
    depth = 0
    for ch in _JSON_STRING.sub('""', text):
        if ch in "{[":
            depth += 1
            if depth > max_depth:
                return True
        elif ch in "}]":
            depth -= 1
    return False


def _parse_object(payload: object, where: str, max_bytes: int, max_depth: int) -> dict[str, Any]:
    if isinstance(payload, str):
        try:
            data = payload.encode("utf-8")
        except UnicodeEncodeError as exc:
            raise PayloadError(f"{where}: not UTF-8 text ({exc.reason})", "not_json") from None
    elif isinstance(payload, bytes | bytearray | memoryview):
        data = bytes(payload)
    else:
        raise PayloadError(
            f"{where}: payload of type {type(payload).__name__}, expected bytes", "not_json"
        )
    # Before anything looks inside: no size-dependent cost beyond this.
    if len(data) > max_bytes:
        raise PayloadError(
            f"{where}: {len(data)} bytes, larger than the {max_bytes} accepted", "oversized"
        )
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise PayloadError(
            f"{where}: not JSON (not UTF-8 at byte {exc.start})", "not_json"
        ) from None
    if _too_deep(text, max_depth):
        raise PayloadError(
            f"{where}: nested deeper than {max_depth} levels (no such message exists)",
            "too_deep",
        )
    try:
        obj = _DECODER.decode(text)
    except PayloadError as exc:
        raise PayloadError(f"{where}: {exc}", exc.reason) from None
    except json.JSONDecodeError as exc:
        raise PayloadError(f"{where}: not JSON ({exc})", "not_json") from None
    except (ValueError, RecursionError, OverflowError) as exc:
        # Belt and braces: the checks above leave none of these to happen.
        raise PayloadError(f"{where}: not JSON ({type(exc).__name__}: {exc})", "not_json") from None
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


def decode_sample(payload: bytes | bytearray | memoryview | str) -> SwingSample:
    """Parse and validate one sample message from an untrusted sender.

    Raises
    ------
    PayloadError
        The only exception, whatever the payload: too large, not JSON, nested,
        a number literal too long, the wrong version, a missing, unknown,
        duplicated or mistyped field, or a value out of its physical range.
        The message names the field; ``reason`` names the rule.
    """
    # A sample is flat; one level more parses, so that the error can name the field.
    d = _parse_object(payload, "swing sample", MAX_SAMPLE_BYTES, 2)
    _check_sample_keys(d)  # the values: checked by the constructor
    return check_sample_ranges(
        SwingSample(
            t=d["t"],
            seq=d["seq"],
            swing_angle=d["swing_angle"],
            swing_rate=d["swing_rate"],
            quality=d["quality"],
            v=d["v"],
        )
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
        ``broker_reconnects``, ``broker_connect_failures``, ``broker_session_errors``,
        ``processing_errors``, ``serial_reader_errors``).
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


def decode_status(payload: bytes | bytearray | memoryview | str) -> SwingStatus:
    """Parse and validate one status message from an untrusted sender.

    Raises
    ------
    PayloadError
        The only exception, whatever the payload (see :func:`decode_sample`),
        naming the offending field.
    """
    where = "swing status"
    d = _parse_object(payload, where, MAX_STATUS_BYTES, 3)  # counters, plus one (see above)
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
        value = d.get(name)
        if value is not None and not isinstance(value, str):
            raise PayloadError(f"{where}: field {name!r} must be a string, got {value!r}")
        if isinstance(value, str) and len(value) > _MAX_STRING:
            raise PayloadError(
                f"{where}: field {name!r} is {len(value)} characters long (at most {_MAX_STRING})",
                "out_of_range",
            )
    counters = d.get("counters", {})
    if not isinstance(counters, dict):
        raise PayloadError(f"{where}: field 'counters' must be an object")
    if len(counters) > _MAX_COUNTERS:
        raise PayloadError(
            f"{where}: field 'counters' has {len(counters)} entries (at most {_MAX_COUNTERS})",
            "out_of_range",
        )
    for key, value in counters.items():
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise PayloadError(f"{where}: field 'counters.{key[:64]}' must be an integer >= 0")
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
