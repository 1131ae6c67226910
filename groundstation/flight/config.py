"""The flight app's mission tables: ``[links]``, ``[limits]``, ``[policy]``, ``[flight]``.

Each table is a frozen dataclass with a ``from_table`` that reads it through
:class:`twinlift.tables.Table` and raises :class:`FlightConfigError` naming the
dotted key (``links.vehicles[1]``, ``limits.max_tilt_deg``...), with the wording
every TwinLift table shares. Every key is optional: the defaults fly the emulator
at its default ports.

Example (all defaults spelled out)::

    [links]
    vehicles = ["udpin://0.0.0.0:14540", "udpin://0.0.0.0:14541"]
    system_ids = [1, 2]
    mqtt = "mqtt://127.0.0.1:1883"
    truth = "udp://127.0.0.1:14650"     # "" disables the truth side channel
    connect_timeout_s = 15.0

    [limits]
    telemetry_max_age_s = 0.05
    swing_max_age_s = 0.05
    geofence_min = [-10.0, -10.0, -0.5]  # ENU, m
    geofence_max = [10.0, 10.0, 10.0]
    max_tilt_deg = 45.0                  # >= [setpoint] max_tilt_deg + 5 (the clamp)
    max_swing_deg = 45.0

    [policy]
    stale_telemetry = "hover"            # continue | hover | abort
    stale_swing = "hover"                # continue flies the last angle with zero rate
    missed_deadline = "continue"
    saturation = "continue"
    limit = "abort"
    abort_action = "land"                # land | hold
    stale_grace_s = 0.2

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
from typing import Any

from groundstation.errors import GroundStationError
from twinlift.errors import ConfigError
from twinlift.tables import Table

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


class AbortAction(StrEnum):
    """What an abort commands both vehicles to do."""

    LAND = "land"
    HOLD = "hold"


class TakeoffMode(StrEnum):
    """How a ground start climbs to the start formation."""

    AUTOPILOT = "autopilot"  #: NAV_TAKEOFF, then offboard from where it stopped
    OFFBOARD = "offboard"  #: the controller's target climbs at ``flight.climb_speed_mps``


POLICY_ACTIONS = tuple(a.value for a in PolicyAction)
#: ``limits.max_tilt_deg`` must exceed the setpoint clamp by at least this much.
TILT_MARGIN_DEG = 5.0


class FlightConfigError(GroundStationError, ConfigError):
    """A flight table of the mission file is wrong; ``key`` names the dotted key."""


def _table(raw: Any, key: str, source: str | None) -> Table:
    return Table(raw, key, source, error=FlightConfigError)


def parse_host_port(url: str, key: str = "url", source: str | None = None) -> tuple[str, int]:
    """Split ``scheme://HOST:PORT`` into ``(host, port)``; errors name ``key`` (and ``source``)."""
    rest = url.split("://", 1)[-1]
    host, sep, port = rest.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise FlightConfigError(key, f"must end in HOST:PORT, got {url!r}", source)
    return host, int(port)


@dataclass(frozen=True)
class LinksConfig:
    """Where the vehicles, the swing sensor's broker and the truth channel are."""

    vehicles: tuple[str, str] = ("udpin://0.0.0.0:14540", "udpin://0.0.0.0:14541")
    system_ids: tuple[int, int] = (1, 2)
    mqtt: str = "mqtt://127.0.0.1:1883"
    truth: str = "udp://127.0.0.1:14650"
    connect_timeout_s: float = 15.0

    @classmethod
    def from_table(cls, t: Table) -> LinksConfig:
        """Validate a ``[links]`` table."""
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
        mqtt = t.string("mqtt", cls.mqtt)
        if not mqtt.startswith("mqtt://"):
            raise t.error("mqtt", f"must be mqtt://HOST:PORT, got {mqtt!r}")
        parse_host_port(mqtt, t.dotted("mqtt"), t.source)
        truth = t.string("truth", cls.truth)
        if truth and not truth.startswith("udp://"):
            raise t.error("truth", f"must be udp://HOST:PORT or '', got {truth!r}")
        if truth:
            parse_host_port(truth, t.dotted("truth"), t.source)
        timeout = t.positive("connect_timeout_s", cls.connect_timeout_s)
        t.done()
        return cls(
            vehicles=(vehicles[0], vehicles[1]),
            system_ids=(ids[0], ids[1]),
            mqtt=mqtt,
            truth=truth,
            connect_timeout_s=timeout,
        )


@dataclass(frozen=True)
class LimitsConfig:
    """Input freshness limits and the flight envelope (ENU, metres, degrees)."""

    telemetry_max_age_s: float = 0.05
    swing_max_age_s: float = 0.05
    geofence_min: tuple[float, float, float] = (-10.0, -10.0, -0.5)
    geofence_max: tuple[float, float, float] = (10.0, 10.0, 10.0)
    max_tilt_deg: float = 45.0
    max_swing_deg: float = 45.0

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
    abort_action: AbortAction = AbortAction.LAND
    stale_grace_s: float = 0.2

    def __post_init__(self) -> None:
        # Plain strings (code, tests) become the enums; a wrong one is a ValueError.
        for name in ("stale_telemetry", "stale_swing", "missed_deadline", "saturation", "limit"):
            object.__setattr__(self, name, PolicyAction(getattr(self, name)))
        object.__setattr__(self, "abort_action", AbortAction(self.abort_action))

    @classmethod
    def from_table(cls, t: Table) -> PolicyConfig:
        """Validate a ``[policy]`` table."""

        def action(name: str) -> PolicyAction:
            return PolicyAction(t.choice(name, getattr(cls, name).value, POLICY_ACTIONS))

        policy = cls(
            stale_telemetry=action("stale_telemetry"),
            stale_swing=action("stale_swing"),
            missed_deadline=action("missed_deadline"),
            saturation=action("saturation"),
            limit=action("limit"),
            abort_action=AbortAction(
                t.choice("abort_action", cls.abort_action.value, [a.value for a in AbortAction])
            ),
            stale_grace_s=t.number("stale_grace_s", cls.stale_grace_s, lo=0.0),
        )
        if policy.limit is PolicyAction.CONTINUE:
            raise t.error("limit", "a breached limit cannot be ignored: hover or abort")
        if policy.stale_telemetry is PolicyAction.CONTINUE:
            # Flying on stale positions is flying blind; the autopilot's hold is safer.
            raise t.error("stale_telemetry", "stale telemetry cannot be ignored: hover or abort")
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
    """All four flight tables of one mission."""

    links: LinksConfig = field(default_factory=LinksConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    flight: FlightSettings = field(default_factory=FlightSettings)

    @classmethod
    def from_raw(cls, raw: Mapping[str, Any], source: str | None = None) -> FlightConfig:
        """Validate the four tables of a parsed mission (``Mission.raw``; ``source`` for messages).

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
        )
