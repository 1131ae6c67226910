"""The laptop's end of the signed WiFi hop: one ``onboard router --role ground`` per vehicle.

MAVSDK 4 cannot sign MAVLink, so the flight app starts, for vehicle i, the same router
the vehicles run, in its ground role (``onboard.launch.router_argv``)::

    onboard router --role ground --local udpout://127.0.0.1:M_i --network udpin://HOST:PORT \\
        --key K_i --sysid i --name gs-q<i> --status-file DIR/gs-q<i>.json --status-interval 0.5

``--network`` is where vehicle i's router sends (``links.vehicles[i]``); the router
verifies every frame from there and signs what it sends back; ``--sysid i`` makes it
drop, as ``foreign``, frames of any other system id; MAVSDK listens on
``udpin://127.0.0.1:M_i`` (a free port): only this router talks to it, on loopback.
``links.insecure`` (``--insecure``) passes ``--insecure`` instead of the key.

:class:`GroundRouters` starts them (the ready line gives the ports the kernel chose),
keeps their JSON status (the link health's source,
:mod:`~groundstation.flight.link_health`), and supervises them: a router that dies
means no command reaches its vehicle, so it is reported as a fault event and
restarted on the same network port (the vehicle's router accepts the new one after
its first verified frame). Every child is started from the event loop's thread
(its parent-death signal is tied to that thread), without blocking the loop.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import shutil
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

from groundstation.errors import GroundStationError
from groundstation.flight.config import LinksConfig
from onboard.launch import ReadyLine, parse_ready_line, router_argv
from twinlift.procs import ChildProcess, console_command, free_udp_ports

__all__ = [
    "GroundRouterError",
    "RouterEvent",
    "GroundRouterSpec",
    "GroundRouter",
    "GroundRouters",
]

#: How long a (re)started router may take to print its ready line.
READY_TIMEOUT_S = 15.0
#: Waits between restart attempts of a router that keeps dying.
RESTART_BACKOFF_S = (0.0, 0.5, 1.0, 2.0)


class GroundRouterError(GroundStationError):
    """A ground router could not be started (the message has its output)."""


@dataclass(frozen=True)
class RouterEvent:
    """Something that happened to a ground router, for the flight log."""

    t_mono: float
    index: int
    kind: Literal["fault", "info"]
    message: str


@dataclass(frozen=True)
class GroundRouterSpec:
    """What one ground router is started with."""

    index: int
    name: str
    network: str
    mavsdk_port: int
    key: Path | None
    sysid: int
    status_file: Path
    status_interval_s: float = 0.5


class GroundRouter:
    """One ground-role router child: its start, ready line, status file and restarts.

    Parameters
    ----------
    spec
        How to start it.
    command
        The ``onboard`` command (default: the console script beside this interpreter).
    """

    def __init__(self, spec: GroundRouterSpec, command: Sequence[str] | None = None) -> None:
        self.spec = spec
        self.network = spec.network
        self.command = list(command) if command is not None else console_command("onboard")
        self.child: ChildProcess | None = None
        self.ready: ReadyLine | None = None
        self.starts = 0
        self.restarts = 0
        #: The latest JSON status the router wrote, and when it was read (monotonic).
        self.status: dict[str, Any] | None = None
        self.status_t = 0.0
        self._status_mtime = 0.0
        #: When the supervisor last found it dead (monotonic): its vehicle's link was lost then.
        self.died_t: float | None = None

    @property
    def index(self) -> int:
        return self.spec.index

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def mavsdk_url(self) -> str:
        """Where MAVSDK listens for this vehicle."""
        return f"udpin://127.0.0.1:{self.spec.mavsdk_port}"

    @property
    def signing(self) -> bool:
        return self.spec.key is not None

    def argv(self) -> list[str]:
        """The command line (the network endpoint as first opened, on a restart)."""
        s = self.spec
        return [
            *self.command,
            "router",
            *router_argv(
                role="ground",
                local=f"udpout://127.0.0.1:{s.mavsdk_port}",
                network=[self.network],
                key=s.key,
                name=s.name,
                sysid=s.sysid,
                status_file=s.status_file,
                status_interval_s=s.status_interval_s,
            ),
        ]

    def spawn(self) -> None:
        """Start the child (returns at once; :meth:`wait_ready` waits for its ready line)."""
        self.ready = None
        self.status = None
        self.child = ChildProcess(self.name, self.argv(), essential=False).start()
        self.starts += 1

    @property
    def alive(self) -> bool:
        return self.child is not None and self.child.running

    @property
    def pid(self) -> int | None:
        return None if self.child is None else self.child.pid

    def setpoint_address(self) -> tuple[str, int] | None:
        """Where the loop sends its setpoints (this router's local socket), None while down.

        A restarted router binds a new port: asked at every send.
        """
        ready = self.ready
        return ready.local_socket if ready is not None and self.alive else None

    def exit_note(self) -> str:
        """How the child ended, with its last lines."""
        child = self.child
        if child is None:
            return "not started"
        last = child.tail(1).strip()
        return f"exited with {child.returncode}" + (f" (last said: {last[-160:]})" if last else "")

    async def wait_ready(self, timeout_s: float = READY_TIMEOUT_S) -> ReadyLine:
        """The router's ready line (polled, the event loop keeps running)."""
        child = self.child
        if child is None:
            raise GroundRouterError(f"{self.name}: not started")
        deadline = time.monotonic() + timeout_s
        while True:
            for line in child.output():
                ready = parse_ready_line(line)
                if ready is not None:
                    self.ready = ready
                    # A port 0 became a real one: a restart must listen there again.
                    self.network = ready.network[0]
                    return ready
            if not child.running:
                raise GroundRouterError(f"ground router {self.name} {self.exit_note()}".rstrip())
            if time.monotonic() > deadline:
                raise GroundRouterError(
                    f"ground router {self.name}: no ready line within {timeout_s:g} s:\n"
                    f"{child.tail(5)}"
                )
            await asyncio.sleep(0.02)

    def read_status(self, now: float) -> bool:
        """Re-read the status file if it changed; whether a new status was read."""
        path = self.spec.status_file
        try:
            mtime = path.stat().st_mtime
            if mtime == self._status_mtime:
                return False
            status = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return False
        if not isinstance(status, dict):
            return False
        self._status_mtime = mtime
        self.status = status
        self.status_t = now
        return True

    def stop(self) -> None:
        """SIGTERM (SIGKILL after a deadline)."""
        if self.child is not None:
            self.child.stop(timeout_s=3.0)


def _path(name: str | None) -> Path | None:
    return Path(name) if name else None


class GroundRouters:
    """The ground routers of one flight (an async context manager); see the module docstring.

    Parameters
    ----------
    links
        ``[links]``: where the vehicles send (``vehicles``), their system ids, the key
        files or ``insecure``, the status interval.
    workdir
        Where the status files go (default: a temporary directory, removed at the end).
    command
        The ``onboard`` command (tests).
    names
        The routers' names (default ``gs-q1``, ``gs-q2``).
    """

    def __init__(
        self,
        links: LinksConfig,
        workdir: Path | None = None,
        *,
        command: Sequence[str] | None = None,
        names: Sequence[str] = ("gs-q1", "gs-q2"),
    ) -> None:
        problem = links.signing_problem()
        if problem is not None:
            raise problem
        self.links = links
        self._own_workdir = workdir is None
        self.workdir = (
            Path(workdir)
            if workdir is not None
            else Path(tempfile.mkdtemp(prefix="twinlift-gs-routers-"))
        )
        self.workdir.mkdir(mode=0o700, parents=True, exist_ok=True)
        # Not a port the links name: those belong to programs that may not have bound
        # them yet (the routers' own network ports, the truth receiver).
        ports = free_udp_ports(2, avoid=_named_ports((*links.vehicles, links.truth)))
        keys: Sequence[str | None] = (
            links.keys if links.keys is not None and not links.insecure else (None, None)
        )
        self.routers = [
            GroundRouter(
                GroundRouterSpec(
                    index=i,
                    name=names[i],
                    network=links.vehicles[i],  # the router reads the URL
                    mavsdk_port=ports[i],
                    key=_path(keys[i]),
                    sysid=links.system_ids[i],
                    status_file=self.workdir / f"{names[i]}.json",
                    status_interval_s=links.router_status_interval_s,
                ),
                command,
            )
            for i in range(2)
        ]
        #: Deaths and restarts, for the flight log (drained by the link monitor).
        self.events: collections.deque[RouterEvent] = collections.deque(maxlen=256)
        self._task: asyncio.Task[None] | None = None
        self._backoff = [0, 0]

    @property
    def mavsdk_urls(self) -> list[str]:
        """MAVSDK's connection per vehicle."""
        return [r.mavsdk_url for r in self.routers]

    @property
    def signing(self) -> bool:
        return all(r.signing for r in self.routers)

    def describe(self) -> str:
        """One line for the log and ``sim``'s start message."""
        parts = []
        for r in self.routers:
            net = r.ready.network[0] if r.ready else r.network
            parts.append(f"{r.name} pid {r.pid} {net} -> MAVSDK 127.0.0.1:{r.spec.mavsdk_port}")
        mode = "signed" if self.signing else "INSECURE (no signing)"
        return f"ground routers {mode}: " + "; ".join(parts)

    async def start(self) -> GroundRouters:
        """Start both routers and wait for their ready lines; :class:`GroundRouterError`."""
        for r in self.routers:
            r.spawn()
        try:
            for r in self.routers:
                await r.wait_ready()
        except BaseException:
            self.stop()
            raise
        self._task = asyncio.create_task(self._supervise(), name="ground-routers")
        return self

    async def _supervise(self) -> None:
        interval = min(0.25, self.links.router_status_interval_s / 2)
        while True:
            now = time.monotonic()
            for r in self.routers:
                r.read_status(now)
                if not r.alive:
                    await self._restart(r)
            await asyncio.sleep(interval)

    async def _restart(self, r: GroundRouter) -> None:
        i = r.index
        r.died_t = time.monotonic()
        self.events.append(
            RouterEvent(
                time.monotonic(),
                i,
                "fault",
                f"ground router {r.name} (pid {r.pid}) {r.exit_note()}: no command reaches "
                f"vehicle {i + 1}; restarting it",
            )
        )
        await asyncio.sleep(RESTART_BACKOFF_S[min(self._backoff[i], len(RESTART_BACKOFF_S) - 1)])
        t0 = time.monotonic()
        r.spawn()
        r.restarts += 1
        try:
            await r.wait_ready()
        except GroundRouterError as e:
            self._backoff[i] += 1
            self.events.append(RouterEvent(time.monotonic(), i, "fault", f"restart failed: {e}"))
            return
        self._backoff[i] = 0
        self.events.append(
            RouterEvent(
                time.monotonic(),
                i,
                "info",
                f"ground router {r.name} restarted (pid {r.pid}, restart {r.restarts}) in "
                f"{time.monotonic() - t0:.2f} s on {r.network}",
            )
        )

    def stop(self) -> None:
        """Stop the supervisor and both routers; remove the working directory if ours."""
        if self._task is not None:
            self._task.cancel()
            self._task = None
        for r in self.routers:
            r.stop()
        if self._own_workdir:
            shutil.rmtree(self.workdir, ignore_errors=True)

    async def __aenter__(self) -> GroundRouters:
        return await self.start()

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(BaseException):
                await task
        await asyncio.to_thread(self.stop)


def _named_ports(urls: Sequence[str]) -> set[int]:
    """The ports of ``urls`` that end in ``:PORT`` (``udpin://H:P``, ``udp://H:P``...)."""
    ports = set()
    for url in urls:
        port = url.rpartition(":")[2]
        if port.isdigit():
            ports.add(int(port))
    return ports
