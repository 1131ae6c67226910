"""WitMotion standard-protocol frame codec (pure: no I/O, no clock).

A frame is 11 bytes: ``0x55``, a type byte, four little-endian ``int16``
values and a checksum (low byte of the sum of the first 10 bytes).

=====  ==================  ==========================================
type   content             scaling (raw / 32768 * full scale)
=====  ==================  ==========================================
0x51   acceleration        16 g per axis; 4th value temperature * 100
0x52   angular rate        2000 deg/s per axis; 4th value temperature * 100
0x53   angle               180 deg (roll, pitch, yaw); 4th value version
0x54   magnetic field      raw counts (device-specific); 4th value temperature * 100
0x59   quaternion          1 (w, x, y, z)
=====  ==================  ==========================================

Encoders take SI units (m/s^2, rad/s, rad) and saturate at full scale like
the sensor does; the :class:`FrameParser` turns an arbitrary byte stream
into frames, resynchronising after garbage and counting what it threw away.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from enum import IntEnum

from swing_sensor.errors import SwingSensorError

__all__ = [
    "angle_about_y",
    "euler_in_range",
    "ACCEL_FULL_SCALE",
    "ANGLE_FULL_SCALE",
    "FRAME_LENGTH",
    "GRAVITY",
    "HEADER",
    "RATE_FULL_SCALE",
    "Acceleration",
    "Angle",
    "AngularRate",
    "Frame",
    "FrameParser",
    "FrameType",
    "Magnetic",
    "ParserCounters",
    "Quaternion",
    "WitMotionError",
    "checksum",
    "decode_frame",
    "encode_acceleration",
    "encode_angle",
    "encode_angular_rate",
    "encode_frame",
    "encode_magnetic",
    "encode_quaternion",
]

HEADER = 0x55
FRAME_LENGTH = 11
GRAVITY = 9.80665  # m/s^2, the value WitMotion's 16 g scale refers to
ACCEL_FULL_SCALE = 16.0 * GRAVITY  # m/s^2
RATE_FULL_SCALE = math.radians(2000.0)  # rad/s
ANGLE_FULL_SCALE = math.pi  # rad
_RAW_SCALE = 32768.0
_INT16_MIN, _INT16_MAX = -32768, 32767
_BODY = struct.Struct("<4h")


class WitMotionError(SwingSensorError, ValueError):
    """A value cannot be encoded as, or a buffer is not, a WitMotion frame."""


class FrameType(IntEnum):
    """Frame types this codec understands."""

    ACCELERATION = 0x51
    ANGULAR_RATE = 0x52
    ANGLE = 0x53
    MAGNETIC = 0x54
    QUATERNION = 0x59


# Type bytes the WitMotion protocol defines (time, GPS, pressure, ...); a
# frame with one of these that we do not decode is counted, not treated as noise.
_PROTOCOL_TYPES = frozenset(range(0x50, 0x60))
_WAIT = -1  # parser decision: need more bytes


@dataclass(frozen=True, slots=True)
class Acceleration:
    """Specific force in the IMU frame, m/s^2, and the die temperature, deg C."""

    ax: float
    ay: float
    az: float
    temperature_c: float


@dataclass(frozen=True, slots=True)
class AngularRate:
    """Angular rate about the IMU axes, rad/s, and the die temperature, deg C."""

    wx: float
    wy: float
    wz: float
    temperature_c: float


@dataclass(frozen=True, slots=True)
class Angle:
    """Euler angles, rad, in [-pi, pi); ``pitch`` is the rotation about y."""

    roll: float
    pitch: float
    yaw: float
    version: int


@dataclass(frozen=True, slots=True)
class Magnetic:
    """Magnetic field in raw sensor counts (the scale is device-specific)."""

    hx: int
    hy: int
    hz: int
    temperature_c: float


@dataclass(frozen=True, slots=True)
class Quaternion:
    """Orientation quaternion (w, x, y, z), dimensionless."""

    w: float
    x: float
    y: float
    z: float


Payload = Acceleration | AngularRate | Angle | Magnetic | Quaternion


@dataclass(frozen=True, slots=True)
class Frame:
    """One checksum-valid, decoded frame.

    Attributes
    ----------
    type : FrameType
        The frame's type byte.
    raw : tuple of int
        The four signed 16-bit values as transmitted.
    payload : Acceleration | AngularRate | Angle | Magnetic | Quaternion
        The values in SI units.
    """

    type: FrameType
    raw: tuple[int, int, int, int]
    payload: Payload


def checksum(data: bytes) -> int:
    """Low byte of the sum of ``data`` (the first 10 bytes of a frame)."""
    return sum(data) & 0xFF


def _to_raw(value: float, full_scale: float, name: str) -> int:
    if not math.isfinite(value):
        raise WitMotionError(f"{name} must be finite, got {value!r}")
    # Saturate like the sensor rather than wrapping around int16.
    raw = round(value / full_scale * _RAW_SCALE)
    return max(_INT16_MIN, min(_INT16_MAX, raw))


def _angle_to_raw(value: float, name: str) -> int:
    if not math.isfinite(value):
        raise WitMotionError(f"{name} must be finite, got {value!r}")
    # Angles wrap: +pi and -pi are the same attitude, int16 covers [-pi, pi).
    raw = round(value / ANGLE_FULL_SCALE * _RAW_SCALE)
    return (raw + 32768) % 65536 - 32768


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def euler_in_range(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """The same attitude as a WitMotion reports it: roll and yaw in [-pi, pi), pitch in
    [-pi/2, pi/2].

    Past +-90 deg of pitch the Z-Y-X Euler angles continue as ``pitch' = +-pi - pitch``
    with roll and yaw turned by half a turn (the body is upside down).
    """
    p = _wrap(pitch)
    if p > math.pi / 2.0:
        p, roll, yaw = math.pi - p, roll + math.pi, yaw + math.pi
    elif p < -math.pi / 2.0:
        p, roll, yaw = -math.pi - p, roll + math.pi, yaw + math.pi
    return _wrap(roll), p, _wrap(yaw)


def angle_about_y(roll: float, pitch: float) -> float:
    """The rotation about the IMU's y axis from a WitMotion's roll and pitch, in [-pi, pi).

    Pitch alone stops at +-90 deg; beyond, the sensor reports roll near +-180 deg and
    ``pitch = +-180 - angle``: that is unfolded here, so a swing past 90 deg (or a sensor
    mounted upside down) reads continuously.
    """
    if abs(_wrap(roll)) > math.pi / 2.0:
        return _wrap(math.pi - pitch)
    return _wrap(pitch)


def _temperature_to_raw(temperature_c: float) -> int:
    return _to_raw(temperature_c, _RAW_SCALE / 100.0, "temperature_c")


def encode_frame(frame_type: int, raw: tuple[int, int, int, int]) -> bytes:
    """Build an 11-byte frame from a type byte and four raw int16 values.

    Raises
    ------
    WitMotionError
        If ``frame_type`` is not a byte or a value does not fit in int16.
    """
    if not 0 <= frame_type <= 0xFF:
        raise WitMotionError(f"frame type must be a byte, got {frame_type!r}")
    if len(raw) != 4:
        raise WitMotionError(f"a frame carries 4 values, got {len(raw)}")
    for i, value in enumerate(raw):
        if not _INT16_MIN <= value <= _INT16_MAX:
            raise WitMotionError(f"raw value {i} = {value} does not fit in int16")
    head = bytes((HEADER, frame_type)) + _BODY.pack(*raw)
    return head + bytes((checksum(head),))


def encode_acceleration(ax: float, ay: float, az: float, temperature_c: float = 25.0) -> bytes:
    """Acceleration frame (0x51) from m/s^2 (saturating at 16 g)."""
    raw = (
        _to_raw(ax, ACCEL_FULL_SCALE, "ax"),
        _to_raw(ay, ACCEL_FULL_SCALE, "ay"),
        _to_raw(az, ACCEL_FULL_SCALE, "az"),
        _temperature_to_raw(temperature_c),
    )
    return encode_frame(FrameType.ACCELERATION, raw)


def encode_angular_rate(wx: float, wy: float, wz: float, temperature_c: float = 25.0) -> bytes:
    """Angular-rate frame (0x52) from rad/s (saturating at 2000 deg/s)."""
    raw = (
        _to_raw(wx, RATE_FULL_SCALE, "wx"),
        _to_raw(wy, RATE_FULL_SCALE, "wy"),
        _to_raw(wz, RATE_FULL_SCALE, "wz"),
        _temperature_to_raw(temperature_c),
    )
    return encode_frame(FrameType.ANGULAR_RATE, raw)


def encode_angle(roll: float, pitch: float, yaw: float, version: int = 0) -> bytes:
    """Angle frame (0x53) from rad (wrapped into [-pi, pi))."""
    raw = (
        _angle_to_raw(roll, "roll"),
        _angle_to_raw(pitch, "pitch"),
        _angle_to_raw(yaw, "yaw"),
        version,
    )
    return encode_frame(FrameType.ANGLE, raw)


def encode_magnetic(hx: int, hy: int, hz: int, temperature_c: float = 25.0) -> bytes:
    """Magnetic-field frame (0x54) from raw counts."""
    return encode_frame(FrameType.MAGNETIC, (hx, hy, hz, _temperature_to_raw(temperature_c)))


def encode_quaternion(w: float, x: float, y: float, z: float) -> bytes:
    """Quaternion frame (0x59) from a unit quaternion (w, x, y, z)."""
    raw = tuple(_to_raw(v, 1.0, n) for v, n in ((w, "w"), (x, "x"), (y, "y"), (z, "z")))
    return encode_frame(FrameType.QUATERNION, raw)  # type: ignore[arg-type]


def _decode_payload(frame_type: FrameType, raw: tuple[int, int, int, int]) -> Payload:
    a, b, c, d = raw
    if frame_type is FrameType.ACCELERATION:
        k = ACCEL_FULL_SCALE / _RAW_SCALE
        return Acceleration(a * k, b * k, c * k, d / 100.0)
    if frame_type is FrameType.ANGULAR_RATE:
        k = RATE_FULL_SCALE / _RAW_SCALE
        return AngularRate(a * k, b * k, c * k, d / 100.0)
    if frame_type is FrameType.ANGLE:
        k = ANGLE_FULL_SCALE / _RAW_SCALE
        return Angle(a * k, b * k, c * k, d)
    if frame_type is FrameType.MAGNETIC:
        return Magnetic(a, b, c, d / 100.0)
    return Quaternion(a / _RAW_SCALE, b / _RAW_SCALE, c / _RAW_SCALE, d / _RAW_SCALE)


def decode_frame(data: bytes) -> Frame:
    """Decode exactly one 11-byte frame.

    Raises
    ------
    WitMotionError
        Naming what is wrong: length, header, checksum or type.
    """
    if len(data) != FRAME_LENGTH:
        raise WitMotionError(f"frame must be {FRAME_LENGTH} bytes, got {len(data)}")
    if data[0] != HEADER:
        raise WitMotionError(f"frame header must be 0x55, got 0x{data[0]:02x}")
    expected = checksum(data[:10])
    if data[10] != expected:
        raise WitMotionError(
            f"checksum mismatch in frame type 0x{data[1]:02x}: "
            f"got 0x{data[10]:02x}, expected 0x{expected:02x}"
        )
    try:
        frame_type = FrameType(data[1])
    except ValueError:
        raise WitMotionError(f"unsupported frame type 0x{data[1]:02x}") from None
    raw: tuple[int, int, int, int] = _BODY.unpack_from(data, 2)
    return Frame(frame_type, raw, _decode_payload(frame_type, raw))


@dataclass(slots=True)
class ParserCounters:
    """What the parser has seen since it was created.

    Attributes
    ----------
    frames : int
        Checksum-valid frames of a supported type returned.
    checksum_failures : int
        Candidate frames (``0x55`` followed by a protocol type byte) whose
        checksum did not match; each costs a resynchronisation.
    garbage_bytes : int
        Bytes discarded while searching for a frame header.
    resyncs : int
        Times the parser lost frame alignment and had to search for a header.
    unknown_types : int
        Checksum-valid frames of a protocol type this codec does not decode
        (time, GPS, pressure...), skipped whole.
    """

    frames: int = 0
    checksum_failures: int = 0
    garbage_bytes: int = 0
    resyncs: int = 0
    unknown_types: int = 0

    def as_dict(self) -> dict[str, int]:
        """The counters as a plain dict (for status reports)."""
        return {
            "frames": self.frames,
            "checksum_failures": self.checksum_failures,
            "garbage_bytes": self.garbage_bytes,
            "resyncs": self.resyncs,
            "unknown_types": self.unknown_types,
        }


@dataclass
class FrameParser:
    """Incremental parser: bytes in, checksum-valid frames out.

    Never raises on bad input. After garbage, a truncated or a corrupt frame
    it discards one byte at a time until a header with a valid checksum is
    found again. An 8-bit checksum lets about one in 256 random windows
    through; when a checksum-valid window contains the start of another
    candidate frame, is not followed by a header, and overlaps another
    checksum-valid frame, the overlapping one wins (the usual case of a
    truncated frame followed by an intact one). Frames are returned as soon
    as their last byte arrives; only a window containing a candidate header
    (about 1 frame in 200) waits for the next byte, and up to 10 more in the
    ambiguous case.

    The output is a function of the byte stream only: it is the same however
    the stream is split into ``feed`` calls.
    """

    counters: ParserCounters = field(default_factory=ParserCounters)
    _buffer: bytearray = field(default_factory=bytearray, repr=False)
    _in_sync: bool = field(default=True, repr=False)

    def feed(self, data: bytes) -> list[Frame]:
        """Add ``data`` and return every complete frame it finishes."""
        buf = self._buffer
        buf += data
        frames: list[Frame] = []
        counters = self.counters
        pos = 0
        end = len(buf)
        while end - pos >= 2:
            if buf[pos] != HEADER or buf[pos + 1] not in _PROTOCOL_TYPES:
                self._lose_sync()
                # Skip to the next candidate header in one step.
                nxt = buf.find(HEADER, pos + 1)
                nxt = end if nxt < 0 else nxt
                counters.garbage_bytes += nxt - pos
                pos = nxt
                continue
            if end - pos < FRAME_LENGTH:
                break
            if (sum(buf[pos : pos + 10]) & 0xFF) != buf[pos + 10]:
                counters.checksum_failures += 1
                self._lose_sync()
                counters.garbage_bytes += 1
                pos += 1
                continue
            nxt = pos + FRAME_LENGTH
            if self._inner_header(buf, pos, nxt):
                # The window holds the start of another candidate frame: this
                # may be a chance checksum pass straddling a truncated frame
                # and a real one. Decide on bytes of the stream only, never on
                # where a read happened to end (the output must not depend on
                # read chunking): wait for the next byte; unless it is a
                # header, prefer an overlapping candidate that also passes.
                if nxt >= end:
                    break
                better = None if buf[nxt] == HEADER else self._overlapping_candidate(buf, pos, end)
                if better == _WAIT:
                    break
                if better is not None:
                    self._lose_sync()
                    counters.garbage_bytes += better - pos
                    pos = better
                    continue
            self._in_sync = True
            type_byte = buf[pos + 1]
            if type_byte in FrameType._value2member_map_:
                frame_type = FrameType(type_byte)
                raw: tuple[int, int, int, int] = _BODY.unpack_from(buf, pos + 2)
                frames.append(Frame(frame_type, raw, _decode_payload(frame_type, raw)))
                counters.frames += 1
            else:
                counters.unknown_types += 1
            pos += FRAME_LENGTH
        if end - pos == 1 and buf[pos] != HEADER:
            self._lose_sync()
            counters.garbage_bytes += 1
            pos += 1
        del buf[:pos]
        return frames

    @staticmethod
    def _inner_header(buf: bytearray, pos: int, nxt: int) -> bool:
        # A header byte inside the window followed by a protocol type, or as
        # its last byte (the type is beyond the window): a frame could start
        # there. Rare in real frames (about 1 in 200), so holding only these
        # back costs almost no latency.
        q = buf.find(HEADER, pos + 1, nxt)
        while q >= 0:
            if q == nxt - 1 or buf[q + 1] in _PROTOCOL_TYPES:
                return True
            q = buf.find(HEADER, q + 1, nxt)
        return False

    @staticmethod
    def _overlapping_candidate(buf: bytearray, pos: int, end: int) -> int | None:
        q = buf.find(HEADER, pos + 1, pos + FRAME_LENGTH)
        while q >= 0:
            if q + 1 >= end:
                return _WAIT
            if buf[q + 1] in _PROTOCOL_TYPES:
                if q + FRAME_LENGTH > end:
                    return _WAIT
                if (sum(buf[q : q + 10]) & 0xFF) == buf[q + 10]:
                    return q
            q = buf.find(HEADER, q + 1, pos + FRAME_LENGTH)
        return None

    def _lose_sync(self) -> None:
        if self._in_sync:
            self._in_sync = False
            self.counters.resyncs += 1

    @property
    def pending(self) -> int:
        """Bytes held back as the start of an incomplete frame."""
        return len(self._buffer)
