"""``onboard``: the companion-computer daemon.

Subcommand ``router``: MAVLink router between the flight controller and the
ground station(s), with the offboard setpoint watchdog. See onboard/README.md.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import logging
import signal
import sys
from pathlib import Path
from typing import Any

from onboard.config import (
    STATUS_INTERVAL_BOUNDS,
    WATCHDOG_BOUNDS,
    RouterConfig,
    check_option,
    load_config,
    parse_mqtt_url,
)
from onboard.endpoints import parse_endpoint
from onboard.errors import ConfigError, OnboardError
from onboard.watchdog import Failsafe
from twinlift.tables import Table

log = logging.getLogger("onboard")

READY = "onboard: ready"


def _number(text: str) -> float:
    # Range checks are config_from_args's, shared with the config file.
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None


def add_router_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``onboard router``."""
    p.add_argument(
        "--fc",
        metavar="ENDPOINT",
        help="flight controller: serial:DEV[:BAUD], udpin:HOST:PORT, udpout:HOST:PORT, "
        "udp:HOST:PORT (= udpin)",
    )
    p.add_argument(
        "--gcs",
        metavar="ENDPOINT",
        action="append",
        help="ground station (repeat for more): udpout:HOST:PORT, udpin:HOST:PORT, "
        "udp:HOST:PORT (= udpout)",
    )
    p.add_argument(
        "--config",
        metavar="FILE",
        type=Path,
        help="TOML file with a [router] table (options override it)",
    )
    p.add_argument("--name", help="name in logs and status topics (default: onboard)")
    p.add_argument(
        "--sysid", type=int, help="vehicle MAVLink system id (default: learn from the FC heartbeat)"
    )
    p.add_argument("--status-mqtt", metavar="URL", help="publish JSON status to mqtt://HOST:PORT")
    p.add_argument("--status-file", metavar="PATH", type=Path, help="rewrite JSON status to PATH")
    p.add_argument(
        "--status-interval", metavar="S", type=_number, help="status period (default 5 s)"
    )
    p.add_argument(
        "--watchdog-timeout",
        metavar="S",
        type=_number,
        help="setpoint silence/freeze timeout (default 0.3 s)",
    )
    p.add_argument(
        "--heartbeat-timeout",
        metavar="S",
        type=_number,
        help="GCS heartbeat timeout (default 2.5 s)",
    )
    p.add_argument(
        "--failsafe", choices=("hold", "land"), help="what the watchdog commands (default hold)"
    )
    p.add_argument("--no-watchdog", action="store_true", help="forward only, never command the FC")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))


def config_from_args(args: argparse.Namespace) -> RouterConfig:
    """Merge ``--config`` with the command-line options.

    Raises
    ------
    ConfigError
        Naming the option or dotted config key at fault.
    """
    cfg = load_config(args.config) if args.config else RouterConfig()
    # Field name -> new value; the values are checked here, replace() only assembles.
    changes: dict[str, Any] = {}
    if args.fc:
        changes["fc"] = parse_endpoint(args.fc, side="fc", key="--fc")
    if args.gcs:
        changes["gcs"] = tuple(parse_endpoint(g, side="gcs", key="--gcs") for g in args.gcs)
    if args.name:
        changes["name"] = args.name
    if args.sysid is not None:
        sysid = Table({"--sysid": args.sysid}, error=ConfigError)
        changes["sysid"] = sysid.integer("--sysid", lo=1, hi=255)
    if args.status_mqtt:
        parse_mqtt_url(args.status_mqtt, key="--status-mqtt")
        changes["status_mqtt"] = args.status_mqtt
    # Numeric options go through the same bounds as the config keys.
    if args.status_interval is not None:
        changes["status_interval_s"] = check_option(
            "--status-interval", args.status_interval, STATUS_INTERVAL_BOUNDS
        )
    wd: dict[str, Any] = {}
    for option, key, value in (
        ("--watchdog-timeout", "setpoint_timeout_s", args.watchdog_timeout),
        ("--heartbeat-timeout", "heartbeat_timeout_s", args.heartbeat_timeout),
    ):
        if value is not None:
            wd[key] = check_option(option, value, WATCHDOG_BOUNDS[key])
    if args.failsafe:
        wd["failsafe"] = Failsafe(args.failsafe)  # argparse allowed only hold and land
    if args.no_watchdog:
        wd["enabled"] = False
    if wd:
        changes["watchdog"] = dataclasses.replace(cfg.watchdog, **wd)
    cfg = dataclasses.replace(cfg, **changes)
    if cfg.fc is None:
        raise ConfigError("--fc", "a flight-controller endpoint is required (option or router.fc)")
    if not cfg.gcs:
        raise ConfigError(
            "--gcs", "at least one ground-station endpoint is required (option or router.gcs)"
        )
    return cfg


async def run_router(cfg: RouterConfig, status_file: Path | None = None) -> int:
    """Run the router until SIGINT or SIGTERM; print the ready line once it listens."""
    from onboard.router import Router
    from onboard.status import MqttStatus, dump_status, write_status_file

    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    async with Router(cfg) as router:
        extras: list[asyncio.Task[None]] = []
        if cfg.status_mqtt:
            mqtt = parse_mqtt_url(cfg.status_mqtt)
            assert mqtt is not None
            extras.append(loop.create_task(MqttStatus(router, *mqtt, cfg.status_interval_s).run()))
        if status_file:
            extras.append(
                loop.create_task(write_status_file(router, status_file, cfg.status_interval_s))
            )
        print(f"{READY} fc={router.fc_address} gcs={','.join(router.gcs_addresses)}", flush=True)
        await stop.wait()
        log.info("stopping: %s | %s", router.up.summary(), router.down.summary())
        for task in extras:
            task.cancel()
        for task in extras:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        if status_file:
            dump_status(router, status_file)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``onboard`` console script."""
    parser = argparse.ArgumentParser(prog="onboard", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    add_router_arguments(sub.add_parser("router", help="MAVLink router with the offboard watchdog"))
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=getattr(logging, args.log_level),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    try:
        cfg = config_from_args(args)
        return asyncio.run(run_router(cfg, args.status_file))
    except ConfigError as exc:
        print(f"onboard: error: {exc}", file=sys.stderr)
        return 2
    except OnboardError as exc:
        print(f"onboard: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
