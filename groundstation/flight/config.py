"""The flight app's mission tables: ``[links]``, ``[limits]``, ``[policy]``, ``[flight]``.

Each table is a frozen dataclass with a ``from_dict`` that validates a parsed
TOML table and raises :class:`FlightConfigError` naming the dotted key
(``links.vehicle1``, ``limits.max_tilt_deg``...). Every key is optional:
the defaults fly the emulator at its default ports.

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

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from groundstation.errors import TwinLiftError

__all__ = [
    "FlightConfigError",
    "LinksConfig",
    "LimitsConfig",
    "PolicyConfig",
    "FlightSettings",
    "FlightConfig",
    "POLICY_ACTIONS",
]

POLICY_ACTIONS = ("continue", "hover", "abort")
ABORT_ACTIONS = ("land", "hold")
TAKEOFF_MODES = ("autopilot", "offboard")
#: ``limits.max_tilt_deg`` must exceed the setpoint clamp by at least this much.
TILT_MARGIN_DEG = 5.0


class FlightConfigError(TwinLiftError, ValueError):
    """A flight table of the mission file is wrong.

    Parameters
    ----------
    key
        Dotted key of the offending value, e.g. ``"limits.max_tilt_deg"``.
    message
        What is wrong with it.
    """

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"{key}: {message}")
        self.key = key
        self.message = message


def _table(d: Any, section: str) -> Mapping[str, Any]:
    if d is None:
        return {}
    if not isinstance(d, Mapping):
        raise FlightConfigError(section, f"must be a table, got {type(d).__name__}")
    return d


def _check_keys(d: Mapping[str, Any], section: str, known: set[str]) -> None:
    for key in d:
        if key not in known:
            raise FlightConfigError(
                f"{section}.{key}", f"unknown key (known: {', '.join(sorted(known))})"
            )


def _float(d: Mapping[str, Any], section: str, key: str, default: float, *, minimum=None) -> float:
    v = d.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise FlightConfigError(f"{section}.{key}", f"must be a finite number, got {v!r}")
    if minimum is not None and v <= minimum:
        raise FlightConfigError(f"{section}.{key}", f"must be > {minimum}, got {v!r}")
    return float(v)


def _choice(d: Mapping[str, Any], section: str, key: str, default: str, choices) -> str:
    v = d.get(key, default)
    if v not in choices:
        raise FlightConfigError(f"{section}.{key}", f"must be one of {list(choices)}, got {v!r}")
    return str(v)


def _vec(d: Mapping[str, Any], section: str, key: str, default, n: int) -> tuple[float, ...]:
    v = d.get(key, default)
    if (
        not isinstance(v, list | tuple)
        or len(v) != n
        or any(isinstance(x, bool) or not isinstance(x, int | float) for x in v)
    ):
        raise FlightConfigError(f"{section}.{key}", f"must be a list of {n} numbers, got {v!r}")
    return tuple(float(x) for x in v)


@dataclass(frozen=True)
class LinksConfig:
    """Where the vehicles, the swing sensor's broker and the truth channel are."""

    vehicles: tuple[str, str] = ("udpin://0.0.0.0:14540", "udpin://0.0.0.0:14541")
    system_ids: tuple[int, int] = (1, 2)
    mqtt: str = "mqtt://127.0.0.1:1883"
    truth: str = "udp://127.0.0.1:14650"
    connect_timeout_s: float = 15.0

    @classmethod
    def from_dict(cls, d: Any) -> LinksConfig:
        """Validate a ``[links]`` table."""
        s = "links"
        d = _table(d, s)
        _check_keys(d, s, {"vehicles", "system_ids", "mqtt", "truth", "connect_timeout_s"})
        vehicles = d.get("vehicles", list(cls.vehicles))
        if not isinstance(vehicles, list | tuple) or len(vehicles) != 2:
            raise FlightConfigError(f"{s}.vehicles", f"must be a list of 2 URLs, got {vehicles!r}")
        for i, url in enumerate(vehicles):
            if not isinstance(url, str) or "://" not in url:
                raise FlightConfigError(
                    f"{s}.vehicles[{i}]",
                    f"must be a MAVSDK URL like udpin://0.0.0.0:14540, got {url!r}",
                )
        if vehicles[0] == vehicles[1]:
            # Two vehicles on one port cross-talk (every packet goes to every remote).
            raise FlightConfigError(f"{s}.vehicles", "the two vehicles need distinct connections")
        ids = d.get("system_ids", list(cls.system_ids))
        if (
            not isinstance(ids, list | tuple)
            or len(ids) != 2
            or any(isinstance(x, bool) or not isinstance(x, int) or not 1 <= x <= 255 for x in ids)
            or ids[0] == ids[1]
        ):
            raise FlightConfigError(
                f"{s}.system_ids", f"must be 2 distinct ids 1..255, got {ids!r}"
            )
        mqtt = d.get("mqtt", cls.mqtt)
        if not isinstance(mqtt, str) or not mqtt.startswith("mqtt://"):
            raise FlightConfigError(f"{s}.mqtt", f"must be mqtt://HOST:PORT, got {mqtt!r}")
        parse_host_port(mqtt, f"{s}.mqtt")
        truth = d.get("truth", cls.truth)
        if not isinstance(truth, str) or (truth and not truth.startswith("udp://")):
            raise FlightConfigError(f"{s}.truth", f"must be udp://HOST:PORT or '', got {truth!r}")
        if truth:
            parse_host_port(truth, f"{s}.truth")
        return cls(
            vehicles=(str(vehicles[0]), str(vehicles[1])),
            system_ids=(int(ids[0]), int(ids[1])),
            mqtt=mqtt,
            truth=truth,
            connect_timeout_s=_float(d, s, "connect_timeout_s", cls.connect_timeout_s, minimum=0.0),
        )


def parse_host_port(url: str, key: str = "url") -> tuple[str, int]:
    """Split ``scheme://HOST:PORT`` into ``(host, port)``; errors name ``key``."""
    rest = url.split("://", 1)[-1]
    host, sep, port = rest.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise FlightConfigError(key, f"must end in HOST:PORT, got {url!r}")
    return host, int(port)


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
    def from_dict(cls, d: Any) -> LimitsConfig:
        """Validate a ``[limits]`` table."""
        s = "limits"
        d = _table(d, s)
        _check_keys(d, s, {f for f in cls.__dataclass_fields__})
        lo = _vec(d, s, "geofence_min", cls.geofence_min, 3)
        hi = _vec(d, s, "geofence_max", cls.geofence_max, 3)
        if any(a >= b for a, b in zip(lo, hi, strict=True)):
            raise FlightConfigError(
                f"{s}.geofence_max", f"must exceed geofence_min {lo} on every axis"
            )
        tilt = _float(d, s, "max_tilt_deg", cls.max_tilt_deg, minimum=0.0)
        if tilt >= 90.0:
            raise FlightConfigError(f"{s}.max_tilt_deg", f"must be < 90, got {tilt}")
        return cls(
            telemetry_max_age_s=_float(
                d, s, "telemetry_max_age_s", cls.telemetry_max_age_s, minimum=0.0
            ),
            swing_max_age_s=_float(d, s, "swing_max_age_s", cls.swing_max_age_s, minimum=0.0),
            geofence_min=lo,  # type: ignore[arg-type]
            geofence_max=hi,  # type: ignore[arg-type]
            max_tilt_deg=tilt,
            max_swing_deg=_float(d, s, "max_swing_deg", cls.max_swing_deg, minimum=0.0),
        )


@dataclass(frozen=True)
class PolicyConfig:
    """What the loop does on each fault: ``continue``, ``hover`` (autopilot hold) or ``abort``.

    ``stale_grace_s`` is how long an input may stay stale before its policy
    acts (a single late sample at 100 Hz is not a fault); ``abort_action`` is
    what an abort commands both vehicles to do.
    """

    stale_telemetry: str = "hover"
    stale_swing: str = "hover"
    missed_deadline: str = "continue"
    saturation: str = "continue"
    limit: str = "abort"
    abort_action: str = "land"
    stale_grace_s: float = 0.2

    @classmethod
    def from_dict(cls, d: Any) -> PolicyConfig:
        """Validate a ``[policy]`` table."""
        s = "policy"
        d = _table(d, s)
        _check_keys(d, s, {f for f in cls.__dataclass_fields__})
        kw: dict[str, Any] = {}
        for key in ("stale_telemetry", "stale_swing", "missed_deadline", "saturation", "limit"):
            kw[key] = _choice(d, s, key, getattr(cls, key), POLICY_ACTIONS)
        if kw["limit"] == "continue":
            raise FlightConfigError(
                f"{s}.limit", "a breached limit cannot be ignored: hover or abort"
            )
        if kw["stale_telemetry"] == "continue":
            # Flying on stale positions is flying blind; the autopilot's hold is safer.
            raise FlightConfigError(
                f"{s}.stale_telemetry", "stale telemetry cannot be ignored: hover or abort"
            )
        kw["abort_action"] = _choice(d, s, "abort_action", cls.abort_action, ABORT_ACTIONS)
        kw["stale_grace_s"] = _float(d, s, "stale_grace_s", cls.stale_grace_s, minimum=-1e-12)
        return cls(**kw)


@dataclass(frozen=True)
class FlightSettings:
    """How the runner flies the phases (``[flight]``)."""

    takeoff: str = "autopilot"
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

    @classmethod
    def from_dict(cls, d: Any) -> FlightSettings:
        """Validate a ``[flight]`` table."""
        s = "flight"
        d = _table(d, s)
        _check_keys(d, s, {f for f in cls.__dataclass_fields__})
        land = d.get("land", True)
        if not isinstance(land, bool):
            raise FlightConfigError(f"{s}.land", f"must be true or false, got {land!r}")
        prio = d.get("realtime_priority", 0)
        if isinstance(prio, bool) or not isinstance(prio, int) or not 0 <= prio <= 99:
            raise FlightConfigError(
                f"{s}.realtime_priority", f"must be an integer 0 (off) .. 99, got {prio!r}"
            )
        calibrated = d.get("require_calibrated", True)
        if not isinstance(calibrated, bool):
            raise FlightConfigError(
                f"{s}.require_calibrated", f"must be true or false, got {calibrated!r}"
            )
        return cls(
            takeoff=_choice(d, s, "takeoff", cls.takeoff, TAKEOFF_MODES),
            land=land,
            hover_s=_float(d, s, "hover_s", cls.hover_s, minimum=-1e-12),
            settle_tolerance_m=_float(
                d, s, "settle_tolerance_m", cls.settle_tolerance_m, minimum=0.0
            ),
            waypoint_tolerance_m=_float(
                d, s, "waypoint_tolerance_m", cls.waypoint_tolerance_m, minimum=0.0
            ),
            offboard_warmup_s=_float(
                d, s, "offboard_warmup_s", cls.offboard_warmup_s, minimum=-1e-12
            ),
            climb_speed_mps=_float(d, s, "climb_speed_mps", cls.climb_speed_mps, minimum=0.0),
            require_calibrated=calibrated,
            realtime_priority=prio,
            origin_alt_m=_float(d, s, "origin_alt_m", cls.origin_alt_m),
            preflight_timeout_s=_float(
                d, s, "preflight_timeout_s", cls.preflight_timeout_s, minimum=0.0
            ),
            takeoff_timeout_s=_float(d, s, "takeoff_timeout_s", cls.takeoff_timeout_s, minimum=0.0),
            land_timeout_s=_float(d, s, "land_timeout_s", cls.land_timeout_s, minimum=0.0),
        )


@dataclass(frozen=True)
class FlightConfig:
    """All four flight tables of one mission."""

    links: LinksConfig = field(default_factory=LinksConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    flight: FlightSettings = field(default_factory=FlightSettings)

    @classmethod
    def from_raw(cls, raw: Mapping[str, Any]) -> FlightConfig:
        """Validate the four tables of a parsed mission (``Mission.raw``).

        Also checked against the mission's other tables: ``limits.max_tilt_deg``
        must exceed the setpoint clamp (``[setpoint] max_tilt_deg``) by
        :data:`TILT_MARGIN_DEG`, else a slight overshoot of a clamped setpoint
        aborts the flight; ``flight.origin_alt_m`` defaults to the emulator's.
        """
        limits = LimitsConfig.from_dict(raw.get("limits"))
        setpoint = raw.get("setpoint")
        clamp = setpoint.get("max_tilt_deg", 35.0) if isinstance(setpoint, Mapping) else 35.0
        if isinstance(clamp, int | float) and limits.max_tilt_deg < clamp + TILT_MARGIN_DEG:
            raise FlightConfigError(
                "limits.max_tilt_deg",
                f"{limits.max_tilt_deg} must exceed the setpoint clamp setpoint.max_tilt_deg "
                f"{clamp} by at least {TILT_MARGIN_DEG} deg",
            )
        flight_raw = _table(raw.get("flight"), "flight")
        emulator = raw.get("emulator")
        if (
            "origin_alt_m" not in flight_raw
            and isinstance(emulator, Mapping)
            and isinstance(emulator.get("origin_alt_m"), int | float)
        ):
            flight_raw = {**flight_raw, "origin_alt_m": emulator["origin_alt_m"]}
        return cls(
            links=LinksConfig.from_dict(raw.get("links")),
            limits=limits,
            policy=PolicyConfig.from_dict(raw.get("policy")),
            flight=FlightSettings.from_dict(flight_raw),
        )
