"""Mission files: TOML, validated, with the paper's two experiments built in.

``load_mission("indoor")`` / ``load_mission("outdoor")`` load the built-in
missions (Section V of the paper, exactly as printed); any other argument is
a path to a TOML file. Every error names the dotted key at fault::

    missions/my.toml: system.mo: must be positive, got -0.43

The tables of the control core, ``[mission] [system] [start] [target] [control]
[setpoint] [reference]``, are read here (``[reference]``: :mod:`.reference`). Tables
owned by other parts of TwinLift are kept raw in ``Mission.raw`` and validated by their
owners: ``[links] [limits] [policy]
[flight] [frames]`` by the flight app, ``[world] [sensors] [emulator]`` by the emulator,
``[swing_sensor]`` by the swing sensor, ``[router]`` by the onboard router.

``groundstation missions`` lists the built-ins; ``groundstation missions NAME``
prints one, a template for your own.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.core.controllers.adaptive import AdaptiveGains
from groundstation.core.controllers.antiswing import AntiSwingSettings
from groundstation.core.controllers.pid import PidGains
from groundstation.core.model import DualLiftModel, ModelParams
from groundstation.core.references import ReferenceError, ReferenceSpec, plan_reference
from groundstation.core.setpoint import SetpointLimits, ThrustModel
from groundstation.errors import ControllerError, MissionError, ModelSingularityError
from groundstation.missions.reference import (
    ReferenceSettings,
    envelope_for,
    read_reference,
    spec_for,
)
from twinlift.tables import REQUIRED, Table, dump_toml, parse_toml, read_toml, suggest

__all__ = [
    "Mission",
    "MissionError",
    "builtin_names",
    "builtin_text",
    "load_mission",
    "load_mission_text",
]

#: Tables validated by their owners (kept raw here).
FOREIGN_TABLES = (
    "emulator",
    "world",
    "sensors",
    "swing_sensor",
    "router",
    "links",
    "limits",
    "policy",
    "flight",
    "frames",
)
KNOWN_TABLES = ("mission", "system", "start", "target", "control", "setpoint", "reference")

_BUILTIN = "groundstation.missions.builtin"


def builtin_names() -> list[str]:
    """Names of the missions shipped inside the package."""
    files = resources.files(_BUILTIN)
    return sorted(p.name[:-5] for p in files.iterdir() if p.name.endswith(".toml"))


def builtin_text(name: str) -> str:
    """The TOML text of the built-in mission ``name``."""
    return resources.files(_BUILTIN).joinpath(f"{name}.toml").read_text(encoding="utf-8")


# -- the mission -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Start:
    xi1: np.ndarray
    xi2: np.ndarray
    on_ground: bool = False
    yaw_deg: tuple[float, float] = (0.0, 0.0)
    #: initial swing theta_s (deg) with the vehicles hovering (offline simulation, tests)
    theta_s_deg: float = 0.0


@dataclass(frozen=True)
class Target:
    xi1: np.ndarray
    xi2: np.ndarray
    #: optional intermediate formations [(xi1, xi2), ...] flown before the target
    waypoints: tuple[tuple[np.ndarray, np.ndarray], ...] = ()


@dataclass(frozen=True)
class ControlSettings:
    rate_hz: float
    adaptive: AdaptiveGains
    pid: PidGains
    antiswing: AntiSwingSettings = AntiSwingSettings()
    #: What a tick waits for (``groundstation.flight.lock``): none, telemetry, swing, all.
    lock: str = "telemetry"
    #: Carry each input to the tick's time (positions from velocities, theta from its rate).
    predict: bool = True


@dataclass(frozen=True)
class SetpointSettings:
    limits: SetpointLimits
    thrust_models: tuple[ThrustModel, ThrustModel]


@dataclass(frozen=True)
class Mission:
    """A validated mission."""

    name: str
    description: str
    path: Path | None
    source_text: str
    raw: dict[str, Any]
    duration_s: float
    system: ModelParams
    start: Start
    target: Target
    control: ControlSettings
    setpoint: SetpointSettings
    #: ``[reference]``: what the transport follows (default: the paper's step)
    reference: ReferenceSettings = ReferenceSettings(ReferenceSpec())

    @property
    def source(self) -> str:
        """Where the mission came from, for messages."""
        return str(self.path) if self.path else f"built-in mission {self.name!r}"

    def table(self, name: str) -> dict[str, Any]:
        """A raw table of the mission (``{}`` if absent), for the table's owner to validate."""
        value = self.raw.get(name, {})
        return value if isinstance(value, dict) else {}

    def with_tables(self, **tables: dict[str, Any]) -> Mission:
        """This mission with whole tables replaced (``world={...}``), validated again.

        The new mission's TOML text is written from its tables, so a flight log records
        what was flown.
        """
        raw = {**self.raw, **tables}
        text = dump_toml(raw)
        data = parse_toml(text, self.source, error=MissionError)
        parsed = _parse(data, self.source, self.name)
        return Mission(path=self.path, source_text=text, raw=data, **parsed)


def _formation(t: Table, name: str, params: ModelParams) -> tuple[np.ndarray, np.ndarray]:
    """Two positions that the cables can reach, checked with the model itself."""
    xi1 = np.array(t.vector("xi1", 3))
    xi2 = np.array(t.vector("xi2", 3))
    try:
        DualLiftModel(params).geometry(np.concatenate([xi1, xi2, [0.0]]))
    except ModelSingularityError as exc:
        raise t.error("xi2", f"formation {name} is not valid: {exc}") from None
    return xi1, xi2


def _parse(data: dict[str, Any], source: str | None, name_hint: str) -> dict[str, Any]:
    top = Table(data, "", source, error=MissionError)
    for key in data:
        if key not in KNOWN_TABLES and key not in FOREIGN_TABLES:
            raise top.error(key, "unknown table" + suggest(key, KNOWN_TABLES + FOREIGN_TABLES))

    m = top.table("mission")
    name = m.string("name", name_hint)
    description = m.string("description", "")
    duration = m.positive("duration_s", 25.0, lo=1.0, hi=3600.0, hint=" s")
    m.done()

    s = top.table("system", REQUIRED)
    mass_hint = " kg (masses are in kg, not g)"
    len_hint = " m (lengths are in m, not cm)"
    params = ModelParams(
        m1=s.positive("m1", lo=0.05, hi=50.0, hint=mass_hint),
        m2=s.positive("m2", lo=0.05, hi=50.0, hint=mass_hint),
        mo=s.positive("mo", lo=0.001, hi=50.0, hint=mass_hint),
        l1=s.positive("l1", lo=0.05, hi=30.0, hint=len_hint),
        l2=s.positive("l2", lo=0.05, hi=30.0, hint=len_hint),
        g=s.positive("g", 9.80665, lo=9.7, hi=9.9, hint=" m/s^2"),
    )
    s.done()

    st = top.table("start", REQUIRED)
    xi1, xi2 = _formation(st, "start", params)
    yaw = st.vector("yaw_deg", 2, [0.0, 0.0], lo=-360.0, hi=360.0)
    on_ground = st.boolean("on_ground", False)
    theta_s = st.number("theta_s_deg", 0.0, lo=-60.0, hi=60.0, hint=" deg")
    if on_ground and theta_s != 0.0:
        raise st.error("theta_s_deg", "a cargo resting on the ground cannot start swinging")
    start = Start(xi1, xi2, on_ground, (yaw[0], yaw[1]), theta_s)
    st.done()

    tg = top.table("target", REQUIRED)
    t1, t2 = _formation(tg, "target", params)
    waypoints = []
    for i, wt in enumerate(tg.tables("waypoints")):
        waypoints.append(_formation(wt, f"waypoint {i}", params))
        wt.done()
    target = Target(t1, t2, tuple(waypoints))
    tg.done()

    c = top.table("control", REQUIRED)
    rate = c.positive("rate_hz", 100.0, lo=10.0, hi=1000.0, hint=" Hz (a rate, not a period)")
    a = c.table("adaptive")
    pt = c.table("pid")
    try:
        adaptive = AdaptiveGains(
            kp=a.vector("kp", 6, list(AdaptiveGains.kp), positive=True),
            kd=a.vector("kd", 6, list(AdaptiveGains.kd), positive=True),
            ks=a.number("ks", AdaptiveGains.ks, lo=0.0, hi=1e3),
            gamma=a.matrix("gamma", 6, 2, [list(r) for r in AdaptiveGains.gamma]),
            omega0=a.matrix("omega0", 6, 2, [list(r) for r in AdaptiveGains.omega0]),
        )
        pid = PidGains(
            kp=pt.vector("kp", 6, list(PidGains.kp)),
            ki=pt.vector("ki", 6, list(PidGains.ki)),
            kd=pt.vector("kd", 6, list(PidGains.kd)),
            integral_limit_n=pt.number("integral_limit_n", PidGains.integral_limit_n, lo=0, hi=100),
        )
    except ControllerError as exc:
        raise MissionError("control", str(exc), source) from None
    antiswing = _antiswing(c.table("antiswing"), source)
    lock = c.choice("lock", ControlSettings.lock, ("none", "telemetry", "swing", "all"))
    predict = c.boolean("predict", ControlSettings.predict)
    a.done()
    pt.done()
    c.done()

    sp = top.table("setpoint")
    try:
        limits = SetpointLimits(
            max_tilt_deg=sp.number("max_tilt_deg", 35.0, lo=1.0, hi=89.0, hint=" deg"),
            thrust_min=sp.number("thrust_min", 0.05, lo=0.0, hi=1.0),
            thrust_max=sp.number("thrust_max", 0.95, lo=0.0, hi=1.0),
        )
    except ValueError as exc:
        raise MissionError("setpoint", str(exc), source) from None
    models = []
    for i in (1, 2):
        vt = sp.table(f"vehicle{i}")
        models.append(
            ThrustModel(
                max_thrust_n=vt.positive(
                    "max_thrust_n", ThrustModel.max_thrust_n, lo=1.0, hi=2000.0, hint=" N"
                ),
                curve=vt.number("thrust_curve", ThrustModel.curve, lo=0.0, hi=1.0),
            )
        )
        vt.done()
    sp.done()
    reference = read_reference(top.table("reference"), source)
    # (smooth or shaped with [[target.waypoints]] is refused here: they would skip them)
    spec = spec_for(reference.spec, None, target.waypoints, source)
    if spec.kind != "step":
        # Plan the mission's own reference once: a file whose reference breaks a limit is
        # refused here, before anything flies (mission_reference plans it for a flight).
        envelope = envelope_for(reference, params, limits, (models[0], models[1]))
        try:
            plan_reference(
                spec,
                DualLiftModel(params),
                np.concatenate([start.xi1, start.xi2]),
                np.concatenate([target.xi1, target.xi2]),
                envelope,
            )
        except ReferenceError as exc:
            raise MissionError("reference", str(exc), source) from None
    top.done(allowed=FOREIGN_TABLES)
    return {
        "name": name,
        "description": description,
        "duration_s": duration,
        "system": params,
        "start": start,
        "target": target,
        "control": ControlSettings(rate, adaptive, pid, antiswing, lock, predict),
        "setpoint": SetpointSettings(limits, (models[0], models[1])),
        "reference": reference,
    }


def _antiswing(t: Table, source: str | None) -> AntiSwingSettings:
    """``[control.antiswing]``: every key optional, the defaults derive from ``[system]``."""
    d = AntiSwingSettings()
    force = t.vector("force_n", 2, None, positive=True, hi=1000.0) if t.has("force_n") else None
    lag = t.vector("lag_s", 2, list(d.lag_s), positive=True, hi=1.0)
    delay = t.vector("delay_s", 2, list(d.delay_s), lo=0.0, hi=0.5)
    try:
        settings = AntiSwingSettings(
            position_m=t.positive("position_m", None, hi=10.0, hint=" m"),
            velocity_mps=t.positive("velocity_mps", None, hi=10.0, hint=" m/s"),
            swing_deg=t.positive("swing_deg", None, hi=45.0, hint=" deg"),
            swing_rate_dps=t.positive("swing_rate_dps", None, hi=1000.0, hint=" deg/s"),
            integral_ms=t.positive("integral_ms", None, hi=100.0, hint=" m s"),
            force_n=None if force is None else (force[0], force[1]),
            vertical_factor=t.positive("vertical_factor", d.vertical_factor, hi=100.0),
            lag_s=(lag[0], lag[1]),
            delay_s=(delay[0], delay[1]),
            integral_limit_n=t.number("integral_limit_n", None, lo=0.0, hi=1000.0, hint=" N"),
            max_swing_deg=t.positive("max_swing_deg", d.max_swing_deg, hi=89.0, hint=" deg"),
            max_error_m=t.positive("max_error_m", d.max_error_m, hi=100.0, hint=" m"),
            ground_z=t.number("ground_z", None, lo=-1000.0, hi=1000.0, hint=" m"),
            schedule_step_s=t.positive("schedule_step_s", d.schedule_step_s, lo=0.01, hi=60.0),
            safe_bandwidth_rad_s=t.positive(
                "safe_bandwidth_rad_s", d.safe_bandwidth_rad_s, hi=50.0, hint=" rad/s"
            ),
            lead=t.boolean("lead", d.lead),
        )
    except ControllerError as exc:
        raise MissionError(t.key, str(exc), source) from None
    t.done()
    return settings


def load_mission(name_or_path: str | Path) -> Mission:
    """Load and validate a built-in mission by name, or a mission file by path."""
    name = str(name_or_path)
    if isinstance(name_or_path, str) and name in builtin_names():
        return load_mission_text(builtin_text(name), name, f"built-in mission {name!r}")
    path = Path(name_or_path)
    source = str(path)
    if not path.is_file():
        known = ", ".join(builtin_names())
        raise MissionError("", f"no such mission file (built-in missions: {known})", source)
    data = read_toml(path, error=MissionError)
    text = path.read_text(encoding="utf-8")
    mission = Mission(path=path, source_text=text, raw=data, **_parse(data, source, path.stem))
    return mission


def load_mission_text(text: str, name: str = "mission", source: str | None = None) -> Mission:
    """Validate a mission given as TOML text (e.g. the copy recorded in a flight log)."""
    source = source or f"mission {name!r}"
    data = parse_toml(text, source, error=MissionError)
    return Mission(path=None, source_text=text, raw=data, **_parse(data, source, name))


# -- `groundstation missions` ------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", nargs="?", help="print this built-in mission's TOML")


def run(args: argparse.Namespace) -> int:
    if args.name is None:
        for n in builtin_names():
            m = load_mission(n)
            print(f"{n:10s} {m.description}")
        return 0
    if args.name not in builtin_names():
        print(
            f"groundstation: no built-in mission {args.name!r}; have {', '.join(builtin_names())}"
        )
        return 2
    print(builtin_text(args.name), end="")
    return 0
