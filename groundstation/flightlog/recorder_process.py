"""The flight log's writer in a process of its own: the control process only hands records over.

:class:`RecorderProcess` is a :class:`~groundstation.flightlog.sink.LogSink`. Its
``record`` appends ``(topic, log time, message)`` to a list (no JSON, no
compression, no file I/O, no thread in the control process); :meth:`RecorderProcess.pump`,
which the flight's log pump calls between ticks every 20 ms (and ``record`` itself
when nobody did for :attr:`RecorderProcess.SEND_AFTER_S`), pickles that batch and
writes it to the recorder's stdin, a pipe set non-blocking: a slow or stuck recorder
never blocks the caller, what does not fit waits in a bounded buffer and beyond it is
dropped and counted. The recorder process (``python -m
groundstation.flightlog.recorder_process``) feeds every record to a
:class:`~groundstation.flightlog.recorder.FlightRecorder` on the control process's
:class:`~groundstation.flightlog.sink.LogClock`: it receives exactly the records an
in-process recorder would, and keeps its guarantees (flushed at least once a second).

* Normal or aborted exit: :meth:`RecorderProcess.close` sends what is left and a close
  frame, waits for the recorder to write the summary, and reads its final counters.
* The ground station killed: the pipe reaches end-of-file, the recorder writes what it
  received and closes the file properly (what is lost is the last unsent batch, 20 ms).
* The recorder dead: noticed by the next ``pump`` (its exit code, or the pipe broken),
  reported once on stderr and in :attr:`RecorderProcess.error` (the mission policy's
  ``log_lost`` decides whether the flight goes on); later records are counted as dropped.

The recorder's process ignores SIGINT (a Ctrl-C in the terminal is for the flight app,
which closes the log when it is done) and runs in its own session.

Frames on the pipe: 4-byte little-endian length, then a pickled ``(kind, payload)``:
``("open", options)``, ``("records", [(topic, t_ns, message), ...])``,
``("close", reason)``. The recorder answers on its stdout with JSON lines:
``{"opened": path}``, ``{"stats": {...}}`` about once a second, ``{"error": text}``,
``{"closed": {...}}``.
"""

from __future__ import annotations

import contextlib
import copyreg
import errno
import fcntl
import io
import json
import os
import pickle
import select
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

from groundstation.flightlog import schema as logschema
from groundstation.flightlog.errors import RecorderError, UnknownTopicError
from groundstation.flightlog.provenance import Provenance
from groundstation.flightlog.schema import ChannelSpec
from groundstation.flightlog.sink import LogClock

if TYPE_CHECKING:
    from groundstation.missions import Mission

__all__ = ["RecorderProcess"]

_HEADER = struct.Struct("<I")
_F_SETPIPE_SZ = 1031  # fcntl: grow a pipe's buffer (Linux)
#: Records one message of the flight: topic, log time (ns), message.
Record = tuple[str, int, Mapping[str, Any]]


def _as_list(a: np.ndarray) -> tuple[type[list[Any]], tuple[list[Any]]]:
    return list, (a.tolist(),)


def _as_float(x: np.floating[Any]) -> tuple[type[float], tuple[float]]:
    return float, (float(x),)


def _as_int(x: np.integer[Any]) -> tuple[type[int], tuple[int]]:
    return int, (int(x),)


def _as_bool(x: np.bool_) -> tuple[type[bool], tuple[bool]]:
    return bool, (bool(x),)


#: numpy goes over as plain lists and numbers: its own pickling costs ~15 us an array (measured),
#: a list ~1 us, and the log writes JSON lists anyway.
_DISPATCH: dict[Any, Any] = {
    **copyreg.dispatch_table,
    np.ndarray: _as_list,
    np.float64: _as_float,
    np.float32: _as_float,
    np.int64: _as_int,
    np.int32: _as_int,
    np.bool_: _as_bool,
}


def _frame(kind: str, payload: Any) -> bytes:
    f = io.BytesIO()
    f.write(b"\0\0\0\0")
    p = pickle.Pickler(f, protocol=pickle.HIGHEST_PROTOCOL)
    p.dispatch_table = _DISPATCH
    p.dump((kind, payload))
    buf = f.getbuffer()
    _HEADER.pack_into(buf, 0, len(buf) - _HEADER.size)
    del buf
    return f.getvalue()


class RecorderProcess:
    """A :class:`LogSink` whose writer runs in a child process (see the module docstring).

    Parameters
    ----------
    path, log_dir
        As :class:`~groundstation.flightlog.recorder.FlightRecorder`'s: the file, or the
        directory of a :func:`~groundstation.flightlog.recorder.default_log_path` name.
    provenance
        What the metadata record says.
    extra_channels
        Channels beyond the catalogue.
    start_timeout_s
        How long the recorder may take to open the file.
    max_pending_bytes
        Pickled records waiting for a slow recorder beyond which batches are dropped.
    options
        The recorder's own (``validate``, ``flush_interval_s``, ``compression``...).
    """

    #: ``record`` sends the batch itself when ``pump`` was not called for this long, s.
    SEND_AFTER_S = 0.2

    def __init__(
        self,
        path: str | os.PathLike[str] | None = None,
        *,
        log_dir: str | os.PathLike[str] | None = None,
        provenance: Provenance,
        extra_channels: Sequence[ChannelSpec] = (),
        start_timeout_s: float = 30.0,
        max_pending_bytes: int = 64 * 1024 * 1024,
        **options: Any,
    ) -> None:
        if path is None and log_dir is None:
            raise RecorderError("RecorderProcess needs a path or a log_dir")
        self._options: dict[str, Any] = {
            "path": None if path is None else str(path),
            "log_dir": None if log_dir is None else str(log_dir),
            "provenance": provenance,
            "extra_channels": list(extra_channels),
            **options,
        }
        self._topics = frozenset(logschema.TOPICS) | {c.topic for c in extra_channels}
        self.start_timeout_s = start_timeout_s
        self.max_pending_bytes = max_pending_bytes
        self.path: Path | None = None
        self.error: BaseException | None = None
        #: The recorder's last reported counters (``messages``, ``dropped``, ``flushes``...).
        self.remote: dict[str, Any] = {}
        self._clock: LogClock | None = None
        self._proc: subprocess.Popen[bytes] | None = None
        self._batch: list[Record] = []
        self._out = bytearray()
        self._status = b""
        self._last_send = 0.0
        self._dropped = 0
        self._sent = 0
        self._closed = False

    @classmethod
    def for_mission(
        cls,
        mission: Mission,
        controller: str,
        *,
        log_dir: str | os.PathLike[str] = "logs",
        extra_metadata: Mapping[str, str] | None = None,
        **options: Any,
    ) -> RecorderProcess:
        """A recorder process writing ``mission`` flown by ``controller`` into ``log_dir``."""
        provenance = Provenance.of_mission(mission, controller, extra_metadata)
        return cls(log_dir=log_dir, provenance=provenance, **options)

    # ---------------------------------------------------------------- lifecycle

    def __enter__(self) -> RecorderProcess:
        return self.open()

    def __exit__(self, exc_type: type[BaseException] | None, exc: object, tb: object) -> None:
        self.close("normal" if exc_type is None else f"exception: {exc_type.__name__}: {exc}")

    def open(self) -> RecorderProcess:
        """Start the recorder, have it open the file; returns ``self`` (RecorderError if not)."""
        if self._proc is not None:
            raise RecorderError("recorder already opened")
        self._clock = LogClock.start()
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "groundstation.flightlog.recorder_process"],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                start_new_session=True,
            )
        except OSError as e:
            raise RecorderError(f"cannot start the recorder process: {e}") from e
        assert self._proc.stdin is not None and self._proc.stdout is not None
        with contextlib.suppress(OSError):
            fcntl.fcntl(self._proc.stdin.fileno(), _F_SETPIPE_SZ, 1 << 20)
        self._write_blocking(_frame("open", {**self._options, "clock": self._clock}))
        deadline = time.monotonic() + self.start_timeout_s
        while self.path is None:
            left = deadline - time.monotonic()
            ready, _, _ = select.select([self._proc.stdout], [], [], max(left, 0.0))
            if not ready:
                self._kill()
                raise RecorderError(
                    f"the recorder did not open the log in {self.start_timeout_s} s"
                )
            line = self._proc.stdout.readline()
            if not line:
                rc = self._proc.wait()
                raise RecorderError(f"the recorder process exited ({rc}) before opening the log")
            msg = json.loads(line)
            if "error" in msg:
                self._kill()
                raise RecorderError(f"the recorder cannot open the log: {msg['error']}")
            if "opened" in msg:
                self.path = Path(msg["opened"])
        for f in (self._proc.stdin, self._proc.stdout):
            os.set_blocking(f.fileno(), False)
        self._last_send = time.monotonic()
        return self

    def close(self, reason: str = "normal") -> None:
        """Send what is left and the close frame; wait for the summary; idempotent."""
        if self._closed:
            return
        self.pump()
        self._closed = True
        proc = self._proc
        if proc is None:
            return
        if self.error is None:
            self._out += _frame("close", reason)
            try:
                self._flush_out(deadline=time.monotonic() + 10.0)
            except OSError as e:
                self._failed(f"cannot send to the recorder: {e}")
        with contextlib.suppress(OSError):
            assert proc.stdin is not None
            proc.stdin.close()
        try:
            proc.wait(60.0)
        except subprocess.TimeoutExpired:
            self._failed("the recorder did not finish the log within 60 s; killed")
            self._kill()
        self._read_status(final=True)
        if proc.returncode not in (0, None) and self.error is None:
            self._failed(f"the recorder process exited with {proc.returncode}")

    def _kill(self) -> None:
        if self._proc is not None and self._proc.poll() is None:
            self._proc.kill()
            with contextlib.suppress(subprocess.TimeoutExpired):
                self._proc.wait(5.0)

    @property
    def closed(self) -> bool:
        """True once closed."""
        return self._closed

    @property
    def pid(self) -> int | None:
        """The recorder's process id (None before :meth:`open`)."""
        return None if self._proc is None else self._proc.pid

    # ---------------------------------------------------------------- LogSink

    @property
    def clock(self) -> LogClock:
        """The log's clock (from :meth:`open` on)."""
        if self._clock is None:
            raise RecorderError("the recorder's clock starts at open()")
        return self._clock

    @property
    def dropped(self) -> int:
        """Records not written: dropped here (recorder dead or too slow) or by the recorder."""
        return self._dropped + int(self.remote.get("dropped", 0))

    def record(self, topic: str, log_time_ns: int | None, message: Mapping[str, Any]) -> None:
        """Take one record (a reference: the caller does not change it afterwards)."""
        if topic not in self._topics:
            raise UnknownTopicError(f"unknown log topic {topic!r}")
        if self._closed or self.error is not None:
            self._dropped += 1
            return
        if log_time_ns is None:
            log_time_ns = self.clock.now_ns()
        self._batch.append((topic, log_time_ns, message))
        if len(self._batch) >= 4096 or time.monotonic() - self._last_send > self.SEND_AFTER_S:
            self.pump()

    def event(self, event: str, log_time_ns: int | None = None, **fields: Any) -> None:
        """A ``/mission/event`` message."""
        self.record(logschema.MISSION_EVENT_TOPIC, log_time_ns, {"event": event, **fields})

    def pump(self) -> None:
        """Send the batch, read the recorder's status, notice its death (never blocks)."""
        self._last_send = time.monotonic()
        proc = self._proc
        if proc is None or self.error is not None:
            self._dropped += len(self._batch)
            self._batch.clear()
            return
        batch, self._batch = self._batch, []
        if batch:
            try:
                frame = _frame("records", batch)
            except Exception:  # noqa: BLE001 - one unpicklable message must not lose the rest
                frame = self._frame_each(batch)
            if len(self._out) + len(frame) > self.max_pending_bytes:
                self._dropped += len(batch)
            else:
                self._out += frame
                self._sent += len(batch)
        try:
            self._flush_out()
        except OSError as e:
            self._failed(f"the recorder process died or stopped reading ({e})")
        self._read_status()
        if self.error is None and proc.poll() is not None:
            self._failed(f"the recorder process died (exit {proc.returncode})")

    def _frame_each(self, batch: list[Record]) -> bytes:
        good = []
        for rec in batch:
            try:
                _frame("records", [rec])
            except Exception:  # noqa: BLE001
                self._dropped += 1
                continue
            good.append(rec)
        return _frame("records", good)

    def _flush_out(self, deadline: float | None = None) -> None:
        """Write the buffer as far as the pipe takes it (until ``deadline``: all of it)."""
        assert self._proc is not None and self._proc.stdin is not None
        fd = self._proc.stdin.fileno()
        while self._out:
            try:
                n = os.write(fd, self._out)
            except BlockingIOError:
                n = 0
            del self._out[:n]
            if not self._out or deadline is None:
                return
            left = deadline - time.monotonic()
            if left <= 0:
                raise OSError(errno.ETIMEDOUT, "recorder not reading")
            select.select([], [fd], [], left)

    def _write_blocking(self, data: bytes) -> None:
        assert self._proc is not None and self._proc.stdin is not None
        self._proc.stdin.write(data)
        self._proc.stdin.flush()

    def _read_status(self, final: bool = False) -> None:
        assert self._proc is not None and self._proc.stdout is not None
        fd = self._proc.stdout.fileno()
        if final:
            os.set_blocking(fd, True)
        while True:
            try:
                chunk = os.read(fd, 65536)
            except (BlockingIOError, OSError):
                break
            if not chunk:
                break
            self._status += chunk
        *lines, self._status = self._status.split(b"\n")
        for line in lines:
            with contextlib.suppress(ValueError):
                msg = json.loads(line)
                if "stats" in msg:
                    self.remote = msg["stats"]
                elif "closed" in msg:
                    self.remote = msg["closed"]
                elif "error" in msg and self.error is None:
                    self._failed(f"the recorder cannot write: {msg['error']}")

    def _failed(self, why: str) -> None:
        if self.error is None:
            self.error = RecorderError(why)
            print(f"groundstation: flight log {self.path}: {why}", file=sys.stderr, flush=True)
        self._dropped += len(self._batch)
        self._batch.clear()
        self._out.clear()

    def health(self) -> dict[str, Any]:
        """Counters for the flight's end event."""
        return {"sent": self._sent, "dropped_here": self._dropped, "recorder": dict(self.remote)}


# --------------------------------------------------------------------------- the process


def _read_exact(f: IO[bytes], n: int) -> bytes | None:
    buf = b""
    while len(buf) < n:
        chunk = f.read(n - len(buf))
        if not chunk:
            return None
        buf += chunk
    return buf


def _say(**msg: Any) -> None:
    sys.stdout.write(json.dumps(msg, default=str) + "\n")
    sys.stdout.flush()


def _stats(rec: Any, bad: int) -> dict[str, Any]:
    st = rec.stats
    return {
        "messages": st.message_count,
        "dropped": st.dropped + bad,
        "flushes": st.flushes,
        "flush_s_max": round(st.flush_s_max, 4),
        "bytes_written": st.bytes_written,
    }


def main() -> int:  # pragma: no cover - runs in the recorder's process (tests drive it)
    """The recorder's process: frames from stdin into a FlightRecorder."""
    from groundstation.flightlog.recorder import FlightRecorder

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _terminate)
    stdin = sys.stdin.buffer
    head = _read_exact(stdin, _HEADER.size)
    if head is None:
        return 2
    data = _read_exact(stdin, _HEADER.unpack(head)[0])
    if data is None:
        return 2
    kind, options = pickle.loads(data)
    if kind != "open":
        _say(error=f"first frame {kind!r}, not open")
        return 2
    try:
        rec = FlightRecorder(**options).open()
    except Exception as e:  # noqa: BLE001 - said to the ground station
        _say(error=f"{type(e).__name__}: {e}")
        return 1
    _say(opened=str(rec.path))
    bad = 0
    reason = "ground station gone (its channel ended)"
    try:
        reason, bad = _serve(rec, stdin, reason)
    except _TerminatedError:
        reason = "recorder terminated (SIGTERM)"
    rec.close(reason)
    with contextlib.suppress(OSError):  # the ground station may be gone
        _say(closed=_stats(rec, bad))
    return 0


class _TerminatedError(Exception):
    """SIGTERM: end the log now (a blocking read is not resumed)."""


def _terminate(*_a: Any) -> None:  # pragma: no cover - signal handler
    raise _TerminatedError


def _serve(rec: Any, stdin: IO[bytes], reason: str) -> tuple[str, int]:  # pragma: no cover
    bad = 0
    next_stats = time.monotonic() + 1.0
    while True:
        head = _read_exact(stdin, _HEADER.size)
        data = None if head is None else _read_exact(stdin, _HEADER.unpack(head)[0])
        if data is None:
            break
        kind, payload = pickle.loads(data)
        if kind == "close":
            reason = str(payload)
            break
        for topic, t_ns, message in payload:
            try:
                rec.record(topic, t_ns, message)
            except Exception as e:  # noqa: BLE001 - one bad message must not end the log
                bad += 1
                if bad <= 10:
                    print(f"recorder: {topic}: {type(e).__name__}: {e}", file=sys.stderr)
        if rec.error is not None:
            _say(error=str(rec.error))
        now = time.monotonic()
        if now >= next_stats:
            next_stats = now + 1.0
            _say(stats=_stats(rec, bad))
    return reason, bad


if __name__ == "__main__":
    sys.exit(main())
