"""Where a flight log comes from: the ``twinlift`` metadata record.

Every log opens with one MCAP metadata record (:data:`schema.METADATA_NAME
<groundstation.flightlog.schema.METADATA_NAME>`, keys documented in
:data:`~groundstation.flightlog.schema.METADATA_KEYS`): the mission by name, path
and verbatim TOML, the controller, the control rate, the targets, the start time,
the versions of TwinLift and its dependencies, the git revision of the source tree
and the host. :class:`Provenance` holds what the caller knows; :meth:`Provenance.metadata`
adds what the machine knows.
"""

from __future__ import annotations

import datetime as _dt
import functools
import os
import platform
import subprocess
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from groundstation.flightlog.encoding import encode_json

if TYPE_CHECKING:
    from groundstation.missions import Mission

__all__ = ["Provenance", "versions", "git_info"]

#: Distributions whose versions every log records.
VERSIONED = ("twinlift", "mavsdk", "pymavlink", "mcap", "numpy")


@functools.lru_cache(maxsize=1)
def versions() -> dict[str, str]:
    """``version_<dist>`` of Python and of :data:`VERSIONED` ("not installed" if absent)."""
    from importlib.metadata import PackageNotFoundError, version

    out = {"version_python": platform.python_version()}
    for dist in VERSIONED:
        try:
            out[f"version_{dist}"] = version(dist)
        except PackageNotFoundError:
            out[f"version_{dist}"] = "not installed"
    return out


@functools.lru_cache(maxsize=1)
def git_info() -> dict[str, str]:
    """Git revision of the source tree; 'unknown' without git, outside a repo or before a commit."""
    root = Path(__file__).resolve().parent.parent
    info = {"git_revision": "unknown", "git_dirty": "unknown"}

    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(
                ["git", "-C", str(root), *args],
                capture_output=True,
                text=True,
                timeout=3.0,
                check=False,
            )
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    rev = git("rev-parse", "--verify", "-q", "HEAD")
    if rev:
        info["git_revision"] = rev
        status = git("status", "--porcelain", "--untracked-files=no")
        if status is not None:
            info["git_dirty"] = "true" if status else "false"
    return info


@dataclass(frozen=True)
class Provenance:
    """What the caller knows about a flight, for the log's metadata record.

    Attributes
    ----------
    mission, controller
        Names (also parts of the default file name).
    mission_toml, mission_path
        The mission file's text (verbatim) and path, if any.
    targets
        ``(xi1_d, xi2_d)``: the desired positions (ENU, m); ``replay`` falls back to
        them when no transport event names targets.
    control_rate_hz
        Configured control rate (lets readers check the channel rates).
    extra
        More string key/values (``links``...).
    """

    mission: str = "mission"
    controller: str = "controller"
    mission_toml: str | None = None
    mission_path: str | os.PathLike[str] | None = None
    targets: tuple[ArrayLike, ArrayLike] | None = None
    control_rate_hz: float | None = None
    extra: Mapping[str, str] = field(default_factory=dict)

    @classmethod
    def of_mission(
        cls, mission: Mission, controller: str, extra: Mapping[str, str] | None = None
    ) -> Provenance:
        """Name, TOML text, path, targets and rate of ``mission``, flown by ``controller``."""
        return cls(
            mission=mission.name,
            controller=controller,
            mission_toml=mission.source_text,
            mission_path=mission.path,
            targets=(mission.target.xi1, mission.target.xi2),
            control_rate_hz=mission.control.rate_hz,
            extra=dict(extra or {}),
        )

    def metadata(self, start: _dt.datetime, start_ns: int) -> dict[str, str]:
        """The ``twinlift`` metadata record of a log opened at ``start`` (log time ``start_ns``)."""
        rate = self.control_rate_hz
        md: dict[str, str] = {
            "mission_name": self.mission,
            "mission_path": str(self.mission_path or ""),
            "mission_toml": self.mission_toml or "",
            "controller": self.controller,
            "control_rate_hz": "" if rate is None else repr(float(rate)),
            "start_time_utc": start.isoformat(),
            "start_time_ns": str(start_ns),
            "hostname": platform.node(),
        }
        if self.targets is not None:
            for key, value in zip(("target_xi1", "target_xi2"), self.targets, strict=True):
                md[key] = encode_json(np.asarray(value, dtype=float).reshape(3))
        md.update(versions())
        md.update(git_info())
        md.update({str(k): str(v) for k, v in self.extra.items()})
        return md
