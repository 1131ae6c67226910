"""Reading only what an analysis needs from a flight log, in bounded memory.

:func:`read_columns` walks the MCAP file's records once, chunk by chunk (each chunk
decompressed, parsed and dropped), and keeps per channel only its log times and the
fields asked for, as packed float64 columns: not the raw bytes, not the decoded
messages. A chunk's messages are found by the message indexes that follow it (numpy
over the offsets, checked against the records' bytes; a chunk without them, or whose
indexes do not describe it, is walked record by record), and of a block of one
channel's messages only the asked-for top-level fields are decoded
(:func:`~groundstation.flightlog.jsonscan.top_level_values`; a block it cannot read so
simply is decoded whole, message by message). The columns are allocated once, at the
message counts of the summary's statistics. A 1-hour log then takes about what its
numbers take (8 bytes each), not the gigabytes of Python objects
:func:`~groundstation.flightlog.reader.read_log` builds for every message. Channels
named in ``whole`` keep their decoded messages (the small ones: mission events).
Fields are dotted paths; a number picks a list item (``setpoints.0.tilt_deg``).

The result is a :class:`~groundstation.flightlog.reader.FlightLog` whose
:class:`~groundstation.flightlog.reader.TopicLog` answer ``field`` from the columns.
A file this fast path cannot read whole (truncated, damaged, a compression it does not
know) raises :class:`ColumnsUnavailableError`: callers fall back to ``read_log``, which
recovers what it can.
"""

from __future__ import annotations

import ctypes
import gc
import os
import struct
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.flightlog import schema as logschema
from groundstation.flightlog.jsonscan import loads as _loads
from groundstation.flightlog.jsonscan import top_level_values
from groundstation.flightlog.reader import MCAP_MAGIC, FlightLog, TopicLog

__all__ = ["ColumnsUnavailableError", "read_columns"]

_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x03, 0x04, 0x05, 0x06
_OP_MESSAGE_INDEX, _OP_STATISTICS, _OP_METADATA = 0x07, 0x0B, 0x0C
_OP_FOOTER, _OP_DATA_END = 0x02, 0x0F
#: A footer record: opcode, length, summary start, summary offset start, CRC.
_FOOTER = struct.Struct("<BQQQI")
#: Statistics before its channel message counts: message, schema, channel, attachment,
#: metadata and chunk counts, first and last message times.
_STATS_HEAD = struct.Struct("<QHIIIIQQ")
#: The largest summary read for its message counts (a damaged footer may point anywhere).
_MAX_SUMMARY = 64 * 1024 * 1024
_U8_U64 = struct.Struct("<BQ")
_MSG_HEAD = struct.Struct("<HIQQ")
#: A message record's bytes before its data: opcode, length, channel, sequence, two times.
_MSG_DATA_AT = 9 + _MSG_HEAD.size
#: Messages of one channel whose values are turned into a column block at once: bounds the
#: Python objects held (a recorder's chunk holds tens of thousands of messages).
_BLOCK = 1024


def _try_loads(data: memoryview) -> Any:
    """The decoded message, None when it is not JSON."""
    try:
        return _loads(data)
    except (ValueError, UnicodeDecodeError):
        return None


class ColumnsUnavailableError(Exception):
    """The file cannot be read by the fast path (the caller falls back to ``read_log``)."""


def _string(buf: bytes | memoryview, at: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, at)
    at += 4
    return bytes(buf[at : at + n]).decode(), at + n


def _string_map(buf: bytes | memoryview, at: int) -> tuple[dict[str, str], int]:
    (n,) = struct.unpack_from("<I", buf, at)
    at += 4
    end = at + n
    out: dict[str, str] = {}
    while at < end:
        k, at = _string(buf, at)
        v, at = _string(buf, at)
        out[k] = v
    return out, at


class _Rows:
    """Blocks of rows appended into one array, allocated at the rows expected.

    The summary's message counts size it exactly: no block list to concatenate at the end
    (twice the column at once) and no freed blocks left as holes in the heap.
    """

    __slots__ = ("data", "n")

    def __init__(self, width: int, expected: int, dtype: type = np.float64) -> None:
        """``width`` 0: one value per row (a 1-D array)."""
        self.data: np.ndarray = np.empty((expected, width) if width else expected, dtype)
        self.n = 0

    def __len__(self) -> int:
        return self.n

    def extend(self, block: np.ndarray) -> None:
        need = self.n + len(block)
        if need > len(self.data):  # more rows than counted (no summary): grow by half
            size = max(need, len(self.data) * 3 // 2 + _BLOCK)
            grown = np.empty((size, *self.data.shape[1:]), self.data.dtype)
            grown[: self.n] = self.data[: self.n]
            self.data = grown
        self.data[self.n : need] = block
        self.n = need

    def append(self, value: int) -> None:
        """One row (messages outside chunks, a chunk without indexes)."""
        if self.n == len(self.data):
            self.extend(np.array([value], self.data.dtype))
        else:
            self.data[self.n] = value
            self.n += 1

    def array(self) -> np.ndarray:
        return self.data[: self.n]


class _Channel:
    __slots__ = (
        "topic",
        "schema_id",
        "metadata",
        "times",
        "fields",
        "rows",
        "expected",
        "whole",
        "leading",
        "batch",
    )

    def __init__(
        self,
        topic: str,
        schema_id: int,
        metadata: dict[str, str],
        fields: Sequence[str],
        expected: int = 0,
    ) -> None:
        self.topic = topic
        self.schema_id = schema_id
        self.metadata = metadata
        self.times = _Rows(0, expected, np.int64)
        self.fields = [(f, f.split(".")) for f in fields]
        #: Per field, its rows so far (from its first value on: the width is the first's).
        self.rows: dict[str, _Rows] = {}
        #: Messages the summary counts for the channel (0: unknown).
        self.expected = expected
        #: Rows before the first with a value (their width is the first value's).
        self.leading: dict[str, int] = {}
        self.whole: list[dict[str, Any]] | None = None
        #: Per field, the values of the messages read since the last chunk ended.
        self.batch: list[list[Any]] = [[] for _ in fields]

    def add(self, name: str, values: list[Any]) -> None:
        """One batch of a field's values (one per message) as a block of rows."""
        n = len(values)
        rows = self.rows.get(name)
        width = rows.data.shape[1] if rows is not None else None
        if width is None and all(v is None for v in values):
            # (numpy would read them as NaN of width 1; the width is the first value's)
            self.leading[name] = self.leading.get(name, 0) + n
            return
        try:
            a = np.array(values, dtype=np.float64)
            a = a.reshape(n, -1) if n else a.reshape(0, width or 1)
            ok = a.shape[1] == width if width is not None else a.shape[1] > 0
        except (TypeError, ValueError):
            ok = False
        if not ok:
            flat = [_flat(v) for v in values]
            if width is None:
                width = next((len(r) for r in flat if r), None)
                if width is None:
                    self.leading[name] = self.leading.get(name, 0) + n
                    return
            a = np.full((n, width), np.nan)
            for i, r in enumerate(flat):
                if r is not None and len(r) == width:
                    a[i] = r
        if rows is None:
            rows = self.rows[name] = _Rows(a.shape[1], self.expected)
            lead = self.leading.pop(name, 0)
            if lead:
                rows.extend(np.full((lead, a.shape[1]), np.nan))
        rows.extend(a)

    def column(self, name: str) -> np.ndarray:
        """The field's rows: ``(N,)`` for one number per message, else ``(N, width)``."""
        rows = self.rows.get(name)
        if rows is None:
            return np.full(self.leading.get(name, 0), np.nan)
        a = rows.array()
        return a if a.shape[1] > 1 else a[:, 0]


def _value(msg: Any, parts: list[str]) -> Any:
    v = msg
    for p in parts:
        if isinstance(v, dict):
            v = v.get(p)
        elif isinstance(v, list) and p.isdigit() and int(p) < len(v):
            v = v[int(p)]
        else:
            return None
    return v


def _flat(v: Any) -> list[float] | None:
    if isinstance(v, int | float) and not isinstance(v, bool):
        return [float(v)]
    if isinstance(v, list):
        out: list[float] = []
        for x in v:
            f = _flat(x)
            if f is None:
                return None
            out += f
        return out
    return None


def _message_counts(f: Any, size: int) -> dict[int, int]:
    """Messages per channel from the summary's statistics record ({} without one).

    They size the columns before the first message is read (:class:`_Rows`).
    """
    at = size - len(MCAP_MAGIC) - _FOOTER.size
    if at < len(MCAP_MAGIC):
        return {}
    f.seek(at)
    op, _length, start, _offsets, _crc = _FOOTER.unpack(f.read(_FOOTER.size))
    if op != _OP_FOOTER or not len(MCAP_MAGIC) <= start < at or at - start > _MAX_SUMMARY:
        return {}
    f.seek(start)
    summary = f.read(at - start)
    p = 0
    while p + 9 <= len(summary):
        op, length = _U8_U64.unpack_from(summary, p)
        body, p = p + 9, p + 9 + length
        if op == _OP_STATISTICS and p <= len(summary):
            (n,) = struct.unpack_from("<I", summary, body + _STATS_HEAD.size)
            pairs = struct.iter_unpack("<HQ", summary[body + _STATS_HEAD.size + 4 :][:n])
            return dict(pairs)
    return {}


def _gather(u8: np.ndarray, at: np.ndarray, width: int) -> np.ndarray:
    """The little-endian unsigned integers of ``width`` bytes at each offset ``at`` of ``u8``."""
    b = u8[at[:, None] + np.arange(width)]
    return b.view(f"<u{width}").ravel()


class _Indexed:
    """A chunk's message records located by its message indexes, checked against the bytes.

    ``off``, ``cid``, ``ends``, ``times``: per message in file order (offset of its record,
    channel, end of its data, log time as the record gives it); ``gaps``: the byte ranges
    between them (schema and channel records).
    """

    __slots__ = ("off", "cid", "ends", "times", "gaps")

    def __init__(
        self, off: np.ndarray, cid: np.ndarray, ends: np.ndarray, times: np.ndarray, size: int
    ) -> None:
        self.off, self.cid, self.ends, self.times = off, cid, ends, times
        starts, stops = np.concatenate([[0], ends]), np.concatenate([off, [size]])
        at = np.flatnonzero(starts != stops)
        self.gaps = list(zip(starts[at].tolist(), stops[at].tolist(), strict=True))

    @classmethod
    def of(cls, raw: bytes, indexes: list[bytes]) -> _Indexed | None:
        """The chunk's messages by its indexes; None when they do not describe ``raw`` exactly
        (the caller walks its records one by one)."""
        offs, cids = [], []
        for body in indexes:
            cid, n = struct.unpack_from("<HI", body, 0)
            if n % 16 or 6 + n > len(body):
                return None
            pairs = np.frombuffer(body, dtype="<u8", count=n // 8, offset=6).reshape(-1, 2)
            offs.append(pairs[:, 1])
            cids.append(np.full(len(pairs), cid, np.int64))
        if not offs:
            return None
        size = len(raw)
        off_u = np.concatenate(offs)
        if not len(off_u) or int(off_u.max()) > size - _MSG_DATA_AT:
            return None
        off = off_u.astype(np.int64)
        order = np.argsort(off, kind="stable")  # file order (the index is by log time)
        off, cid = off[order], np.concatenate(cids)[order]
        u8 = np.frombuffer(raw, np.uint8)
        length = _gather(u8, off + 1, 8)
        if np.any(u8[off] != _OP_MESSAGE) or np.any(length > size) or np.any(length < 22):
            return None
        ends = off + 9 + length.astype(np.int64)
        if ends[-1] > size or np.any(ends[:-1] > off[1:]):
            return None
        if np.any(_gather(u8, off + 9, 2) != cid):
            return None
        times = _gather(u8, off + 15, 8).astype(np.int64)
        found = cls(off, cid, ends, times, size)
        for a, b in found.gaps:
            while a < b:  # only other records there: a message the index misses means walk all
                if a + 9 > b:
                    return None
                op, n = _U8_U64.unpack_from(raw, a)
                if op == _OP_MESSAGE:
                    return None
                a += 9 + n
            if a != b:
                return None
        return found


def _pick(
    levels: dict[tuple[str, ...], list[Any]], fields: list[tuple[str, list[str]]]
) -> list[list[Any]]:
    """Per field, its value in each message (as :func:`_value`), one level at a time.

    ``levels`` holds the values known per path prefix: ``{(): messages}``, or the top-level
    fields' values (:func:`~groundstation.flightlog.jsonscan.top_level_values`). A path's
    prefixes are shared (``setpoints.0`` once for ``setpoints.0.tilt_deg`` and
    ``setpoints.0.thrust_normalised``), each level one comprehension: the per-message cost.
    """
    levels = dict(levels)
    out = []
    for _name, parts in fields:
        for k in range(1, len(parts) + 1):
            key = tuple(parts[:k])
            if key in levels:
                continue
            up, p = levels[key[:-1]], parts[k - 1]
            if p.isdigit():
                i = int(p)
                levels[key] = [
                    v.get(p)
                    if type(v) is dict
                    else (v[i] if type(v) is list and i < len(v) else None)
                    for v in up
                ]
            else:
                levels[key] = [v.get(p) if type(v) is dict else None for v in up]
        out.append(levels[tuple(parts)])
    return out


class _Reader:
    def __init__(self, fields: Mapping[str, Sequence[str]], whole: Sequence[str]) -> None:
        self.want = fields
        self.whole = set(whole)
        self.schemas: dict[int, str] = {}
        self.channels: dict[int, _Channel] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.decode_errors = 0
        self.counts: dict[int, int] = {}

    def file(self, f: Any) -> bool:
        """Read the file's records in order, one at a time; True once the footer was read.

        Only one chunk is in memory at a time (a second of flight from the recorder).
        """
        size = os.fstat(f.fileno()).st_size
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise ColumnsUnavailableError("no MCAP magic")
        f.seek(size - len(MCAP_MAGIC))
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise ColumnsUnavailableError("no MCAP magic at the end (truncated)")
        try:
            self.counts = _message_counts(f, size)
        except struct.error:  # a damaged summary: the columns grow as they are read
            self.counts = {}
        f.seek(len(MCAP_MAGIC))
        keep = (_OP_CHUNK, _OP_CHANNEL, _OP_SCHEMA, _OP_METADATA, _OP_MESSAGE, _OP_MESSAGE_INDEX)
        # A chunk waits for the message indexes that follow it (they locate its messages).
        pending: tuple[bytes, list[bytes]] | None = None
        while True:
            head = f.read(9)
            if len(head) < 9:
                return False
            op, length = _U8_U64.unpack(head)
            if op != _OP_MESSAGE_INDEX and pending is not None:
                self.chunk_messages(*pending)
                pending = None
            if op == _OP_FOOTER:
                return True
            if op == _OP_DATA_END:
                # The summary repeats schemas and channels: nothing more to read.
                return True
            if op not in keep or (op == _OP_MESSAGE_INDEX and pending is None):
                f.seek(length, os.SEEK_CUR)
                continue
            body = f.read(length)
            if len(body) < length:
                raise ColumnsUnavailableError("record runs past the end (truncated file)")
            if op == _OP_CHUNK:
                pending = (self.chunk(body), [])
            elif op == _OP_MESSAGE_INDEX:
                pending[1].append(body)  # type: ignore[index]
            else:
                self.records(head + body, 0, 9 + length, top=True)

    def records(self, buf: bytes | memoryview, at: int, end: int, top: bool) -> bool:
        """Parse the records in ``buf[at:end]``; True once the footer was read."""
        while at < end:
            op, length = _U8_U64.unpack_from(buf, at)
            at += 9
            body = at
            at += length
            if at > end:
                raise ColumnsUnavailableError("record runs past the end (truncated file)")
            if op == _OP_MESSAGE:
                self.message(buf, body, at)
            elif op == _OP_CHANNEL:
                self.channel(buf, body)
            elif op == _OP_SCHEMA:
                (sid,) = struct.unpack_from("<H", buf, body)
                self.schemas[sid], _ = _string(buf, body + 2)
            elif op == _OP_METADATA and top:
                name, p = _string(buf, body)
                self.metadata[name], _ = _string_map(buf, p)
            elif op == _OP_FOOTER and top:
                return True
        return False

    def channel(self, buf: bytes | memoryview, at: int) -> None:
        cid, sid = struct.unpack_from("<HH", buf, at)
        if cid in self.channels:
            return
        topic, p = _string(buf, at + 4)
        encoding, p = _string(buf, p)
        if encoding != logschema.MESSAGE_ENCODING:
            return  # Foxglove's protobuf channels: derived, for viewers (as read_log)
        meta, _ = _string_map(buf, p)
        ch = _Channel(topic, sid, meta, self.want.get(topic, ()), self.counts.get(cid, 0))
        if topic in self.whole:
            ch.whole = []
        self.channels[cid] = ch

    def message(self, buf: bytes | memoryview, at: int, end: int) -> None:
        cid, _seq, log_time, _pub = _MSG_HEAD.unpack_from(buf, at)
        ch = self.channels.get(cid)
        if ch is None:
            return
        if not ch.fields and ch.whole is None:
            ch.times.append(log_time)
            return
        try:
            msg = _loads(buf[at + 22 : end])
        except (ValueError, UnicodeDecodeError):
            self.decode_errors += 1
            return
        if type(msg) is not dict:
            self.decode_errors += 1
            return
        ch.times.append(log_time)
        if ch.whole is not None:
            ch.whole.append(msg)
        # Only the values are kept (a block's worth), not the message.
        for (name, parts), values in zip(ch.fields, ch.batch, strict=True):
            values.append(msg.get(name) if len(parts) == 1 else _value(msg, parts))
        if ch.batch and len(ch.batch[0]) >= _BLOCK:
            self.decode_channel(ch)

    def decode_batches(self) -> None:
        """Turn the values collected since the last call (one chunk's) into column blocks."""
        for ch in self.channels.values():
            self.decode_channel(ch)

    @staticmethod
    def decode_channel(ch: _Channel) -> None:
        if not ch.batch or not ch.batch[0]:
            return
        for (name, _parts), values in zip(ch.fields, ch.batch, strict=True):
            ch.add(name, values)
        ch.batch = [[] for _ in ch.fields]

    @staticmethod
    def chunk(body: bytes) -> bytes:
        """A chunk record's records, decompressed."""
        _start, _end, size, _crc = struct.unpack_from("<QQQI", body, 0)
        compression, p = _string(body, 28)
        (n,) = struct.unpack_from("<Q", body, p)
        data = body[p + 8 : p + 8 + n]
        if compression == "zstd":
            import zstandard

            return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        if compression == "lz4":
            import lz4.frame

            return bytes(lz4.frame.decompress(data))
        if compression == "":
            return data
        raise ColumnsUnavailableError(f"unknown chunk compression {compression!r}")

    def chunk_messages(self, raw: bytes, indexes: list[bytes]) -> None:
        """A chunk's records: by its message indexes, else one by one."""
        found = _Indexed.of(raw, indexes)
        if found is None:
            self.records(raw, 0, len(raw), top=False)
        else:
            for a, b in found.gaps:  # schemas and channels before their messages
                self.records(raw, a, b, top=False)
            view = memoryview(raw)
            for cid in np.unique(found.cid).tolist():
                ch = self.channels.get(cid)
                if ch is not None:
                    sel = np.flatnonzero(found.cid == cid)
                    self.indexed(ch, view, found.off[sel], found.ends[sel], found.times[sel])
        self.decode_batches()

    def indexed(
        self, ch: _Channel, view: memoryview, off: np.ndarray, ends: np.ndarray, times: np.ndarray
    ) -> None:
        """One channel's messages of a chunk (their records' offsets, ends and log times)."""
        if not ch.fields and ch.whole is None:
            ch.times.extend(times)
            return
        starts = (off + _MSG_DATA_AT).tolist()
        stops = ends.tolist()
        tops = list(dict.fromkeys(parts[0] for _name, parts in ch.fields))
        for i in range(0, len(starts), _BLOCK):
            part = slice(i, i + _BLOCK)
            slices = [view[a:b] for a, b in zip(starts[part], stops[part], strict=True)]
            t = times[part]
            found = None
            if ch.whole is None:  # only some fields: located, the rest never decoded
                sizes = np.fromiter(map(len, slices), np.int64, len(slices))
                at = np.concatenate([[0], np.cumsum(sizes[:-1])])
                found = top_level_values(b"".join(slices), at, tops)
            if found is not None:
                levels: dict[tuple[str, ...], list[Any]] = {(k,): v for k, v in found.items()}
            else:
                msgs, keep = self.decode(slices)
                if keep is not None:
                    t = t[keep]
                levels = {(): msgs}
            ch.times.extend(t)
            if ch.whole is not None:
                ch.whole.extend(levels[()])
            for (name, _parts), values in zip(ch.fields, _pick(levels, ch.fields), strict=True):
                if values:
                    ch.add(name, values)

    def decode(self, slices: list[memoryview]) -> tuple[list[Any], np.ndarray | None]:
        """The messages that are JSON objects, and which they are (None: all); the others
        are counted as decode errors."""
        try:
            msgs = [_loads(m) for m in slices]
        except (ValueError, UnicodeDecodeError):  # a bad one: each alone, it is skipped
            msgs = [_try_loads(m) for m in slices]
        if all(type(m) is dict for m in msgs):
            return msgs, None
        keep = np.array([type(m) is dict for m in msgs], dtype=bool)
        self.decode_errors += int(len(msgs) - keep.sum())
        return [m for m in msgs if type(m) is dict], keep


def _topic_log(ch: _Channel, schema: str) -> TopicLog:
    t = ch.times.array()
    order = np.argsort(t, kind="stable")
    sorted_ = bool(np.all(order == np.arange(len(t))))
    columns: dict[str, np.ndarray] = {}
    for name, _parts in ch.fields:
        a = ch.column(name)
        if len(a) != len(t):
            a = np.full(len(t), np.nan)
        columns[name] = a if sorted_ else a[order]
    messages = ch.whole or []
    if not sorted_ and messages:
        messages = [messages[i] for i in order]
    return TopicLog(
        topic=ch.topic,
        schema_name=schema,
        channel_metadata=ch.metadata,
        log_time_ns=t if sorted_ else t[order],
        messages=messages,
        columns=columns,
    )


def _release_freed_heap() -> None:
    """Give the heap's free pages back to the system (glibc's ``malloc_trim``).

    The read's transient buffers (chunks, blocks, their scans) leave some 20 MB of freed
    heap behind on a 1-hour log, resident until the process ends, under what the tables
    then compute; elsewhere (no glibc) nothing is done.
    """
    try:
        trim = ctypes.CDLL(None).malloc_trim
    except (OSError, AttributeError):  # pragma: no cover - not glibc
        return
    trim(0)


def read_columns(
    path: str | os.PathLike[str],
    fields: Mapping[str, Sequence[str]],
    whole: Sequence[str] = (logschema.MISSION_EVENT_TOPIC,),
) -> FlightLog:
    """The log at ``path`` with only ``fields`` per topic (and ``whole`` topics' messages).

    Every other channel keeps its log times (counts and rates). Raises
    :class:`ColumnsUnavailableError` for a file it cannot read whole (truncated, damaged).
    """
    path = Path(path)
    r = _Reader(fields, whole)
    # The messages decoded here are dropped a chunk later and hold no cycles: the cyclic
    # collector's passes over them would cost more than the whole parse.
    gc_was_on = gc.isenabled()
    gc.disable()
    try:
        with open(path, "rb") as f:
            footer = r.file(f)
    except ColumnsUnavailableError:
        raise
    except Exception as e:  # OSError, struct.error, a corrupt chunk (zstd, lz4)...
        raise ColumnsUnavailableError(f"{type(e).__name__}: {e}") from e
    finally:
        if gc_was_on:
            gc.enable()
    if not footer:
        raise ColumnsUnavailableError("no footer")
    r.decode_batches()  # messages outside chunks
    _release_freed_heap()
    topics = {
        ch.topic: _topic_log(ch, r.schemas.get(ch.schema_id, "")) for ch in r.channels.values()
    }
    info = r.metadata.get(logschema.METADATA_NAME, {})
    try:
        start_ns = int(info["start_time_ns"])
    except (KeyError, ValueError):
        firsts = [int(t.log_time_ns[0]) for t in topics.values() if len(t)]
        start_ns = min(firsts) if firsts else 0
    note = (
        f"{r.decode_errors} messages could not be decoded as JSON objects and were skipped"
        if r.decode_errors
        else None
    )
    return FlightLog(path, True, note, r.metadata, topics, start_ns, r.decode_errors)
