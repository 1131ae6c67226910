"""Configuration of the swing sensor service (TOML).

Read with :mod:`twinlift.tables` (one wording of errors across TwinLift: the
file, the dotted key, the problem); the only thing the service writes back is
the ``[calibration]`` table, rewritten in place so that the rest of the file
(comments included) survives. The same structure is accepted as the
``[swing_sensor]`` section of a mission (:meth:`SensorConfig.from_dict`).
See ``swing_sensor/deploy/swing-sensor.toml`` for an annotated example.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import re
import stat
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from swing_sensor.calibration import Calibration, StillnessLimits
from swing_sensor.errors import ConfigError
from swing_sensor.imu import DECODERS
from swing_sensor.mqtt_address import BrokerAddress, broker_address, parse_broker_url
from swing_sensor.payload import DEFAULT_PREFIX, topics
from twinlift.tables import Table, parse_toml, read_toml

__all__ = [
    "BrokerAddress",
    "SensorConfig",
    "load_config",
    "parse_broker_url",
    "render_calibration",
    "serial_address",
    "write_calibration",
]

log = logging.getLogger(__name__)


def serial_address(value: object) -> tuple[str, int | None]:
    """The IMU's device and the baud rate the address names, if it names one.

    ``serial:DEVICE[:BAUD]``, the serial address of every TwinLift command (``serial:///dev/...``
    too), or a bare device path (``/dev/ttyUSB0``, the older form).

    Raises
    ------
    ValueError
        If it is not a string or names no device.
    """
    if not isinstance(value, str):
        raise ValueError(f"must be a string, got {value!r}")
    device, baud = value, None
    if value.startswith("serial:"):
        device = value.removeprefix("serial:").removeprefix("//")
        head, sep, tail = device.rpartition(":")
        if sep and tail.isdigit():
            device, baud = head, int(tail)
    if not device:
        raise ValueError(f"expected serial:DEVICE[:BAUD] or a device path, got {value!r}")
    return device, baud


def _broker_url(value: object) -> str:
    if not isinstance(value, str):
        raise ValueError(f"must be a string, got {value!r}")
    try:
        parse_broker_url(value)
    except ConfigError as exc:
        raise ValueError(exc.message) from None
    return value


@dataclass(frozen=True, slots=True)
class SensorConfig:
    """Everything the service and ``calibrate`` need.

    Attributes
    ----------
    port : str
        Serial device of the IMU (TTL-USB adapter). In a file: ``serial:DEVICE[:BAUD]``
        (:func:`serial_address`) or the device alone.
    baud : int
        Serial baud rate (WitMotion default 9600; TwinLift's IMUs run 115200); a ``baud``
        key wins over the one in ``port``.
    broker : str
        MQTT broker URL, ``mqtt://host:port`` or ``mqtts://host:port`` (TLS).
    topic_prefix : str
        Topics are ``PREFIX/sample`` and ``PREFIX/status``.
    client_id : str
        MQTT client identifier.
    username, password : str or None
        MQTT credentials (override those in the URL; see
        :mod:`swing_sensor.mqtt_address` for the order of the sources).
    password_file : str or None
        File whose first line is the MQTT password (keeps it out of this file).
    ca_file, cert_file, key_file : str or None
        TLS (``mqtts://``): the CA of the broker's certificate, and an optional
        client certificate with its key.
    imu : str
        IMU driver (:data:`swing_sensor.imu.DECODERS`).
    rate_hz : float
        The IMU's output rate.
    status_interval_s : float
        Period of the retained status report.
    keepalive_s : int
        MQTT keepalive: a silent broker is noticed after about 1.5 times this.
    stillness : StillnessLimits
        Acceptance limits of ``swing-sensor calibrate``.
    calibration : Calibration or None
        The zero offset, written by ``swing-sensor calibrate``.
    path : Path or None
        The file this was loaded from.
    """

    port: str = "/dev/ttyUSB0"
    baud: int = 115200
    broker: str = "mqtt://127.0.0.1:1883"
    topic_prefix: str = DEFAULT_PREFIX
    client_id: str = "twinlift-swing-sensor"
    username: str | None = None
    password: str | None = None
    password_file: str | None = None
    ca_file: str | None = None
    cert_file: str | None = None
    key_file: str | None = None
    imu: str = "witmotion"
    rate_hz: float = 100.0
    status_interval_s: float = 1.0
    keepalive_s: int = 5
    stillness: StillnessLimits = field(default_factory=StillnessLimits)
    calibration: Calibration | None = None
    path: Path | None = None

    @classmethod
    def from_dict(cls, d: Any, source: str | None = None) -> SensorConfig:
        """Validate a parsed TOML table.

        Raises
        ------
        ConfigError
            Naming the dotted key that is unknown, has the wrong type or value.
        """
        return cls.from_table(Table(d, "", source, error=ConfigError))

    @classmethod
    def from_table(cls, t: Table) -> SensorConfig:
        """Validate a table already wrapped in a :class:`~twinlift.tables.Table`."""
        default = cls()
        broker = t.string("broker", default.broker, non_empty=True)
        t.convert("broker", broker, _broker_url)
        port = t.string("port", default.port, non_empty=True)
        device, addressed_baud = t.convert("port", port, serial_address)
        config = cls(
            port=device,
            baud=t.integer("baud", addressed_baud or default.baud, lo=50),
            broker=broker,
            topic_prefix=t.convert("topic_prefix", default.topic_prefix, _topic_prefix),
            client_id=t.string("client_id", default.client_id, non_empty=True),
            username=t.string("username", "") or None,
            password=t.string("password", "") or None,
            password_file=t.string("password_file", "") or None,
            ca_file=t.string("ca_file", "") or None,
            cert_file=t.string("cert_file", "") or None,
            key_file=t.string("key_file", "") or None,
            imu=t.choice("imu", default.imu, sorted(DECODERS)),
            rate_hz=t.positive("rate_hz", default.rate_hz),
            status_interval_s=t.positive("status_interval_s", default.status_interval_s),
            keepalive_s=t.integer("keepalive_s", default.keepalive_s, lo=1),
            stillness=_stillness(t.table("stillness")),
            calibration=_calibration(t.table("calibration")) if t.has("calibration") else None,
        )
        t.done(allowed=["calibration"])
        return config

    def broker_address(self, env: Mapping[str, str] | None = None) -> BrokerAddress:
        """The broker with credentials and TLS applied (see :mod:`swing_sensor.mqtt_address`).

        Parameters
        ----------
        env
            Where ``$TWINLIFT_MQTT_USERNAME`` / ``$TWINLIFT_MQTT_PASSWORD`` are
            looked up (default ``os.environ``).

        Raises
        ------
        ConfigError
            If ``password_file`` cannot be read or a TLS file does not load.
        """
        source = None if self.path is None else str(self.path)
        address = broker_address(
            self.broker,
            username=self.username,
            password=self.password,
            password_file=self.password_file,
            ca_file=self.ca_file,
            cert_file=self.cert_file,
            key_file=self.key_file,
            env=env,
            source=source,
        )
        in_file = self.password is not None or parse_broker_url(self.broker).password is not None
        if in_file and self.password_file is None and self.path is not None:
            mode = _mode(self.path)
            if mode is not None and mode & 0o077:
                log.warning(
                    "%s holds the MQTT password and other users can read it (mode %04o): "
                    "move it to a password_file with mode 600",
                    self.path,
                    mode,
                )
        return address

    def with_overrides(self, **overrides: Any) -> SensorConfig:
        """A copy with the non-``None`` ``overrides`` applied (command-line options)."""
        kept = {k: v for k, v in overrides.items() if v is not None}
        if not kept:
            return self
        merged = replace(self, **kept)
        if "broker" in kept:
            # A command line is readable by every user: no password in it.
            parse_broker_url(merged.broker, key="--broker", allow_password=False)
        return merged

    @property
    def topics(self) -> tuple[str, str]:
        """``(sample_topic, status_topic)``."""
        return topics(self.topic_prefix)


def _mode(path: Path) -> int | None:
    try:
        return stat.S_IMODE(path.stat().st_mode)
    except OSError:
        return None


def _topic_prefix(value: object) -> str:
    if not isinstance(value, str):
        raise ValueError(f"must be a string, got {value!r}")
    topics(value)  # PayloadError (a ValueError) names what is wrong with it
    return value


def _stillness(t: Table) -> StillnessLimits:
    default = StillnessLimits()
    limits = StillnessLimits(
        duration_s=t.positive("duration_s", default.duration_s),
        max_angle_std_deg=t.positive("max_angle_std_deg", default.max_angle_std_deg),
        max_angle_span_deg=t.positive("max_angle_span_deg", default.max_angle_span_deg),
        max_rate_deg_s=t.positive("max_rate_deg_s", default.max_rate_deg_s),
        min_fraction=t.positive(
            "min_fraction", default.min_fraction, lo=0.0, hi=1.0, hint=" (of the expected samples)"
        ),
    )
    t.done()
    return limits


def _calibration(t: Table) -> Calibration:
    calibration = Calibration(
        offset_rad=t.number("offset_rad", lo=-math.pi, hi=math.pi, hint=" rad"),
        date=t.string("date", ""),
        samples=t.integer("samples", 0, lo=0),
        angle_std_deg=t.number("angle_std_deg", 0.0),
    )
    t.done()
    return calibration


def load_config(path: str | os.PathLike[str] | None) -> SensorConfig:
    """Load and validate a config file; ``None`` gives the defaults.

    Raises
    ------
    ConfigError
        If the file cannot be read, is not TOML, or a key is wrong.
    """
    if path is None:
        return SensorConfig()
    p = Path(path)
    data = read_toml(p, error=ConfigError, key="--config")
    return replace(SensorConfig.from_dict(data, source=str(p)), path=p)


def render_calibration(calibration: Calibration) -> str:
    """The ``[calibration]`` table as TOML text."""
    return (
        "[calibration]\n"
        "# Written by `swing-sensor calibrate`; theta_s = angle about IMU y - offset_rad.\n"
        f"offset_rad = {calibration.offset_rad!r}\n"
        f'date = "{calibration.date}"\n'
        f"samples = {calibration.samples}\n"
        f"angle_std_deg = {calibration.angle_std_deg:.6f}\n"
    )


_TABLE_HEADER = re.compile(r"^\s*\[")
_CALIBRATION_HEADER = re.compile(r"^\s*\[\s*calibration\s*\]\s*(#.*)?$")


def write_calibration(path: str | os.PathLike[str], calibration: Calibration) -> None:
    """Store ``calibration`` in the config file at ``path``, creating it if needed.

    Only the ``[calibration]`` table is replaced (or appended). The new text is
    validated before anything is replaced; it is written to a temporary file
    in the same directory (same mode as the old file), flushed to disk and
    renamed over the old one, then the directory is synced: a crash or a full
    disk leaves the old file or the new one, never a broken one.

    Raises
    ------
    ConfigError
        If the existing file is invalid, the result would be, or the file or
        its directory cannot be read or written (the message names the path).
    """
    p = Path(path)
    source = str(p)
    try:
        text = p.read_text() if p.exists() else ""
        mode = stat.S_IMODE(p.stat().st_mode) if p.exists() else 0o644
    except OSError as exc:
        raise ConfigError(
            "calibration", f"cannot read {p}: {exc.strerror or exc}", source
        ) from None
    if text:
        load_config(p)  # refuse to touch a file that is already broken
    lines = text.splitlines(keepends=True)
    start = next((i for i, line in enumerate(lines) if _CALIBRATION_HEADER.match(line)), None)
    block = render_calibration(calibration)
    if start is None:
        if lines and not lines[-1].endswith("\n"):
            lines[-1] += "\n"
        new_text = "".join(lines) + ("\n" if lines else "") + block
    else:
        end = next(
            (i for i in range(start + 1, len(lines)) if _TABLE_HEADER.match(lines[i])),
            len(lines),
        )
        tail = lines[end:]
        new_text = "".join(lines[:start]) + block + ("\n" if tail else "") + "".join(tail)
    SensorConfig.from_dict(parse_toml(new_text, source, error=ConfigError), source=source)
    _replace_atomically(p, new_text.encode(), mode)


def _replace_atomically(p: Path, data: bytes, mode: int) -> None:
    directory = p.parent
    tmp: str | None = None
    try:
        fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".{p.name}.", suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), mode)
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
        tmp = None
        # The rename itself must survive a power cut.
        dir_fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except OSError as exc:
        where = exc.filename or p
        raise ConfigError(
            "calibration",
            f"cannot write {p} ({where}: {exc.strerror or exc}); the directory "
            f"{directory} must be writable by this user "
            "(on the Pi: sudo install -d -o twinlift /etc/twinlift)",
            str(p),
        ) from None
    finally:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
