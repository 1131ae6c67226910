"""Flight recording to MCAP, and reading flight logs back (also truncated ones).

Writing
-------
:class:`FlightRecorder` writes one MCAP file per flight: zstd chunks, JSON
messages with jsonschema schemas, one channel per stream of
:mod:`groundstation.flightlog.schema`, and a ``twinlift`` metadata record (mission
TOML, versions, git revision, controller, start time)::

    with FlightRecorder.for_mission(mission, "adaptive", log_dir="logs") as rec:
        ...
        rec.record("/control/output", rec.now_ns(), {"t": t, ...})

``record`` is meant for a 100-250 Hz control loop: it serialises the message
(numpy arrays and scalars are converted, NaN/inf become ``null``) and queues
it; a background thread puts the queue into an MCAP chunk and compresses and
writes it once per ``flush_interval_s`` (1 s), so the loop never waits for
compression or the disk, and a SIGKILL loses at most about that long.
``close`` writes what is queued and the summary; it runs on leaving the
``with`` block, on interpreter exit (``atexit``), and
:meth:`FlightRecorder.request_close` may be called from a signal handler. A
failing disk does not stop a flight: the recorder logs the error once, drops
further messages and counts them.

Validation of every message against its schema is off by default (it costs
far more than the write); turn it on with ``validate=True`` or the environment
variable ``TWINLIFT_LOG_VALIDATE=1`` (tests and debugging).

Reading
-------
:func:`read_log` returns a :class:`FlightLog`. It first uses MCAP's seeking
reader (summary and indexes at the end of the file); when the summary is
missing (killed writer) it reads the file sequentially as far as it goes and
says what was lost in :attr:`FlightLog.note`.
"""

from __future__ import annotations

import atexit
import collections
import contextlib
import dataclasses
import datetime as _dt
import functools
import io
import itertools
import json
import logging
import math
import os
import platform
import re
import struct
import subprocess
import threading
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from groundstation.errors import TwinLiftError
from groundstation.flightlog import schema as logschema
from groundstation.flightlog.schema import ChannelSpec

__all__ = [
    "RecorderError",
    "UnknownTopicError",
    "MessageValidationError",
    "LogReadError",
    "NotMcapError",
    "FlightRecorder",
    "RecorderStats",
    "default_log_path",
    "TopicLog",
    "FlightLog",
    "read_log",
    "channel_rates",
    "check_channel_rates",
    "iter_messages",
    "encode_message",
    "validate_message",
]

_log = logging.getLogger(__name__)

MCAP_MAGIC = b"\x89MCAP0\r\n"
_PROFILE = ""  # no ROS profile: plain JSON + jsonschema
_LIBRARY = "twinlift.recorder"


# --------------------------------------------------------------------------- errors


class RecorderError(TwinLiftError):
    """Base class of the recorder's errors."""


class UnknownTopicError(RecorderError, KeyError):
    """``record`` on a topic that is not a channel of this recorder."""

    def __str__(self) -> str:  # KeyError would quote the whole message
        return str(self.args[0])


class MessageValidationError(RecorderError, ValueError):
    """A message that does not fit its channel's schema (or cannot be encoded as JSON).

    Attributes
    ----------
    topic
        The channel.
    field
        Path of the offending field (``setpoints[0].thrust_normalised``), ``""``
        for the message as a whole.
    """

    def __init__(self, topic: str, field_path: str, message: str) -> None:
        self.topic = topic
        self.field = field_path
        where = f"field {field_path!r}" if field_path else "message"
        super().__init__(f"{topic}: {where}: {message}")


class LogReadError(TwinLiftError):
    """A flight log that cannot be read."""


class NotMcapError(LogReadError, ValueError):
    """A file that is not an MCAP file at all."""


# --------------------------------------------------------------------------- JSON encoding


def _json_default(obj: Any) -> Any:
    # Called by the encoder only for what JSON does not know: keep the common
    # numpy cases first, they are the ones the control loop produces.
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
    if isinstance(obj, (set, frozenset)):
        return sorted(obj)
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot encode {type(obj).__name__} as JSON")


_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False, default=_json_default)
_encode = _ENCODER.encode


def _finite(obj: Any) -> Any:
    """A copy of ``obj`` with NaN/inf replaced by ``None`` (slow path, rare)."""
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.ndarray):
        return _finite(obj.tolist())
    if isinstance(obj, Mapping):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return _finite(_json_default(obj))
    return obj


def encode_message(topic: str, message: Mapping[str, Any]) -> bytes:
    """JSON bytes of ``message`` as the recorder writes them.

    Raises
    ------
    MessageValidationError
        When ``message`` is not a mapping or holds something JSON cannot encode.
    """
    if not isinstance(message, Mapping):
        raise MessageValidationError(
            topic, "", f"expected a JSON object (dict), got {type(message).__name__}"
        )
    try:
        return _encode(message).encode()
    except ValueError:
        # NaN or inf somewhere: JSON has no such numbers, Foxglove would reject them.
        try:
            return _encode(_finite(message)).encode()
        except (TypeError, ValueError) as exc:
            raise MessageValidationError(topic, "", str(exc)) from exc
    except TypeError as exc:
        raise MessageValidationError(topic, "", str(exc)) from exc


# --------------------------------------------------------------------------- validation


def _field_path(path: Iterable[Any]) -> str:
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


@functools.cache
def _validator(schema_json: str) -> Any:
    import jsonschema  # only needed when validating

    schema = json.loads(schema_json)
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema)


def validate_message(spec: ChannelSpec, data: bytes | Mapping[str, Any]) -> None:
    """Check one message (JSON bytes as written, or a dict) against its channel's schema.

    Raises
    ------
    MessageValidationError
        Naming the topic and the offending field.
    """
    import jsonschema

    doc = json.loads(data) if isinstance(data, bytes | bytearray) else data
    validator = _validator(json.dumps(spec.schema, sort_keys=True))
    error = jsonschema.exceptions.best_match(validator.iter_errors(doc))
    if error is None:
        return
    path = list(error.absolute_path)
    if error.validator == "required":
        # "'position' is a required property": name the missing field itself.
        match = re.match(r"'([^']+)'", error.message)
        if match:
            path.append(match.group(1))
    raise MessageValidationError(spec.topic, _field_path(path), error.message)


# --------------------------------------------------------------------------- metadata


@functools.lru_cache(maxsize=1)
def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"version_python": platform.python_version()}
    for dist in ("twinlift", "mavsdk", "pymavlink", "mcap", "numpy"):
        try:
            out[f"version_{dist}"] = version(dist)
        except PackageNotFoundError:
            out[f"version_{dist}"] = "not installed"
    return out


@functools.lru_cache(maxsize=1)
def _git_info() -> dict[str, str]:
    """Git revision of the source tree; 'unknown' without git, outside a repo or before a commit."""
    root = Path(__file__).resolve().parent.parent
    info = {"git_revision": "unknown", "git_dirty": "unknown"}

    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(
                ["git", "-C", str(root), *args],
                capture_output=True,
                text=True,
                timeout=3.0,
                check=False,
            )
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    rev = git("rev-parse", "--verify", "-q", "HEAD")
    if rev:
        info["git_revision"] = rev
        status = git("status", "--porcelain", "--untracked-files=no")
        if status is not None:
            info["git_dirty"] = "true" if status else "false"
    return info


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


# --------------------------------------------------------------------------- recorder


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
    """Write one flight to an MCAP file; a context manager.

    Parameters
    ----------
    path
        Log file to create (never overwritten). Or give ``log_dir`` and the
        name is :func:`default_log_path` of ``mission`` and ``controller``.
    log_dir, mission, controller
        Directory and name parts; ``mission`` and ``controller`` also go into
        the metadata record.
    mission_toml, mission_path
        The mission file's text and path, stored verbatim in the metadata.
    targets
        ``(xi1_d, xi2_d)``: the desired positions, stored in the metadata
        (``replay`` falls back to them when no transport event names targets).
    control_rate_hz
        Configured control rate (metadata; lets readers check channel rates).
    extra_metadata
        More string key/values for the ``twinlift`` metadata record.
    extra_channels
        Channels beyond :data:`groundstation.flightlog.schema.CATALOGUE`.
    validate
        Check every message against its schema (slow; default: the environment
        variable ``TWINLIFT_LOG_VALIDATE``).
    flush_interval_s
        Longest time data waits in memory before it is written out.
    compression
        ``"zstd"`` (default), ``"lz4"`` or ``"none"``.
    background
        Write from a background thread (default): ``record`` only encodes and
        queues, the thread builds, compresses and writes the chunk once per
        ``flush_interval_s``, yielding the interpreter often so the control
        loop is not held up. With ``False`` everything happens inside
        ``record`` (and its time-based flush): deterministic, for tests/tools.
    max_queued
        Messages waiting for the writer thread beyond which new ones are
        dropped (and counted): a stuck disk must not eat the memory.
    register_atexit
        Close the file on interpreter exit if the caller did not.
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
        targets: tuple[Any, Any] | None = None,
        control_rate_hz: float | None = None,
        extra_metadata: Mapping[str, str] | None = None,
        extra_channels: Sequence[ChannelSpec] = (),
        validate: bool | None = None,
        flush_interval_s: float = 1.0,
        compression: str = "zstd",
        background: bool = True,
        max_queued: int = 200_000,
        register_atexit: bool = True,
    ) -> None:
        if path is None and log_dir is None:
            raise RecorderError("FlightRecorder needs a path or a log_dir")
        if not flush_interval_s > 0:
            raise RecorderError(f"flush_interval_s must be > 0, got {flush_interval_s!r}")
        if compression not in ("zstd", "lz4", "none"):
            raise RecorderError(f"compression must be zstd, lz4 or none, got {compression!r}")
        self._requested_path = Path(path) if path is not None else None
        self._log_dir = Path(log_dir) if log_dir is not None else None
        self.mission = mission or "mission"
        self.controller = controller or "controller"
        self._mission_toml = mission_toml
        self._mission_path = mission_path
        self._targets = targets
        self._control_rate_hz = control_rate_hz
        self._extra_metadata = dict(extra_metadata or {})
        specs = list(logschema.CATALOGUE) + list(extra_channels)
        topics = [s.topic for s in specs]
        if len(set(topics)) != len(topics):
            raise RecorderError(f"duplicate channel topics: {topics}")
        self._specs: dict[str, ChannelSpec] = {s.topic: s for s in specs}
        if validate is None:
            validate = os.environ.get("TWINLIFT_LOG_VALIDATE", "") not in ("", "0", "false")
        self.validate = bool(validate)
        self.flush_interval_s = float(flush_interval_s)
        self._compression = compression
        self._background = background
        self._max_queued = int(max_queued)
        self._register_atexit = register_atexit

        self.path: Path | None = None
        self.stats = RecorderStats(messages={t: 0 for t in self._specs})
        self.error: BaseException | None = None
        self._file: IO[bytes] | None = None
        self._writer: Any = None
        self._channel_ids: dict[str, int] = {}
        self._seq: dict[int, Iterator[int]] = {}
        # Everything that touches the MCAP writer holds _lock; record() in
        # background mode only appends to _queue (atomic) and never waits for it.
        self._lock = threading.Lock()
        self._lock_owner: int | None = None
        self._queue: collections.deque[tuple[int, int, bytes, int]] = collections.deque()
        self._opened = False
        self._closed = False
        self._close_requested: str | None = None
        self._last_flush = 0.0
        self._wall0_ns = 0
        self._mono0_ns = 0
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._atexit_cb: Any = None
        self._warned_drop = False

    # ---------------------------------------------------------------- construction helpers

    @classmethod
    def for_mission(
        cls,
        mission: Any,
        controller: str,
        *,
        log_dir: str | os.PathLike[str] = "logs",
        **kwargs: Any,
    ) -> FlightRecorder:
        """A recorder for a :class:`groundstation.missions.Mission` flown by ``controller``.

        Name, TOML text, path, targets and control rate come from the mission.
        """
        target = getattr(mission, "target", None)
        targets = None
        if target is not None and getattr(target, "xi1", None) is not None:
            targets = (target.xi1, target.xi2)
        control = getattr(mission, "control", None)
        rate = getattr(control, "rate_hz", None) if control is not None else None
        kwargs.setdefault("targets", targets)
        kwargs.setdefault("control_rate_hz", rate)
        return cls(
            log_dir=log_dir,
            mission=str(getattr(mission, "name", "mission")),
            controller=controller,
            mission_toml=getattr(mission, "source_text", None),
            mission_path=getattr(mission, "path", None),
            **kwargs,
        )

    # ---------------------------------------------------------------- lifecycle

    def __enter__(self) -> FlightRecorder:
        return self.open()

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self.close("normal")
        else:
            self.close(f"exception: {exc_type.__name__}: {exc}")

    def open(self) -> FlightRecorder:
        """Create the file, write header, schemas, channels and metadata; returns ``self``."""
        from mcap.writer import CompressionType, IndexType, Writer

        if self._opened:
            raise RecorderError("recorder already opened")
        self._opened = True
        now = _dt.datetime.now(_dt.UTC)
        self._wall0_ns = time.time_ns()
        self._mono0_ns = time.monotonic_ns()
        if self._requested_path is not None:
            self.path, self._file = _open_exclusive(self._requested_path, unique=False)
        else:
            assert self._log_dir is not None
            target = default_log_path(self._log_dir, self.mission, self.controller, now)
            self.path, self._file = _open_exclusive(target, unique=True)
        compression = {
            "zstd": CompressionType.ZSTD,
            "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE,
        }[self._compression]
        try:
            # Chunks are cut by time (flush), not by size: 1 s at 100 Hz is ~0.3 MB.
            # All indexes: the TypeScript reader Foxglove uses rejects chunk
            # indexes without message indexes (measured with @mcap/core 2.2).
            self._writer = Writer(
                self._file,
                chunk_size=64 * 1024 * 1024,
                compression=compression,
                index_types=IndexType.ALL,
            )
            self._writer.start(profile=_PROFILE, library=_LIBRARY)
            schema_ids: dict[str, int] = {}
            for spec in self._specs.values():
                if spec.schema_name not in schema_ids:
                    schema_ids[spec.schema_name] = self._writer.register_schema(
                        name=spec.schema_name,
                        encoding=logschema.SCHEMA_ENCODING,
                        data=json.dumps(spec.schema).encode(),
                    )
                cid = self._writer.register_channel(
                    topic=spec.topic,
                    message_encoding=logschema.MESSAGE_ENCODING,
                    schema_id=schema_ids[spec.schema_name],
                    metadata=spec.channel_metadata(),
                )
                self._channel_ids[spec.topic] = cid
                self._seq[cid] = itertools.count(1)
            self._writer.add_metadata(logschema.METADATA_NAME, self._metadata(now))
            self._writer.flush()  # header and metadata survive even an immediate crash
        except BaseException:
            self._file.close()
            raise
        self._last_flush = time.monotonic()
        if self._register_atexit:
            self._atexit_cb = functools.partial(_close_at_exit, _WeakRecorder(self))
            atexit.register(self._atexit_cb)
        if self._background:
            self._thread = threading.Thread(
                target=self._run_writer, name=f"recorder:{self.path.name}", daemon=True
            )
            self._thread.start()
        return self

    def _metadata(self, now: _dt.datetime) -> dict[str, str]:
        rate = self._control_rate_hz
        md: dict[str, str] = {
            "mission_name": self.mission,
            "mission_path": str(self._mission_path or ""),
            "mission_toml": self._mission_toml or "",
            "controller": self.controller,
            "control_rate_hz": "" if rate is None else repr(float(rate)),
            "start_time_utc": now.isoformat(),
            "start_time_ns": str(self._wall0_ns),
            "hostname": platform.node(),
        }
        if self._targets is not None:
            for key, value in zip(("target_xi1", "target_xi2"), self._targets, strict=True):
                md[key] = _encode(np.asarray(value, dtype=float).reshape(3))
        md.update(_versions())
        md.update(_git_info())
        md.update({str(k): str(v) for k, v in self._extra_metadata.items()})
        return md

    def close(self, reason: str = "normal") -> None:
        """Write what is queued, then the summary and an end metadata record; idempotent."""
        self._stop.set()
        self._wake.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=10.0)
        with self._locked():
            self._close_locked(reason)

    def request_close(self, reason: str = "signal") -> None:
        """Close from a signal handler (or any thread) without deadlocking.

        If this very thread is inside the writer (the signal interrupted a
        flush), the close is deferred until that write is done.
        """
        if self._lock_owner == threading.get_ident():
            self._close_requested = reason
            return
        self._stop.set()
        self._wake.set()
        if self._lock.acquire(timeout=10.0):
            self._lock_owner = threading.get_ident()
            try:
                self._close_locked(reason)
            finally:
                self._lock_owner = None
                self._lock.release()
        else:  # the writer thread is stuck (disk): leave it a note
            self._close_requested = reason

    @contextlib.contextmanager
    def _locked(self) -> Iterator[None]:
        with self._lock:
            self._lock_owner = threading.get_ident()
            try:
                yield
            finally:
                self._lock_owner = None
        if self._close_requested is not None and not self._closed:
            reason, self._close_requested = self._close_requested, None
            with self._lock:
                self._lock_owner = threading.get_ident()
                try:
                    self._close_locked(reason)
                finally:
                    self._lock_owner = None

    def _close_locked(self, reason: str) -> None:
        if self._closed or not self._opened:
            self._closed = True
            self._stop.set()
            return
        if self._atexit_cb is not None:
            atexit.unregister(self._atexit_cb)
            self._atexit_cb = None
        try:
            self._drain_locked(yield_gil=False)
            self._closed = True
            self._stop.set()
            if self.error is None and self._file is not None:
                end = {
                    "reason": reason,
                    "end_time_utc": _dt.datetime.now(_dt.UTC).isoformat(),
                    "end_time_ns": str(self.now_ns()),
                    "dropped": str(self.stats.dropped),
                    "message_counts": json.dumps(self.stats.messages),
                }
                self._writer.add_metadata(logschema.END_METADATA_NAME, end)
                self._writer.finish()
                self._file.flush()
                os.fsync(self._file.fileno())
        except OSError as exc:
            self._fail(exc)
        finally:
            self._closed = True
            if self._file is not None:
                try:
                    self._file.close()
                except OSError as exc:
                    self._fail(exc)
                self._file = None

    @property
    def closed(self) -> bool:
        """True once closed (or failed)."""
        return self._closed

    # ---------------------------------------------------------------- clock

    def now_ns(self) -> int:
        """Current log time: wall-clock ns at open plus monotonic time since (never jumps)."""
        return self._wall0_ns + (time.monotonic_ns() - self._mono0_ns)

    def log_time_ns(self, monotonic_s: float) -> int:
        """Log time of an instant given on :func:`time.monotonic` (e.g. a tick's deadline)."""
        return self._wall0_ns + (int(monotonic_s * 1e9) - self._mono0_ns)

    # ---------------------------------------------------------------- writing

    def record(self, topic: str, log_time_ns: int | None, message: Mapping[str, Any]) -> None:
        """Append one message to ``topic``'s channel.

        Parameters
        ----------
        topic
            A channel of the catalogue (or of ``extra_channels``).
        log_time_ns
            Log time, ns on the recorder's clock (:meth:`now_ns`,
            :meth:`log_time_ns`); ``None`` means now.
        message
            A JSON-able mapping; numpy arrays/scalars and dataclasses are converted.

        Raises
        ------
        UnknownTopicError
            ``topic`` is not a channel of this recorder.
        MessageValidationError
            The message cannot be encoded, or (with ``validate``) does not fit its schema.

        Notes
        -----
        After :meth:`close` or a disk error, messages are dropped and counted
        (``stats.dropped``) instead of raising: recording must never stop a flight.
        Thread-safe.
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
        if self._closed or self._writer is None:
            self._queue.clear()
            return
        add = self._writer.add_message
        popleft = self._queue.popleft
        n = 0
        try:
            while True:
                try:
                    cid, t, data, seq = popleft()
                except IndexError:
                    break
                try:
                    add(channel_id=cid, log_time=t, data=data, publish_time=t, sequence=seq)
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
        if self._closed:
            return
        t0 = time.perf_counter()
        try:
            self._writer.flush()
        except (OSError, ValueError) as exc:  # disk full, I/O error, file closed under us
            self._fail(exc)
            return
        dt = time.perf_counter() - t0
        self._last_flush = time.monotonic()
        st = self.stats
        st.flushes += 1
        st.flush_s_total += dt
        st.flush_s_max = max(st.flush_s_max, dt)
        if self._file is not None:
            with contextlib.suppress(OSError, ValueError):
                st.bytes_written = self._file.tell()

    def _run_writer(self) -> None:
        # Once per interval: queued messages into the chunk (yielding between
        # batches), then compress and write it (zstd and file I/O release the GIL).
        while not self._stop.is_set():
            self._wake.wait(self.flush_interval_s)
            self._wake.clear()
            if self._stop.is_set():
                break
            try:
                with self._locked():
                    if self._queue and not self._closed:
                        self._drain_locked(yield_gil=True)
                        self._flush_locked()
            except Exception as exc:  # never let the thread die silently
                _log.error("flight recorder writer thread: %s", exc)
                self._fail(exc)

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
        self._stop.set()
        self._queue.clear()


class _WeakRecorder:
    """Weak reference that does not keep a forgotten recorder alive until exit."""

    def __init__(self, rec: FlightRecorder) -> None:
        import weakref

        self._ref = weakref.ref(rec)

    def __call__(self) -> FlightRecorder | None:
        return self._ref()


def _close_at_exit(ref: _WeakRecorder) -> None:
    rec = ref()
    if rec is not None and not rec.closed:
        rec.close("atexit")


# --------------------------------------------------------------------------- reading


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

    def __len__(self) -> int:
        return len(self.messages)

    def times(self, t0_ns: int) -> NDArray[np.float64]:
        """Log times in seconds after ``t0_ns``."""
        return (self.log_time_ns - t0_ns).astype(np.float64) * 1e-9

    def field(self, key: str) -> NDArray[np.float64]:
        """One field of every message as a float array.

        ``(N,)`` for a scalar field, ``(N, k)`` for a vector (nested lists are
        flattened row-major). Missing fields, ``null`` and rows whose size
        differs from the first one become NaN. ``key`` may be dotted
        (``input_ages.swing``).
        """
        parts = key.split(".")
        values: list[Any] = []
        for msg in self.messages:
            value: Any = msg
            for part in parts:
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
        (``/truth`` only if the log has truth at all).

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
        topics = [
            t for t in expected if t != logschema.TRUTH_TOPIC or log.has(logschema.TRUTH_TOPIC)
        ]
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
