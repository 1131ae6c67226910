"""Helpers to run the emulator from tests and benchmarks.

``EmulatorProcess`` runs ``sim-bridge run ...`` (a :class:`twinlift.procs.ChildProcess`)
on free loopback ports, waits for its ``sim-bridge: ready`` line (with a deadline),
and on exit stops it with SIGINT (then SIGKILL if it does not stop) and parses its
exit counters. ``AutopilotHarness`` steps two autopilots on a real world in sim
time, without sockets. Nothing here sleeps to wait for a condition.
"""

from __future__ import annotations

import json
import signal
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.autopilot import Autopilot
from sim_bridge.config import FailsafeConfig, TelemetryConfig, VioConfig
from sim_bridge.physics import World, WorldConfig
from twinlift.procs import ChildProcess, console_command, free_udp_ports

__all__ = ["EmulatorProcess", "AutopilotHarness"]

_READY = "sim-bridge: ready"
_STATS = "sim-bridge: stats "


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
    returncode
        The exit status (after :meth:`stop`).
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
        self.stats: dict[str, Any] | None = None
        self.returncode: int | None = None
        self._child: ChildProcess | None = None

    @property
    def pid(self) -> int:
        assert self._child is not None and self._child.pid is not None
        return self._child.pid

    @property
    def lines(self) -> list[str]:
        """Its output so far (stdout and stderr, as far as the kept tail reaches)."""
        return self._child.output() if self._child is not None else []

    def __enter__(self) -> EmulatorProcess:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> None:
        """Start the process and wait for ``sim-bridge: ready`` (else ChildProcessError)."""
        argv = [
            *console_command("sim-bridge"), "run", self.mission,
            "--gcs-ports", f"{self.gcs_ports[0]},{self.gcs_ports[1]}",
            "--truth", f"127.0.0.1:{self.truth_port}",
            *self.args,
        ]  # fmt: skip
        self._child = ChildProcess("sim-bridge", argv, stop_signal=signal.SIGINT).start()
        try:
            self._child.wait_line(_READY, self.ready_timeout)
        except BaseException:
            self.stop()
            raise
        for line in self._child.output():
            words = line.split()
            if line.startswith("sim-bridge: vehicle "):
                host, port = words[6].rsplit(":", 1)
                self.vehicle_addresses.append((host, int(port)))
            elif line.startswith("sim-bridge: imu pty "):
                self.imu_pty = words[3]

    def stop(self, timeout: float = 15.0) -> dict[str, Any] | None:
        """SIGINT, wait, SIGKILL if needed; parse and return the exit counters."""
        child = self._child
        if child is None:
            return self.stats
        self.returncode = child.stop(timeout)
        self._child = None
        for line in child.output():
            if line.startswith(_STATS):
                self.stats = json.loads(line[len(_STATS) :])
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
        vio: VioConfig | None = None,
        failsafe: FailsafeConfig | None = None,
        telemetry: TelemetryConfig | None = None,
        seed: int = 0,
    ) -> None:
        cfg = WorldConfig()
        self.world = World(cfg, seed)
        self.world.reset(positions, on_ground=on_ground)
        self.captures = [_Capture(), _Capture()]
        self.autopilots: list[Autopilot] = []
        for i in range(2):
            mav = mavlink.MAVLink(self.captures[i], srcSystem=i + 1, srcComponent=1)
            ap = Autopilot.for_vehicle(
                i,
                mav,
                self.world,
                params=params or {},
                telemetry=telemetry or TelemetryConfig(),
                vio=vio or VioConfig(position_noise_m=0.0, velocity_noise_mps=0.0),
                failsafe=failsafe or FailsafeConfig(),
                origin=(47.0, 8.0, 400.0),
                armed=not on_ground,
                rng=np.random.default_rng(seed + i),
            )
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

    def run(self, seconds: float, until: Callable[[], bool] | None = None) -> float:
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
