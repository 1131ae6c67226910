"""``onboard``: the companion-computer daemon and its signing tools.

``onboard router``: the MAVLink router between the flight controller and the
ground station(s), with the offboard setpoint watchdog and MAVLink 2 signing on
the WiFi hop; with ``--role ground``, the same router on the ground-station
laptop, between MAVSDK and the vehicle. ``onboard keygen PATH``: a new signing
key file. See onboard/README.md.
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
from typing import TYPE_CHECKING, Any

from onboard.config import (
    STATUS_INTERVAL_BOUNDS,
    WATCHDOG_BOUNDS,
    Role,
    RouterConfig,
    SigningConfig,
    check_option,
    load_config,
    parse_mqtt_url,
    status_broker,
)
from onboard.endpoints import parse_endpoint
from onboard.errors import ConfigError, OnboardError
from onboard.keys import check_key_path, generate_key_file
from onboard.launch import READY
from onboard.signing import key_fingerprint
from onboard.watchdog import Failsafe
from twinlift import aio as twinlift_aio
from twinlift.cli import polish
from twinlift.install_service import Component
from twinlift.tables import Table

if TYPE_CHECKING:
    from onboard.router import Router

log = logging.getLogger("onboard")

__all__ = ["READY", "add_router_arguments", "config_from_args", "main", "ready_line"]


def _number(text: str) -> float:
    # Range checks are config_from_args's, shared with the config file.
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None


def add_router_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``onboard router``."""
    p.add_argument(
        "--role",
        choices=[r.value for r in Role],
        help="vehicle (companion computer, the default) or ground (laptop, between MAVSDK "
        "and one vehicle)",
    )
    p.add_argument(
        "--local",
        metavar="ENDPOINT",
        help="the trusted side: the flight controller (vehicle role) or MAVSDK (ground role); "
        "serial:DEV[:BAUD], udpin://HOST:PORT, udpout://HOST:PORT, udp://HOST:PORT (the older "
        "udpin:HOST:PORT too)",
    )
    p.add_argument(
        "--network",
        metavar="ENDPOINT",
        action="append",
        help="the signed WiFi side (repeat for more): the ground station(s), or the vehicle "
        "(ground role); udpout://HOST:PORT, udpin://HOST:PORT, udp://HOST:PORT",
    )
    p.add_argument(
        "--fc",
        metavar="ENDPOINT",
        help="vehicle role: the flight controller, same as --local (udp://HOST:PORT = udpin)",
    )
    p.add_argument(
        "--gcs",
        metavar="ENDPOINT",
        action="append",
        help="vehicle role: a ground station, same as --network (udp://HOST:PORT = udpout)",
    )
    p.add_argument(
        "--key",
        metavar="PATH",
        help="signing key file (onboard keygen PATH): sign the network side, verify what "
        "comes from it",
    )
    p.add_argument(
        "--insecure",
        action="store_true",
        help="no MAVLink signing at all (reported loudly in the status and as STATUSTEXT)",
    )
    p.add_argument(
        "--link-id",
        type=int,
        metavar="N",
        help="link id of the router's signatures (0-255; default: 1 in the vehicle role, 2 in the "
        "ground role)",
    )
    p.add_argument(
        "--sign-local",
        action="store_true",
        help="vehicle role: the flight controller holds the key too (SETUP_SIGNING): sign "
        "what goes to it",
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
    p.add_argument(
        "--status-mqtt", metavar="URL", help="publish JSON status to mqtt://HOST:PORT or mqtts://"
    )
    p.add_argument("--status-mqtt-username", metavar="USER", help="the status broker's login")
    p.add_argument(
        "--status-mqtt-password-file",
        metavar="PATH",
        type=Path,
        help="its password (first line; else $TWINLIFT_MQTT_PASSWORD; never on the command line)",
    )
    p.add_argument("--status-mqtt-ca-file", metavar="PEM", type=Path, help="mqtts: the broker's CA")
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
    role = Role(args.role) if args.role else cfg.role
    changes["role"] = role
    local = _side_option(args.local, args.fc, "--local", "--fc", role)
    if local:
        changes["local"] = parse_endpoint(local[1], side=role.local_side, key=local[0])
    network = _side_option(args.network, args.gcs, "--network", "--gcs", role)
    if network:
        option, texts = network
        changes["network"] = tuple(
            parse_endpoint(g, side=role.network_side, key=option) for g in texts
        )
    changes["signing"] = _signing_from_args(args, cfg)
    if args.name:
        changes["name"] = args.name
    if args.sysid is not None:
        sysid = Table({"--sysid": args.sysid}, error=ConfigError)
        changes["sysid"] = sysid.integer("--sysid", lo=1, hi=255)
    if args.status_mqtt:
        parse_mqtt_url(args.status_mqtt, key="--status-mqtt")
        changes["status_mqtt"] = args.status_mqtt
    for option, name in (
        ("status_mqtt_username", "status_mqtt_username"),
        ("status_mqtt_password_file", "status_mqtt_password_file"),
        ("status_mqtt_ca_file", "status_mqtt_ca_file"),
    ):
        value = getattr(args, option, None)
        if value:
            changes[name] = value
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
    cfg.check()
    # The status broker's login and TLS files: an error now, naming the key, not at connect.
    status_broker(cfg, key_prefix="--" if args.status_mqtt else "router.")
    return cfg


def _side_option(
    new: Any, old: Any, new_name: str, old_name: str, role: Role
) -> tuple[str, Any] | None:
    # (option, value) of one side, given under its new name or the vehicle role's old one.
    if old and role is Role.GROUND:
        raise ConfigError(
            old_name,
            f"in the ground role the sides are --local (MAVSDK) and --network (the vehicle): "
            f"use {new_name}",
        )
    if old and new:
        raise ConfigError(new_name, f"give {new_name} or {old_name}, not both")
    if new:
        return new_name, new
    if old:
        return old_name, old
    return None


def _signing_from_args(args: argparse.Namespace, cfg: RouterConfig) -> SigningConfig:
    signing = cfg.signing
    changes: dict[str, Any] = {}
    if args.key:
        changes["key"] = check_key_path(args.key, "--key")
        changes["insecure"] = False  # the option wins over the file
    if args.insecure:
        if args.key:
            raise ConfigError("--insecure", "give --key or --insecure, not both")
        changes["insecure"] = True
        changes["key"] = None
    if args.link_id is not None:
        link = Table({"--link-id": args.link_id}, error=ConfigError)
        changes["link_id"] = link.integer("--link-id", lo=0, hi=255)
    if args.sign_local:
        changes["sign_local"] = True
    return dataclasses.replace(signing, **changes)


def ready_line(router: Router) -> str:
    """``onboard: ready ...``: the endpoints as opened, under the role's names, and signing.

    The vehicle role keeps the names ``fc=`` and ``gcs=`` that scripts parse today.
    """
    local, network = router.local_address, ",".join(router.network_addresses)
    if router.role is Role.VEHICLE:
        sides = f"fc={local} gcs={network}"
    else:
        sides = f"local={local} network={network}"
    signing = "on" if router.hop.enabled else "off"
    bound = router.local_socket
    if router.role is Role.GROUND and bound is not None:
        sides += f" local_socket={bound[0]}:{bound[1]}"
    return f"{READY} {sides} role={router.role.value} signing={signing}"


def keygen(path: Path, force: bool) -> int:
    """``onboard keygen``: write a new key file; print where and its fingerprint."""
    secret = generate_key_file(path, force=force, key="PATH")
    print(f"onboard: key written to {path} (mode 0600), fingerprint {key_fingerprint(secret)}")
    return 0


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
        address = status_broker(cfg)
        if address is not None:
            extras.append(
                loop.create_task(MqttStatus(router, address, cfg.status_interval_s).run())
            )
        if status_file:
            extras.append(
                loop.create_task(write_status_file(router, status_file, cfg.status_interval_s))
            )
        print(ready_line(router), flush=True)
        await stop.wait()
        log.info("stopping: %s", router.summary())
        for task in extras:
            task.cancel()
        for task in extras:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        if status_file:
            dump_status(router, status_file)
    return 0


ONBOARD_SERVICE = Component(
    package="onboard",
    extra="onboard",
    script="onboard",
    config_name="onboard.toml",
    unit_name="twinlift-onboard.service",
)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``onboard`` console script."""
    parser = argparse.ArgumentParser(prog="onboard", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    add_router_arguments(
        sub.add_parser("router", help="MAVLink router with signing and the offboard watchdog")
    )
    gen = sub.add_parser("keygen", help="write a new signing key file (mode 0600)")
    gen.add_argument("path", metavar="PATH", type=Path, help="the key file to write")
    gen.add_argument("--force", action="store_true", help="replace an existing file")
    from twinlift.install_service import add_arguments as add_install_arguments

    add_install_arguments(
        sub.add_parser(
            "install-service", help="create the venv, /etc/twinlift/onboard.toml and the unit"
        ),
        ONBOARD_SERVICE,
    )
    args = polish(parser).parse_args(argv)
    try:
        if args.command == "keygen":
            return keygen(args.path, args.force)
        if args.command == "install-service":
            from twinlift.install_service import install

            return install(ONBOARD_SERVICE, args)
        logging.basicConfig(
            level=getattr(logging, args.log_level),
            format="%(asctime)s %(levelname)s %(name)s: %(message)s",
            stream=sys.stderr,
        )
        cfg = config_from_args(args)
        return twinlift_aio.run(run_router(cfg, args.status_file))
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
