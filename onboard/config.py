"""Router configuration: the ``[router]`` table of a TOML file or mission.

Example (all keys optional; command-line options override them)::

    [router]
    role = "vehicle"          # or "ground": the signing end on the ground-station laptop
    name = "q1"
    local = "serial:/dev/ttyTHS1:921600"     # the trusted side ("fc" in the vehicle role)
    network = ["udpout://192.168.1.10:14540"]  # the signed WiFi hop ("gcs" in the vehicle role)
    sysid = 0                 # 0: learn from the autopilot's HEARTBEAT
    compid = 0                # 0: 191 (vehicle role) or 240 (ground role)
    status_interval_s = 5.0
    status_mqtt = "mqtts://192.168.1.10:8883"  # optional JSON status (mqtt:// or mqtts://)
    status_mqtt_username = "twinlift-router-q1"     # else $TWINLIFT_MQTT_USERNAME
    status_mqtt_password_file = "q1-mqtt.password"  # else $TWINLIFT_MQTT_PASSWORD
    status_mqtt_ca_file = "mqtt-ca.crt"             # mqtts: the broker's CA
    serial_reopen_s = 0.5

    [router.signing]
    key = "/etc/twinlift/q1.key"   # a key file (onboard keygen), never the key itself
    insecure = false          # true: no signing at all, reported loudly
    link_id = 1               # default 1 (vehicle role), 2 (ground role)
    sign_local = false        # true: PX4 holds the key too (SETUP_SIGNING), sign what goes to it

    [router.watchdog]         # the vehicle role only
    enabled = true
    setpoint_timeout_s = 0.3
    heartbeat_timeout_s = 2.5
    failsafe = "hold"         # or "land"
    retry_interval_s = 0.2
    fresh_setpoints = 3

The two sides have the same names in both roles: *local* is the trusted side
(the flight controller's serial port on the vehicle, MAVSDK on loopback on the
laptop), *network* the signed WiFi hop. ``fc`` and ``gcs`` (keys and options)
are the vehicle role's older names for them.

Every value is read through :class:`twinlift.tables.Table`, so a wrong one is
reported like everywhere else in TwinLift, by its dotted key
(``onboard.toml: router.watchdog.setpoint_timeout_s: 0.01 is outside the allowed
range [0.05, 10] s``). The command-line options go through the same bounds and
name the option instead. A relative key path is relative to the config file.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any, Literal

from onboard.endpoints import EndpointSpec, parse_endpoint
from onboard.errors import ConfigError, EndpointError
from onboard.keys import KeyFileError, check_key_path
from onboard.watchdog import Failsafe, WatchdogConfig
from twinlift.mqtt_address import BrokerAddress, broker_address
from twinlift.tables import REQUIRED, Table, read_toml, suggest

__all__ = [
    "DEFAULT_COMPID",
    "STATUS_INTERVAL_BOUNDS",
    "WATCHDOG_BOUNDS",
    "Role",
    "RouterConfig",
    "SigningConfig",
    "check_option",
    "load_config",
    "parse_failsafe",
    "parse_mqtt_url",
    "status_broker",
    "watchdog_from_table",
]

DEFAULT_COMPID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
GROUND_COMPID = 240  # MAV_COMP_ID_UDP_BRIDGE: the laptop's signing end is a bridge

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


class Role(Enum):
    """Where the router runs."""

    #: On the companion computer: local = the flight controller, network = the ground station(s).
    VEHICLE = "vehicle"
    #: On the ground-station laptop, one per vehicle: local = MAVSDK, network = the vehicle.
    GROUND = "ground"

    @property
    def local_side(self) -> Literal["fc", "gcs"]:
        """What ``udp://`` means on the local side (``fc``: udpin, ``gcs``: udpout)."""
        return "fc" if self is Role.VEHICLE else "gcs"

    @property
    def network_side(self) -> Literal["fc", "gcs"]:
        """What ``udp://`` means on the network side."""
        return "gcs" if self is Role.VEHICLE else "fc"


@dataclass(frozen=True, slots=True)
class SigningConfig:
    """MAVLink 2 signing on the network side (validated by :func:`signing_from_table`).

    Exactly one of ``key`` and ``insecure`` must be given before the router starts
    (:meth:`RouterConfig.check`).
    """

    key: Path | None = None
    insecure: bool = False
    #: The link id of the router's signatures; ``None``: 1 (vehicle role) or 2 (ground role).
    link_id: int | None = None
    #: Sign the frames to the local side too (PX4 was given the key with SETUP_SIGNING).
    sign_local: bool = False


@dataclass(frozen=True, slots=True)
class RouterConfig:
    """Everything the router needs; see the module docstring for the keys."""

    local: EndpointSpec | None = None
    network: tuple[EndpointSpec, ...] = ()
    role: Role = Role.VEHICLE
    name: str = "onboard"
    sysid: int = 0
    compid: int = 0
    status_interval_s: float = 5.0
    status_mqtt: str | None = None
    #: The status broker's login and CA (files relative to the config file; never a password).
    status_mqtt_username: str | None = None
    status_mqtt_password_file: Path | None = None
    status_mqtt_ca_file: Path | None = None
    serial_reopen_s: float = 0.5
    watchdog: WatchdogConfig = field(default_factory=WatchdogConfig)
    signing: SigningConfig = field(default_factory=SigningConfig)

    @property
    def own_compid(self) -> int:
        """The component id of the router's own frames (``compid``, else by role)."""
        if self.compid:
            return self.compid
        return DEFAULT_COMPID if self.role is Role.VEHICLE else GROUND_COMPID

    @property
    def link_id(self) -> int:
        """The link id of the router's signatures on the network side."""
        if self.signing.link_id is not None:
            return self.signing.link_id
        return 1 if self.role is Role.VEHICLE else 2

    def check(self, *, have_key: bool = False) -> None:
        """Refuse a configuration the router cannot run with.

        Parameters
        ----------
        have_key
            The caller holds the key itself (tests): no key file is needed.

        Raises
        ------
        ConfigError
            No local or network endpoint; neither a key nor ``insecure`` (or both);
            ``sign_local`` in the ground role.
        """
        local, network = (
            ("--fc", "--gcs") if self.role is Role.VEHICLE else ("--local", "--network")
        )
        if self.local is None:
            raise ConfigError(local, "a local endpoint is required (option or router.local)")
        if not self.network:
            raise ConfigError(
                network, "at least one network endpoint is required (option or router.network)"
            )
        signing = self.signing
        if signing.key is None and not signing.insecure and not have_key:
            raise ConfigError(
                "--key",
                "MAVLink signing needs a key file (--key PATH or router.signing.key; create one "
                "with `onboard keygen PATH`), or --insecure to run without signing",
            )
        if signing.key is not None and signing.insecure:
            raise ConfigError("--insecure", "give a key or --insecure, not both")
        if signing.sign_local and self.role is Role.GROUND:
            raise ConfigError(
                "--sign-local", "only in the vehicle role (the local side is the flight controller)"
            )
        if signing.sign_local and signing.insecure:
            raise ConfigError("--sign-local", "needs a key, not --insecure")

    @classmethod
    def from_dict(
        cls,
        d: Any,
        prefix: str = "router",
        source: str | None = None,
        base_dir: Path | None = None,
    ) -> RouterConfig:
        """Validate a ``[router]`` table.

        Parameters
        ----------
        d
            The parsed table.
        prefix
            Its dotted key, for messages.
        source
            Where it came from (a file path), for messages.
        base_dir
            What a relative key path is relative to (the config file's directory);
            ``None``: the working directory.

        Raises
        ------
        ConfigError
            Naming the dotted key (``router.watchdog.failsafe``) and the problem.
        """
        return cls.from_table(Table(d, prefix, source, error=ConfigError), base_dir)

    @classmethod
    def from_table(cls, t: Table, base_dir: Path | None = None) -> RouterConfig:
        """Validate a ``[router]`` table already wrapped in a :class:`Table`."""
        default = cls()
        role = Role(t.choice("role", default.role.value, [r.value for r in Role]))
        local = _side(t, "local", "fc", role, role.local_side, many=False)
        network = _side(t, "network", "gcs", role, role.network_side, many=True)
        lo, hi = STATUS_INTERVAL_BOUNDS
        status_interval_s = t.number(
            "status_interval_s", default.status_interval_s, lo=lo, hi=hi, hint=_SECONDS
        )
        lo, hi = SERIAL_REOPEN_BOUNDS
        serial_reopen_s = t.number(
            "serial_reopen_s", default.serial_reopen_s, lo=lo, hi=hi, hint=_SECONDS
        )
        config = cls(
            local=local[0] if local else None,
            network=tuple(network),
            role=role,
            name=t.string("name", default.name),
            sysid=t.integer("sysid", default.sysid, lo=0, hi=255),
            compid=t.integer("compid", default.compid, lo=0, hi=255),
            status_interval_s=status_interval_s,
            status_mqtt=t.convert("status_mqtt", default.status_mqtt, _mqtt_url),
            status_mqtt_username=t.string("status_mqtt_username", None) or None,
            status_mqtt_password_file=_path(t, "status_mqtt_password_file", base_dir),
            status_mqtt_ca_file=_path(t, "status_mqtt_ca_file", base_dir),
            serial_reopen_s=serial_reopen_s,
            watchdog=watchdog_from_table(t.table("watchdog")),
            signing=signing_from_table(t.table("signing"), base_dir),
        )
        t.done()
        return config


def with_role(config: RouterConfig) -> RouterConfig:
    """``config`` as it runs: the watchdog is the vehicle role's (off in the ground role)."""
    if config.role is Role.GROUND and config.watchdog.enabled:
        return dataclasses.replace(
            config, watchdog=dataclasses.replace(config.watchdog, enabled=False)
        )
    return config


def _side(
    t: Table,
    name: str,
    old: str,
    role: Role,
    side: Literal["fc", "gcs"],
    *,
    many: bool,
) -> list[EndpointSpec]:
    # One side under its new name or, in the vehicle role, its old one.
    if t.has(old) and role is Role.GROUND:
        raise t.error(
            old,
            "in the ground role the sides are local (MAVSDK) and network (the vehicle): "
            f"use {name}",
        )
    if t.has(old) and t.has(name):
        raise t.error(name, f"give {name} or {old}, not both ({old} is the older name)")
    if role is Role.VEHICLE:
        t.used.add(old)  # a known key: "fcc" gets "did you mean 'fc'?"
    key = old if t.has(old) else name
    if many:
        texts = t.strings(key, [])
        names = [f"{key}[{i}]" for i in range(len(texts))]
    else:
        text = t.string(key, None)
        texts = [] if text is None else [text]
        names = [key] * len(texts)
    return [_endpoint(t, n, text, side=side) for n, text in zip(names, texts, strict=True)]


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


def signing_from_table(t: Table, base_dir: Path | None = None) -> SigningConfig:
    """Validate a ``[router.signing]`` table (a relative key path is taken from ``base_dir``)."""
    text = t.string("key", None)
    key: Path | None = None
    if text is not None:
        try:
            key = check_key_path(text, t.dotted("key"))
        except KeyFileError as exc:
            raise KeyFileError(exc.key, exc.message, t.source) from None
        if base_dir is not None and not key.is_absolute():
            key = base_dir / key
    config = SigningConfig(
        key=key,
        insecure=t.boolean("insecure", False),
        link_id=t.integer("link_id", None, lo=0, hi=255),
        sign_local=t.boolean("sign_local", False),
    )
    t.done()
    return config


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
    rest = url.split("://", 1)[-1]
    host, sep, port = rest.rstrip("/").rpartition(":")
    if (
        not url.startswith(("mqtt://", "mqtts://"))
        or not sep
        or not host
        or not port.isdigit()
        or not 0 < int(port) < 65536
    ):
        raise ValueError(f"expected mqtt://HOST:PORT or mqtts://HOST:PORT, got {url!r}")
    return host, int(port)


def _path(t: Table, name: str, base_dir: Path | None) -> Path | None:
    text = t.string(name, None)
    if not text:
        return None
    path = Path(text).expanduser()
    return base_dir / path if base_dir is not None and not path.is_absolute() else path


def status_broker(cfg: RouterConfig, key_prefix: str = "router.") -> BrokerAddress | None:
    """The status broker with its login and TLS (files read now); None without ``status_mqtt``.

    Raises
    ------
    ConfigError
        An unreadable password file, a CA that does not load, TLS files with ``mqtt://``;
        naming the key (``router.status_mqtt_ca_file``...).
    """
    if not cfg.status_mqtt:
        return None
    try:
        return broker_address(
            cfg.status_mqtt,
            username=cfg.status_mqtt_username,
            password_file=cfg.status_mqtt_password_file,
            ca_file=None if cfg.status_mqtt_ca_file is None else str(cfg.status_mqtt_ca_file),
            key_prefix=f"{key_prefix}status_mqtt_",
            error=ConfigError,
        )
    except ConfigError as e:
        key = e.key.replace("status_mqtt_broker", "status_mqtt")
        if key_prefix.startswith("--"):
            key = key.replace("_", "-")  # the option's spelling
        raise ConfigError(key, e.message, e.source) from None


def parse_mqtt_url(url: str, key: str = "--status-mqtt") -> tuple[str, int] | None:
    """``mqtt://HOST:PORT`` or ``mqtts://`` -> (host, port); empty string -> ``None``.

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
    base = Path(os.fspath(path)).resolve().parent
    return RouterConfig.from_table(top.table("router", REQUIRED), base)
