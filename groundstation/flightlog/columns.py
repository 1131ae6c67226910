"""Reading only what an analysis needs from a flight log, in bounded memory.

:func:`read_columns` walks the MCAP file's records once, chunk by chunk (each chunk
decompressed, parsed and dropped), and keeps per channel only its log times and the
fields asked for, as packed float64 columns: not the raw bytes, not the decoded
messages. A 1-hour log then takes about what its numbers take (8 bytes each), not the
gigabytes of Python objects :func:`~groundstation.flightlog.reader.read_log` builds for
every message. Channels named in ``whole`` keep their decoded messages (the small
ones: mission events). Fields are dotted paths; a number picks a list item
(``setpoints.0.tilt_deg``).

The result is a :class:`~groundstation.flightlog.reader.FlightLog` whose
:class:`~groundstation.flightlog.reader.TopicLog` answer ``field`` from the columns.
A file this fast path cannot read whole (truncated, damaged, a compression it does not
know) raises :class:`ColumnsUnavailableError`: callers fall back to ``read_log``, which
recovers what it can.
"""

from __future__ import annotations

import gc
import json
import os
import struct
from array import array
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.flightlog import schema as logschema
from groundstation.flightlog.reader import MCAP_MAGIC, FlightLog, TopicLog

__all__ = ["ColumnsUnavailableError", "read_columns"]

_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x03, 0x04, 0x05, 0x06
_OP_METADATA, _OP_FOOTER, _OP_DATA_END = 0x0C, 0x02, 0x0F
_U8_U64 = struct.Struct("<BQ")
_MSG_HEAD = struct.Struct("<HIQQ")
#: Messages of one channel whose values are turned into a column block at once: bounds the
#: Python objects held (a recorder's chunk holds tens of thousands of messages).
_BLOCK = 1024


try:  # orjson parses several times faster; the standard library's json does the same job
    from orjson import loads as _orjson_loads

    def _loads(data: bytes | memoryview) -> Any:
        return _orjson_loads(data)
except ImportError:  # pragma: no cover - without the optional speed-up

    def _loads(data: bytes | memoryview) -> Any:
        return json.loads(bytes(data))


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


class _Channel:
    __slots__ = (
        "topic",
        "schema_id",
        "metadata",
        "times",
        "fields",
        "parts",
        "widths",
        "whole",
        "leading",
        "batch",
    )

    def __init__(
        self, topic: str, schema_id: int, metadata: dict[str, str], fields: Sequence[str]
    ) -> None:
        self.topic = topic
        self.schema_id = schema_id
        self.metadata = metadata
        self.times = array("q")
        self.fields = [(f, f.split(".")) for f in fields]
        #: Per field, one ``(rows, width)`` float64 block per decoded batch (a chunk).
        self.parts: dict[str, list[np.ndarray]] = {f: [] for f in fields}
        self.widths: dict[str, int] = {}
        #: Rows before the first with a value (their width is the first value's).
        self.leading: dict[str, int] = {}
        self.whole: list[dict[str, Any]] | None = None
        #: Per field, the values of the messages read since the last chunk ended.
        self.batch: list[list[Any]] = [[] for _ in fields]

    def add(self, name: str, values: list[Any]) -> None:
        """One batch of a field's values (one per message) as a block of rows."""
        n = len(values)
        width = self.widths.get(name)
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
            rows = [_flat(v) for v in values]
            if width is None:
                width = next((len(r) for r in rows if r), None)
                if width is None:
                    self.leading[name] = self.leading.get(name, 0) + n
                    return
            a = np.full((n, width), np.nan)
            for i, r in enumerate(rows):
                if r is not None and len(r) == width:
                    a[i] = r
        if name not in self.widths:
            self.widths[name] = a.shape[1]
            lead = self.leading.pop(name, 0)
            if lead:
                self.parts[name].append(np.full((lead, a.shape[1]), np.nan))
        self.parts[name].append(a)

    def column(self, name: str) -> np.ndarray:
        """The field's rows: ``(N,)`` for one number per message, else ``(N, width)``."""
        width = self.widths.get(name)
        if width is None:
            return np.full(self.leading.get(name, 0), np.nan)
        blocks = self.parts[name]
        a = np.concatenate(blocks) if len(blocks) > 1 else blocks[0]
        self.parts[name] = []
        return a if width > 1 else a[:, 0]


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


class _Reader:
    def __init__(self, fields: Mapping[str, Sequence[str]], whole: Sequence[str]) -> None:
        self.want = fields
        self.whole = set(whole)
        self.schemas: dict[int, str] = {}
        self.channels: dict[int, _Channel] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.decode_errors = 0

    def file(self, f: Any) -> bool:
        """Read the file's records in order, one at a time; True once the footer was read.

        Only one chunk (about a megabyte) is in memory at a time.
        """
        size = os.fstat(f.fileno()).st_size
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise ColumnsUnavailableError("no MCAP magic")
        f.seek(size - len(MCAP_MAGIC))
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise ColumnsUnavailableError("no MCAP magic at the end (truncated)")
        f.seek(len(MCAP_MAGIC))
        keep = (_OP_CHUNK, _OP_CHANNEL, _OP_SCHEMA, _OP_METADATA, _OP_MESSAGE)
        while True:
            head = f.read(9)
            if len(head) < 9:
                return False
            op, length = _U8_U64.unpack(head)
            if op == _OP_FOOTER:
                return True
            if op == _OP_DATA_END:
                # The summary repeats schemas and channels: nothing more to read.
                return True
            if op not in keep:
                f.seek(length, os.SEEK_CUR)
                continue
            body = f.read(length)
            if len(body) < length:
                raise ColumnsUnavailableError("record runs past the end (truncated file)")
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
            elif op == _OP_CHUNK and top:
                self.chunk(buf, body)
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
        ch = _Channel(topic, sid, meta, self.want.get(topic, ()))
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

    def chunk(self, buf: bytes | memoryview, at: int) -> None:
        _start, _end, size, _crc = struct.unpack_from("<QQQI", buf, at)
        compression, p = _string(buf, at + 28)
        (n,) = struct.unpack_from("<Q", buf, p)
        data = buf[p + 8 : p + 8 + n]
        if compression == "zstd":
            import zstandard

            raw: bytes | memoryview = zstandard.ZstdDecompressor().decompress(
                bytes(data), max_output_size=size
            )
        elif compression == "lz4":
            import lz4.frame

            raw = lz4.frame.decompress(bytes(data))
        elif compression == "":
            raw = data
        else:
            raise ColumnsUnavailableError(f"unknown chunk compression {compression!r}")
        self.records(raw, 0, len(raw), top=False)
        self.decode_batches()


def _topic_log(ch: _Channel, schema: str) -> TopicLog:
    t = np.frombuffer(ch.times, dtype=np.int64) if len(ch.times) else np.zeros(0, np.int64)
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
