"""The flight app's mission tables: ``[links]``, ``[limits]``, ``[policy]``, ``[flight]``.

Each table is a frozen dataclass with a ``from_table`` that reads it through
:class:`twinlift.tables.Table` and raises :class:`FlightConfigError` naming the
dotted key (``links.vehicles[1]``, ``limits.max_tilt_deg``...), with the wording
every TwinLift table shares. Every key is optional: the defaults fly the emulator
at its default ports.

Example (all defaults spelled out)::

    [links]
    vehicles = ["udpin://0.0.0.0:14540", "udpin://0.0.0.0:14541"]  # where each vehicle's
                                         # router sends (the ground routers listen there)
    system_ids = [1, 2]
    keys = ["q1.key", "q2.key"]          # key files (onboard keygen), relative to the mission
    insecure = false                     # true: no MAVLink signing (also --insecure)
    ground_routers = true                # false: MAVSDK connects to `vehicles` itself
    router_status_interval_s = 0.5       # how often the ground routers report their links
    mqtt = "mqtt://127.0.0.1:1883"       # or mqtts://HOST:8883 (TLS)
    mqtt_username = "twinlift-groundstation"   # else $TWINLIFT_MQTT_USERNAME
    mqtt_password_file = "gs.password"   # else $TWINLIFT_MQTT_PASSWORD; never the password
    mqtt_ca_file = "ca.crt"              # mqtts: the CA of the broker's certificate
    mqtt_cert_file = ""                  # optional client certificate (and mqtt_key_file)
    truth = "udp://127.0.0.1:14650"     # "" disables the truth side channel
    connect_timeout_s = 15.0

    [limits]
    telemetry_max_age_s = 0.05
    swing_max_age_s = 0.05
    geofence_min = [-10.0, -10.0, -0.5]  # ENU, m
    geofence_max = [10.0, 10.0, 10.0]
    max_tilt_deg = 45.0                  # >= [setpoint] max_tilt_deg + 5 (the clamp)
    max_swing_deg = 45.0
    max_speed_mps = 10.0                 # telemetry faster than this is implausible
    max_accel_mps2 = 40.0                # ... and so is a jump needing more than this
    max_link_loss = 0.5                  # fraction lost on a WiFi hop (5 s window)
    max_link_rtt_ms = 500.0              # round trip of a hop (TIMESYNC)

    [policy]
    stale_telemetry = "hover"            # hover | abort | resume (hold, then carry on
                                         # once both links are back)
    stale_swing = "hover"                # continue flies the last angle with zero rate
    missed_deadline = "continue"
    saturation = "continue"
    limit = "abort"
    vehicle_fault = "abort"              # uncommanded disarm / landing, implausible telemetry
    link_degraded = "continue"           # a hop beyond limits.max_link_loss / max_link_rtt_ms
    log_lost = "continue"                # the flight log's writer died (disk, crash)
    abort_action = "land"                # land | hold
    stale_grace_s = 0.2
    resume_after_s = 1.0                 # resume: both links fresh this long
    resume_timeout_s = 10.0              # resume: not back by then -> abort_action

    [flight]
    takeoff = "autopilot"                # autopilot (NAV_TAKEOFF) | offboard
    land = true
    hover_s = 3.0
    settle_tolerance_m = 0.05
    waypoint_tolerance_m = 0.15          # [target] waypoints count as reached within this
    offboard_warmup_s = 0.5
    climb_speed_mps = 0.5                # offboard takeoff: the target climbs at this speed
    require_calibrated = true            # preflight refuses an uncalibrated swing sensor
    realtime_priority = 0                # 1..99: SCHED_FIFO (root or CAP_SYS_NICE)
    origin_alt_m = 0.0                   # AMSL of ENU z = 0 (NAV_TAKEOFF param7 is AMSL);
                                         # default: [emulator] origin_alt_m, else 0
    preflight_timeout_s = 20.0
    takeoff_timeout_s = 30.0
    land_timeout_s = 30.0
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Any

from groundstation.core.local_frame import IDENTITY, LocalFrame
from groundstation.errors import GroundStationError
from twinlift.errors import ConfigError
from twinlift.tables import Table

if TYPE_CHECKING:
    from swing_sensor.mqtt_address import BrokerAddress

__all__ = [
    "FlightConfigError",
    "PolicyAction",
    "AbortAction",
    "TakeoffMode",
    "LinksConfig",
    "LimitsConfig",
    "PolicyConfig",
    "FlightSettings",
    "FlightConfig",
    "POLICY_ACTIONS",
    "parse_host_port",
]


class PolicyAction(StrEnum):
    """What the mission policy does about a condition."""

    CONTINUE = "continue"  #: fly on (the condition is logged and counted)
    HOVER = "hover"  #: both vehicles to the autopilot's hold
    ABORT = "abort"  #: both vehicles to ``policy.abort_action``
    #: Both vehicles hold; once both links are back, offboard again and carry on
    #: (``stale_telemetry`` only: a lost link).
    RESUME = "resume"


class AbortAction(StrEnum):
    """What an abort commands both vehicles to do."""

    LAND = "land"
    HOLD = "hold"


class TakeoffMode(StrEnum):
    """How a ground start climbs to the start formation."""

    AUTOPILOT = "autopilot"  #: NAV_TAKEOFF, then offboard from where it stopped
    OFFBOARD = "offboard"  #: the controller's target climbs at ``flight.climb_speed_mps``


POLICY_ACTIONS = tuple(a.value for a in PolicyAction if a is not PolicyAction.RESUME)
_POLICY_KEYS = (
    "stale_telemetry",
    "stale_swing",
    "missed_deadline",
    "saturation",
    "limit",
    "vehicle_fault",
    "link_degraded",
    "log_lost",
)
#: ``limits.max_tilt_deg`` must exceed the setpoint clamp by at least this much.
TILT_MARGIN_DEG = 5.0


class FlightConfigError(GroundStationError, ConfigError):
    """A flight table of the mission file is wrong; ``key`` names the dotted key."""


def _table(raw: Any, key: str, source: str | None) -> Table:
    return Table(raw, key, source, error=FlightConfigError)


def parse_host_port(
    url: str, key: str = "url", source: str | None = None, *, allow_zero: bool = False
) -> tuple[str, int]:
    """Split ``scheme://HOST:PORT`` into ``(host, port)``; errors name ``key`` (and ``source``).

    ``allow_zero``: port 0 (any free one, for a listener) is accepted.
    """
    rest = url.split("://", 1)[-1]
    host, sep, port = rest.rpartition(":")
    low = 0 if allow_zero else 1
    if not sep or not host or not port.isdigit() or not low <= int(port) < 65536:
        raise FlightConfigError(key, f"must end in HOST:PORT, got {url!r}", source)
    return host, int(port)


@dataclass(frozen=True)
class LinksConfig:
    """Where the vehicles, the swing sensor's broker and the truth channel are; whom to trust.

    With ``ground_routers`` (the default) the flight app starts one ``onboard router
    --role ground`` per vehicle: it listens where ``vehicles[i]`` says (the vehicle's
    router sends there), verifies and signs the WiFi hop with ``keys[i]``, and hands
    the vehicle to MAVSDK on loopback. Signing is on unless ``insecure`` (or
    ``--insecure``) says otherwise; :meth:`signing_problem` refuses a mission that
    neither names key files nor says ``insecure``. Key and MQTT credential files are
    paths, relative to the mission file; never key material or a password.
    """

    vehicles: tuple[str, str] = ("udpin://0.0.0.0:14540", "udpin://0.0.0.0:14541")
    system_ids: tuple[int, int] = (1, 2)
    mqtt: str = "mqtt://127.0.0.1:1883"
    truth: str = "udp://127.0.0.1:14650"
    connect_timeout_s: float = 15.0
    #: Signing key files per vehicle (absolute, resolved against the mission file).
    keys: tuple[str, str] | None = None
    #: No MAVLink signing at all: every router runs ``--insecure`` (shown and logged).
    insecure: bool = False
    #: Start a ground-role router per vehicle; False: MAVSDK connects to ``vehicles``.
    ground_routers: bool = True
    router_status_interval_s: float = 0.5
    mqtt_username: str | None = None
    mqtt_password_file: str | None = None
    mqtt_ca_file: str | None = None
    mqtt_cert_file: str | None = None
    mqtt_key_file: str | None = None

    @classmethod
    def from_table(cls, t: Table) -> LinksConfig:
        """Validate a ``[links]`` table (relative files: from the mission file's directory)."""
        base = _base_dir(t.source)
        vehicles = t.get("vehicles", list(cls.vehicles))
        if not isinstance(vehicles, list | tuple) or len(vehicles) != 2:
            raise t.error("vehicles", f"must be a list of 2 URLs, got {vehicles!r}")
        for i, url in enumerate(vehicles):
            if not isinstance(url, str) or "://" not in url:
                raise t.error(
                    f"vehicles[{i}]",
                    f"must be a MAVSDK URL like udpin://0.0.0.0:14540, got {url!r}",
                )
        if vehicles[0] == vehicles[1]:
            # Two vehicles on one port cross-talk (every packet goes to every remote).
            raise t.error("vehicles", "the two vehicles need distinct connections")
        ids = t.get("system_ids", list(cls.system_ids))
        if (
            not isinstance(ids, list | tuple)
            or len(ids) != 2
            or any(isinstance(x, bool) or not isinstance(x, int) or not 1 <= x <= 255 for x in ids)
            or ids[0] == ids[1]
        ):
            raise t.error("system_ids", f"must be 2 distinct ids 1..255, got {ids!r}")
        ground_routers = t.boolean("ground_routers", cls.ground_routers)
        if ground_routers:
            for i, url in enumerate(vehicles):
                if not url.startswith(("udpin://", "udp://")):
                    raise t.error(
                        f"vehicles[{i}]",
                        "the ground router listens for the vehicle (it speaks first): "
                        f"udpin://HOST:PORT, got {url!r}",
                    )
                parse_host_port(url, t.dotted(f"vehicles[{i}]"), t.source, allow_zero=True)
        keys = None
        if t.has("keys"):
            names = t.strings("keys", n=2)
            keys = (
                _key_path(t, "keys[0]", names[0], base),
                _key_path(t, "keys[1]", names[1], base),
            )
        insecure = t.boolean("insecure", cls.insecure)
        if insecure and keys is not None:
            raise t.error("insecure", "give key files or insecure = true, not both")
        mqtt = t.string("mqtt", cls.mqtt)
        if not mqtt.startswith(("mqtt://", "mqtts://")):
            raise t.error("mqtt", f"must be mqtt://HOST:PORT or mqtts://HOST:PORT, got {mqtt!r}")
        parse_host_port(mqtt, t.dotted("mqtt"), t.source)
        files = {
            name: _file(t, name, base)
            for name in (
                "mqtt_password_file",
                "mqtt_ca_file",
                "mqtt_cert_file",
                "mqtt_key_file",
            )
        }
        truth = t.string("truth", cls.truth)
        if truth and not truth.startswith("udp://"):
            raise t.error("truth", f"must be udp://HOST:PORT or '', got {truth!r}")
        if truth:
            parse_host_port(truth, t.dotted("truth"), t.source)
        timeout = t.positive("connect_timeout_s", cls.connect_timeout_s)
        interval = t.number(
            "router_status_interval_s", cls.router_status_interval_s, lo=0.1, hi=60.0
        )
        username = t.string("mqtt_username", None) or None
        t.done()
        links = cls(
            vehicles=(vehicles[0], vehicles[1]),
            system_ids=(ids[0], ids[1]),
            mqtt=mqtt,
            truth=truth,
            connect_timeout_s=timeout,
            keys=keys,
            insecure=insecure,
            ground_routers=ground_routers,
            router_status_interval_s=interval,
            mqtt_username=username,
            **files,
        )
        # The broker's address as the swing link will build it: a bad URL, TLS file or
        # password file is an error now, naming its key (links.mqtt_ca_file ...).
        links.broker_address(t.source)
        return links

    def broker_address(self, source: str | None = None) -> BrokerAddress:
        """The swing sensor's broker with credentials and TLS settings (files read now).

        Raises
        ------
        FlightConfigError
            A bad URL, an unreadable password file, a TLS file that does not load;
            naming the ``links.`` key.
        """
        from swing_sensor.mqtt_address import broker_address

        try:
            return broker_address(
                self.mqtt,
                username=self.mqtt_username,
                password_file=self.mqtt_password_file,
                ca_file=self.mqtt_ca_file,
                cert_file=self.mqtt_cert_file,
                key_file=self.mqtt_key_file,
                key_prefix="links.",
                source=source,
            )
        except ConfigError as e:
            # broker_address names its own keys (links.broker, links.ca_file): ours are mqtt_*.
            field_name = e.key.removeprefix("links.")
            key = "links.mqtt" if field_name == "broker" else f"links.mqtt_{field_name}"
            raise FlightConfigError(key, e.message, e.source) from None

    @property
    def signing(self) -> bool:
        """Whether the WiFi hop is signed (ground routers with key files)."""
        return self.ground_routers and not self.insecure and self.keys is not None

    def signing_problem(self) -> FlightConfigError | None:
        """Why these links cannot fly as they are (signing is on by default), None if they can.

        With ground routers, either key files per vehicle (checked: present, mode 0600,
        a key) or ``insecure``.
        """
        if not self.ground_routers or self.insecure:
            return None
        if self.keys is None:
            return FlightConfigError(
                "links.keys",
                "MAVLink signing is on by default: give a key file per vehicle (the one its "
                "router uses; `onboard keygen q1.key`), or --insecure (links.insecure = true) "
                "to fly without signing",
            )
        from onboard.keys import load_key
        from twinlift.errors import ConfigError as AnyConfigError

        for i, path in enumerate(self.keys):
            try:
                load_key(Path(path), key=f"links.keys[{i}]")
            except AnyConfigError as e:
                return FlightConfigError(e.key, e.message)
        return None


def _base_dir(source: str | None) -> Path | None:
    """The directory of the mission file ``source`` names (None: built in, or no file)."""
    if not source:
        return None
    path = Path(source)
    return path.parent if path.is_file() else None


def _resolve(name: str, base: Path | None) -> str:
    path = Path(name).expanduser()
    if not path.is_absolute() and base is not None:
        path = base / path
    return str(path)


def _key_path(t: Table, key: str, name: str, base: Path | None) -> str:
    from onboard.keys import check_key_path
    from twinlift.errors import ConfigError as AnyConfigError

    try:
        return _resolve(str(check_key_path(name, t.dotted(key))), base)
    except AnyConfigError as e:
        raise t.error(key, e.message) from None


def _file(t: Table, name: str, base: Path | None) -> str | None:
    value = t.string(name, None)
    return _resolve(value, base) if value else None


@dataclass(frozen=True)
class LimitsConfig:
    """Input freshness limits and the flight envelope (ENU, metres, degrees)."""

    telemetry_max_age_s: float = 0.05
    swing_max_age_s: float = 0.05
    geofence_min: tuple[float, float, float] = (-10.0, -10.0, -0.5)
    geofence_max: tuple[float, float, float] = (10.0, 10.0, 10.0)
    max_tilt_deg: float = 45.0
    max_swing_deg: float = 45.0
    #: Telemetry beyond these is implausible (a forged or broken source): a vehicle fault.
    max_speed_mps: float = 10.0
    max_accel_mps2: float = 40.0
    #: A WiFi hop losing more than this fraction (5 s window), or slower than this round trip.
    max_link_loss: float = 0.5
    max_link_rtt_ms: float = 500.0

    @classmethod
    def from_table(cls, t: Table) -> LimitsConfig:
        """Validate a ``[limits]`` table."""
        lo = t.vector("geofence_min", 3, cls.geofence_min)
        hi = t.vector("geofence_max", 3, cls.geofence_max)
        if any(a >= b for a, b in zip(lo, hi, strict=True)):
            raise t.error("geofence_max", f"must exceed geofence_min {lo} on every axis")
        tilt = t.positive("max_tilt_deg", cls.max_tilt_deg)
        if tilt >= 90.0:
            raise t.error("max_tilt_deg", f"must be < 90, got {tilt:g}")
        limits = cls(
            telemetry_max_age_s=t.positive("telemetry_max_age_s", cls.telemetry_max_age_s),
            swing_max_age_s=t.positive("swing_max_age_s", cls.swing_max_age_s),
            geofence_min=(lo[0], lo[1], lo[2]),
            geofence_max=(hi[0], hi[1], hi[2]),
            max_tilt_deg=tilt,
            max_swing_deg=t.positive("max_swing_deg", cls.max_swing_deg),
            max_speed_mps=t.positive("max_speed_mps", cls.max_speed_mps),
            max_accel_mps2=t.positive("max_accel_mps2", cls.max_accel_mps2),
            max_link_loss=t.number("max_link_loss", cls.max_link_loss, lo=0.0, hi=1.0),
            max_link_rtt_ms=t.positive("max_link_rtt_ms", cls.max_link_rtt_ms),
        )
        t.done()
        return limits


@dataclass(frozen=True)
class PolicyConfig:
    """What the loop does on each fault: ``continue``, ``hover`` (autopilot hold) or ``abort``.

    ``stale_grace_s`` is how long an input may stay stale before its policy
    acts (a single late sample at 100 Hz is not a fault); ``abort_action`` is
    what an abort commands both vehicles to do. Plain strings are accepted and
    turned into the enums.
    """

    stale_telemetry: PolicyAction = PolicyAction.HOVER
    stale_swing: PolicyAction = PolicyAction.HOVER
    missed_deadline: PolicyAction = PolicyAction.CONTINUE
    saturation: PolicyAction = PolicyAction.CONTINUE
    limit: PolicyAction = PolicyAction.ABORT
    #: A vehicle that disarms or lands uncommanded, or whose telemetry is implausible.
    vehicle_fault: PolicyAction = PolicyAction.ABORT
    #: A WiFi hop beyond ``limits.max_link_loss`` / ``limits.max_link_rtt_ms``.
    link_degraded: PolicyAction = PolicyAction.CONTINUE
    #: The flight log's writer stopped (its process died, the disk failed).
    log_lost: PolicyAction = PolicyAction.CONTINUE
    abort_action: AbortAction = AbortAction.LAND
    stale_grace_s: float = 0.2
    #: ``resume``: how long both links must be fresh before offboard is taken again.
    resume_after_s: float = 1.0
    #: ``resume``: links not back by then end the flight in ``abort_action``.
    resume_timeout_s: float = 10.0

    def __post_init__(self) -> None:
        # Plain strings (code, tests) become the enums; a wrong one is a ValueError.
        for name in _POLICY_KEYS:
            object.__setattr__(self, name, PolicyAction(getattr(self, name)))
        object.__setattr__(self, "abort_action", AbortAction(self.abort_action))

    @classmethod
    def from_table(cls, t: Table) -> PolicyConfig:
        """Validate a ``[policy]`` table."""

        def action(name: str) -> PolicyAction:
            return PolicyAction(t.choice(name, getattr(cls, name).value, POLICY_ACTIONS))

        policy = cls(
            stale_telemetry=PolicyAction(
                t.choice(
                    "stale_telemetry",
                    cls.stale_telemetry.value,
                    [*POLICY_ACTIONS, PolicyAction.RESUME.value],
                )
            ),
            stale_swing=action("stale_swing"),
            missed_deadline=action("missed_deadline"),
            saturation=action("saturation"),
            limit=action("limit"),
            vehicle_fault=action("vehicle_fault"),
            link_degraded=action("link_degraded"),
            log_lost=action("log_lost"),
            abort_action=AbortAction(
                t.choice("abort_action", cls.abort_action.value, [a.value for a in AbortAction])
            ),
            stale_grace_s=t.number("stale_grace_s", cls.stale_grace_s, lo=0.0),
            resume_after_s=t.number("resume_after_s", cls.resume_after_s, lo=0.1, hi=60.0),
            resume_timeout_s=t.number("resume_timeout_s", cls.resume_timeout_s, lo=0.5, hi=600.0),
        )
        if policy.limit is PolicyAction.CONTINUE:
            raise t.error("limit", "a breached limit cannot be ignored: hover or abort")
        if policy.stale_telemetry is PolicyAction.CONTINUE:
            # Flying on stale positions is flying blind; the autopilot's hold is safer.
            raise t.error(
                "stale_telemetry", "stale telemetry cannot be ignored: hover, abort or resume"
            )
        if policy.vehicle_fault is PolicyAction.CONTINUE:
            raise t.error(
                "vehicle_fault",
                "a vehicle that disarmed or landed on its own, or sends implausible "
                "telemetry, cannot be ignored: hover or abort",
            )
        t.done()
        return policy


@dataclass(frozen=True)
class FlightSettings:
    """How the runner flies the phases (``[flight]``)."""

    takeoff: TakeoffMode = TakeoffMode.AUTOPILOT
    land: bool = True
    hover_s: float = 3.0
    settle_tolerance_m: float = 0.05
    waypoint_tolerance_m: float = 0.15
    offboard_warmup_s: float = 0.5
    climb_speed_mps: float = 0.5
    require_calibrated: bool = True
    realtime_priority: int = 0
    origin_alt_m: float = 0.0
    preflight_timeout_s: float = 20.0
    takeoff_timeout_s: float = 30.0
    land_timeout_s: float = 30.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "takeoff", TakeoffMode(self.takeoff))

    @classmethod
    def from_table(cls, t: Table, origin_alt_m: float | None = None) -> FlightSettings:
        """Validate a ``[flight]`` table; ``origin_alt_m`` is the default of that key."""
        settings = cls(
            takeoff=TakeoffMode(
                t.choice("takeoff", cls.takeoff.value, [m.value for m in TakeoffMode])
            ),
            land=t.boolean("land", cls.land),
            hover_s=t.number("hover_s", cls.hover_s, lo=0.0),
            settle_tolerance_m=t.positive("settle_tolerance_m", cls.settle_tolerance_m),
            waypoint_tolerance_m=t.positive("waypoint_tolerance_m", cls.waypoint_tolerance_m),
            offboard_warmup_s=t.number("offboard_warmup_s", cls.offboard_warmup_s, lo=0.0),
            climb_speed_mps=t.positive("climb_speed_mps", cls.climb_speed_mps),
            require_calibrated=t.boolean("require_calibrated", cls.require_calibrated),
            realtime_priority=t.integer("realtime_priority", cls.realtime_priority, lo=0, hi=99),
            origin_alt_m=t.number(
                "origin_alt_m", cls.origin_alt_m if origin_alt_m is None else origin_alt_m
            ),
            preflight_timeout_s=t.positive("preflight_timeout_s", cls.preflight_timeout_s),
            takeoff_timeout_s=t.positive("takeoff_timeout_s", cls.takeoff_timeout_s),
            land_timeout_s=t.positive("land_timeout_s", cls.land_timeout_s),
        )
        t.done()
        return settings


@dataclass(frozen=True)
class FlightConfig:
    """All flight tables of one mission (``[links] [limits] [policy] [flight] [frames]``)."""

    links: LinksConfig = field(default_factory=LinksConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    flight: FlightSettings = field(default_factory=FlightSettings)
    #: Each vehicle's local frame in the world (``[frames]``, :mod:`.frames_config`).
    frames: tuple[LocalFrame, LocalFrame] = (IDENTITY, IDENTITY)

    @classmethod
    def from_raw(cls, raw: Mapping[str, Any], source: str | None = None) -> FlightConfig:
        """Validate the flight tables of a parsed mission (``Mission.raw``, ``source``).

        Also checked against the mission's other tables: ``limits.max_tilt_deg``
        must exceed the setpoint clamp (``[setpoint] max_tilt_deg``) by
        :data:`TILT_MARGIN_DEG`, else a slight overshoot of a clamped setpoint
        aborts the flight; ``flight.origin_alt_m`` defaults to the emulator's.
        """
        limits = LimitsConfig.from_table(_table(raw.get("limits"), "limits", source))
        setpoint = raw.get("setpoint")
        clamp = setpoint.get("max_tilt_deg", 35.0) if isinstance(setpoint, Mapping) else 35.0
        if isinstance(clamp, int | float) and limits.max_tilt_deg < clamp + TILT_MARGIN_DEG:
            raise FlightConfigError(
                "limits.max_tilt_deg",
                f"{limits.max_tilt_deg:g} must exceed the setpoint clamp setpoint.max_tilt_deg "
                f"{clamp:g} by at least {TILT_MARGIN_DEG:g} deg",
                source,
            )
        from groundstation.flight.frames_config import read_frames

        emulator = raw.get("emulator")
        origin = emulator.get("origin_alt_m") if isinstance(emulator, Mapping) else None
        if isinstance(origin, bool) or not isinstance(origin, int | float):
            origin = None
        return cls(
            links=LinksConfig.from_table(_table(raw.get("links"), "links", source)),
            limits=limits,
            policy=PolicyConfig.from_table(_table(raw.get("policy"), "policy", source)),
            flight=FlightSettings.from_table(
                _table(raw.get("flight"), "flight", source),
                None if origin is None else float(origin),
            ),
            frames=read_frames(raw, source),
        )
