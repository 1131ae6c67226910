"""``sim-bridge``: the PX4-like vehicle emulator.

Subcommands: ``run MISSION`` (the emulator), ``params MISSION`` (the autopilot
parameters and their defaults), ``config MISSION`` (the effective
``[emulator]`` settings). Machine-readable lines on stdout, each starting
with ``sim-bridge:`` (``vehicle``, ``imu pty``, ``truth``, ``ready``,
``stats``); human messages on stderr.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import signal
import sys
from typing import TYPE_CHECKING

from sim_bridge.config import EmulatorConfig
from twinlift.cli import polish
from twinlift.cli_checks import duration_arg, writable_file_problem
from twinlift.errors import TwinLiftError

if TYPE_CHECKING:
    from groundstation.missions import Mission

__all__ = ["main", "build_parser"]


def _say(line: str) -> None:
    print(f"sim-bridge: {line}", flush=True)


def _error(line: str) -> None:
    print(f"sim-bridge: error: {line}", file=sys.stderr, flush=True)


def _port_pair(text: str) -> tuple[int, int]:
    try:
        a, b = (int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected two ports P1,P2, got {text!r}") from None
    for p in (a, b):
        if not 0 <= p <= 65535:
            raise argparse.ArgumentTypeError(f"port {p} outside 0..65535")
    return a, b


def _host_port(text: str) -> tuple[str, int]:
    """``udp://HOST:PORT``, the URL form the other commands use, or the older ``HOST:PORT``."""
    host, sep, port = text.removeprefix("udp://").rpartition(":")
    try:
        value = int(port)
    except ValueError:
        value = -1
    if not sep or not host or not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"expected udp://HOST:PORT, got {text!r}")
    return host, value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sim-bridge", description=(__doc__ or "").splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    run = sub.add_parser("run", help="run the world and two emulated PX4 autopilots in real time")
    run.add_argument("mission", help="built-in mission name (indoor, outdoor) or TOML path")
    run.add_argument("--realtime-factor", type=float, default=1.0, help="sim s per wall s")
    start = run.add_mutually_exclusive_group()
    start.add_argument("--ground", action="store_true", help="start on the ground, disarmed")
    start.add_argument("--hover", action="store_true", help="start hovering, armed, in HOLD")
    run.add_argument("--seed", type=int, default=0, help="seed of wind and sensor noise")
    run.add_argument("--gcs-host", help="address the vehicles send to (default 127.0.0.1)")
    run.add_argument("--gcs-ports", type=_port_pair, help="P1,P2 (default 14540,14541)")
    run.add_argument("--bind-ports", type=_port_pair, help="local P1,P2 (default 0,0: any)")
    run.add_argument("--imu-pty", metavar="LINK", help="also symlink the IMU pty at LINK")
    run.add_argument("--no-imu", action="store_true", help="no IMU pseudo-terminal")
    run.add_argument(
        "--truth",
        type=_host_port,
        metavar="udp://HOST:PORT",
        help="truth channel address (HOST:PORT too; default: the mission's [emulator.truth], "
        "127.0.0.1:14650)",
    )
    run.add_argument("--no-truth", action="store_true", help="no truth side channel")
    run.add_argument(
        "--duration",
        type=duration_arg(1e7),
        help="stop after this many sim seconds (finite, > 0; default: run until stopped)",
    )
    run.add_argument("--stats-json", metavar="PATH", help="also write the exit counters here")
    for name, text in (
        ("params", "list the autopilot parameters"),
        ("config", "print the effective [emulator] settings"),
    ):
        p = sub.add_parser(name, help=text)
        p.add_argument("mission", help="built-in mission name or TOML path")
    return polish(parser)


def _load(mission_name: str) -> tuple[Mission, EmulatorConfig]:
    from groundstation.missions import load_mission

    mission = load_mission(mission_name)
    config = EmulatorConfig.from_dict(mission.raw.get("emulator"), source=mission.source)
    return mission, config


def _run(args: argparse.Namespace) -> int:
    from sim_bridge.bridge import Bridge
    from sim_bridge.plant import make_world

    if args.stats_json:
        # Checked before the run, not after it (an hour of emulation for nothing).
        problem = writable_file_problem(args.stats_json)
        if problem is not None:
            raise SystemExit(f"sim-bridge: error: --stats-json {problem}")
    mission, config = _load(args.mission)
    config = config.with_overrides(
        gcs_host=args.gcs_host,
        gcs_ports=args.gcs_ports,
        bind_ports=args.bind_ports,
        imu_link=args.imu_pty,
        imu_enabled=False if args.no_imu else None,
        truth=args.truth,
        truth_enabled=False if args.no_truth else None,
    )
    on_ground = mission.start.on_ground
    if args.ground:
        on_ground = True
    elif args.hover:
        on_ground = False
    world = make_world(mission, seed=args.seed, on_ground=on_ground)
    bridge = Bridge(
        world, config, on_ground=on_ground, seed=args.seed, realtime_factor=args.realtime_factor
    )
    signal.signal(signal.SIGINT, lambda *_: bridge.request_stop())
    signal.signal(signal.SIGTERM, lambda *_: bridge.request_stop())
    with bridge:
        for link, ap in zip(bridge.links, bridge.autopilots, strict=True):
            host, port = link.local_address
            _say(
                f"vehicle {ap.index + 1} sysid {ap.sysid} udp {host}:{port} "
                f"-> {link.gcs[0]}:{link.gcs[1]}"
            )
        if bridge.imu_port is not None:
            _say(f"imu pty {bridge.imu_port.path}")
            if bridge.imu_port.link:
                _say(f"imu link {bridge.imu_port.link}")
        if bridge.truth is not None:
            _say(f"truth udp {config.truth.host}:{config.truth.port}")
        _say(f"start {'ground' if on_ground else 'hover'} mission {mission.name}")
        _say("ready")
        bridge.run(
            duration=args.duration,
            report=lambda text: print(f"sim-bridge: warning: {text}", file=sys.stderr, flush=True),
        )
        counters = bridge.counters()
    _say("stats " + json.dumps(counters, separators=(",", ":")))
    if args.stats_json:
        try:
            with open(args.stats_json, "w") as f:
                json.dump(counters, f, indent=2)
        except OSError as e:
            print(f"sim-bridge: error: --stats-json {args.stats_json}: {e}", file=sys.stderr)
            return 1
    return 0


def _params(args: argparse.Namespace) -> int:
    from sim_bridge.autopilot import vehicle_param_specs
    from sim_bridge.plant import world_config

    mission, config = _load(args.mission)
    wcfg = world_config(mission)
    for i, vcfg in enumerate(config.vehicles):
        specs = vehicle_param_specs(
            wcfg.vehicles[i],
            g=wcfg.g,
            inner_loop=wcfg.inner_loop,
            sysid=vcfg.sysid,
            failsafe=config.failsafe,
        )
        print(f"# vehicle {i + 1} (sysid {vcfg.sysid})")
        for s in specs:
            value = config.params.get(s.name, s.default)
            print(f"{s.name:<17} {value:<12.6g} {s.description}")
    return 0


def _config(args: argparse.Namespace) -> int:
    _, config = _load(args.mission)
    print(json.dumps(dataclasses.asdict(config), indent=2))
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return {"run": _run, "params": _params, "config": _config}[args.command](args)
    except (TwinLiftError, ValueError) as e:
        _error(str(e))
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
