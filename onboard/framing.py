"""Split a byte stream or datagram into validated MAVLink frames.

Every candidate frame is checked against pymavlink's message definitions:
known message id, incompatibility flags and the CRC with the message's
CRC_EXTRA. A payload longer than the definition is accepted, as MAVLink 2
requires: it carries extension fields newer than our dialect (the CRC_EXTRA
covers the base fields only). A wrong length field shows up as a CRC failure
or, at the end of a datagram, as a truncated frame.

The *original bytes* of a valid frame are returned so the router can forward
them unchanged. A signed frame keeps its signature; checking it is
:mod:`onboard.signing`'s job, not the framer's.

Frames whose id is in ``decode`` are also decoded by pymavlink (the router
needs the fields of HEARTBEAT, setpoints and commands); the others are only
validated, with a CRC computed in C (``binascii.crc_hqx`` on bit-reversed
bytes equals MAVLink's X.25 CRC), which keeps the router's CPU per frame a
few microseconds. ``decode=None`` decodes everything (pymavlink's own
decoder then also checks the CRC).

Unlike pymavlink's stream parser, which swallows ``len`` bytes after any false
start byte, the framer resynchronises one byte at a time after garbage, so a
valid frame that follows a corrupt one is not lost.
"""

from __future__ import annotations

import binascii
import re
import struct
from collections import Counter
from collections.abc import Collection
from typing import Any

from pymavlink.dialects.v20 import all as mavlink

STX_V2 = 0xFD
STX_V1 = 0xFE
_SIGNATURE_LEN = 13
_IFLAG_SIGNED = 0x01
_MAP = mavlink.mavlink_map
_REV = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))
# Per message id: the CRC_EXTRA byte.
_CRC_EXTRA = {mid: bytes([t.crc_extra]) for mid, t in _MAP.items()}


def payload_offset(msgid: int, field: str) -> int:
    """Byte offset of ``field`` in the payload of message ``msgid`` (wire order).

    Computed from pymavlink's definition (its struct format, one item per
    field in wire order), so the router can read a byte without decoding.
    """
    msgtype = _MAP[msgid]
    fmt = msgtype.unpacker.format
    items = re.findall(r"(\d*)([a-zA-Z?])", fmt.lstrip("<>=!@"))
    names = msgtype.ordered_fieldnames
    if len(items) != len(names):
        raise ValueError(f"cannot map the fields of {msgtype.msgname} onto {fmt!r}")
    offset = 0
    for name, (count, code) in zip(names, items, strict=True):
        if name == field:
            return offset
        offset += struct.calcsize("<" + count + code)
    raise KeyError(f"{msgtype.msgname} has no field {field!r}")


def crc_extra(msgid: int) -> bytes | None:
    """The CRC_EXTRA byte of message ``msgid`` (``None`` if our dialect does not know it)."""
    return _CRC_EXTRA.get(msgid)


def x25_crc(data: bytes) -> int:
    """MAVLink's CRC-16/MCRF4XX of ``data``, computed in C."""
    crc = binascii.crc_hqx(data.translate(_REV), 0xFFFF)
    return _REV[crc & 0xFF] << 8 | _REV[crc >> 8]


class Frame:
    """A validated frame: original bytes, header fields, and the message if decoded."""

    __slots__ = ("raw", "msgid", "sysid", "compid", "seq", "msg")

    def __init__(
        self, raw: bytes, msgid: int, sysid: int, compid: int, seq: int, msg: Any | None
    ) -> None:
        self.raw = raw
        self.msgid = msgid
        self.sysid = sysid
        self.compid = compid
        self.seq = seq
        self.msg = msg

    def __repr__(self) -> str:
        name = _MAP[self.msgid].msgname if self.msgid in _MAP else self.msgid
        return f"Frame({name} from {self.sysid}/{self.compid} seq {self.seq}, {len(self.raw)} B)"


def _classify(error: mavlink.MAVError) -> str:
    text = error.message.lower()
    if "crc" in text:
        return "bad_crc"
    if "length" in text:
        return "bad_length"
    if "signature" in text:
        return "bad_signature"
    return "bad_frame"


class MavFramer:
    """Incremental MAVLink 1/2 framer with malformed-data accounting.

    Parameters
    ----------
    datagram
        ``True`` for UDP: every :meth:`feed` is one whole datagram, and bytes
        left over at its end are a truncated frame. ``False`` for a serial
        stream: an incomplete frame waits for the next read.
    malformed
        Counter to add malformed pieces to (shared by the framers of one
        direction); a new one by default.
    decode
        Message ids to decode into pymavlink messages (``Frame.msg``); the
        others are validated only. ``None``: decode every frame.

    Attributes
    ----------
    malformed
        Dropped pieces by reason (``bad_crc``, ``bad_flags``,
        ``unknown_msgid``, ``garbage``, ``truncated``; ``bad_length`` and
        ``bad_frame`` if pymavlink's decoder rejects a frame for that). A corrupt frame whose
        declared length is consistent with what follows counts once; a run of
        garbage between two valid frames counts once.
    dropped_bytes
        Bytes that were not part of any valid frame.
    """

    def __init__(
        self,
        *,
        datagram: bool,
        malformed: Counter[str] | None = None,
        decode: Collection[int] | None = None,
    ) -> None:
        self.datagram = datagram
        self.malformed: Counter[str] = Counter() if malformed is None else malformed
        self.dropped_bytes = 0
        self.decode = None if decode is None else frozenset(decode)
        self._buf = b""
        self._in_run = False
        # Decoder only: never sends, holds no signing key.
        self._mav = mavlink.MAVLink(None)

    def reset(self) -> None:
        """Forget a partial frame (the stream restarted, e.g. a reopened port)."""
        self._buf = b""
        self._in_run = False

    @property
    def malformed_total(self) -> int:
        """Total number of malformed pieces dropped."""
        return sum(self.malformed.values())

    def _drop(self, nbytes: int, reason: str, *, whole_frame: bool) -> None:
        self.dropped_bytes += nbytes
        if whole_frame:
            self.malformed[reason] += 1
            self._in_run = False
        elif not self._in_run:
            self.malformed[reason] += 1
            self._in_run = True

    def feed(self, data: bytes) -> list[Frame]:
        """Consume ``data`` and return the valid frames completed by it."""
        buf = self._buf + data if self._buf else bytes(data)
        size = len(buf)
        frames: list[Frame] = []
        i = 0
        while i < size:
            start = buf[i]
            if start != STX_V2 and start != STX_V1:
                j2 = buf.find(b"\xfd", i)
                j1 = buf.find(b"\xfe", i)
                nxt = min(j for j in (j1, j2, size) if j >= 0)
                self._drop(nxt - i, "garbage", whole_frame=False)
                i = nxt
                continue
            if start == STX_V2:
                if size - i < 3:
                    break
                flags = buf[i + 2]
                if flags & ~_IFLAG_SIGNED:
                    self._drop(1, "bad_flags", whole_frame=False)
                    i += 1
                    continue
                length = 12 + buf[i + 1] + (_SIGNATURE_LEN if flags & _IFLAG_SIGNED else 0)
            else:
                if size - i < 2:
                    break
                length = 8 + buf[i + 1]
            end = i + length
            if end > size:
                break
            frame_or_reason = self._validate(buf[i:end] if i or end != size else buf)
            if isinstance(frame_or_reason, Frame):
                frames.append(frame_or_reason)
                self._in_run = False
                i = end
                continue
            reason = frame_or_reason
            # A frame-sized corrupt piece followed by a start byte (or the end
            # of the data) is one bad frame; otherwise resynchronise byte-wise.
            if end == size or buf[end] in (STX_V2, STX_V1):
                self._drop(length, reason, whole_frame=True)
                i = end
            else:
                self._drop(1, reason, whole_frame=False)
                i += 1
        if self.datagram:
            if i < size:
                self._drop(size - i, "truncated", whole_frame=True)
            self._buf = b""
            self._in_run = False
        else:
            self._buf = buf[i:]
        return frames

    def _validate(self, raw: bytes) -> Frame | str:
        if raw[0] == STX_V2:
            plen = raw[1]
            seq, sysid, compid = raw[4], raw[5], raw[6]
            msgid = raw[7] | raw[8] << 8 | raw[9] << 16
            header = 10
        else:
            plen = raw[1]
            seq, sysid, compid, msgid = raw[2], raw[3], raw[4], raw[5]
            header = 6
        crc_extra = _CRC_EXTRA.get(msgid)
        if crc_extra is None:
            # Without the message definition the CRC cannot be checked.
            return "unknown_msgid"
        decode = self.decode
        if decode is None or msgid in decode:
            try:
                msg = self._mav.decode(bytearray(raw))
            except mavlink.MAVError as exc:
                return _classify(exc)
            return Frame(raw, msgid, sysid, compid, seq, msg)
        crc_end = header + plen
        if x25_crc(raw[1:crc_end] + crc_extra) != raw[crc_end] | raw[crc_end + 1] << 8:
            return "bad_crc"
        return Frame(raw, msgid, sysid, compid, seq, None)
