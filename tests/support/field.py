"""An emulated field for ``groundstation fly``: the vehicles' side and the station's side.

:class:`Field` starts what a field deployment runs, and then ``groundstation fly``
as a process of its own, exactly as an operator would:

* the vehicles' side: one ``onboard router`` per vehicle (signed with the vehicle's
  key, or ``--insecure``), its flight controller the emulator (``sim-bridge run``,
  both vehicles in one process);
* the station's side: the broker with users, the ACL and TLS
  (:class:`sim_bridge.stack_security.StackSecurity`, as ``groundstation sim``), the
  swing sensor on the emulated IMU, optionally an impairment relay
  (``support/impair.py``, a process) in front of each ground router, and the ground
  station, which starts its own ground routers.

:class:`Topology` says where: all on loopback (ports chosen by the kernel), or in
network namespaces (``ip netns``): one for the ground station, one per vehicle,
joined by veth pairs (10.12.<i>.1 station side, 10.12.<i>.2 vehicle side). Each
namespace has a worker thread that entered it (``setns``): every process of that
side is started from that thread, so it runs in that namespace with no ``ip netns
exec`` and dies with the thread's parent-death signal if the test process dies.
:meth:`Topology.close` kills whatever still runs in a namespace and deletes them
all, also after a failure. Where namespaces cannot be made, :func:`netns_problem`
says why (the tests skip with that reason).
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, TypeVar

from support.impair import RelayProcess

from onboard.keys import generate_key_file
from onboard.launch import parse_ready_line
from twinlift.procs import ChildProcess, console_command, free_udp_ports
from twinlift.tables import dump_toml, read_toml

T = TypeVar("T")
VENV_BIN = Path(sys.executable).parent
CLONE_NEWNET = 0x40000000
IMU_PTY_RE = re.compile(r"sim-bridge: imu pty (\S+)")


# ============================================================================ namespaces


def netns_problem() -> str | None:
    """Why network namespaces cannot be made here (None: they can)."""
    if os.geteuid() != 0:
        return "network namespaces need root (ip netns add)"
    name = f"tl12probe{os.getpid()}"
    try:
        r = subprocess.run(["ip", "netns", "add", name], capture_output=True, text=True)
    except OSError as e:
        return f"no ip command: {e}"
    if r.returncode != 0:
        return f"ip netns add failed: {r.stderr.strip() or r.returncode}"
    subprocess.run(["ip", "netns", "del", name], capture_output=True)
    return None


class Netns:
    """One network namespace and a worker thread inside it (everything started there is in it)."""

    def __init__(self, name: str) -> None:
        self.name = name
        self._executor = ThreadPoolExecutor(1, thread_name_prefix=name, initializer=self._enter)

    def _enter(self) -> None:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        fd = os.open(f"/run/netns/{self.name}", os.O_RDONLY)
        try:
            if libc.setns(fd, CLONE_NEWNET) != 0:
                raise OSError(ctypes.get_errno(), f"setns {self.name}")
        finally:
            os.close(fd)

    def run(self, fn: Callable[..., T], *args: Any) -> T:
        """``fn(*args)`` in this namespace (sockets and processes made there live there)."""
        return self._executor.submit(fn, *args).result()

    def kill_all(self) -> None:
        r = subprocess.run(["ip", "netns", "pids", self.name], capture_output=True, text=True)
        for pid in r.stdout.split():
            with contextlib.suppress(ProcessLookupError, ValueError):
                os.kill(int(pid), signal.SIGKILL)

    def close(self) -> None:
        self.kill_all()
        self._executor.shutdown(wait=True)
        subprocess.run(["ip", "netns", "del", self.name], capture_output=True)


def _ip(*args: str) -> None:
    r = subprocess.run(["ip", *args], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")


class Topology:
    """Where the station and the vehicles run: :meth:`loopback` or :meth:`netns`."""

    def __init__(self, gs: Netns | None = None, vehicles: Sequence[Netns | None] = (None, None)):
        self.gs = gs
        self.vehicles = list(vehicles)
        self.namespaces = [n for n in (gs, *vehicles) if n is not None]

    @classmethod
    def loopback(cls) -> Topology:
        return cls()

    @classmethod
    def netns(cls, tag: str = "tl12") -> Topology:
        """Namespaces TAG-gs, TAG-v1, TAG-v2 and veth pairs (:meth:`close` removes them)."""
        made: list[Netns] = []
        tag = f"{tag}{os.getpid() % 10000}"
        try:
            names = [f"{tag}-gs", f"{tag}-v1", f"{tag}-v2"]
            for name in names:
                subprocess.run(["ip", "netns", "del", name], capture_output=True)  # a leftover
                _ip("netns", "add", name)
                made.append(Netns(name))
                _ip("-n", name, "link", "set", "lo", "up")
            for i in (1, 2):
                gs_if, v_if = f"g{tag[-4:]}v{i}", f"v{tag[-4:]}g{i}"
                _ip("link", "add", gs_if, "type", "veth", "peer", "name", v_if)
                _ip("link", "set", gs_if, "netns", names[0])
                _ip("link", "set", v_if, "netns", names[i])
                _ip("-n", names[0], "addr", "add", f"10.12.{i}.1/24", "dev", gs_if)
                _ip("-n", names[i], "addr", "add", f"10.12.{i}.2/24", "dev", v_if)
                _ip("-n", names[0], "link", "set", gs_if, "up")
                _ip("-n", names[i], "link", "set", v_if, "up")
        except BaseException:
            for n in made:
                n.close()
            raise
        return cls(made[0], made[1:])

    @property
    def isolated(self) -> bool:
        return self.gs is not None

    def station_host(self, i: int) -> str:
        """The station's address as vehicle ``i`` (0, 1) sees it."""
        return f"10.12.{i + 1}.1" if self.isolated else "127.0.0.1"

    def vehicle_host(self, i: int) -> str:
        """Vehicle ``i``'s companion computer's address."""
        return f"10.12.{i + 1}.2" if self.isolated else "127.0.0.1"

    def in_gs(self, fn: Callable[..., T], *args: Any) -> T:
        return self.gs.run(fn, *args) if self.gs is not None else fn(*args)

    def in_vehicle(self, i: int, fn: Callable[..., T], *args: Any) -> T:
        ns = self.vehicles[i]
        return ns.run(fn, *args) if ns is not None else fn(*args)

    def ports(self, n: int) -> list[int]:
        """``n`` UDP ports for the station's side (any free ones; fixed in a namespace)."""
        return self.in_gs(free_udp_ports, n)

    def close(self) -> None:
        for n in self.namespaces:
            n.close()


# ============================================================================ the station


class StationProcess:
    """``groundstation fly ...`` with stdout and stderr read apart (stdout: the JSON result)."""

    def __init__(self, argv: Sequence[str], cwd: Path) -> None:
        self.argv = list(argv)
        self.proc = subprocess.Popen(
            self.argv,
            cwd=cwd,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            stdin=subprocess.DEVNULL,
            text=True,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
            start_new_session=True,
        )
        self.out: list[str] = []
        self.err: list[str] = []
        self._threads = [
            threading.Thread(target=self._pump, args=(self.proc.stdout, self.out), daemon=True),
            threading.Thread(target=self._pump, args=(self.proc.stderr, self.err), daemon=True),
        ]
        for t in self._threads:
            t.start()

    @staticmethod
    def _pump(stream: Any, sink: list[str]) -> None:
        for line in stream:
            sink.append(line.rstrip("\n"))

    @property
    def pid(self) -> int:
        return self.proc.pid

    def finish(self, timeout: float) -> int:
        try:
            rc = self.proc.wait(timeout)
        except subprocess.TimeoutExpired as e:
            raise AssertionError(
                f"{self.argv} did not finish in {timeout} s:\n{self.tail()}"
            ) from e
        for t in self._threads:
            t.join(5)
        return rc

    def json(self) -> Any:
        try:
            return json.loads("\n".join(self.out))
        except ValueError as e:
            raise AssertionError(f"stdout is not JSON ({e}):\n{self.tail()}") from e

    def tail(self, n: int = 40) -> str:
        return "\n".join(["-- stdout:", *self.out[-n:], "-- stderr:", *self.err[-n:]])

    def kill(self) -> None:
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(10)


class Field:
    """The vehicles, the emulator, the broker, the sensor and relays; then ``groundstation fly``.

    Parameters
    ----------
    mission
        A mission file (its ``[links]`` and ``[emulator]`` vehicle links are written here).
    workdir
        Keys, password files, status files, the derived mission.
    topology
        Where each side runs.
    relays
        ``impair.py`` options per vehicle (None: no relay in front of that ground router).
    insecure
        No signing anywhere.
    mirror
        Also send each vehicle's MAVLink to the station's side (for a mode observer):
        ``mirror_ports`` then says where.
    """

    def __init__(
        self,
        mission: Path,
        workdir: Path,
        topology: Topology,
        *,
        relays: Sequence[Sequence[str] | None] = (None, None),
        insecure: bool = False,
        mirror: bool = True,
    ) -> None:
        from sim_bridge.stack_security import StackSecurity

        self.base = Path(mission)
        self.workdir = Path(workdir)
        self.topology = topology
        self.relay_args = list(relays)
        self.insecure = insecure
        self.mirror = mirror
        self.security = StackSecurity(self.workdir, insecure=insecure)
        self.keys: list[Path] = []
        self.children: list[ChildProcess] = []
        self.routers: list[ChildProcess] = []
        self.relays: list[RelayProcess | None] = [None, None]
        self.ground_ports: list[int] = []
        self.mirror_ports: list[int] = []
        self.mission_path = self.workdir / "field.toml"
        self.status_files = [self.workdir / f"q{i + 1}.json" for i in range(2)]
        self.station: StationProcess | None = None

    # -- starting ------------------------------------------------------------------------

    def _spawn(self, child: ChildProcess, where: Callable[..., Any]) -> ChildProcess:
        self.children.append(child)
        where(child.start)
        return child

    def start(self) -> Field:
        topo = self.topology
        self.workdir.mkdir(parents=True, exist_ok=True)
        if not self.insecure:
            keydir = self.workdir / "keys"
            keydir.mkdir(mode=0o700, exist_ok=True)
            self.keys = [keydir / f"q{i + 1}.key" for i in range(2)]
            for k in self.keys:
                generate_key_file(k, force=True)
        broker = topo.in_gs(self.security.start_broker)
        # Station side: the ground routers' network ports, the relays' fronts, mirrors.
        self.ground_ports = topo.ports(2)
        fronts = [topo.in_gs(free_udp_ports, 1, topo.station_host(i))[0] for i in range(2)]
        if self.mirror:
            self.mirror_ports = [
                topo.in_gs(free_udp_ports, 1, topo.station_host(i))[0] for i in range(2)
            ]
        fc_ports = []
        for i in range(2):
            relay_args = self.relay_args[i]
            to = self.ground_ports[i]
            if relay_args is not None:
                relay = RelayProcess(
                    ("127.0.0.1", self.ground_ports[i]),
                    list(relay_args),
                    listen=(topo.station_host(i), fronts[i]),
                )
                topo.in_gs(relay.__enter__)
                self.relays[i] = relay
                to = fronts[i]
            fc_ports.append(self._vehicle_router(i, to))
        self._write_mission(broker.url, fc_ports)
        emu = self._spawn(
            ChildProcess(
                "sim-bridge", [*console_command("sim-bridge"), "run", str(self.mission_path)]
            ),
            topo.in_gs,
        )
        pty = emu.wait_line(IMU_PTY_RE, 30).group(1)
        emu.wait_line("sim-bridge: ready", 30)
        self._sensor(pty, broker.url)
        return self

    def _vehicle_router(self, i: int, station_port: int) -> int:
        topo = self.topology
        argv = [
            *console_command("onboard"), "router",
            "--fc", f"udpin:{topo.vehicle_host(i)}:0",
            "--gcs", f"udpout:{topo.station_host(i)}:{station_port}",
            "--name", f"q{i + 1}", "--sysid", str(i + 1),
            "--status-file", str(self.status_files[i]), "--status-interval", "0.5",
            *(["--insecure"] if self.insecure else ["--key", str(self.keys[i])]),
        ]  # fmt: skip
        if self.mirror:
            argv += ["--gcs", f"udpout:{topo.station_host(i)}:{self.mirror_ports[i]}"]
        router = self._spawn(
            ChildProcess(f"router{i + 1}", argv, essential=False, keep_lines=5000),
            lambda fn, i=i: topo.in_vehicle(i, fn),
        )
        self.routers.append(router)
        ready = parse_ready_line(router.wait_line(re.compile(r"^onboard: ready .*"), 30).group(0))
        assert ready is not None
        return ready.local_port

    def _write_mission(self, broker_url: str, fc_ports: list[int]) -> None:
        from groundstation.missions import load_mission

        raw = json.loads(json.dumps(load_mission(self.base).raw))
        topo = self.topology
        links = self.security.links()
        links.pop("keys", None)
        links.update(
            vehicles=[f"udpin://127.0.0.1:{p}" for p in self.ground_ports],
            truth="",
            router_status_interval_s=0.5,
        )
        if not self.insecure:
            links["keys"] = [str(k) for k in self.keys]
        raw.setdefault("links", {}).update(links)
        emulator = raw.setdefault("emulator", {})
        for i in range(2):
            emulator[f"vehicle{i + 1}"] = {
                "gcs_host": topo.vehicle_host(i),
                "gcs_port": fc_ports[i],
                "bind_host": topo.station_host(i),
            }
        emulator["truth"] = {"enabled": False}
        if "frames" not in raw:
            # Each emulated vehicle reports in its own local frame: what align would measure.
            from sim_bridge.stack import emulated_frames

            raw["frames"] = {"vehicles": [f.as_table() for f in emulated_frames(raw)]}
        self.mission_path.write_text(dump_toml(raw))
        read_toml(self.mission_path)

    def _sensor(self, pty: str, broker_url: str) -> None:
        cfg = self.workdir / "swing-sensor.toml"
        cal = ChildProcess(
            "swing-sensor calibrate",
            [*console_command("swing-sensor"), "calibrate", "--port", pty,
             "--duration", "1", "--output", str(cfg)],
        )  # fmt: skip
        self.topology.in_gs(cal.start)
        rc = cal.wait(30)
        cal.stop()
        if rc != 0:
            raise RuntimeError(f"swing-sensor calibrate failed ({rc}):\n{cal.tail()}")
        self._spawn(
            ChildProcess(
                "swing-sensor",
                [
                    *console_command("swing-sensor"),
                    "run",
                    "--config",
                    str(cfg),
                    "--port",
                    pty,
                    "--broker",
                    broker_url,
                    *self.security.sensor_options(),
                ],
                essential=False,
            ),  # fmt: skip
            self.topology.in_gs,
        )

    # -- flying -------------------------------------------------------------------------

    def fly(self, *args: str) -> StationProcess:
        """``groundstation fly`` the field's mission (``--json --no-view`` and ``args``)."""
        argv = [
            str(VENV_BIN / "groundstation"), "fly", str(self.mission_path), "--json", "--no-view",
            "--log-dir", str(self.workdir / "logs"), *args,
        ]  # fmt: skip
        self.station = self.topology.in_gs(StationProcess, argv, self.workdir)
        return self.station

    def router_status(self, i: int) -> dict[str, Any]:
        """Vehicle ``i``'s router's latest JSON status."""
        return json.loads(self.status_files[i].read_text())

    def blackout(self) -> None:
        """Start each relay's ``--blackout-on-signal`` blackout now."""
        for r in self.relays:
            if r is not None:
                r.blackout()

    def stop(self) -> None:
        if self.station is not None:
            self.station.kill()
        for r in self.relays:
            if r is not None:
                r.stop()
        for c in reversed(self.children):
            c.stop()
        if self.security.broker is not None:
            self.security.broker.close()

    def __enter__(self) -> Field:
        try:
            return self.start()
        except BaseException:
            self.stop()
            raise

    def __exit__(self, *exc: object) -> None:
        self.stop()


# ============================================================================ observing


class ModeObserver:
    """Reads each vehicle's PX4 mode from the heartbeats its router mirrors to ``ports``.

    Make it on the station's side (``topology.in_gs(ModeObserver, ports, hosts)``): its
    sockets live in the namespace they were made in; its thread can run anywhere.
    """

    def __init__(self, ports: Sequence[int], hosts: Sequence[str]) -> None:
        import socket as socket_mod

        from pymavlink.dialects.v20 import common as mav

        self._mav = mav
        self.socks = []
        for host, p in zip(hosts, ports, strict=True):
            s = socket_mod.socket(socket_mod.AF_INET, socket_mod.SOCK_DGRAM)
            # Room for every heartbeat queued while the test thread is busy.
            s.setsockopt(socket_mod.SOL_SOCKET, socket_mod.SO_RCVBUF, 1 << 20)
            s.bind((host, p))
            s.setblocking(False)
            self.socks.append(s)
        self.parsers = [mav.MAVLink(None) for _ in ports]
        for parser in self.parsers:
            parser.robust_parsing = True
        #: sysid -> [(monotonic time, main mode, sub mode, armed)]
        self.modes: dict[int, list[tuple[float, int, int, bool]]] = {1: [], 2: []}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> ModeObserver:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)
        for s in self.socks:
            s.close()

    def _run(self) -> None:
        import select

        parsers = dict(zip(self.socks, self.parsers, strict=True))
        mav = self._mav
        while not self._stop.is_set():
            ready, _, _ = select.select(self.socks, [], [], 0.05)
            for s in ready:
                while True:
                    try:
                        data = s.recv(65536)
                    except OSError:
                        break
                    now = time.monotonic()
                    for m in parsers[s].parse_buffer(data) or []:
                        if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                            sysid = m.get_srcSystem()
                            if sysid in self.modes:
                                armed = bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
                                main, sub = (m.custom_mode >> 16) & 0xFF, m.custom_mode >> 24
                                self.modes[sysid].append((now, main, sub, armed))

    def mode(self, sysid: int) -> tuple[int, int] | None:
        m = self.modes[sysid]
        return (m[-1][1], m[-1][2]) if m else None

    def main_mode(self, sysid: int) -> int | None:
        m = self.mode(sysid)
        return m[0] if m else None

    def last(self) -> dict[int, tuple[float, int, int, bool] | None]:
        return {s: (m[-1] if m else None) for s, m in self.modes.items()}

    def wait(
        self, pred: Callable[[int, int], bool], timeout: float, what: str, station: Any = None
    ) -> float:
        """Wait until ``pred(main, sub)`` holds for both vehicles; the time it did.

        ``station`` (with ``proc`` and ``tail()``): fail at once if it exits first.
        """
        deadline = time.monotonic() + timeout
        while True:
            modes = [self.mode(s) for s in (1, 2)]
            if all(m is not None and pred(*m) for m in modes):
                return time.monotonic()
            if time.monotonic() > deadline:
                raise AssertionError(f"{what}: not within {timeout} s; modes {modes}")
            if station is not None and station.proc.poll() is not None:
                raise AssertionError(f"{what}: the ground station exited first:\n{station.tail()}")
            time.sleep(0.01)

    def seen(self, sysid: int, pred: Callable[[int, int], bool], after: float) -> bool:
        return any(t >= after and pred(main, sub) for t, main, sub, _ in self.modes[sysid])
