"""Child processes and free loopback ports: the one launcher of TwinLift.

:class:`ChildProcess` starts a command in its own process group (so a Ctrl-C in a
terminal reaches only the supervisor, and a stop reaches the child's own children
too), reads its merged output on a thread, keeps the tail, lets the caller wait for
a line (a ready line, an address) with a deadline, and stops it with a signal, then
SIGKILL. With ``die_with_parent`` the kernel sends SIGTERM to the child if the
supervisor dies without tearing it down (Linux ``PR_SET_PDEATHSIG``).

``groundstation sim`` (the emulated-stack supervisor), the tests and the benchmarks
all start TwinLift's daemons through it.

Note on ``die_with_parent``: Linux sends the signal when the *thread* that
forked the child ends, not only the process. Start long-lived children from a
thread that lives as long as they should (the main thread, or a worker that
stays until the children are stopped).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

from twinlift.errors import TwinLiftError

__all__ = [
    "ChildProcess",
    "ChildProcessError",
    "console_command",
    "free_udp_port",
    "free_udp_ports",
    "free_tcp_port",
    "UdpPortReservation",
]

#: Console scripts of the installed distribution and the module each runs.
CONSOLE_MODULES = {
    "groundstation": "groundstation.cli",
    "sim-bridge": "sim_bridge.cli",
    "swing-sensor": "swing_sensor.cli",
    "onboard": "onboard.cli",
}


class ChildProcessError(TwinLiftError):  # noqa: A001 - ours, under TwinLiftError
    """A child could not be started, died early or did not print what it should."""


def free_udp_ports(n: int, host: str = "127.0.0.1", avoid: Iterable[int] = ()) -> list[int]:
    """``n`` distinct UDP ports free on ``host`` now (bound together, then released).

    ``avoid``: ports not to return although free now, such as ports already handed to
    another program that has not bound them yet.
    """
    avoided = set(avoid)
    socks = []
    try:
        ports: list[int] = []
        while len(ports) < n:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind((host, 0))
            socks.append(s)  # held until the end, so the kernel never hands it out twice
            port = int(s.getsockname()[1])
            if port not in avoided:
                ports.append(port)
        return ports
    finally:
        for s in socks:
            s.close()


class UdpPortReservation:
    """UDP ports held bound (``SO_REUSEADDR``) until the program they are meant for binds them.

    A port picked by :func:`free_udp_ports` is released at once, so any bind to port 0
    before its real owner binds it (a router's ephemeral port, another picker) can be
    handed the same port: two programs then share it and talk to themselves. A
    reservation keeps the port in use: the kernel gives it to nobody, and a later bind
    with ``SO_REUSEADDR`` (TwinLift's ``udpin`` endpoints, the truth receiver) still
    succeeds and from then on receives every datagram (Linux delivers to the newest of
    such sockets). The reservation never reads; :meth:`close` it when the run ends.

    Only binds that set ``SO_REUSEADDR`` themselves can still land on a held port, so
    TwinLift never sets it on a port-0 bind (:class:`onboard.endpoints.UdpLink`).
    """

    def __init__(self, n: int, host: str = "127.0.0.1") -> None:
        self._socks: list[socket.socket] = []
        try:
            for _ in range(n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self._socks.append(s)
                # Bound first, flagged after: a port-0 bind that sets SO_REUSEADDR
                # first may be handed a port other SO_REUSEADDR sockets hold.
                s.bind((host, 0))
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        except BaseException:
            self.close()
            raise
        #: The reserved ports, in order.
        self.ports = [int(s.getsockname()[1]) for s in self._socks]

    def close(self) -> None:
        """Release the ports."""
        for s in self._socks:
            s.close()
        self._socks = []

    def __enter__(self) -> UdpPortReservation:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port free on ``host`` right now."""
    return free_udp_ports(1, host)[0]


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on ``host`` right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def console_command(name: str) -> list[str]:
    """How to run TwinLift's console script ``name``: the one beside this interpreter
    (the venv), else on PATH, else ``python -m`` its module."""
    exe = Path(sys.executable).with_name(name)
    if exe.exists():
        return [str(exe)]
    found = shutil.which(name)
    if found:
        return [found]
    return [sys.executable, "-m", CONSOLE_MODULES[name]]


def _die_with_parent() -> None:  # pragma: no cover - runs in the child
    with contextlib.suppress(Exception):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


class ChildProcess:
    """One child in its own process group; its output is kept (tail) and scanned for lines.

    Parameters
    ----------
    name
        For messages (``sim-bridge``, ``router1``...).
    argv
        Command line.
    essential
        Whether its death must end what it serves (the emulator) or only be reported
        (the sensor, a router: a mission policy handles what follows).
    env
        Extra environment variables.
    stop_signal
        The signal :meth:`stop` sends first (SIGKILL follows after its timeout).
    keep_lines
        How many output lines are kept.
    die_with_parent
        SIGTERM the child if this process dies.
    """

    def __init__(
        self,
        name: str,
        argv: Sequence[str],
        *,
        essential: bool = True,
        env: Mapping[str, str] | None = None,
        stop_signal: int = signal.SIGTERM,
        keep_lines: int = 500,
        die_with_parent: bool = True,
        cwd: str | os.PathLike[str] | None = None,
    ) -> None:
        self.name = name
        self.argv = list(argv)
        self.essential = essential
        self.env = dict(os.environ, **(env or {}), PYTHONUNBUFFERED="1")
        self.stop_signal = stop_signal
        self.die_with_parent = die_with_parent
        self.cwd = cwd
        self.proc: subprocess.Popen[str] | None = None
        self.lines: deque[str] = deque(maxlen=keep_lines)
        self.line_count = 0  # lines ever read (the deque keeps the last keep_lines)
        self._cond = threading.Condition()
        self._reader: threading.Thread | None = None
        self.stopping = False

    def start(self) -> ChildProcess:
        """Spawn it (stdout and stderr merged, read by a thread)."""
        try:
            self.proc = subprocess.Popen(
                self.argv,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                text=True,
                errors="replace",
                bufsize=1,
                env=self.env,
                cwd=self.cwd,
                start_new_session=True,
                preexec_fn=_die_with_parent if self.die_with_parent else None,
            )
        except OSError as e:
            raise ChildProcessError(f"{self.name}: cannot start {self.argv[0]}: {e}") from e
        self._reader = threading.Thread(target=self._read, name=f"{self.name}-out", daemon=True)
        self._reader.start()
        return self

    def __enter__(self) -> ChildProcess:
        if self.proc is None:
            self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _read(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append(line.rstrip("\n"))
                self.line_count += 1
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc else None

    @property
    def returncode(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def output(self) -> list[str]:
        """Every kept line."""
        with self._cond:
            return list(self.lines)

    def tail(self, n: int = 15) -> str:
        """The last ``n`` lines of its output."""
        with self._cond:
            return "\n".join(list(self.lines)[-n:])

    def wait_line(self, pattern: re.Pattern[str] | str, timeout_s: float) -> re.Match[str]:
        """Block until a line matches ``pattern`` (a ``str`` is literal); else the error.

        Lines printed before the call count too (as far as the kept tail reaches).
        """
        rx = re.compile(re.escape(pattern)) if isinstance(pattern, str) else pattern
        deadline = time.monotonic() + timeout_s
        seen = self.line_count - len(self.lines)
        with self._cond:
            while True:
                fresh = min(self.line_count - seen, len(self.lines))
                for line in list(self.lines)[len(self.lines) - fresh :]:
                    m = rx.search(line)
                    if m:
                        return m
                seen = self.line_count
                reader_done = self._reader is None or not self._reader.is_alive()
                if self.returncode is not None and reader_done:
                    raise ChildProcessError(
                        f"{self.name} exited with {self.returncode} before printing "
                        f"{rx.pattern!r}:\n{self.tail()}"
                    )
                left = deadline - time.monotonic()
                if left <= 0:
                    raise ChildProcessError(
                        f"{self.name}: no {rx.pattern!r} within {timeout_s} s:\n{self.tail()}"
                    )
                self._cond.wait(min(left, 0.2))

    def wait(self, timeout_s: float) -> int | None:
        """Wait for it to exit on its own; its exit code, or None if it still runs."""
        if self.proc is None:
            return None
        try:
            rc = self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            return None
        if self._reader is not None:
            self._reader.join(2.0)
        return rc

    def signal(self, sig: int) -> None:
        """Send ``sig`` to its process group."""
        if self.proc is not None and self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.proc.pid, sig)

    def stop(self, timeout_s: float = 5.0, sig: int | None = None) -> int | None:
        """``sig`` (default :attr:`stop_signal`) to its process group, SIGKILL after
        ``timeout_s``; its exit code."""
        self.stopping = True
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.signal(self.stop_signal if sig is None else sig)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5.0)
        else:
            # It died on its own: its group may still hold grandchildren.
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.proc.pid, signal.SIGKILL)
        if self._reader is not None:
            self._reader.join(2.0)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        return self.proc.returncode
