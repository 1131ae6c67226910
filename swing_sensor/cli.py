"""``swing-sensor``: the cargo Pi's swing-angle service.

Subcommands: ``run`` (the daemon), ``calibrate`` (zero offset while still),
``monitor`` (print what the sensor publishes), ``broker`` (start a loopback
broker for trying things out).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import datetime as dt
import logging
import math
import signal
import sys
from dataclasses import replace
from pathlib import Path

from aiomqtt import MqttError

from swing_sensor.calibration import compute_calibration
from swing_sensor.config import SensorConfig, load_config, serial_address, write_calibration
from swing_sensor.errors import CalibrationError, ConfigError, NotStillError, SwingSensorError
from swing_sensor.imu import make_decoder
from swing_sensor.mqtt_address import ENV_PASSWORD
from swing_sensor.payload import PayloadError
from twinlift.cli import polish
from twinlift.install_service import Component, install
from twinlift.install_service import add_arguments as add_install_arguments

__all__ = ["main"]

log = logging.getLogger("swing_sensor")

EXIT_OK, EXIT_ERROR, EXIT_CONFIG, EXIT_NOT_STILL = 0, 1, 2, 3


def _add_common(p: argparse.ArgumentParser, *, serial: bool = True) -> None:
    p.add_argument("--config", type=Path, help="TOML config file (see deploy/swing-sensor.toml)")
    if serial:
        p.add_argument(
            "--port",
            metavar="serial:DEV[:BAUD]",
            help="the IMU's serial port (a bare device path too; default from config, "
            "serial:/dev/ttyUSB0)",
        )
        p.add_argument(
            "--baud",
            type=int,
            help="baud rate, over the one in --port (default from config, 115200)",
        )
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])


class _RefusePassword(argparse.Action):
    """``--password``: refused without echoing the value (it would land in ps and logs)."""

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: object,
        option_string: str | None = None,
    ) -> None:
        parser.error(
            f"{option_string}: a password on the command line can be read by every user of "
            f"this machine (ps, /proc) and stays in the shell's history; use --password-file "
            f"FILE, password_file in the config, or ${ENV_PASSWORD}"
        )


def _add_broker(p: argparse.ArgumentParser) -> None:
    p.add_argument("--broker", help="mqtt://HOST:PORT or mqtts://HOST:PORT (default from config)")
    p.add_argument("--username", help="MQTT user (default from config or $TWINLIFT_MQTT_USERNAME)")
    p.add_argument(
        "--password-file", metavar="FILE", help="file whose first line is the MQTT password"
    )
    p.add_argument("--password", action=_RefusePassword, help=argparse.SUPPRESS)
    p.add_argument("--ca-file", metavar="PEM", help="CA of the broker's certificate (mqtts)")
    p.add_argument("--cert-file", metavar="PEM", help="client certificate (mqtts, optional)")
    p.add_argument("--key-file", metavar="PEM", help="key of the client certificate")


SWING_SERVICE = Component(
    package="swing_sensor",
    extra="swing-sensor",
    script="swing-sensor",
    config_name="swing-sensor.toml",
    unit_name="swing-sensor.service",
)


def build_parser() -> argparse.ArgumentParser:
    # No abbreviations: "--password X" must never be taken for "--password-file X".
    parser = argparse.ArgumentParser(
        prog="swing-sensor", description=__doc__.splitlines()[0], allow_abbrev=False
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser(
        "run", help="read the IMU and publish swing samples (daemon)", allow_abbrev=False
    )
    _add_common(p)
    _add_broker(p)
    p.set_defaults(func=_run)

    p = sub.add_parser("calibrate", help="zero the swing angle while the cargo hangs still")
    _add_common(p)
    p.add_argument("--duration", type=float, help="seconds to average (default from config, 5)")
    p.add_argument(
        "--output",
        type=Path,
        help="config file to write the offset to (default: --config, else ./swing-sensor.toml)",
    )
    p.add_argument(
        "--first-data-timeout",
        type=float,
        default=3.0,
        metavar="S",
        help="give up if no IMU tick arrives within S seconds of opening the port (default 3)",
    )
    p.set_defaults(func=_calibrate)

    p = sub.add_parser(
        "monitor", help="print the samples and status a sensor publishes", allow_abbrev=False
    )
    _add_common(p, serial=False)
    _add_broker(p)
    p.add_argument("--count", type=int, default=0, help="stop after this many samples (0: never)")
    p.set_defaults(func=_monitor)

    p = sub.add_parser("broker", help="run a loopback MQTT broker (mosquitto, else amqtt)")
    p.add_argument("--kind", default="auto", choices=["auto", "mosquitto", "amqtt"])
    p.add_argument("--port", type=int, default=1883)
    p.add_argument(
        "--secure",
        metavar="DIR",
        type=Path,
        help="as the ground station's broker: TLS, the ACL, a password per identity "
        "(mosquitto); the password files and the CA are written to DIR",
    )
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    p.set_defaults(func=_broker)

    p = sub.add_parser(
        "install-service",
        help="create the venv, /etc/twinlift/swing-sensor.toml and the systemd unit",
    )
    add_install_arguments(p, SWING_SERVICE)
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    p.set_defaults(func=lambda args: install(SWING_SERVICE, args))
    return polish(parser)


def _config(args: argparse.Namespace) -> SensorConfig:
    config = load_config(args.config)
    port, baud = getattr(args, "port", None), getattr(args, "baud", None)
    if port is not None:
        try:
            port, addressed_baud = serial_address(port)
        except ValueError as e:
            raise ConfigError("--port", str(e)) from None
        baud = addressed_baud if baud is None else baud
    return config.with_overrides(
        port=port,
        baud=baud,
        broker=getattr(args, "broker", None),
        username=getattr(args, "username", None),
        password_file=getattr(args, "password_file", None),
        ca_file=getattr(args, "ca_file", None),
        cert_file=getattr(args, "cert_file", None),
        key_file=getattr(args, "key_file", None),
    )


def _install_stop(stop: asyncio.Event) -> None:
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)


# -- run --------------------------------------------------------------------------------


def _run(args: argparse.Namespace) -> int:
    from swing_sensor.service import SwingService

    config = _config(args)

    async def main() -> None:
        stop = asyncio.Event()
        _install_stop(stop)
        await SwingService(config).run(stop)

    asyncio.run(main())
    log.info("stopped")
    return EXIT_OK


# -- calibrate --------------------------------------------------------------------------


def _calibrate(args: argparse.Namespace) -> int:
    from swing_sensor.serial_io import collect

    config = _config(args)
    output = args.output or args.config or Path("swing-sensor.toml")
    limits = config.stillness
    duration = args.duration if args.duration is not None else limits.duration_s
    if duration <= 0:
        raise CalibrationError(f"--duration must be > 0, got {duration:g}")
    decoder = make_decoder(config.imu)
    angles: list[float] = []
    rates: list[float | None] = []

    def feed(data: bytes, t: float) -> int:
        ticks = decoder.feed(data, t)
        for tick in ticks:
            angles.append(tick.angle_y)
            rates.append(tick.rate_y)
        return len(ticks)

    log.info("calibrating on %s for %g s: keep the cargo hanging still", config.port, duration)
    if args.first_data_timeout <= 0:
        raise CalibrationError(f"--first-data-timeout must be > 0, got {args.first_data_timeout:g}")
    asyncio.run(
        collect(
            config.port,
            config.baud,
            feed,
            duration,
            first_data_timeout_s=args.first_data_timeout,
        )
    )
    # dt.timezone.utc, not dt.UTC: that alias is Python 3.11+ (the Pi may run 3.10).
    utc = dt.timezone.utc
    date = dt.datetime.now(utc).replace(microsecond=0).isoformat().replace("+00:00", "Z")
    calibration = compute_calibration(
        angles, rates, replace(limits, duration_s=duration), date, rate_hz=config.rate_hz
    )
    write_calibration(output, calibration)
    offset = calibration.offset_rad
    print(
        f"offset {offset:+.6f} rad ({math.degrees(offset):+.3f} deg) "
        f"from {calibration.samples} samples, std {calibration.angle_std_deg:.3f} deg; "
        f"written to {output}"
    )
    return EXIT_OK


# -- monitor ----------------------------------------------------------------------------


def _monitor(args: argparse.Namespace) -> int:
    from swing_sensor.monitor import Monitor

    config = _config(args)
    sample_topic, status_topic = config.topics
    monitor = Monitor(
        config.broker_address(),
        sample_topic,
        status_topic,
        out=sys.stdout,
        err=sys.stderr,
        count=args.count,
    )

    async def main() -> None:
        stop = asyncio.Event()
        _install_stop(stop)
        await monitor.run(stop)

    asyncio.run(main())
    return EXIT_OK


# -- broker -----------------------------------------------------------------------------


def _broker(args: argparse.Namespace) -> int:
    import shutil

    from swing_sensor.acl import identities, make_passwords, render_acl
    from swing_sensor.broker import Broker

    if args.secure is None:
        broker = Broker(args.kind, port=args.port)
    else:
        args.secure.mkdir(parents=True, exist_ok=True)
        passwords, _files = make_passwords(args.secure, [i.username for i in identities()])
        acl = render_acl(identities())
        broker = Broker(args.kind, port=args.port, users=passwords, acl=acl, tls=True)

    async def main() -> None:
        stop = asyncio.Event()
        _install_stop(stop)
        async with broker:
            if broker.ca_file is not None:
                shutil.copy(broker.ca_file, args.secure / "ca.crt")
                print(
                    f"users, ACL and TLS as deployed; password files USER.password and the "
                    f"CA ca.crt in {args.secure}",
                    flush=True,
                )
            print(f"{broker.kind} broker at {broker.url} (Ctrl-C to stop)", flush=True)
            await stop.wait()

    asyncio.run(main())
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``swing-sensor`` console script."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=args.log_level,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    # paho's own logger repeats every connection error; ours reports outages once.
    logging.getLogger("mqtt").setLevel(logging.CRITICAL)
    try:
        return int(args.func(args))
    except NotStillError as exc:
        print(f"swing-sensor: calibration refused, nothing written: {exc}", file=sys.stderr)
        return EXIT_NOT_STILL
    except (ConfigError, PayloadError) as exc:
        print(f"swing-sensor: error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except (SwingSensorError, MqttError) as exc:
        print(f"swing-sensor: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        return 130
    finally:
        with contextlib.suppress(Exception):
            logging.shutdown()


if __name__ == "__main__":
    sys.exit(main())
