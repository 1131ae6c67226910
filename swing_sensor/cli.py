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
from swing_sensor.config import SensorConfig, load_config, write_calibration
from swing_sensor.errors import CalibrationError, ConfigError, NotStillError, SwingSensorError
from swing_sensor.imu import make_decoder
from swing_sensor.payload import PayloadError

__all__ = ["main"]

log = logging.getLogger("swing_sensor")

EXIT_OK, EXIT_ERROR, EXIT_CONFIG, EXIT_NOT_STILL = 0, 1, 2, 3


def _add_common(p: argparse.ArgumentParser, *, serial: bool = True) -> None:
    p.add_argument("--config", type=Path, help="TOML config file (see deploy/swing-sensor.toml)")
    if serial:
        p.add_argument("--port", help="IMU serial device (default from config, /dev/ttyUSB0)")
        p.add_argument("--baud", type=int, help="baud rate (default from config, 115200)")
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="swing-sensor", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("run", help="read the IMU and publish swing samples (daemon)")
    _add_common(p)
    p.add_argument("--broker", help="mqtt://HOST:PORT (default from config)")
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

    p = sub.add_parser("monitor", help="print the samples and status a sensor publishes")
    _add_common(p, serial=False)
    p.add_argument("--broker", help="mqtt://HOST:PORT (default from config)")
    p.add_argument("--count", type=int, default=0, help="stop after this many samples (0: never)")
    p.set_defaults(func=_monitor)

    p = sub.add_parser("broker", help="run a loopback MQTT broker (mosquitto, else amqtt)")
    p.add_argument("--kind", default="auto", choices=["auto", "mosquitto", "amqtt"])
    p.add_argument("--port", type=int, default=1883)
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    p.set_defaults(func=_broker)
    return parser


def _config(args: argparse.Namespace) -> SensorConfig:
    config = load_config(args.config)
    return config.with_overrides(
        port=getattr(args, "port", None),
        baud=getattr(args, "baud", None),
        broker=getattr(args, "broker", None),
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
    date = dt.datetime.now(dt.UTC).replace(microsecond=0).isoformat().replace("+00:00", "Z")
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
    import aiomqtt

    from swing_sensor.payload import decode_sample, decode_status

    config = _config(args)
    broker = config.broker_address()
    sample_topic, status_topic = config.topics

    async def main() -> None:
        stop = asyncio.Event()
        _install_stop(stop)
        seen = 0
        async with aiomqtt.Client(
            broker.host, broker.port, username=broker.username, password=broker.password
        ) as client:
            await client.subscribe(sample_topic)
            await client.subscribe(status_topic, qos=1)
            messages = aiter(client.messages)
            while not stop.is_set():
                getter = asyncio.ensure_future(anext(messages))
                stopper = asyncio.ensure_future(stop.wait())
                done, _ = await asyncio.wait({getter, stopper}, return_when=asyncio.FIRST_COMPLETED)
                stopper.cancel()
                if getter not in done:
                    getter.cancel()
                    break
                message = getter.result()
                payload = bytes(message.payload)
                try:
                    if message.topic.matches(status_topic):
                        print(f"status {decode_status(payload)}", flush=True)
                        continue
                    s = decode_sample(payload)
                except PayloadError as exc:
                    print(f"bad message on {message.topic}: {exc}", file=sys.stderr, flush=True)
                    continue
                print(
                    f"{s.t:.3f} seq={s.seq} theta_s={s.swing_angle:+.5f} rad "
                    f"rate={s.swing_rate:+.5f} rad/s {s.quality}",
                    flush=True,
                )
                seen += 1
                if args.count and seen >= args.count:
                    break

    asyncio.run(main())
    return EXIT_OK


# -- broker -----------------------------------------------------------------------------


def _broker(args: argparse.Namespace) -> int:
    from swing_sensor.broker import Broker

    async def main() -> None:
        stop = asyncio.Event()
        _install_stop(stop)
        async with Broker(args.kind, port=args.port) as broker:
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
