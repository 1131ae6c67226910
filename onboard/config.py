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
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomllib

from onboard.endpoints import EndpointSpec, parse_endpoint
from onboard.errors import ConfigError
from onboard.watchdog import Failsafe, WatchdogConfig

DEFAULT_COMPID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER

# (low, high) bounds of the numeric keys, shared by the file and the CLI options.
# A heartbeat timeout under 1.5 s trips on one late 1 Hz heartbeat; a setpoint
# timeout under 50 ms is below the jitter of a WiFi link.
STATUS_INTERVAL_BOUNDS = (0.1, 3600.0)
WATCHDOG_BOUNDS: dict[str, tuple[float, float]] = {
    "setpoint_timeout_s": (0.05, 10.0),
    "heartbeat_timeout_s": (1.5, 60.0),
    "retry_interval_s": (0.02, 10.0),
}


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
    def from_dict(cls, d: dict[str, Any], prefix: str = "router") -> RouterConfig:
        """Validate a ``[router]`` table.

        Raises
        ------
        ConfigError
            Naming the dotted key (``router.watchdog.failsafe``) and the problem.
        """
        if not isinstance(d, dict):
            raise ConfigError(prefix, f"expected a table, got {type(d).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        for key in d:
            if key not in known:
                raise ConfigError(
                    f"{prefix}.{key}", f"unknown key (known: {', '.join(sorted(known))})"
                )
        kwargs: dict[str, Any] = {}
        if "fc" in d:
            kwargs["fc"] = parse_endpoint(_str(d, "fc", prefix), side="fc", key=f"{prefix}.fc")
        if "gcs" in d:
            gcs = d["gcs"]
            if isinstance(gcs, str):
                gcs = [gcs]
            if not isinstance(gcs, list) or not all(isinstance(g, str) for g in gcs):
                raise ConfigError(f"{prefix}.gcs", "expected an endpoint string or a list of them")
            kwargs["gcs"] = tuple(
                parse_endpoint(g, side="gcs", key=f"{prefix}.gcs[{i}]") for i, g in enumerate(gcs)
            )
        if "name" in d:
            kwargs["name"] = _str(d, "name", prefix)
        if "sysid" in d:
            kwargs["sysid"] = _int(d, "sysid", prefix, 0, 255)
        if "compid" in d:
            kwargs["compid"] = _int(d, "compid", prefix, 1, 255)
        if "status_interval_s" in d:
            kwargs["status_interval_s"] = _float(
                d, "status_interval_s", prefix, *STATUS_INTERVAL_BOUNDS
            )
        if "status_mqtt" in d:
            url = _str(d, "status_mqtt", prefix)
            parse_mqtt_url(url, key=f"{prefix}.status_mqtt")
            kwargs["status_mqtt"] = url or None
        if "serial_reopen_s" in d:
            kwargs["serial_reopen_s"] = _float(d, "serial_reopen_s", prefix, 0.01, 60)
        if "watchdog" in d:
            kwargs["watchdog"] = watchdog_from_dict(d["watchdog"], f"{prefix}.watchdog")
        return cls(**kwargs)


def watchdog_from_dict(d: Any, prefix: str = "router.watchdog") -> WatchdogConfig:
    """Validate a ``[router.watchdog]`` table."""
    if not isinstance(d, dict):
        raise ConfigError(prefix, f"expected a table, got {type(d).__name__}")
    known = {f.name for f in dataclasses.fields(WatchdogConfig)}
    for key in d:
        if key not in known:
            raise ConfigError(f"{prefix}.{key}", f"unknown key (known: {', '.join(sorted(known))})")
    kwargs: dict[str, Any] = {}
    if "enabled" in d:
        if not isinstance(d["enabled"], bool):
            raise ConfigError(f"{prefix}.enabled", "expected true or false")
        kwargs["enabled"] = d["enabled"]
    for key, (lo, hi) in WATCHDOG_BOUNDS.items():
        if key in d:
            kwargs[key] = _float(d, key, prefix, lo, hi)
    if "failsafe" in d:
        kwargs["failsafe"] = parse_failsafe(_str(d, "failsafe", prefix), f"{prefix}.failsafe")
    if "fresh_setpoints" in d:
        kwargs["fresh_setpoints"] = _int(d, "fresh_setpoints", prefix, 1, 1000)
    return WatchdogConfig(**kwargs)


def parse_failsafe(value: str, key: str = "router.watchdog.failsafe") -> Failsafe:
    """``"hold"`` or ``"land"``."""
    try:
        return Failsafe(value.lower())
    except ValueError:
        raise ConfigError(key, f"expected 'hold' or 'land', got {value!r}") from None


def parse_mqtt_url(url: str, key: str = "--status-mqtt") -> tuple[str, int] | None:
    """``mqtt://HOST:PORT`` -> (host, port); empty string -> ``None``."""
    if not url:
        return None
    if not url.startswith("mqtt://"):
        raise ConfigError(key, f"expected mqtt://HOST:PORT, got {url!r}")
    host, sep, port = url[len("mqtt://") :].rstrip("/").rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(key, f"expected mqtt://HOST:PORT, got {url!r}")
    return host, int(port)


def load_config(path: str | Path) -> RouterConfig:
    """Read the ``[router]`` table of a TOML file."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(str(p), f"cannot read: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(p), f"invalid TOML: {exc}") from None
    if "router" not in data:
        raise ConfigError(f"{p}: router", "missing [router] table")
    return RouterConfig.from_dict(data["router"])


def _str(d: dict[str, Any], key: str, prefix: str) -> str:
    value = d[key]
    if not isinstance(value, str):
        raise ConfigError(f"{prefix}.{key}", f"expected a string, got {value!r}")
    return value


def _int(d: dict[str, Any], key: str, prefix: str, lo: int, hi: int) -> int:
    value = d[key]
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ConfigError(f"{prefix}.{key}", f"expected an integer in [{lo}, {hi}], got {value!r}")
    return value


def _float(d: dict[str, Any], key: str, prefix: str, lo: float, hi: float) -> float:
    return check_number(d[key], lo, hi, f"{prefix}.{key}")


def check_number(value: Any, lo: float, hi: float, name: str) -> float:
    """``value`` as a float in [``lo``, ``hi``], else a :class:`ConfigError` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not lo <= value <= hi:
        raise ConfigError(name, f"expected a number in [{lo:g}, {hi:g}], got {value!r}")
    return float(value)
