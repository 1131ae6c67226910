"""Helpers to run the emulator as a process from tests and benchmarks.

``EmulatorProcess`` starts ``python -m sim_bridge run ...`` on free loopback
ports, waits for its ``sim-bridge: ready`` line (with a deadline), and on
exit stops it with SIGINT (then SIGKILL if it does not stop) and parses its
exit counters. Nothing here sleeps to wait for a condition.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

__all__ = ["EmulatorProcess", "free_udp_ports", "EmulatorStartError", "AutopilotHarness"]


class EmulatorStartError(RuntimeError):
    """The emulator process did not become ready."""


def free_udp_ports(n: int) -> list[int]:
    """``n`` distinct UDP ports free on 127.0.0.1 now (bound together, then released)."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


class EmulatorProcess:
    """``sim-bridge run MISSION`` as a child process.

    Parameters
    ----------
    mission
        Built-in name or TOML path.
    args
        Extra command-line arguments (``--ground``, ``--realtime-factor``...).
    gcs_ports
        Where the vehicles send; free ports by default (see :attr:`gcs_ports`).
    truth_port
        Truth channel port; a free one by default.
    ready_timeout
        Seconds to wait for the ready line.

    Attributes
    ----------
    vehicle_addresses
        ``[(host, port), ...]``: where each vehicle listens.
    imu_pty
        Path of the IMU pseudo-terminal ('' without one).
    stats
        The exit counters (after :meth:`stop`).
    """

    def __init__(
        self,
        mission: str = "indoor",
        args: Sequence[str] = (),
        *,
        gcs_ports: Sequence[int] | None = None,
        truth_port: int | None = None,
        ready_timeout: float = 30.0,
    ) -> None:
        ports = free_udp_ports(3)
        self.gcs_ports = list(gcs_ports) if gcs_ports is not None else ports[:2]
        self.truth_port = truth_port if truth_port is not None else ports[2]
        self.mission = mission
        self.args = list(args)
        self.ready_timeout = ready_timeout
        self.vehicle_addresses: list[tuple[str, int]] = []
        self.imu_pty = ""
        self.lines: list[str] = []
        self.stderr_lines: list[str] = []
        self.stats: dict[str, Any] | None = None
        self.returncode: int | None = None
        self._proc: subprocess.Popen[str] | None = None
        self._queue: queue.Queue[str | None] = queue.Queue()
        self._threads: list[threading.Thread] = []

    @property
    def pid(self) -> int:
        assert self._proc is not None
        return self._proc.pid

    def __enter__(self) -> EmulatorProcess:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> None:
        """Start the process and wait for ``sim-bridge: ready``."""
        cmd = [
            sys.executable, "-m", "sim_bridge", "run", self.mission,
            "--gcs-ports", f"{self.gcs_ports[0]},{self.gcs_ports[1]}",
            "--truth", f"127.0.0.1:{self.truth_port}",
            *self.args,
        ]  # fmt: skip
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self._proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
        )
        out = threading.Thread(target=self._pump, args=(self._proc.stdout, True), daemon=True)
        err = threading.Thread(target=self._pump, args=(self._proc.stderr, False), daemon=True)
        self._threads = [out, err]
        out.start()
        err.start()
        deadline = time.monotonic() + self.ready_timeout
        try:
            while True:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise EmulatorStartError(f"no ready line within {self.ready_timeout} s")
                try:
                    line = self._queue.get(timeout=remaining)
                except queue.Empty:
                    continue
                if line is None:
                    raise EmulatorStartError(
                        "emulator exited before ready: " + " | ".join(self.stderr_lines[-5:])
                    )
                self._parse(line)
                if line == "sim-bridge: ready":
                    return
        except BaseException:
            self.stop()
            raise

    def _pump(self, stream: Any, is_stdout: bool) -> None:
        for raw in stream:
            line = raw.rstrip("\n")
            if is_stdout:
                self.lines.append(line)
                self._queue.put(line)
            else:
                self.stderr_lines.append(line)
        if is_stdout:
            self._queue.put(None)

    def _parse(self, line: str) -> None:
        words = line.split()
        if line.startswith("sim-bridge: vehicle "):
            host, port = words[6].rsplit(":", 1)
            self.vehicle_addresses.append((host, int(port)))
        elif line.startswith("sim-bridge: imu pty "):
            self.imu_pty = words[3]

    def stop(self, timeout: float = 15.0) -> dict[str, Any] | None:
        """SIGINT, wait, SIGKILL if needed; parse and return the exit counters."""
        proc = self._proc
        if proc is None:
            return self.stats
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5.0)
        for t in self._threads:
            t.join(5.0)
        for stream in (proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()
        self.returncode = proc.returncode
        self._proc = None
        for line in self.lines:
            if line.startswith("sim-bridge: stats "):
                self.stats = json.loads(line[len("sim-bridge: stats ") :])
        return self.stats


class _Capture:
    """A pymavlink ``file`` that decodes what the autopilot sends."""

    def __init__(self) -> None:
        self._parser = mavlink.MAVLink(None)
        self.messages: list[Any] = []

    def write(self, buf: bytes) -> None:
        self.messages.extend(self._parser.parse_buffer(buf) or [])


class AutopilotHarness:
    """Two autopilots on a real physics world, stepped in sim time, without sockets.

    For unit tests of the autopilot's logic: messages go in through
    :meth:`send` (encoded and decoded as on the wire, from system 250), what
    the autopilots send is decoded into :meth:`sent`. :meth:`run` steps the
    world and both autopilots exactly as the bridge does, minus the pacing.
    """

    def __init__(
        self,
        *,
        on_ground: bool = False,
        positions: Sequence[Sequence[float]] = ((-0.68, 0.0, 2.0), (0.68, 0.0, 2.0)),
        params: dict[str, float] | None = None,
        vio: Any = None,
        failsafe: Any = None,
        telemetry: Any = None,
        seed: int = 0,
    ) -> None:
        from sim_bridge.autopilot import Autopilot
        from sim_bridge.bridge import hover_thrust
        from sim_bridge.config import FailsafeConfig, TelemetryConfig, VioConfig
        from sim_bridge.params import ParamTable
        from sim_bridge.physics.config import WorldConfig
        from sim_bridge.physics.world import World
        from sim_bridge.px4_params import default_param_specs
        from sim_bridge.sensors.vio import VioSensor

        cfg = WorldConfig()
        self.world = World(cfg, seed)
        self.world.reset(positions, on_ground=on_ground)
        self.captures = [_Capture(), _Capture()]
        self.autopilots: list[Any] = []
        vio = vio or VioConfig(position_noise_m=0.0, velocity_noise_mps=0.0)
        failsafe = failsafe or FailsafeConfig()
        telemetry = telemetry or TelemetryConfig()
        for i in range(2):
            v = cfg.vehicles[i]
            specs = default_param_specs(
                sysid=i + 1,
                hover_thrust=hover_thrust(v.mass, cfg.g, v.max_thrust, v.thrust_curve),
                thrust_curve=v.thrust_curve,
                inner_loop=cfg.inner_loop,
                failsafe=failsafe,
            )
            mav = mavlink.MAVLink(self.captures[i], srcSystem=i + 1, srcComponent=1)
            ap = Autopilot(
                i, mav, self.world, ParamTable(specs, params or {}), telemetry,
                VioSensor(vio, np.random.default_rng(seed + i)), (47.0, 8.0, 400.0),
                armed=not on_ground, max_thrust_n=v.max_thrust,
            )  # fmt: skip
            self.autopilots.append(ap)
        self._enc = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
        self._dec = mavlink.MAVLink(None)

    def send(self, i: int, msg: Any) -> bool:
        """Deliver ``msg`` (a pymavlink message object) to autopilot ``i`` now."""
        (decoded,) = self._dec.parse_buffer(msg.pack(self._enc))
        return self.autopilots[i].handle(decoded, self.world.t)

    def encoder(self) -> Any:
        """The ground station's encoder (``.command_long_encode(...)``...)."""
        return self._enc

    def step(self) -> None:
        """One physics step, as the bridge runs it."""
        t = self.world.t
        states = None
        for i, ap in enumerate(self.autopilots):
            if ap.needs_state(t):
                states = states or self.world.vehicles
                ap.update(t, states[i])
            else:
                ap.tick(t)
        self.world.step()

    def run(self, seconds: float, until: Any = None) -> float:
        """Step ``seconds`` of sim time, or until ``until()`` is true; return sim time now."""
        end = self.world.t + seconds
        while self.world.t < end - 1e-9:
            self.step()
            if until is not None and until():
                break
        return self.world.t

    def sent(self, i: int, kind: str | None = None) -> list[Any]:
        """Messages (of ``kind``) autopilot ``i`` sent and nobody took yet; take them."""
        msgs = self.captures[i].messages
        taken = [m for m in msgs if kind is None or m.get_type() == kind]
        self.captures[i].messages = [m for m in msgs if not (kind is None or m.get_type() == kind)]
        return taken
