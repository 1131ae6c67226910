"""Reading flight logs back, also truncated and damaged ones.

:func:`read_log` returns a :class:`FlightLog`: every channel as a :class:`TopicLog`
(log times, decoded JSON messages, sequence numbers) and the metadata records.
It first uses MCAP's seeking reader (summary and indexes at the end of the file,
chunk CRCs checked); when the summary is missing (a killed writer) or unreadable,
it reads the file sequentially as far as it goes and says what was lost in
:attr:`FlightLog.note`::

    log truncated after t=12.30 s: summary missing, 1234 messages recovered

A file that is not MCAP at all is a :class:`~groundstation.flightlog.errors.NotMcapError`.
:func:`channel_rates` and :func:`check_channel_rates` compare each channel's rate
with the catalogue's (:mod:`groundstation.flightlog.schema`).
"""

from __future__ import annotations

import io
import json
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from groundstation.flightlog import schema as logschema
from groundstation.flightlog.errors import LogReadError, NotMcapError

__all__ = [
    "MCAP_MAGIC",
    "TopicLog",
    "FlightLog",
    "read_log",
    "channel_rates",
    "check_channel_rates",
    "iter_messages",
]

MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass
class TopicLog:
    """Messages of one channel, in log-time order.

    Attributes
    ----------
    log_time_ns
        ``int64`` array, one entry per message.
    messages
        Decoded JSON messages.
    """

    topic: str
    schema_name: str = ""
    channel_metadata: dict[str, str] = field(default_factory=dict)
    log_time_ns: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    messages: list[dict[str, Any]] = field(default_factory=list)
    sequence: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    #: Fields read as packed columns (:func:`~groundstation.flightlog.columns.read_columns`),
    #: one row per message: what :meth:`field` answers from when ``messages`` are not kept.
    columns: dict[str, NDArray[np.float64]] = field(default_factory=dict)

    def __len__(self) -> int:
        return max(len(self.messages), len(self.log_time_ns))

    def times(self, t0_ns: int) -> NDArray[np.float64]:
        """Log times in seconds after ``t0_ns``."""
        return (self.log_time_ns - t0_ns).astype(np.float64) * 1e-9

    def field(self, key: str) -> NDArray[np.float64]:
        """One field of every message as a float array.

        ``(N,)`` for a scalar field, ``(N, k)`` for a vector (nested lists are
        flattened row-major). Missing fields, ``null`` and rows whose size
        differs from the first one become NaN. ``key`` may be dotted
        (``input_ages.swing``; a number picks a list item: ``setpoints.0.tilt_deg``).
        """
        if key in self.columns:
            return self.columns[key]
        parts = key.split(".")
        values: list[Any] = []
        for msg in self.messages:
            value: Any = msg
            for part in parts:
                if isinstance(value, list) and part.isdigit():
                    value = value[int(part)] if int(part) < len(value) else None
                else:
                    value = value.get(part) if isinstance(value, dict) else None
            values.append(value)
        rows: list[NDArray[np.float64] | None] = []
        for value in values:
            try:
                rows.append(None if value is None else np.asarray(value, dtype=float).ravel())
            except (TypeError, ValueError):
                rows.append(None)
        first = next((i for i, r in enumerate(rows) if r is not None), None)
        if first is None:
            return np.full(len(rows), np.nan)
        width = rows[first].size  # type: ignore[union-attr]
        out = np.full((len(rows), width), np.nan)
        for i, r in enumerate(rows):
            if r is not None and r.size == width:
                out[i] = r
        return out if isinstance(values[first], list | tuple) else out[:, 0]


@dataclass
class FlightLog:
    """A flight log read back.

    Attributes
    ----------
    path
        The file.
    complete
        The file was closed properly (summary present and readable).
    note
        What was lost or skipped when not complete (``None`` otherwise).
    metadata
        Metadata records by name (``twinlift``, ``twinlift.end``).
    topics
        :class:`TopicLog` per topic that has a channel.
    start_ns
        Time zero of the log: the recorder's start time, else the first message.
    """

    path: Path
    complete: bool
    note: str | None
    metadata: dict[str, dict[str, str]]
    topics: dict[str, TopicLog]
    start_ns: int
    decode_errors: int = 0

    def topic(self, name: str) -> TopicLog:
        """The channel ``name`` (empty if the log has none)."""
        return self.topics.get(name) or TopicLog(name)

    def has(self, name: str) -> bool:
        """Whether ``name`` has at least one message."""
        return len(self.topic(name)) > 0

    @property
    def message_count(self) -> int:
        """Messages recovered, all channels."""
        return sum(len(t) for t in self.topics.values())

    @property
    def end_ns(self) -> int:
        """Log time of the last message (``start_ns`` if none)."""
        ends = [int(t.log_time_ns[-1]) for t in self.topics.values() if len(t)]
        return max(ends) if ends else self.start_ns

    @property
    def info(self) -> dict[str, str]:
        """The ``twinlift`` metadata record (empty if missing)."""
        return self.metadata.get(logschema.METADATA_NAME, {})

    def summary_dict(self) -> dict[str, Any]:
        """A JSON-able description of the log (for ``replay --json``)."""
        return {
            "path": str(self.path),
            "complete": self.complete,
            "note": self.note,
            "messages": self.message_count,
            "duration_s": (self.end_ns - self.start_ns) * 1e-9,
            "mission": self.info.get("mission_name"),
            "controller": self.info.get("controller"),
            "decode_errors": self.decode_errors,
        }


class _Collector:
    """Accumulates channels, messages and metadata from either reader."""

    def __init__(self) -> None:
        self.schemas: dict[int, Any] = {}
        self.channels: dict[int, Any] = {}
        self.raw: dict[int, tuple[list[int], list[bytes], list[int]]] = {}
        self.metadata: dict[str, dict[str, str]] = {}

    def message(self, channel_id: int, log_time: int, data: bytes, sequence: int) -> None:
        times, datas, seqs = self.raw.setdefault(channel_id, ([], [], []))
        times.append(log_time)
        datas.append(data)
        seqs.append(sequence)

    @property
    def count(self) -> int:
        return sum(len(v[0]) for v in self.raw.values())

    def build(self, path: Path, complete: bool, note: str | None) -> FlightLog:
        topics: dict[str, TopicLog] = {}
        decode_errors = 0
        for cid, channel in self.channels.items():
            if channel.message_encoding != logschema.MESSAGE_ENCODING:
                continue  # Foxglove's protobuf channels: derived, for viewers only
            schema = self.schemas.get(channel.schema_id)
            times, datas, seqs = self.raw.get(cid, ([], [], []))
            t = np.asarray(times, dtype=np.int64)
            order = np.argsort(t, kind="stable")
            messages: list[dict[str, Any]] = []
            keep: list[int] = []
            for i in order:
                try:
                    msg = json.loads(datas[i])
                except (ValueError, UnicodeDecodeError):
                    decode_errors += 1
                    continue
                if isinstance(msg, dict):
                    messages.append(msg)
                    keep.append(int(i))
                else:
                    decode_errors += 1
            idx = np.asarray(keep, dtype=np.int64)
            topics[channel.topic] = TopicLog(
                topic=channel.topic,
                schema_name=schema.name if schema is not None else "",
                channel_metadata=dict(channel.metadata),
                log_time_ns=t[idx] if len(idx) else np.zeros(0, np.int64),
                messages=messages,
                sequence=np.asarray(seqs, dtype=np.int64)[idx]
                if len(idx)
                else np.zeros(0, np.int64),
            )
        start_ns: int | None = None
        info = self.metadata.get(logschema.METADATA_NAME, {})
        try:
            start_ns = int(info["start_time_ns"])
        except (KeyError, ValueError):
            firsts = [int(t.log_time_ns[0]) for t in topics.values() if len(t)]
            start_ns = min(firsts) if firsts else 0
        if decode_errors and note is None:
            note = f"{decode_errors} messages could not be decoded as JSON objects and were skipped"
        return FlightLog(path, complete, note, self.metadata, topics, start_ns, decode_errors)


def _check_magic(path: Path) -> tuple[int, bool]:
    """Size of the file and whether it ends with the MCAP magic; raises for a non-MCAP file."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
            if size >= 2 * len(MCAP_MAGIC):
                f.seek(-len(MCAP_MAGIC), io.SEEK_END)
                tail = f.read(len(MCAP_MAGIC))
            else:
                tail = b""
    except FileNotFoundError:
        raise LogReadError(f"no such log file: {path}") from None
    except IsADirectoryError:
        raise LogReadError(f"not a file: {path} (a directory)") from None
    except OSError as exc:
        raise LogReadError(f"cannot read log {path}: {exc.strerror or exc}") from exc
    if size == 0:
        raise NotMcapError(f"not an MCAP file: {path} (empty file)")
    if head != MCAP_MAGIC[: len(head)] or len(head) < len(MCAP_MAGIC):
        why = "bad magic" if head != MCAP_MAGIC[: len(head)] else f"only {size} bytes"
        raise NotMcapError(f"not an MCAP file: {path} ({why})")
    return size, tail == MCAP_MAGIC


def _read_seeking(path: Path) -> _Collector:
    from mcap.reader import SeekingReader

    col = _Collector()
    with open(path, "rb") as f:
        reader = SeekingReader(f, validate_crcs=True)
        summary = reader.get_summary()
        if summary is None or not summary.chunk_indexes:
            raise LogReadError("summary has no chunk index")
        col.schemas = dict(summary.schemas)
        col.channels = dict(summary.channels)
        for _schema, channel, msg in reader.iter_messages(log_time_order=False):
            col.message(channel.id, msg.log_time, msg.data, msg.sequence)
        for md in reader.iter_metadata():
            col.metadata[md.name] = dict(md.metadata)
        expected = summary.statistics.message_count if summary.statistics else None
    if expected is not None and expected != col.count:
        raise LogReadError(f"summary counts {expected} messages, chunks hold {col.count}")
    return col


def _read_streaming(path: Path) -> tuple[_Collector, bool, str | None]:
    """Read records in file order as far as they go; (collected, footer seen, why stopped)."""
    from mcap.records import Channel, Footer, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    col = _Collector()
    stopped: str | None = None
    footer = False
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Message):
                    col.message(record.channel_id, record.log_time, record.data, record.sequence)
                elif isinstance(record, Channel):
                    col.channels[record.id] = record
                elif isinstance(record, Schema):
                    col.schemas[record.id] = record
                elif isinstance(record, Metadata):
                    col.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Footer):
                    footer = True
        except Exception as exc:  # truncation shows up as EndOfFile, struct.error, zstd, CRC...
            stopped = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    # A message whose channel record was lost cannot be interpreted.
    orphans = [cid for cid in col.raw if cid not in col.channels]
    for cid in orphans:
        del col.raw[cid]
    return col, footer, stopped


def read_log(path: str | os.PathLike[str]) -> FlightLog:
    """Read a flight log, tolerating truncation.

    Parameters
    ----------
    path
        An MCAP file written by :class:`FlightRecorder` (other MCAP files with
        JSON messages work too).

    Returns
    -------
    FlightLog
        ``complete`` is False and ``note`` says what was lost when the file had
        no readable summary (killed writer): ``"log truncated after t=12.3 s:
        summary missing, 1234 messages recovered"``.

    Raises
    ------
    NotMcapError
        The file is empty or does not start with the MCAP magic.
    LogReadError
        The file is missing or unreadable.
    """
    path = Path(path)
    _size, has_tail_magic = _check_magic(path)
    seek_problem: str | None = None
    if has_tail_magic:
        try:
            col = _read_seeking(path)
            return col.build(path, complete=True, note=None)
        except Exception as exc:  # fall back to the sequential reader, and say why
            seek_problem = f"{type(exc).__name__}: {exc}"
    col, footer, stopped = _read_streaming(path)
    log = col.build(path, complete=False, note=None)
    n = log.message_count
    if footer and stopped is None:
        log.note = f"summary unreadable ({seek_problem}); {n} messages read sequentially"
        return log
    t_end = (log.end_ns - log.start_ns) * 1e-9 if n else 0.0
    if stopped is None or stopped.startswith(("EndOfFile", "error: unpack requires")):
        # The file simply ends early: a killed or crashed writer.
        what = "summary missing" if not has_tail_magic else f"summary unreadable ({seek_problem})"
        note = f"log truncated after t={t_end:.2f} s: {what}, {n} messages recovered"
    else:
        note = (
            f"log damaged after t={t_end:.2f} s: {stopped}; {n} messages recovered, "
            "the rest of the file is unreadable"
        )
    if log.decode_errors:
        note += f"; {log.decode_errors} undecodable messages skipped"
    log.note = note
    return log


def channel_rates(log: FlightLog, topics: Iterable[str] | None = None) -> dict[str, float]:
    """Messages per second of each channel over its own span (0 for fewer than 2 messages)."""
    out: dict[str, float] = {}
    for name in topics if topics is not None else log.topics:
        t = log.topic(name).log_time_ns
        if len(t) >= 2 and t[-1] > t[0]:
            out[name] = (len(t) - 1) / ((t[-1] - t[0]) * 1e-9)
        else:
            out[name] = 0.0
    return out


def check_channel_rates(
    log: FlightLog,
    *,
    control_rate_hz: float | None = None,
    rel_tol: float = 0.1,
    topics: Iterable[str] | None = None,
) -> list[str]:
    """Channels whose rate is off their catalogue rate; an empty list means all are fine.

    Parameters
    ----------
    control_rate_hz
        Rate of the ``control`` channels; default: the log's ``control_rate_hz``
        metadata, else 100 Hz.
    rel_tol
        Accepted relative deviation of the measured rate.
    topics
        Channels to check; default: every periodic channel of the catalogue
        (optional ones, ``/truth`` and ``/link/health``, only if the log has them at all).

    Returns
    -------
    list of str
        One line per problem: ``"/swing/sample: 61.2 msg/s, expected 100 (+-10 %)"``.
    """
    if control_rate_hz is None:
        try:
            control_rate_hz = float(log.info.get("control_rate_hz") or 100.0)
        except ValueError:
            control_rate_hz = 100.0
    expected = logschema.expected_rates(control_rate_hz)
    if topics is None:
        topics = [t for t in expected if not logschema.channel(t).optional or log.has(t)]
    measured = channel_rates(log, topics)
    problems = []
    for topic in topics:
        want = expected.get(topic)
        got = measured[topic]
        if want is None:
            continue
        if not log.has(topic):
            problems.append(f"{topic}: no messages, expected {want:g} msg/s")
        elif abs(got - want) > rel_tol * want:
            problems.append(f"{topic}: {got:.1f} msg/s, expected {want:g} (+-{100 * rel_tol:g} %)")
    return problems


def iter_messages(log: FlightLog, topic: str) -> Iterator[tuple[int, dict[str, Any]]]:
    """``(log_time_ns, message)`` of one channel, in time order."""
    tl = log.topic(topic)
    yield from zip(tl.log_time_ns.tolist(), tl.messages, strict=True)
