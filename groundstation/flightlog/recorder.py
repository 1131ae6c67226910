"""The flight log's writer: one MCAP file per flight, flushed at least once a second.

:class:`FlightRecorder` writes zstd chunks of JSON messages with jsonschema
schemas, one channel per stream of :mod:`groundstation.flightlog.schema`, and a
``twinlift`` metadata record (:mod:`groundstation.flightlog.provenance`)::

    with FlightRecorder.for_mission(mission, "adaptive", log_dir="logs") as rec:
        ...
        rec.record("/control/output", rec.now_ns(), {"t": t, ...})

It is a :class:`~groundstation.flightlog.sink.LogSink`. ``record`` encodes the
message (:mod:`groundstation.flightlog.encoding`) and queues it; a background
thread puts the queue into an MCAP chunk and compresses and writes it once per
``flush_interval_s`` (1 s), so the caller never waits for compression or the
disk, and a SIGKILL loses at most about that long. ``close`` writes what is
queued, the summary and a ``twinlift.end`` record; it runs on leaving the
``with`` block, on interpreter exit (``atexit``), and :meth:`FlightRecorder.request_close`
may be called from a signal handler. A failing disk does not stop a flight: the
recorder logs the error once, drops further messages and counts them
(:attr:`FlightRecorder.dropped`, the one drop counter of a flight's log).

Beside every channel of the catalogue the file holds Foxglove's well-known messages
(:mod:`groundstation.flightlog.scene`: frame transforms, the 3D scene, poses, the log
panel's messages), derived from the messages as the writer thread puts them into the
chunk, never in the caller's thread; a ``live`` tap (a Foxglove server) gets all of them too.

Validation of every message against its schema is off by default (it costs far
more than the write); turn it on with ``validate=True`` or the environment
variable ``TWINLIFT_LOG_VALIDATE=1`` (tests and debugging).
"""

from __future__ import annotations

import atexit
import collections
import contextlib
import datetime as _dt
import functools
import itertools
import json
import logging
import os
import re
import struct
import threading
import time
import weakref
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, Protocol

from mcap.writer import CompressionType, IndexType, Writer
from numpy.typing import ArrayLike

from groundstation.flightlog import schema as logschema
from groundstation.flightlog.encoding import encode_message, validate_message
from groundstation.flightlog.errors import RecorderError, UnknownTopicError
from groundstation.flightlog.provenance import Provenance
from groundstation.flightlog.scene import DERIVED, SceneBuilder, cargo_estimate_from_mission
from groundstation.flightlog.schema import ChannelSpec
from groundstation.flightlog.sink import LiveTap, LogClock

if TYPE_CHECKING:
    from groundstation.missions import Mission

__all__ = ["FlightRecorder", "RecorderStats", "default_log_path"]

_log = logging.getLogger(__name__)

_PROFILE = ""  # no ROS profile: plain JSON + jsonschema
_LIBRARY = "twinlift.recorder"
#: One queued message: channel id, log time (ns), JSON bytes, sequence number.
_Queued = tuple[int, int, bytes, int]


def _safe_part(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.+-]+", "-", text).strip("-") or "unnamed"


def default_log_path(
    log_dir: str | os.PathLike[str],
    mission: str,
    controller: str,
    when: _dt.datetime | None = None,
) -> Path:
    """``LOG_DIR/YYYYmmdd-HHMMSS_<mission>_<controller>.mcap`` (time in UTC)."""
    when = when or _dt.datetime.now(_dt.UTC)
    stamp = when.astimezone(_dt.UTC).strftime("%Y%m%d-%H%M%S")
    return Path(log_dir) / f"{stamp}_{_safe_part(mission)}_{_safe_part(controller)}.mcap"


def _open_exclusive(path: Path, unique: bool) -> tuple[Path, IO[bytes]]:
    """Open ``path`` for writing without overwriting a log; with ``unique``, add -2, -3..."""
    path.parent.mkdir(parents=True, exist_ok=True)
    candidate = path
    for n in range(2, 1000):
        try:
            return candidate, open(candidate, "xb")  # noqa: SIM115 - closed by the recorder
        except FileExistsError:
            if not unique:
                raise RecorderError(f"log file exists, not overwriting: {candidate}") from None
            candidate = path.with_name(f"{path.stem}-{n}{path.suffix}")
    raise RecorderError(f"no free log file name next to {path}")


def _check_options(where: bool, flush_interval_s: float, compression: str) -> None:
    if not where:
        raise RecorderError("FlightRecorder needs a path or a log_dir")
    if not flush_interval_s > 0:
        raise RecorderError(f"flush_interval_s must be > 0, got {flush_interval_s!r}")
    if compression not in ("zstd", "lz4", "none"):
        raise RecorderError(f"compression must be zstd, lz4 or none, got {compression!r}")


def _channels(extra: Sequence[ChannelSpec]) -> dict[str, ChannelSpec]:
    """The catalogue's channels and ``extra``, by topic (a topic appears once)."""
    specs = list(logschema.CATALOGUE) + list(extra)
    topics = [s.topic for s in specs]
    if len(set(topics)) != len(topics):
        raise RecorderError(f"duplicate channel topics: {topics}")
    return {s.topic: s for s in specs}


class _ChunkWriter(Protocol):
    """What the recorder uses of :class:`mcap.writer.Writer` once the channels are registered.

    (``flush`` and ``finish`` carry no annotations in the mcap package: this is their type.)
    """

    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0
    ) -> None: ...

    def add_metadata(self, name: str, data: dict[str, str]) -> None: ...

    def flush(self) -> None: ...

    def finish(self) -> None: ...


def _derived_channels(
    writer: Writer, live: LiveTap | None, mission_toml: str | None
) -> tuple[SceneBuilder, dict[str, int]]:
    """Register the Foxglove channels (:mod:`~groundstation.flightlog.scene`) with ``writer``."""
    ids: dict[str, int] = {}
    schema_ids: dict[str, int] = {}
    for ch in DERIVED:
        schema = ch.schema
        if schema.name not in schema_ids:
            schema_ids[schema.name] = writer.register_schema(
                name=schema.name, encoding=schema.encoding, data=bytes(schema.data)
            )
        ids[ch.topic] = writer.register_channel(
            topic=ch.topic,
            message_encoding=schema.encoding,
            schema_id=schema_ids[schema.name],
            metadata={"description": ch.description, "derived": "true"},
        )
        if live is not None:
            live.advertise(
                ch.topic, schema.name, schema.encoding, bytes(schema.data), schema.encoding
            )
    return SceneBuilder(cargo_estimate=cargo_estimate_from_mission(mission_toml)), ids


class _McapFile:
    """One open MCAP log: the file and its writer. Not thread-safe: the recorder locks.

    Creating it writes header, schemas, channels and the metadata record.
    """

    def __init__(
        self,
        file: IO[bytes],
        specs: Sequence[ChannelSpec],
        compression: str,
        metadata: dict[str, str],
        live: LiveTap | None = None,
    ) -> None:
        self.file = file
        self.live = live
        # Chunks are cut by time (flush), not by size: 1 s at 100 Hz is ~0.3 MB. All
        # indexes: the TypeScript reader Foxglove uses rejects chunk indexes without
        # message indexes (measured with @mcap/core 2.2).
        writer = Writer(
            file,
            chunk_size=64 * 1024 * 1024,
            compression=CompressionType[compression.upper()],
            index_types=IndexType.ALL,
        )
        writer.start(profile=_PROFILE, library=_LIBRARY)
        schema_ids: dict[str, int] = {}
        self.channel_ids: dict[str, int] = {}
        for spec in specs:
            if spec.schema_name not in schema_ids:
                schema_ids[spec.schema_name] = writer.register_schema(
                    name=spec.schema_name,
                    encoding=logschema.SCHEMA_ENCODING,
                    data=json.dumps(spec.schema).encode(),
                )
            self.channel_ids[spec.topic] = writer.register_channel(
                topic=spec.topic,
                message_encoding=logschema.MESSAGE_ENCODING,
                schema_id=schema_ids[spec.schema_name],
                metadata=spec.channel_metadata(),
            )
            if live is not None:
                live.advertise(
                    spec.topic,
                    spec.schema_name,
                    logschema.SCHEMA_ENCODING,
                    json.dumps(spec.schema).encode(),
                    logschema.MESSAGE_ENCODING,
                )
        self.topics = {cid: topic for topic, cid in self.channel_ids.items()}
        self.scene, self.derived_ids = _derived_channels(writer, live, metadata.get("mission_toml"))
        self._derived_seq = itertools.count(1)
        self.writer: _ChunkWriter = writer
        self._metadata(metadata)

    def _metadata(self, metadata: dict[str, str]) -> None:
        # Flushed at once: header, schemas, channels and metadata survive an immediate crash.
        self.writer.add_metadata(logschema.METADATA_NAME, metadata)
        self.writer.flush()

    def add(self, item: _Queued) -> None:
        """One message into the chunk in memory."""
        cid, t, data, seq = item
        self.writer.add_message(channel_id=cid, log_time=t, data=data, publish_time=t, sequence=seq)
        topic = self.topics[cid]
        if self.live is not None:
            self.live.publish(topic, t, data)
        # Foxglove's well-known messages, derived here on the writer's side, never in the tick.
        for d_topic, d_t, d_data in self.scene.feed(topic, t, data):
            self.writer.add_message(
                channel_id=self.derived_ids[d_topic],
                log_time=d_t,
                data=d_data,
                publish_time=d_t,
                sequence=next(self._derived_seq),
            )
            if self.live is not None:
                self.live.publish(d_topic, d_t, d_data)

    def flush(self, stats: RecorderStats) -> None:
        """Compress and write the chunk; timed into ``stats``. Raises OSError/ValueError."""
        t0 = time.perf_counter()
        self.writer.flush()
        dt = time.perf_counter() - t0
        stats.flushes += 1
        stats.flush_s_total += dt
        stats.flush_s_max = max(stats.flush_s_max, dt)
        with contextlib.suppress(OSError, ValueError):
            stats.bytes_written = self.file.tell()

    def finish(self, end: dict[str, str]) -> None:
        """The end metadata record, the summary, and the file synced to the disk."""
        self.writer.add_metadata(logschema.END_METADATA_NAME, end)
        self.writer.finish()
        self.file.flush()
        os.fsync(self.file.fileno())


class _FlushThread:
    """The background writer: ``work()`` once per ``interval_s`` until stopped.

    zstd and file I/O release the interpreter lock, so the thread costs the control
    loop little; an exception in ``work`` goes to ``on_error`` and never ends the thread
    silently.
    """

    def __init__(
        self,
        name: str,
        interval_s: float,
        work: Callable[[], None],
        on_error: Callable[[BaseException], None],
    ) -> None:
        self.interval_s = interval_s
        self._work = work
        self._on_error = on_error
        self._stopped = threading.Event()
        self._wake = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def stop(self, *, wait: bool = False) -> None:
        """End the thread (after the write in progress); ``wait``: join it (not from itself)."""
        self._stopped.set()
        self._wake.set()
        if wait and self._thread is not threading.current_thread():
            self._thread.join(timeout=10.0)

    def _run(self) -> None:
        while not self._stopped.is_set():
            self._wake.wait(self.interval_s)
            self._wake.clear()
            if self._stopped.is_set():
                break
            try:
                self._work()
            except Exception as exc:
                _log.error("flight recorder writer thread: %s", exc)
                self._on_error(exc)


class _WriterLock:
    """The lock around the MCAP writer, knowing its owner, so a signal handler can close.

    A signal handler runs between two bytecodes of the thread it interrupts, possibly
    inside the writer: taking the lock again would deadlock, entering the writer would
    corrupt the file. It leaves a close request instead, which the owner carries out
    as soon as it lets go (:meth:`FlightRecorder._locked`).
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.owner: int | None = None
        #: Reason of a close requested while the lock was held.
        self.close_requested: str | None = None

    @property
    def mine(self) -> bool:
        """Whether this very thread holds the lock."""
        return self.owner == threading.get_ident()

    @contextlib.contextmanager
    def held(self, timeout_s: float = -1.0) -> Iterator[bool]:
        """Hold the lock (``False`` if not taken within ``timeout_s``; -1: wait)."""
        if not self._lock.acquire(timeout=timeout_s):
            yield False
            return
        self.owner = threading.get_ident()
        try:
            yield True
        finally:
            self.owner = None
            self._lock.release()


@dataclass
class RecorderStats:
    """Counters of a recorder (read them at any time; updated in place)."""

    messages: dict[str, int] = field(default_factory=dict)
    dropped: int = 0
    flushes: int = 0
    flush_s_total: float = 0.0
    flush_s_max: float = 0.0
    bytes_written: int = 0

    @property
    def message_count(self) -> int:
        """Messages written, all channels."""
        return sum(self.messages.values())


class FlightRecorder:
    """Write one flight to an MCAP file; a context manager and a ``LogSink``.

    Parameters
    ----------
    path
        Log file to create (never overwritten). Or give ``log_dir`` and the
        name is :func:`default_log_path` of the mission and the controller.
    log_dir
        Directory of the log when ``path`` is not given.
    mission, controller, mission_toml, mission_path, targets, control_rate_hz, extra_metadata
        What the metadata record says (:class:`~groundstation.flightlog.provenance.Provenance`);
        or give ``provenance`` whole.
    extra_channels
        Channels beyond :data:`groundstation.flightlog.schema.CATALOGUE`.
    clock
        The producer's log clock, when it is not in this process (default: one started
        at :meth:`open`).
    validate
        Check every message against its schema (slow; default: the environment
        variable ``TWINLIFT_LOG_VALIDATE``).
    flush_interval_s
        Longest time data waits in memory before it is written out.
    compression
        ``"zstd"`` (default), ``"lz4"`` or ``"none"``.
    background
        Write from a background thread (default, see the module docstring). With
        ``False`` everything happens inside ``record`` (and its time-based flush):
        deterministic, for tests and tools.
    max_queued
        Messages waiting for the writer thread beyond which new ones are
        dropped (and counted): a stuck disk must not eat the memory.
    register_atexit
        Close the file on interpreter exit if the caller did not.
    live
        Also send every message written, and the Foxglove messages derived from them, to
        this tap (a live Foxglove server), from the writer's thread every 50 ms.
    """

    #: Messages handed to the MCAP writer between two yields of the interpreter lock.
    BATCH = 32
    #: Length of such a yield: long enough for a waiting thread to take the lock.
    YIELD_S = 50e-6

    def __init__(
        self,
        path: str | os.PathLike[str] | None = None,
        *,
        log_dir: str | os.PathLike[str] | None = None,
        mission: str | None = None,
        controller: str | None = None,
        mission_toml: str | None = None,
        mission_path: str | os.PathLike[str] | None = None,
        targets: tuple[ArrayLike, ArrayLike] | None = None,
        control_rate_hz: float | None = None,
        extra_metadata: Mapping[str, str] | None = None,
        provenance: Provenance | None = None,
        extra_channels: Sequence[ChannelSpec] = (),
        clock: LogClock | None = None,
        validate: bool | None = None,
        flush_interval_s: float = 1.0,
        compression: str = "zstd",
        background: bool = True,
        max_queued: int = 200_000,
        register_atexit: bool = True,
        live: LiveTap | None = None,
    ) -> None:
        _check_options(path is not None or log_dir is not None, flush_interval_s, compression)
        self._requested_path = Path(path) if path is not None else None
        self._log_dir = Path(log_dir) if log_dir is not None else None
        self.provenance = provenance or Provenance(
            mission or "mission",
            controller or "controller",
            mission_toml,
            mission_path,
            targets,
            control_rate_hz,
            dict(extra_metadata or {}),
        )
        self._specs = _channels(extra_channels)
        if validate is None:
            validate = os.environ.get("TWINLIFT_LOG_VALIDATE", "") not in ("", "0", "false")
        self.validate = bool(validate)
        self.flush_interval_s = float(flush_interval_s)
        self._compression = compression
        self._background = background
        self._max_queued = int(max_queued)
        self._register_atexit = register_atexit
        self._live = live

        self.path: Path | None = None
        self.stats = RecorderStats(messages={t: 0 for t in self._specs})
        self.error: BaseException | None = None
        self._clock: LogClock | None = clock
        self._mcap: _McapFile | None = None
        self._channel_ids: dict[str, int] = {}
        self._seq: dict[int, Iterator[int]] = {}
        # Everything that touches the MCAP writer holds _lock; record() in background
        # mode only appends to _queue (atomic) and never waits for it.
        self._lock = _WriterLock()
        self._queue: collections.deque[_Queued] = collections.deque()
        self._opened = False
        self._closed = False
        self._last_flush = 0.0
        self._flusher: _FlushThread | None = None
        self._atexit_cb: functools.partial[None] | None = None
        self._warned_drop = False

    @classmethod
    def for_mission(
        cls,
        mission: Mission,
        controller: str,
        *,
        log_dir: str | os.PathLike[str] = "logs",
        extra_metadata: Mapping[str, str] | None = None,
        **options: Any,
    ) -> FlightRecorder:
        """A recorder in ``log_dir`` for ``mission`` flown by ``controller``.

        Name, TOML text, path, targets and control rate come from the mission;
        ``options`` are the recorder's own (``validate``, ``flush_interval_s``...).
        """
        provenance = Provenance.of_mission(mission, controller, extra_metadata)
        return cls(log_dir=log_dir, provenance=provenance, **options)

    # ---------------------------------------------------------------- lifecycle

    def __enter__(self) -> FlightRecorder:
        return self.open()

    def __exit__(self, exc_type: type[BaseException] | None, exc: object, tb: object) -> None:
        if exc_type is None:
            self.close("normal")
        else:
            self.close(f"exception: {exc_type.__name__}: {exc}")

    def open(self) -> FlightRecorder:
        """Create the file, write header, schemas, channels and metadata; returns ``self``."""
        if self._opened:
            raise RecorderError("recorder already opened")
        self._opened = True
        now = _dt.datetime.now(_dt.UTC)
        self._clock = clock = self._clock or LogClock.start()
        if self._requested_path is not None:
            self.path, file = _open_exclusive(self._requested_path, unique=False)
        else:
            assert self._log_dir is not None
            p = self.provenance
            target = default_log_path(self._log_dir, p.mission, p.controller, now)
            self.path, file = _open_exclusive(target, unique=True)
        try:
            metadata = self.provenance.metadata(now, clock.wall0_ns)
            specs = list(self._specs.values())
            self._mcap = _McapFile(file, specs, self._compression, metadata, self._live)
        except BaseException:
            file.close()
            raise
        self._channel_ids = self._mcap.channel_ids
        self._seq = {cid: itertools.count(1) for cid in self._channel_ids.values()}
        self._last_flush = time.monotonic()
        if self._register_atexit:
            self._atexit_cb = functools.partial(_close_at_exit, weakref.ref(self))
            atexit.register(self._atexit_cb)
        if self._background:
            # Live: hand messages on every 50 ms (the chunk is still written once per interval).
            interval = min(self.flush_interval_s, 0.05) if self._live else self.flush_interval_s
            self._flusher = _FlushThread(
                f"recorder:{self.path.name}", interval, self._flush_queued, self._fail
            )
        return self

    def close(self, reason: str = "normal") -> None:
        """Write what is queued, then the summary and an end metadata record; idempotent."""
        self._stop_flusher(wait=True)
        with self._locked():
            self._close_locked(reason)

    def request_close(self, reason: str = "signal") -> None:
        """Close from a signal handler (or any thread) without deadlocking.

        If this very thread is inside the writer (the signal interrupted a
        flush), the close is deferred until that write is done.
        """
        if self._lock.mine:
            self._lock.close_requested = reason
            return
        self._stop_flusher()
        with self._lock.held(timeout_s=10.0) as taken:
            if taken:
                self._close_locked(reason)
            else:  # the writer thread is stuck (disk): leave it a note
                self._lock.close_requested = reason

    @contextlib.contextmanager
    def _locked(self) -> Iterator[None]:
        with self._lock.held():
            yield
        reason, self._lock.close_requested = self._lock.close_requested, None
        if reason is not None and not self._closed:
            with self._lock.held():
                self._close_locked(reason)

    def _close_locked(self, reason: str) -> None:
        if self._closed or not self._opened:
            self._closed = True
            self._stop_flusher()
            self._close_file()  # after a disk error the file is still open
            return
        if self._atexit_cb is not None:
            atexit.unregister(self._atexit_cb)
            self._atexit_cb = None
        try:
            self._drain_locked(yield_gil=False)
            self._closed = True
            self._stop_flusher()
            if self.error is None and self._mcap is not None:
                self._mcap.finish(
                    {
                        "reason": reason,
                        "end_time_utc": _dt.datetime.now(_dt.UTC).isoformat(),
                        "end_time_ns": str(self.now_ns()),
                        "dropped": str(self.stats.dropped),
                        "message_counts": json.dumps(self.stats.messages),
                    }
                )
        except OSError as exc:
            self._fail(exc)
        finally:
            self._closed = True
            self._close_file()

    def _close_file(self) -> None:
        mcap, self._mcap = self._mcap, None
        if mcap is not None:
            try:
                mcap.file.close()
            except OSError as exc:
                self._fail(exc)

    @property
    def closed(self) -> bool:
        """True once closed (or failed)."""
        return self._closed

    @property
    def dropped(self) -> int:
        """Messages taken but not written: queue full, after close, or after a disk error."""
        return self.stats.dropped

    # ---------------------------------------------------------------- clock

    @property
    def clock(self) -> LogClock:
        """The log's clock (from :meth:`open` on)."""
        if self._clock is None:
            raise RecorderError("the recorder's clock starts at open()")
        return self._clock

    def now_ns(self) -> int:
        """Current log time: wall-clock ns at open plus monotonic time since (never jumps)."""
        return self.clock.now_ns()

    def log_time_ns(self, monotonic_s: float) -> int:
        """Log time of an instant given on :func:`time.monotonic` (e.g. a tick's deadline)."""
        return self.clock.log_time_ns(monotonic_s)

    # ---------------------------------------------------------------- writing

    def record(self, topic: str, log_time_ns: int | None, message: Mapping[str, Any]) -> None:
        """Append one message to ``topic``'s channel (thread-safe).

        ``log_time_ns`` is on the recorder's clock (:meth:`now_ns`, :meth:`log_time_ns`;
        ``None``: now); ``message`` a JSON-able mapping (numpy and dataclasses converted).
        After :meth:`close` or a disk error, messages are dropped and counted
        (:attr:`dropped`) instead of raising: recording must never stop a flight.

        Raises
        ------
        UnknownTopicError
            ``topic`` is not a channel of this recorder.
        MessageValidationError
            The message cannot be encoded, or (with ``validate``) does not fit its schema.
        """
        cid = self._channel_ids.get(topic)
        if cid is None:
            if topic in self._specs:  # not opened yet
                raise RecorderError("record() before open(): use the recorder as a context manager")
            raise UnknownTopicError(
                f"unknown log topic {topic!r}; channels: {', '.join(self._specs)}"
            )
        data = encode_message(topic, message)
        if self.validate:
            validate_message(self._specs[topic], data)
        if log_time_ns is None:
            log_time_ns = self.now_ns()
        elif type(log_time_ns) is not int:
            log_time_ns = int(log_time_ns)  # numpy ints, floats: MCAP wants a uint64
        if log_time_ns < 0:
            raise RecorderError(f"{topic}: log time must be >= 0 ns, got {log_time_ns}")
        if self._closed or len(self._queue) >= self._max_queued:
            self._drop()
            return
        self._queue.append((cid, log_time_ns, data, next(self._seq[cid])))
        self.stats.messages[topic] += 1
        if not self._background:
            with self._locked():
                self._drain_locked(yield_gil=False)
                if time.monotonic() - self._last_flush >= self.flush_interval_s:
                    self._flush_locked()

    def event(self, event: str, log_time_ns: int | None = None, **fields: Any) -> None:
        """Shorthand for a ``/mission/event`` message (``event="phase", phase="transport"``)."""
        self.record(logschema.MISSION_EVENT_TOPIC, log_time_ns, {"event": event, **fields})

    def flush(self) -> None:
        """Write everything recorded so far to the file now (in the calling thread).

        From a worker thread (``asyncio.to_thread(rec.flush)``) it yields the
        interpreter lock between batches, like the background writer.
        """
        yield_gil = threading.current_thread() is not threading.main_thread()
        with self._locked():
            if not self._closed:
                self._drain_locked(yield_gil=yield_gil)
                self._flush_locked()

    def _drain_locked(self, *, yield_gil: bool) -> None:
        """Hand queued messages to the MCAP writer (chunk in memory)."""
        if self._closed or self._mcap is None:
            self._queue.clear()
            return
        add = self._mcap.add
        popleft = self._queue.popleft
        n = 0
        try:
            while True:
                try:
                    item = popleft()
                except IndexError:
                    break
                try:
                    add(item)
                except (struct.error, ValueError, TypeError) as exc:
                    # One unwritable message must not end the recording.
                    _log.error("flight recorder: message dropped: %s", exc)
                    self.stats.dropped += 1
                n += 1
                if yield_gil and n % self.BATCH == 0:
                    # Let a waking control loop have the interpreter now, not
                    # after the 5 ms switch interval (sleep(0) may not hand it over).
                    time.sleep(self.YIELD_S)
        except OSError as exc:
            self._fail(exc)

    def _flush_locked(self) -> None:
        if self._closed or self._mcap is None:
            return
        try:
            self._mcap.flush(self.stats)
        except (OSError, ValueError) as exc:  # disk full, I/O error, file closed under us
            self._fail(exc)
            return
        self._last_flush = time.monotonic()

    def _flush_queued(self) -> None:
        # The writer thread's round: queued messages into the chunk (yielding between
        # batches), then compress and write it.
        with self._locked():
            if self._queue and not self._closed:
                self._drain_locked(yield_gil=True)
                if time.monotonic() - self._last_flush >= 0.9 * self.flush_interval_s:
                    self._flush_locked()

    def _stop_flusher(self, *, wait: bool = False) -> None:
        if self._flusher is not None:
            self._flusher.stop(wait=wait)

    def _drop(self) -> None:
        self.stats.dropped += 1
        if not self._warned_drop:
            self._warned_drop = True
            why = (
                f"failed ({self.error})"
                if self.error
                else ("closed" if self._closed else "writer queue full")
            )
            _log.warning("flight recorder %s: dropping messages (%s)", self.path, why)

    def _fail(self, exc: BaseException) -> None:
        if self.error is None:
            self.error = exc
            _log.error("flight recorder: cannot write %s: %s; recording stops", self.path, exc)
        self._closed = True
        self._stop_flusher()
        self._queue.clear()


def _close_at_exit(ref: weakref.ref[FlightRecorder]) -> None:
    # A weak reference: registering the hook must not keep a forgotten recorder alive.
    rec = ref()
    if rec is not None and not rec.closed:
        rec.close("atexit")
