"""``groundstation sim``: fly a mission on the emulated stack, as separate processes.

For each flight (one per controller; ``--controller pid,antiswing``, ``both`` (adaptive,
pid) or ``all`` fly them in sequence on fresh stacks, each with the same reference: the
mission's, or ``--reference NAME``) the supervisor starts, on loopback and free ports:

1. the MQTT broker (mosquitto if installed, with a password per identity, the ACL and
   TLS, as ``deploy/groundstation`` configures it; else the embedded amqtt, anonymous:
   ``swing_sensor.broker``, :mod:`sim_bridge.stack_security`);
2. one ``onboard router`` per vehicle, when the ``onboard`` package is there
   (ground station <-> router <-> emulator, as on the real vehicles), signing the WiFi
   hop with a key per vehicle made in the working directory (``--insecure``: none); the
   flight app starts the ground station's end of each hop itself, as ``fly`` does;
3. ``sim-bridge run MISSION`` (waits for its IMU pty line and ``sim-bridge: ready``);
4. ``swing-sensor calibrate`` with the cargo at rest, then ``swing-sensor run``
   on the emulated IMU's pseudo-terminal;

then flies the mission in this process (:class:`groundstation.flight.runner.MissionRunner`) and
tears everything down -- also on Ctrl-C, SIGTERM or when a child dies
(each child in its own process group: SIGTERM, then SIGKILL after a
deadline; children also get SIGTERM if this process dies, via PDEATHSIG).
The ports are written into a derived copy of the mission (``[links]`` and
``[emulator]``) so every process reads one file. Table I is printed from
the flight log.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import re
import signal
import subprocess
import sys
import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from groundstation.core.local_frame import LocalFrame
from sim_bridge.config import EmulatorConfig
from sim_bridge.errors import SimBridgeError
from twinlift import aio as twinlift_aio
from twinlift.procs import (
    ChildProcess,
    ChildProcessError,
    UdpPortReservation,
    console_command,
)
from twinlift.tables import dump_toml

if TYPE_CHECKING:
    from groundstation.core.metrics import FlightMetrics, TableOne
    from groundstation.flight.runner import FlightResult, MissionRunner
    from groundstation.missions import Mission
    from swing_sensor.broker import Broker

__all__ = [
    "SimError",
    "EmulatedStack",
    "add_arguments",
    "run",
]

IMU_PTY_RE = re.compile(r"sim-bridge: imu pty (\S+)")
SIM_READY = "sim-bridge: ready"
ROUTER_READY_RE = re.compile(r"onboard: ready fc=(\S+):(\d+)")
#: ``swing-sensor calibrate``'s exit code when the cargo was not still, and how often to try.
EXIT_NOT_STILL = 3
CALIBRATION_ATTEMPTS = 3


class SimError(SimBridgeError):
    """The emulated stack could not be started (the message names the process and its output)."""


def _merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


class EmulatedStack:
    """Broker, routers, emulator and swing sensor for one flight; a context manager.

    Parameters
    ----------
    mission
        The loaded mission (its TOML is the base of the derived file).
    workdir
        Where the derived mission and the sensor's calibration go.
    routers
        Put an ``onboard router`` between the ground station and each vehicle.
    mirror_base_port
        If set, the routers also send vehicle i's traffic to 127.0.0.1:(port + i - 1)
        (for QGroundControl, MAVProxy or a test observer).
    calibrate_s
        Averaging time of the swing sensor's calibration (cargo at rest).
    known_zero
        Write the swing sensor's zero the emulated IMU's mounting implies instead of
        calibrating (also done for a mission that starts swinging): for runs whose wind
        moves the cargo too much to calibrate (benchmarks).
    insecure
        Run every router without MAVLink signing (said loudly).
    """

    def __init__(
        self,
        mission: Mission,
        workdir: Path,
        *,
        routers: bool = True,
        mirror_base_port: int | None = None,
        calibrate_s: float = 1.0,
        start_timeout_s: float = 30.0,
        known_zero: bool = False,
        insecure: bool = False,
    ) -> None:
        from sim_bridge.stack_security import StackSecurity

        self.mission = mission
        self.workdir = Path(workdir)
        self.routers = routers and _have_module("onboard.router")
        self.mirror_base_port = mirror_base_port
        self.calibrate_s = calibrate_s
        self.known_zero = known_zero
        self.start_timeout_s = start_timeout_s
        self.children: list[ChildProcess] = []
        self.broker: Broker | None = None
        self._reserved: UdpPortReservation | None = None
        self.mission_path: Path | None = None
        self.imu_pty: str | None = None
        #: Keys and broker credentials (signing unless ``insecure``).
        self.security = StackSecurity(self.workdir, insecure=insecure)

    def _spawn(self, name: str, argv: Sequence[str], essential: bool = True) -> ChildProcess:
        child = ChildProcess(name, argv, essential=essential)
        self.children.append(child)
        return child.start()

    def start(self) -> EmulatedStack:
        """Start everything and write the derived mission; :class:`SimError` on failure."""
        self.workdir.mkdir(parents=True, exist_ok=True)
        sec = self.security
        sec.make_keys()
        broker = self.broker = sec.start_broker()
        # With routers: where each vehicle's router sends, the ground station's routers listen.
        # Held until they bind them: a port picked and released now could be any
        # process's ephemeral port by then, and a router sharing it talks to itself.
        self._reserved = UdpPortReservation(3)
        gs_ports = self._reserved.ports[:2]
        truth_port = self._reserved.ports[2]
        fc_ports = list(gs_ports)
        if self.routers:
            fc_ports = []
            for i in range(2):
                argv = [
                    *console_command("onboard"),
                    "router",
                    "--fc",
                    "udpin://127.0.0.1:0",
                    "--gcs",
                    f"udpout://127.0.0.1:{gs_ports[i]}",
                    "--name",
                    f"router{i + 1}",
                    "--sysid",
                    str(i + 1),
                    "--status-interval",
                    "1",
                    *sec.router_signing(i),
                ]
                if self.mirror_base_port is not None:
                    argv += ["--gcs", f"udpout://127.0.0.1:{self.mirror_base_port + i}"]
                r = self._spawn(f"router{i + 1}", argv, essential=False)
                m = r.wait_line(ROUTER_READY_RE, self.start_timeout_s)
                fc_ports.append(int(m.group(2)))
        raw = _merge(
            self.mission.raw,
            {
                "links": {
                    "vehicles": [f"udpin://127.0.0.1:{p}" for p in gs_ports],
                    "ground_routers": self.routers,
                    "truth": f"udp://127.0.0.1:{truth_port}",
                    **sec.links(),
                },
                "emulator": {
                    "vehicle1": {"gcs_host": "127.0.0.1", "gcs_port": fc_ports[0]},
                    "vehicle2": {"gcs_host": "127.0.0.1", "gcs_port": fc_ports[1]},
                    "truth": {"host": "127.0.0.1", "port": truth_port},
                },
            },
        )
        raw.setdefault("mission", {})["name"] = self.mission.name
        if "frames" not in raw:
            # The ground station must know each emulated vehicle's local frame: what
            # `groundstation align` would measure (a mission's own [frames] is kept).
            raw["frames"] = {"vehicles": [f.as_table() for f in emulated_frames(raw)]}
        self.mission_path = self.workdir / f"{self.mission.name}.toml"
        self.mission_path.write_text(dump_toml(raw))
        emu = self._spawn(
            "sim-bridge", [*console_command("sim-bridge"), "run", str(self.mission_path)]
        )
        self.imu_pty = emu.wait_line(IMU_PTY_RE, self.start_timeout_s).group(1)
        emu.wait_line(SIM_READY, self.start_timeout_s)
        sensor_cfg = self.workdir / "swing-sensor.toml"
        start = self.mission.start
        if self.known_zero or (start.theta_s_deg and not start.on_ground):
            # The cargo starts swinging (start.theta_s_deg): no still moment to calibrate in.
            # The emulated IMU's zero is known from its mounting: write that calibration.
            self._write_known_calibration(sensor_cfg)
        else:
            self._calibrate(sensor_cfg, emu)
        self._spawn(
            "swing-sensor",
            [
                *console_command("swing-sensor"),
                "run",
                "--config",
                str(sensor_cfg),
                "--port",
                self.imu_pty,
                "--broker",
                broker.url,
                *sec.sensor_options(),
            ],
            essential=False,
        )
        return self

    def _calibrate(self, sensor_cfg: Path, emu: ChildProcess) -> None:
        """``swing-sensor calibrate`` on the emulated IMU, the cargo hanging at rest.

        A calibration refused because the cargo was not still (a gust, the vehicles still
        settling: exit 3) is tried again, up to :data:`CALIBRATION_ATTEMPTS` times, then
        the zero the emulated IMU's mounting implies is written instead (said on stderr).
        """
        assert self.imu_pty is not None
        for attempt in range(1, CALIBRATION_ATTEMPTS + 1):
            cal = ChildProcess(
                "swing-sensor calibrate",
                [
                    *console_command("swing-sensor"),
                    "calibrate",
                    "--port",
                    self.imu_pty,
                    "--duration",
                    f"{self.calibrate_s:g}",
                    "--output",
                    str(sensor_cfg),
                ],
            ).start()
            try:
                rc = cal.proc.wait(self.start_timeout_s) if cal.proc else None
            except subprocess.TimeoutExpired:
                rc = None
            finally:
                cal.stop()
            if rc == 0:
                return
            if rc == EXIT_NOT_STILL and attempt == CALIBRATION_ATTEMPTS:
                # An overloaded machine slows the emulator's physics and the cargo never
                # hangs still enough: the emulator knows the IMU's zero, so fly with that.
                refused = cal.tail(1).strip()
                self._write_known_calibration(
                    sensor_cfg, f"calibration refused {attempt} times ({refused})"
                )
                return
            if rc != EXIT_NOT_STILL:
                break
            print(
                f"groundstation sim: swing-sensor calibrate refused (attempt {attempt}): "
                f"{cal.tail(1).strip()}; again",
                file=sys.stderr,
                flush=True,
            )
        emu_state = (
            f"sim-bridge exited with {emu.returncode}:\n{emu.tail()}"
            if emu.returncode is not None
            else "sim-bridge still runs"
        )
        raise SimError(f"swing-sensor calibrate failed ({rc}):\n{cal.tail()}\n{emu_state}")

    def _write_known_calibration(self, sensor_cfg: Path, why: str | None = None) -> None:
        """The zero offset the emulator's ``[emulator.imu]`` mounting and bias imply."""
        import datetime
        import math

        from sim_bridge.config import EmulatorConfig
        from swing_sensor.calibration import Calibration
        from swing_sensor.config import write_calibration

        imu = EmulatorConfig.from_dict(
            self.mission.raw.get("emulator"), source=self.mission.source
        ).imu
        offset = math.radians(imu.mounting_offset_deg + imu.bias_deg)
        now = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
        write_calibration(sensor_cfg, Calibration(offset_rad=offset, date=now))
        why = why or (
            f"the cargo starts swinging ({self.mission.start.theta_s_deg:g} deg)"
            if self.mission.start.theta_s_deg
            else "asked not to calibrate"
        )
        print(
            f"groundstation sim: {why}: swing sensor zero from the emulated IMU's mounting "
            f"({math.degrees(offset):g} deg), not calibrated",
            file=sys.stderr,
            flush=True,
        )

    def dead(self) -> list[ChildProcess]:
        """Children that exited although nobody stopped them."""
        return [c for c in self.children if not c.stopping and c.returncode is not None]

    def child(self, name: str) -> ChildProcess:
        """The child called ``name``."""
        return next(c for c in self.children if c.name == name)

    def stop(self) -> None:
        """Stop every child (reverse order) and the broker."""
        for c in reversed(self.children):
            c.stop()
        if self.broker is not None:
            self.broker.close()
        if self._reserved is not None:
            self._reserved.close()

    def __enter__(self) -> EmulatedStack:
        try:
            return self.start()
        except BaseException:
            self.stop()
            raise

    def __exit__(self, *exc: object) -> None:
        self.stop()


def emulated_frames(raw: Mapping[str, Any]) -> tuple[LocalFrame, LocalFrame]:
    """The local frames of the emulated vehicles of a parsed mission (``[emulator]``)."""
    cfg = EmulatorConfig.from_dict(raw.get("emulator"))
    return cfg.vehicles[0].frame, cfg.vehicles[1].frame


def _have_module(name: str) -> bool:
    import importlib.util

    try:
        return importlib.util.find_spec(name) is not None
    except ImportError:
        return False


# --------------------------------------------------------------------------- one flight


async def _watch_children(stack: EmulatedStack, runner: MissionRunner) -> None:
    reported: set[str] = set()
    while True:
        for c in stack.dead():
            if c.name in reported:
                continue
            reported.add(c.name)
            msg = f"{c.name} (pid {c.pid}) exited with {c.returncode}"
            print(f"groundstation sim: {msg}\n{c.tail(5)}", file=sys.stderr)
            runner.note_fault(msg)
            if c.essential:
                runner.request_stop(msg)
        await asyncio.sleep(0.1)


async def fly_emulated(
    mission: Mission,
    controller: str,
    *,
    reference: str | None = None,
    log_dir: str | Path,
    view: bool,
    routers: bool = True,
    mirror_base_port: int | None = None,
    on_runner: Callable[[MissionRunner, EmulatedStack], None] | None = None,
    realtime_priority: int | None = None,
    known_zero: bool = False,
    insecure: bool = False,
) -> FlightResult:
    """Start the stack, fly ``mission`` with ``controller``, tear down; returns the FlightResult.

    ``reference``: the transport's reference kind (``None``: the mission's); ``known_zero``:
    see :class:`EmulatedStack`.
    ``on_runner(runner, stack)`` is called once the runner exists (benchmarks, tests).
    """
    from groundstation.flight.config import FlightConfig
    from groundstation.flight.fly_cli import with_realtime
    from groundstation.flight.runner import MissionRunner
    from groundstation.missions import load_mission

    with tempfile.TemporaryDirectory(prefix="twinlift-sim-") as tmp:
        loop = asyncio.get_running_loop()
        stop_reason: list[str] = []
        runner_box: list[MissionRunner] = []

        def on_signal(sig: signal.Signals) -> None:
            stop_reason.append(f"operator stop ({sig.name})")
            if runner_box:
                runner_box[0].request_stop(stop_reason[0])

        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, on_signal, sig)
        try:
            stack = EmulatedStack(
                mission,
                Path(tmp),
                routers=routers,
                mirror_base_port=mirror_base_port,
                known_zero=known_zero,
                insecure=insecure,
            )
            try:
                # Starting blocks (it waits for ready lines): a worker thread keeps signals served.
                await asyncio.to_thread(stack.start)
                if stop_reason:
                    raise SimError(stop_reason[0])
                assert stack.mission_path is not None and stack.broker is not None  # started
                derived = load_mission(stack.mission_path)
                pids = ", ".join(f"{c.name} {c.pid}" for c in stack.children)
                print(
                    f"groundstation sim: stack up ({stack.broker.kind} broker {stack.broker.url}; "
                    f"{pids}; imu {stack.imu_pty}; {stack.security.describe()})",
                    file=sys.stderr,
                    flush=True,
                )
                runner = MissionRunner(
                    derived,
                    controller,
                    reference=reference,
                    config=with_realtime(
                        FlightConfig.from_raw(derived.raw, derived.source), realtime_priority
                    ),
                    log_dir=log_dir,
                    view=view,
                )
                runner_box.append(runner)
                if on_runner is not None:
                    on_runner(runner, stack)
                watch = asyncio.create_task(_watch_children(stack, runner))
                try:
                    return await runner.run()
                finally:
                    watch.cancel()
                    with contextlib.suppress(asyncio.CancelledError):
                        await watch
            finally:
                await asyncio.to_thread(stack.stop)
        finally:
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(sig)


# --------------------------------------------------------------------------- CLI


def _controllers(value: str) -> list[str]:
    from groundstation.core.controllers import controller_names
    from groundstation.errors import ControllerError

    try:
        return controller_names(value)
    except ControllerError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``groundstation sim``."""
    from groundstation.core.controllers import CONTROLLERS
    from groundstation.flight.fly_cli import (
        add_foxglove_argument,
        add_realtime_argument,
        add_reference_argument,
    )

    parser.add_argument("mission", help="built-in mission name (indoor, outdoor) or a TOML file")
    parser.add_argument(
        "--controller",
        type=_controllers,
        default=["adaptive"],
        metavar="NAME[,NAME...]",
        help=f"controllers to fly, one stack each, side by side: {', '.join(CONTROLLERS)}, "
        "both (adaptive,pid) or all (default: adaptive)",
    )
    add_reference_argument(parser)
    parser.add_argument("--log-dir", default="logs", help="directory of the flight logs (MCAP)")
    parser.add_argument("--no-view", action="store_true", help="no live terminal view")
    parser.add_argument(
        "--no-routers", action="store_true", help="connect straight to the emulator"
    )
    parser.add_argument(
        "--insecure",
        action="store_true",
        help="no MAVLink signing: every router runs --insecure (shown and logged)",
    )
    parser.add_argument(
        "--mirror-base-port",
        type=int,
        metavar="PORT",
        help="also send vehicle i's MAVLink to udp://127.0.0.1:PORT+i-1 (QGroundControl, "
        "MAVProxy; default: no mirror)",
    )
    parser.add_argument("--json", action="store_true", help="print results and Table I as JSON")
    add_realtime_argument(parser)
    add_foxglove_argument(parser)


def run(args: argparse.Namespace) -> int:
    """``groundstation sim``."""
    from groundstation.errors import MissionError
    from groundstation.flight.config import FlightConfig, FlightConfigError
    from groundstation.flight.fly_cli import (
        FlightFigures,
        check_reference,
        foxglove_server,
        print_result,
        result_doc,
        with_realtime,
    )
    from groundstation.flightlog.tables import metrics_table, print_tables, table_one_table
    from groundstation.missions import load_mission

    try:
        mission = load_mission(args.mission)
        config = FlightConfig.from_raw(mission.raw, mission.source)
        with_realtime(config, args.realtime_priority)
    except (MissionError, FlightConfigError) as e:
        print(f"groundstation sim: {e}", file=sys.stderr)
        return 2
    problem = check_reference(mission, config, args.reference, "sim")
    if problem is None:
        from twinlift.cli_checks import writable_dir_problem

        log_problem = writable_dir_problem(args.log_dir)
        problem = f"groundstation sim: --log-dir {log_problem}" if log_problem else None
    if problem is not None:
        print(problem, file=sys.stderr)
        return 2
    controllers = args.controller if isinstance(args.controller, list) else [args.controller]
    results: list[FlightResult] = []
    figures: list[FlightFigures] = []
    with contextlib.ExitStack() as stack:
        live = stack.enter_context(foxglove_server(args.foxglove, "groundstation sim"))
        for name in controllers:
            try:
                result = twinlift_aio.run(
                    fly_emulated(
                        mission,
                        name,
                        reference=args.reference,
                        log_dir=args.log_dir,
                        view=not args.no_view,
                        routers=not args.no_routers,
                        mirror_base_port=args.mirror_base_port,
                        realtime_priority=args.realtime_priority,
                        insecure=args.insecure,
                        on_runner=lambda runner, _stack: setattr(runner, "live", live),
                    )
                )
            except (SimError, ChildProcessError) as e:
                print(f"groundstation sim: {e}", file=sys.stderr)
                return 1
            results.append(result)
            if not args.json:
                figures.append(print_result(result))
            if not result.ok and "operator stop" in result.reason:
                break
    if args.json:
        docs = [result_doc(r) for r in results]
        print(json.dumps(docs if len(docs) > 1 else docs[0], indent=2))
    elif len(results) > 1:
        rows: dict[str, TableOne] = {}
        metrics: dict[str, FlightMetrics] = {}
        for r, f in zip(results, figures, strict=True):
            for k, v in f.tables.items():
                rows[f"{r.controller} ({k})"] = v
            for k, m in f.metrics.items():
                metrics[f"{r.controller} ({k})"] = m
        if rows:
            kinds = ", ".join(dict.fromkeys(r.reference for r in results))
            print_tables(
                table_one_table(rows, f"Table I, side by side ({mission.name}, reference {kinds})"),
                metrics_table(metrics),
            )
    return 0 if all(r.ok for r in results) else 1
