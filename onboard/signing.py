"""MAVLink 2 message signing at the byte level: sign, verify, replay windows (pure).

The specification (mavlink.io, "Message signing"): a signed MAVLink 2 frame has
bit 0x01 of its incompatibility flags set and 13 bytes appended after the CRC::

    link id (1) | timestamp (6, little-endian) | signature (6)

The timestamp counts 10 microsecond ticks since 2015-01-01 00:00:00 UTC. The
signature is the first 6 bytes of SHA-256 over the 32-byte secret key followed
by the frame itself: header (with the signed flag), payload, CRC, link id and
timestamp. Because the flag is in the header, and the CRC covers the header,
signing a frame that came unsigned changes its CRC: :meth:`FrameSigner.sign`
recomputes it.

Replay protection is per stream, a stream being one (link id, system id,
component id): a frame is accepted only if its timestamp is newer than the last
one accepted on its stream. A refused frame is a *duplicate* if the stream
accepted that very timestamp within the last :data:`LINK_WINDOW_S`, *late* if it
is older than the stream's last but within that window and unseen (reordered on
the way), and *replayed* otherwise: all three are dropped, but WiFi duplicates
and reordering must not look like an attack in the counters.

A stream not seen before is accepted if its timestamp is at most
:data:`NEW_STREAM_WINDOW_S` behind the local clock (the specification's
minute) *and* not older than this process's start minus
:data:`START_GRACE_S`, so frames captured before a restart cannot be replayed
after it. The stream's timestamp is recorded only once the signature checks out:
pymavlink records it before checking, so one forged frame with a timestamp far
in the future would make it refuse the genuine stream from then on.

The local clock (:class:`SigningClock`) starts at the wall clock, runs on the
monotonic clock, and adopts any newer timestamp it verifies, as the
specification asks of systems without a trustworthy clock. It never runs
backwards, so NTP stepping the wall clock back does not stall signing.

Everything here works on ``bytes``, with :mod:`hashlib` and the router's C CRC:
about 5 µs per frame, signing or verifying. No I/O and no clock of its own
(the caller passes one in).
"""

from __future__ import annotations

import hashlib
import hmac
from collections import deque
from collections.abc import Callable
from enum import Enum

from onboard.framing import STX_V1, STX_V2, crc_extra, x25_crc

__all__ = [
    "EPOCH_2015_UNIX",
    "KEY_LEN",
    "LINK_WINDOW_S",
    "NEW_STREAM_WINDOW_S",
    "SIGNATURE_LEN",
    "START_GRACE_S",
    "TICKS_PER_SECOND",
    "FrameSigner",
    "SignatureVerifier",
    "SigningClock",
    "Verdict",
    "is_signed",
    "key_fingerprint",
    "signature_timestamp",
    "unix_to_ticks",
]

#: 2015-01-01 00:00:00 UTC as a Unix time: the signing timestamp's epoch.
EPOCH_2015_UNIX = 1_420_070_400
#: Signing timestamps count 10 µs ticks.
TICKS_PER_SECOND = 100_000
#: How far behind the local clock a stream seen for the first time may be (the spec's minute).
NEW_STREAM_WINDOW_S = 60.0
#: A new stream may not predate the process's start by more than this (replays across restarts).
START_GRACE_S = 1.0
#: How far back a refused timestamp counts as the link's duplicate or reordering, not a replay.
LINK_WINDOW_S = 1.0
_RECENT = 64  # accepted timestamps remembered per stream, to tell duplicates from late frames
KEY_LEN = 32
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01
_MAX_TICKS = (1 << 48) - 1
_HEADER_V2 = 10


class Verdict(Enum):
    """What :meth:`SignatureVerifier.verify` found; the value names the counter."""

    OK = "ok"
    #: MAVLink 1, or MAVLink 2 without the signed flag.
    UNSIGNED = "unsigned"
    #: The signature does not match: another key, or the frame was altered.
    BAD_SIGNATURE = "bad_signature"
    #: A good signature with a timestamp not newer than its stream's (or too old for a new one).
    REPLAYED = "replayed"
    #: A copy of a frame accepted within the link window (the network duplicated it).
    DUPLICATE = "duplicate"
    #: Older than its stream's last frame, within the link window, not seen: reordered.
    LATE = "late"


def unix_to_ticks(unix_s: float) -> int:
    """A Unix time in seconds as a signing timestamp (clamped at the epoch)."""
    return min(_MAX_TICKS, max(0, int((unix_s - EPOCH_2015_UNIX) * TICKS_PER_SECOND)))


def key_fingerprint(key: bytes) -> str:
    """16 hex digits that identify ``key`` without revealing it (compare keys across machines)."""
    return hashlib.sha256(b"twinlift-mavlink-key\x00" + key).hexdigest()[:16]


def is_signed(raw: bytes) -> bool:
    """Whether a frame carries a signature (MAVLink 2 with the signed flag)."""
    return raw[0] == STX_V2 and bool(raw[2] & IFLAG_SIGNED)


def signature_timestamp(raw: bytes) -> int:
    """The timestamp of a signed frame, in ticks."""
    n = len(raw)
    return int.from_bytes(raw[n - 12 : n - 6], "little")


class SigningClock:
    """The local signing timestamp: monotonic, from the wall clock, adopting newer peers.

    Parameters
    ----------
    monotonic
        Monotonic clock in seconds.
    unix_now
        The wall clock (Unix seconds) when the monotonic clock read ``monotonic()``
        at construction: it fixes the offset once.
    """

    def __init__(self, monotonic: Callable[[], float], unix_now: float) -> None:
        self._monotonic = monotonic
        self._offset = unix_to_ticks(unix_now) - int(monotonic() * TICKS_PER_SECOND)
        self._last = 0
        #: The clock's reading at construction: new streams may not predate it (much).
        self.start = self.now()

    def now(self) -> int:
        """The local time in ticks (never less than a timestamp already adopted)."""
        return int(self._monotonic() * TICKS_PER_SECOND) + self._offset

    def next(self) -> int:
        """A timestamp for the next outgoing frame: now, and above every one given before."""
        ts = self.now()
        if ts <= self._last:
            ts = self._last + 1
        self._last = min(ts, _MAX_TICKS)
        return self._last

    def adopt(self, ts: int) -> None:
        """A verified peer is ahead of us: run from its time on (the spec's max rule)."""
        ahead = ts - self.now()
        if ahead > 0:
            self._offset += ahead


class FrameSigner:
    """Signs validated frames for one link: one link id, one key, the shared clock.

    Parameters
    ----------
    key
        The 32-byte secret.
    link_id
        The link id written into every signature (0-255).
    clock
        The local signing clock (shared with the link's verifier).
    resequence
        Give each sender (sysid, compid) its own gap-free sequence on this link.
        The signed hop then carries sequence numbers that measure its own losses:
        MAVSDK numbers its frames once across all its connections (a vehicle sees
        only part of them), and the router withholds a few frames (its own
        failsafe's ACK) -- neither is loss on the hop.

    Notes
    -----
    The frame may be MAVLink 1 (re-framed as MAVLink 2: v1 cannot carry a
    signature), MAVLink 2 unsigned (the flag is set), or already signed (its
    signature is replaced). The header and payload bytes are kept, apart from
    the flag and, with ``resequence``, the sequence number; the CRC is recomputed.
    """

    def __init__(
        self, key: bytes, link_id: int, clock: SigningClock, *, resequence: bool = True
    ) -> None:
        if len(key) != KEY_LEN:
            raise ValueError(f"a signing key has {KEY_LEN} bytes, got {len(key)}")
        if not 0 <= link_id <= 255:
            raise ValueError(f"a link id is 0-255, got {link_id}")
        self.link_id = link_id
        self.clock = clock
        self.resequence = resequence
        self.signed = 0
        # The key's part of SHA-256 is computed once; each frame continues a copy.
        self._keyed = hashlib.sha256(key)
        self._link = bytes((link_id,))
        self._seq: dict[int, int] = {}  # sysid << 8 | compid -> last sequence number sent

    def sign(self, raw: bytes) -> bytes:
        """``raw`` (one validated frame) signed: MAVLink 2 with the signature appended."""
        if raw[0] == STX_V2:
            plen = raw[1]
            header = bytearray(raw[:_HEADER_V2])
            header[2] |= IFLAG_SIGNED
            payload = raw[_HEADER_V2 : _HEADER_V2 + plen]
            msgid = raw[7] | raw[8] << 8 | raw[9] << 16
        elif raw[0] == STX_V1:
            plen = raw[1]
            msgid = raw[5]
            header = bytearray((STX_V2, plen, IFLAG_SIGNED, 0, raw[2], raw[3], raw[4], msgid, 0, 0))
            payload = raw[6 : 6 + plen]
        else:
            raise ValueError("not a MAVLink frame")
        extra = crc_extra(msgid)
        if extra is None:
            raise ValueError(f"message id {msgid} is unknown: its CRC cannot be computed")
        if self.resequence:
            source = header[5] << 8 | header[6]
            seq = (self._seq.get(source, -1) + 1) & 0xFF
            self._seq[source] = seq
            header[4] = seq
        # The CRC covers the header from the length on: the new flag (and sequence) change it.
        crc = x25_crc(bytes(header[1:]) + payload + extra)
        ts = self.clock.next()
        body = b"".join(
            (header, payload, crc.to_bytes(2, "little"), self._link, ts.to_bytes(6, "little"))
        )
        h = self._keyed.copy()
        h.update(body)
        self.signed += 1
        return body + h.digest()[:6]

    def sign_all(self, frames: list[bytes]) -> bytes:
        """Several frames signed, as one datagram."""
        if len(frames) == 1:
            return self.sign(frames[0])
        return b"".join([self.sign(f) for f in frames])


class SignatureVerifier:
    """Checks signatures and replay windows of the frames arriving on one side.

    Parameters
    ----------
    key
        The 32-byte secret.
    clock
        The local signing clock; a verified newer timestamp moves it forward.

    Attributes
    ----------
    streams : dict
        ``(link id, sysid, compid) -> recent accepted timestamps``, the last one
        last. Only frames with a good signature create or move an entry, so the
        table cannot be filled or poisoned without the key.
    """

    def __init__(self, key: bytes, clock: SigningClock) -> None:
        if len(key) != KEY_LEN:
            raise ValueError(f"a signing key has {KEY_LEN} bytes, got {len(key)}")
        self.clock = clock
        self.streams: dict[tuple[int, int, int], deque[int]] = {}
        self._keyed = hashlib.sha256(key)
        self._window = int(NEW_STREAM_WINDOW_S * TICKS_PER_SECOND)
        self._link_window = int(LINK_WINDOW_S * TICKS_PER_SECOND)
        self._oldest_new = clock.start - int(START_GRACE_S * TICKS_PER_SECOND)

    def last_timestamp(self, link_id: int, sysid: int, compid: int) -> int | None:
        """The last timestamp accepted on a stream (``None``: not seen)."""
        recent = self.streams.get((link_id, sysid, compid))
        return recent[-1] if recent else None

    def verify(self, raw: bytes) -> Verdict:
        """Whether ``raw`` (one validated frame) is signed with our key and fresh."""
        if raw[0] != STX_V2 or not raw[2] & IFLAG_SIGNED:
            return Verdict.UNSIGNED
        n = len(raw)
        h = self._keyed.copy()
        h.update(raw[: n - 6])
        if not hmac.compare_digest(h.digest()[:6], raw[n - 6 :]):
            return Verdict.BAD_SIGNATURE
        ts = int.from_bytes(raw[n - 12 : n - 6], "little")
        stream = (raw[n - 13], raw[5], raw[6])
        recent = self.streams.get(stream)
        if recent is None:
            if ts < self._oldest_new or ts + self._window < self.clock.now():
                return Verdict.REPLAYED
            recent = self.streams[stream] = deque(maxlen=_RECENT)
        elif ts <= recent[-1]:
            if recent[-1] - ts > self._link_window:
                return Verdict.REPLAYED
            return Verdict.DUPLICATE if ts in recent else Verdict.LATE
        recent.append(ts)
        self.clock.adopt(ts)
        return Verdict.OK
