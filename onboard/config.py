"""Router configuration: the ``[router]`` table of a TOML file or mission.

Example (all keys optional; command-line options override them)::

    [router]
    name = "q1"
    fc = "serial:/dev/ttyTHS1:921600"
    gcs = ["udpout:192.168.1.10:14540", "udpout:192.168.1.10:14550"]
    sysid = 0                 # 0: learn from the flight controller's HEARTBEAT
    compid = 191              # MAV_COMP_ID_ONBOARD_COMPUTER
    status_interval_s = 5.0
    status_mqtt = "mqtt://192.168.1.10:1883"   # optional JSON status
    serial_reopen_s = 0.5

    [router.watchdog]
    enabled = true
    setpoint_timeout_s = 0.3
    heartbeat_timeout_s = 2.5
    failsafe = "hold"         # or "land"
    retry_interval_s = 0.2
    fresh_setpoints = 3

Every value is read through :class:`twinlift.tables.Table`, so a wrong one is
reported like everywhere else in TwinLift, by its dotted key
(``onboard.toml: router.watchdog.setpoint_timeout_s: 0.01 is outside the allowed
range [0.05, 10] s``). The command-line options go through the same bounds and
name the option instead.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, Literal

from onboard.endpoints import EndpointSpec, parse_endpoint
from onboard.errors import ConfigError, EndpointError
from onboard.watchdog import Failsafe, WatchdogConfig
from twinlift.tables import REQUIRED, Table, read_toml, suggest

__all__ = [
    "DEFAULT_COMPID",
    "STATUS_INTERVAL_BOUNDS",
    "WATCHDOG_BOUNDS",
    "RouterConfig",
    "check_option",
    "load_config",
    "parse_failsafe",
    "parse_mqtt_url",
    "watchdog_from_table",
]

DEFAULT_COMPID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER

# (low, high) bounds of the numeric keys, shared by the file and the CLI options.
# A heartbeat timeout under 1.5 s trips on one late 1 Hz heartbeat; a setpoint
# timeout under 50 ms is below the jitter of a WiFi link.
STATUS_INTERVAL_BOUNDS = (0.1, 3600.0)
SERIAL_REOPEN_BOUNDS = (0.01, 60.0)
WATCHDOG_BOUNDS: dict[str, tuple[float, float]] = {
    "setpoint_timeout_s": (0.05, 10.0),
    "heartbeat_timeout_s": (1.5, 60.0),
    "retry_interval_s": (0.02, 10.0),
}
_SECONDS = " s"


@dataclass(frozen=True, slots=True)
class RouterConfig:
    """Everything the router needs; see the module docstring for the keys."""

    fc: EndpointSpec | None = None
    gcs: tuple[EndpointSpec, ...] = ()
    name: str = "onboard"
    sysid: int = 0
    compid: int = DEFAULT_COMPID
    status_interval_s: float = 5.0
    status_mqtt: str | None = None
    serial_reopen_s: float = 0.5
    watchdog: WatchdogConfig = field(default_factory=WatchdogConfig)

    @classmethod
    def from_dict(cls, d: Any, prefix: str = "router", source: str | None = None) -> RouterConfig:
        """Validate a ``[router]`` table.

        Parameters
        ----------
        d
            The parsed table.
        prefix
            Its dotted key, for messages.
        source
            Where it came from (a file path), for messages.

        Raises
        ------
        ConfigError
            Naming the dotted key (``router.watchdog.failsafe``) and the problem.
        """
        return cls.from_table(Table(d, prefix, source, error=ConfigError))

    @classmethod
    def from_table(cls, t: Table) -> RouterConfig:
        """Validate a ``[router]`` table already wrapped in a :class:`Table`."""
        default = cls()
        fc_text = t.string("fc", None)
        fc = None if fc_text is None else _endpoint(t, "fc", fc_text, side="fc")
        gcs = tuple(
            _endpoint(t, f"gcs[{i}]", text, side="gcs")
            for i, text in enumerate(t.strings("gcs", []))
        )
        lo, hi = STATUS_INTERVAL_BOUNDS
        status_interval_s = t.number(
            "status_interval_s", default.status_interval_s, lo=lo, hi=hi, hint=_SECONDS
        )
        lo, hi = SERIAL_REOPEN_BOUNDS
        serial_reopen_s = t.number(
            "serial_reopen_s", default.serial_reopen_s, lo=lo, hi=hi, hint=_SECONDS
        )
        config = cls(
            fc=fc,
            gcs=gcs,
            name=t.string("name", default.name),
            sysid=t.integer("sysid", default.sysid, lo=0, hi=255),
            compid=t.integer("compid", default.compid, lo=1, hi=255),
            status_interval_s=status_interval_s,
            status_mqtt=t.convert("status_mqtt", default.status_mqtt, _mqtt_url),
            serial_reopen_s=serial_reopen_s,
            watchdog=watchdog_from_table(t.table("watchdog")),
        )
        t.done()
        return config


def _endpoint(t: Table, name: str, text: str, *, side: Literal["fc", "gcs"]) -> EndpointSpec:
    # parse_endpoint names the key; the table knows the file it came from.
    try:
        return parse_endpoint(text, side=side, key=t.dotted(name))
    except EndpointError as exc:
        raise EndpointError(exc.key, exc.message, t.source) from None


def _mqtt_url(value: object) -> str | None:
    if value is None:
        return None
    if not isinstance(value, str):
        raise ValueError(f"must be a string, got {value!r}")
    if value:
        _split_mqtt_url(value)
    return value or None  # "" switches the MQTT status off


def watchdog_from_table(t: Table) -> WatchdogConfig:
    """Validate a ``[router.watchdog]`` table."""
    default = WatchdogConfig()
    timeouts = {
        key: t.number(key, getattr(default, key), lo=lo, hi=hi, hint=_SECONDS)
        for key, (lo, hi) in WATCHDOG_BOUNDS.items()
    }
    config = WatchdogConfig(
        enabled=t.boolean("enabled", default.enabled),
        setpoint_timeout_s=timeouts["setpoint_timeout_s"],
        heartbeat_timeout_s=timeouts["heartbeat_timeout_s"],
        retry_interval_s=timeouts["retry_interval_s"],
        failsafe=t.convert("failsafe", default.failsafe.value, parse_failsafe),
        fresh_setpoints=t.integer("fresh_setpoints", default.fresh_setpoints, lo=1, hi=1000),
    )
    t.done()
    return config


def parse_failsafe(value: object) -> Failsafe:
    """``"hold"`` or ``"land"`` (any case).

    Raises
    ------
    ValueError
        Worded like :meth:`twinlift.tables.Table.choice`; a :class:`Table` turns it
        into the key's :class:`ConfigError`.
    """
    names = [f.value for f in Failsafe]
    if isinstance(value, str) and value.lower() in names:
        return Failsafe(value.lower())
    near = suggest(value, names) if isinstance(value, str) else ""
    hint = near if "did you mean" in near else ""
    raise ValueError(f"must be one of {', '.join(names)}, got {value!r}{hint}")


def check_option(option: str, value: object, bounds: tuple[float, float]) -> float:
    """A command-line number (seconds) checked like a config key; the error names ``option``."""
    lo, hi = bounds
    return Table({option: value}, error=ConfigError).number(option, lo=lo, hi=hi, hint=_SECONDS)


def _split_mqtt_url(url: str) -> tuple[str, int]:
    host, sep, port = url.removeprefix("mqtt://").rstrip("/").rpartition(":")
    if (
        not url.startswith("mqtt://")
        or not sep
        or not host
        or not port.isdigit()
        or not 0 < int(port) < 65536
    ):
        raise ValueError(f"expected mqtt://HOST:PORT, got {url!r}")
    return host, int(port)


def parse_mqtt_url(url: str, key: str = "--status-mqtt") -> tuple[str, int] | None:
    """``mqtt://HOST:PORT`` -> (host, port); empty string -> ``None``.

    Raises
    ------
    ConfigError
        Naming ``key`` (the option or dotted key the URL came from).
    """
    if not url:
        return None
    try:
        return _split_mqtt_url(url)
    except ValueError as exc:
        raise ConfigError(key, str(exc)) from None


def load_config(path: str | os.PathLike[str]) -> RouterConfig:
    """Read the ``[router]`` table of a TOML file (other tables are left alone).

    Raises
    ------
    ConfigError
        The file cannot be read or parsed, has no ``[router]`` table, or a key is wrong;
        the message names the file and the dotted key.
    """
    data = read_toml(path, error=ConfigError, key="--config")
    top = Table(data, "", os.fspath(path), error=ConfigError)
    return RouterConfig.from_table(top.table("router", REQUIRED))
