"""Campaign files: a base mission, what to fly, and distributions over its keys.

A campaign flies every controller (and reference) of the file in every sampled world.
Its file is TOML::

    [campaign]
    name = "robustness"
    description = "the indoor mission with plausible uncertainty in every parameter"
    mission = "indoor"                  # built-in name, or a path relative to this file
    controllers = ["adaptive", "pid", "antiswing"]
    references = ["step"]               # kinds of [reference]; default: the mission's own
    samples = 200                       # --samples
    seed = 1                            # --seed
    duration_s = 25.0                   # default: the mission's
    wall_limit_s = 60.0                 # per flight: beyond it the flight is a timeout

    [plant]        # what the vehicles, cables, cargo, air and sensors are: [world], [sensors]
    "world.cargo.mass" = { dist = "uniform", low = 0.35, high = 0.55 }
    "world.wind.mean" = { dist = "normal", mean = [0, 0, 0], std = [0.5, 0.5, 0.1] }

    [belief]       # what the controllers believe: [system], [control], [setpoint], [reference]
    "system.mo" = { dist = "normal", mean = 0.43, std = 0.03, bounds = [0.3, 0.6] }

    [scenario]     # where the flight starts and where it goes: [start], [target]
    "start.theta_s_deg" = { dist = "uniform", low = -10, high = 10 }

Keys are the mission's dotted keys; ``[i]`` indexes a list (``world.vehicles[1].mass``,
``start.xi1[2]``); nested tables (``[plant.world.cargo]`` with ``mass = {...}``) read the
same. Distributions: :mod:`.distributions`. The plant is the base mission's ``[world]``
with every value spelled out, the mission's ``[system]`` included, before anything is
drawn: a draw of what the controllers believe (``system.mo``) leaves the plant as it
is, and a draw of the plant (``world.cargo.mass``) leaves the controllers' belief.

At load every key is checked against the mission, and every distribution at the ends
of its support (6 sigma for an open side): a key the mission does not have, or a value
it refuses, is an error naming the key. What only a combination of draws breaks (a
formation the cables cannot reach) is the flight's outcome, recorded, not an error.
"""

from __future__ import annotations

import copy
import re
import zlib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.core.controllers import CONTROLLERS
from groundstation.core.references import KINDS as REFERENCE_KINDS
from groundstation.missions import Mission, builtin_names, builtin_text, load_mission_text
from sim_bridge.campaign.distributions import Distribution, read_distribution
from sim_bridge.errors import SimBridgeError
from sim_bridge.physics.errors import PhysicsError
from sim_bridge.plant import sensor_noise, world_config
from twinlift.errors import ConfigError
from twinlift.tables import REQUIRED, Table, parse_toml, read_toml, suggest

__all__ = [
    "SECTIONS",
    "Campaign",
    "CampaignError",
    "DrawError",
    "Parameter",
    "builtin_campaigns",
    "load_campaign",
]

#: The campaign's tables of distributions, and the mission tables each may change.
SECTIONS: dict[str, tuple[str, ...]] = {
    "plant": ("world", "sensors"),
    "belief": ("system", "control", "setpoint", "reference"),
    "scenario": ("start", "target"),
}
#: Keys no distribution may change, and why.
FIXED_KEYS = {
    "sensors.seed": "each flight's seed comes from the campaign's seed and the sample index",
    "reference.kind": "the references to fly are campaign.references",
    "world.dt": "the physics step is not a parameter of the plant",
}
_BUILTIN = "sim_bridge.campaign.builtin"
_PART = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)$")


class CampaignError(SimBridgeError, ConfigError):
    """A campaign file that is wrong; ``key`` names the dotted key at fault."""


class DrawError(SimBridgeError):
    """A sample the mission refuses: ``unreachable`` (a formation) or ``invalid``."""

    def __init__(self, status: str, cause: str) -> None:
        super().__init__(cause)
        self.status = status
        self.cause = cause


Path_ = tuple[str | int, ...]


def parse_key(key: str) -> Path_:
    """``world.vehicles[1].mass`` -> ``("world", "vehicles", 1, "mass")``; else ValueError."""
    out: list[str | int] = []
    for part in key.split("."):
        m = _PART.match(part)
        if m is None:
            raise ValueError(f"not a dotted key: {key!r} (parts are names, lists take [i])")
        out.append(m.group(1))
        out.extend(int(i) for i in re.findall(r"\[(\d+)\]", m.group(2)))
    return tuple(out)


def format_key(path: Path_) -> str:
    """The inverse of :func:`parse_key`."""
    text = ""
    for p in path:
        text += f"[{p}]" if isinstance(p, int) else (f".{p}" if text else p)
    return text


@dataclass(frozen=True)
class Parameter:
    """One distribution of a campaign: which section, which mission key, how it is drawn."""

    section: str
    key: str  #: the mission's dotted key
    path: Path_
    dist: Distribution

    @property
    def name(self) -> str:
        """Its column in the results: ``plant.world.cargo.mass``."""
        return f"{self.section}.{self.key}"

    def rng(self, seed: int, index: int) -> np.random.Generator:
        """Its own stream for sample ``index``: adding a parameter leaves the others' draws."""
        return np.random.default_rng([seed, index, zlib.crc32(self.name.encode())])


@dataclass(frozen=True)
class Campaign:
    """A validated campaign file (see the module docstring)."""

    name: str
    description: str
    source: str
    text: str  #: the campaign file
    mission_text: str  #: the base mission's file
    mission_source: str
    base: Mission
    controllers: tuple[str, ...]
    references: tuple[str | None, ...]  #: ``None``: the mission's own
    samples: int
    seed: int
    duration_s: float
    wall_limit_s: float
    parameters: tuple[Parameter, ...]

    # -- samples ------------------------------------------------------------------------
    def draw(self, seed: int, index: int) -> dict[str, Any]:
        """Every parameter's value in sample ``index`` of the campaign seeded ``seed``."""
        return {p.name: p.dist.draw(p.rng(seed, index)) for p in self.parameters}

    def mission(self, values: dict[str, Any]) -> Mission:
        """The base mission with the drawn ``values`` (by parameter name), validated.

        Raises
        ------
        DrawError
            ``unreachable`` for a formation the cables cannot reach (the controllers'
            model, or the plant's cables), else ``invalid``, with the mission's message.
        """
        return build_mission(self.base, [(p, values[p.name]) for p in self.parameters])

    @staticmethod
    def flight_seed(seed: int, index: int) -> int:
        """Seed of sample ``index``'s wind gusts and sensor noise, as ``[sensors] seed``."""
        return int(np.random.SeedSequence([seed, index]).generate_state(1)[0]) & 0x7FFFFFFF

    def flights(self) -> list[tuple[str, str | None]]:
        """Each ``(controller, reference)`` flown in every sample."""
        return [(c, r) for c in self.controllers for r in self.references]

    # -- loading ------------------------------------------------------------------------
    @classmethod
    def from_text(
        cls,
        text: str,
        source: str,
        *,
        mission_text: str | None = None,
        mission_source: str | None = None,
        base_dir: Path | None = None,
        check: bool = True,
    ) -> Campaign:
        """Read a campaign from its TOML ``text``.

        Parameters
        ----------
        mission_text, mission_source
            The base mission's file and name, as the driver read it (a worker gets both
            and reads no file); ``None``: load what ``campaign.mission`` names.
        base_dir
            Where a relative ``campaign.mission`` path starts (the campaign file's folder).
        check
            Check every key and distribution's ends against the mission (module docstring).
        """
        data = parse_toml(text, source, error=CampaignError)
        top = Table(data, "", source, error=CampaignError)
        c = top.table("campaign", REQUIRED)
        name = c.string("name", Path(source).stem, non_empty=True)
        description = c.string("description", "")
        mission_ref = c.string("mission", non_empty=True)
        if mission_text is None:
            mission_text, mission_source = _mission_file(c, mission_ref, base_dir)
        assert mission_source is not None
        stem = Path(mission_ref).stem
        try:
            base = load_mission_text(mission_text, stem, mission_source)
        except ConfigError as exc:
            raise CampaignError("campaign.mission", str(exc), source) from None
        controllers = tuple(c.strings("controllers", ["adaptive", "pid"]))
        for i, n in enumerate(controllers):
            if n not in CONTROLLERS:
                raise c.error(
                    f"controllers[{i}]", f"unknown controller {n!r}" + suggest(n, CONTROLLERS)
                )
        if len(set(controllers)) != len(controllers) or not controllers:
            raise c.error("controllers", "must name each controller once, and at least one")
        refs: tuple[str | None, ...] = (None,)
        if c.has("references"):
            named = c.strings("references")
            for i, r in enumerate(named):
                if r not in REFERENCE_KINDS:
                    raise c.error(
                        f"references[{i}]", f"unknown reference {r!r}" + suggest(r, REFERENCE_KINDS)
                    )
            if len(set(named)) != len(named) or not named:
                raise c.error("references", "must name each reference once, and at least one")
            refs = tuple(named)
        campaign = cls(
            name=name,
            description=description,
            source=source,
            text=text,
            mission_text=mission_text,
            mission_source=mission_source,
            base=base,
            controllers=controllers,
            references=refs,
            samples=c.integer("samples", 100, lo=1, hi=10_000_000),
            seed=c.integer("seed", 0, lo=0, hi=2**31),
            duration_s=c.positive("duration_s", base.duration_s, lo=0.1, hi=3600.0, hint=" s"),
            wall_limit_s=c.positive("wall_limit_s", 120.0, hi=86400.0, hint=" s"),
            parameters=tuple(_parameters(top)),
        )
        c.done()
        top.done()
        if check:
            _check(campaign)
        return campaign


def _mission_file(c: Table, ref: str, base_dir: Path | None) -> tuple[str, str]:
    """The text and the name of the mission ``campaign.mission`` names."""
    path = Path(ref)
    if not path.is_absolute() and base_dir is not None:
        path = base_dir / path
    if ref in builtin_names() and not path.is_file():
        return builtin_text(ref), f"built-in mission {ref!r}"
    if not path.is_file():
        raise c.error(
            "mission",
            f"no such mission file {str(path)!r} (built-in missions: {', '.join(builtin_names())})",
        )
    try:
        return path.read_text(encoding="utf-8"), str(path)
    except (OSError, UnicodeDecodeError) as exc:
        raise c.error("mission", f"cannot read {path}: {exc}") from None


#: A table with one of these keys is a distribution (its ``dist`` may be missing: an error).
_DIST_KEYS = {"dist", "low", "high", "mean", "std", "median", "sigma", "bounds", "values"}


def _leaves(t: Table, prefix: str) -> list[tuple[str, Table, str]]:
    """``(mission key, table, name in that table)`` of every leaf: nested tables flattened."""
    out = []
    for k, v in t.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict) and not _DIST_KEYS & set(v):
            out.extend(_leaves(t.table(k), key))
        else:
            out.append((key, t, k))
    return out


def _parameters(top: Table) -> list[Parameter]:
    params: list[Parameter] = []
    owner = {table: section for section, tables in SECTIONS.items() for table in tables}
    for section, tables in SECTIONS.items():
        for key, t, name in _leaves(top.table(section), ""):
            try:
                path = parse_key(key)
            except ValueError as exc:
                raise t.error(name, str(exc)) from None
            table = str(path[0])
            if table not in tables:
                if table in owner:
                    raise t.error(
                        name,
                        f"[{table}] is {_SECTION_DOC[owner[table]]}: put {key} in [{owner[table]}]",
                    )
                raise t.error(name, f"no mission table {table!r} here" + suggest(table, tables))
            if key in FIXED_KEYS:
                raise t.error(name, f"cannot vary: {FIXED_KEYS[key]}")
            params.append(Parameter(section, format_key(path), path, read_distribution(t, name)))
    names = [p.path for p in params]
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            n = min(len(a), len(b))
            if a[:n] == b[:n]:
                raise top.error(
                    "", f"{format_key(a)} and {format_key(b)} overlap: give one of them"
                )
    return params


_SECTION_DOC = {
    "plant": "what the plant is",
    "belief": "what the controllers believe",
    "scenario": "where the flight starts and where it goes",
}


# -- applying a sample to the mission ------------------------------------------------------
def plant_tables(base: Mission) -> dict[str, Any]:
    """The base mission's raw tables, its ``[world]`` spelled out (``[system]`` filled in)."""
    raw = copy.deepcopy(base.raw)
    raw["world"] = world_config(base).to_dict()
    return raw


def _set(raw: dict[str, Any], path: Path_, value: Any) -> None:
    """Put ``value`` at ``path`` in the nested tables ``raw``; ``KeyError`` says what is missing."""
    node: Any = raw
    for i, part in enumerate(path[:-1]):
        nxt = path[i + 1]
        if isinstance(part, int):
            if not isinstance(node, list) or part >= len(node):
                have = len(node) if isinstance(node, list) else 0
                raise KeyError(f"{format_key(path[:i])} has {have} entries, not {part + 1}")
            node = node[part]
            continue
        if not isinstance(node, dict):
            raise KeyError(f"{format_key(path[:i])} is not a table")
        if part not in node:
            if isinstance(nxt, int):
                raise KeyError(
                    f"the mission has no {format_key(path[: i + 1])} to index: give it whole"
                )
            node[part] = {}
        node = node[part]
    last = path[-1]
    if isinstance(last, int):
        if not isinstance(node, list) or last >= len(node):
            have = len(node) if isinstance(node, list) else 0
            raise KeyError(f"{format_key(path[:-1])} has {have} entries, not {last + 1}")
        node[last] = copy.deepcopy(value)
    else:
        if not isinstance(node, dict):
            raise KeyError(f"{format_key(path[:-1])} is not a table")
        node[last] = copy.deepcopy(value)


def build_mission(base: Mission, values: list[tuple[Parameter, Any]]) -> Mission:
    """``base`` with each parameter at its value, validated (plant tables included).

    Raises
    ------
    DrawError
        ``unreachable`` or ``invalid`` (see :meth:`Campaign.mission`).
    KeyError
        A key the mission's tables cannot hold (found by the load-time check).
    """
    raw = plant_tables(base)
    touched = {"world"}
    for p, v in values:
        _set(raw, p.path, v)
        touched.add(str(p.path[0]))
    try:
        mission = base.with_tables(**{t: raw[t] for t in touched})
        world_config(mission)
        sensor_noise(mission)
    except ConfigError as exc:
        raise DrawError(_status(exc), str(exc)) from exc
    return mission


def _status(exc: Exception) -> str:
    text = str(exc)
    return "unreachable" if "formation" in text or "cannot reach" in text else "invalid"


def _check(c: Campaign) -> None:
    """Every key against the mission, every distribution at its ends (module docstring)."""
    for p in c.parameters:
        where = f"{p.section}.{p.key}"
        for value in p.dist.extremes():
            try:
                build_mission(c.base, [(p, value)])
            except KeyError as exc:
                raise CampaignError(where, str(exc.args[0]), c.source) from None
            except DrawError as exc:
                if exc.status == "unreachable":
                    continue  # a formation: the flight's outcome, not the file's error
                err = exc.__cause__
                inner = err.message if isinstance(err, ConfigError) else exc.cause
                key = err.key if isinstance(err, ConfigError) else ""
                if "unknown key" in inner or "unknown table" in inner:
                    raise CampaignError(where, f"{key}: {inner}", c.source) from None
                what = "" if p.dist.kind == "constant" else f"{p.dist.describe()} can draw "
                raise CampaignError(
                    where,
                    f"{what}{_short(value)}, which the mission refuses ({key}: {inner})",
                    c.source,
                ) from None
            except PhysicsError as exc:  # pragma: no cover - plant tables are read above
                raise CampaignError(where, str(exc), c.source) from None


def _short(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, list):
        return "[" + ", ".join(_short(v) for v in value) + "]"
    return repr(value)


# -- finding campaign files ----------------------------------------------------------------
def builtin_campaigns() -> list[str]:
    """Names of the campaigns shipped inside the package."""
    files = resources.files(_BUILTIN)
    return sorted(p.name[:-5] for p in files.iterdir() if p.name.endswith(".toml"))


def load_campaign(name_or_path: str | Path) -> Campaign:
    """Load and check a built-in campaign by name, or a campaign file by path."""
    name = str(name_or_path)
    if isinstance(name_or_path, str) and name in builtin_campaigns() and not Path(name).exists():
        text = resources.files(_BUILTIN).joinpath(f"{name}.toml").read_text(encoding="utf-8")
        return Campaign.from_text(text, f"built-in campaign {name!r}")
    path = Path(name_or_path)
    if not path.is_file():
        known = ", ".join(builtin_campaigns())
        raise CampaignError("", f"no such campaign file (built-in campaigns: {known})", str(path))
    read_toml(path, error=CampaignError)  # not UTF-8, not TOML: the file's error
    return Campaign.from_text(
        path.read_text(encoding="utf-8"), str(path), base_dir=path.resolve().parent
    )
