"""``groundstation align``: measure where each vehicle's local frame sits in the world.

Place both vehicles at known world positions (ENU, m) facing known headings (default:
the mission's ``[start]`` formation and ``start.yaw_deg``), level and still. ``align``
reads each vehicle's local position and heading (its own estimator's frame) for a few
seconds and computes, per vehicle, the :class:`~groundstation.core.local_frame.LocalFrame`
that maps what it reports onto where it stands::

    yaw    = placed heading - reported heading
    origin = placed position - Rz(yaw) @ reported position

Without surveyed positions, ``--spacing D`` defines the world by the placement
itself (:func:`spacing_placement`): its origin under vehicle 1 at ``--height``, its x
axis from vehicle 1 to vehicle 2, which stands D m away; write the mission in that
world. Headings are then measured from the line joining the vehicles.

It writes the calibration file for the mission's ``[frames] calibration = "..."`` and
refuses (exit 1, nothing written) when the placement is one the cables do not allow
(``|xi2 - xi1|`` outside ``(|l1 - l2|, l1 + l2)``), or the vehicles are not still,
not level, or report no position.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import sys
import time
from collections.abc import AsyncIterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from groundstation.core.local_frame import IDENTITY, LocalFrame
from groundstation.errors import GroundStationError, TwinLiftError
from groundstation.flight.config import FlightConfig, FlightConfigError, LinksConfig
from groundstation.flight.frames_config import Frames, frames_file_text
from groundstation.missions import Mission

__all__ = [
    "AlignError",
    "Placement",
    "VehicleReading",
    "MAX_SPREAD_M",
    "MAX_TILT_DEG",
    "check_placement",
    "spacing_placement",
    "solve_frames",
    "add_arguments",
    "run",
]

Vec = NDArray[np.float64]

#: A still vehicle's position samples spread at most this much (m, per axis, std).
MAX_SPREAD_M = 0.03
#: ... its speed at most this (m/s), its tilt at most this (deg).
MAX_SPEED_MPS = 0.1
MAX_TILT_DEG = 10.0


class AlignError(GroundStationError):
    """The alignment is refused: the placement or the readings are not consistent."""


@dataclass(frozen=True)
class Placement:
    """Where the vehicles stand in the world (ENU, m) and which way they face (deg)."""

    positions: tuple[Vec, Vec]
    headings_deg: tuple[float, float]


@dataclass(frozen=True)
class VehicleReading:
    """What one vehicle reported in its own local frame (averaged)."""

    position: Vec
    heading_deg: float
    spread_m: float
    speed_mps: float
    tilt_deg: float
    samples: int


def spacing_placement(
    spacing_m: float, headings_deg: tuple[float, float] = (0.0, 0.0), height_m: float = 0.0
) -> Placement:
    """The placement that defines the world: vehicle 1 at its origin, vehicle 2 on its x axis.

    Parameters
    ----------
    spacing_m
        How far apart the vehicles stand (m, > 0; a tape measure between their centres).
    headings_deg
        Which way each faces, from the line vehicle 1 -> vehicle 2 (deg, counter-clockwise
        seen from above).
    height_m
        Both vehicles' height in the world (m; 0 on the floor that is the world's z = 0).
    """
    if not (math.isfinite(spacing_m) and spacing_m > 0.0):
        raise AlignError(f"the spacing must be a positive distance in metres, got {spacing_m!r}")
    return Placement(
        (np.array([0.0, 0.0, height_m]), np.array([spacing_m, 0.0, height_m])),
        (float(headings_deg[0]), float(headings_deg[1])),
    )


def check_placement(mission: Mission, placement: Placement) -> None:
    """Refuse a placement that the cables do not allow (AlignError)."""
    p1, p2 = placement.positions
    s = mission.system
    d = float(np.linalg.norm(p2 - p1))
    lo, hi = abs(s.l1 - s.l2), s.l1 + s.l2
    if not lo < d < hi:
        raise AlignError(
            f"placement inconsistent with the cables: the vehicles stand {d:.3f} m apart, "
            f"l1={s.l1:g} m and l2={s.l2:g} m allow ({lo:.3f}, {hi:.3f})"
        )


def solve_frames(placement: Placement, readings: Sequence[VehicleReading]) -> Frames:
    """Each vehicle's local frame from where it stands and what it reported.

    Raises
    ------
    AlignError
        A vehicle that is not still or not level (its reading cannot be trusted).
    """
    frames: list[LocalFrame] = []
    for i, r in enumerate(readings):
        name = f"vehicle {i + 1}"
        if r.samples < 10:
            raise AlignError(f"{name}: only {r.samples} position samples")
        if r.spread_m > MAX_SPREAD_M or r.speed_mps > MAX_SPEED_MPS:
            raise AlignError(
                f"{name} is not still: position spread {r.spread_m:.3f} m "
                f"(max {MAX_SPREAD_M:g}), speed {r.speed_mps:.3f} m/s (max {MAX_SPEED_MPS:g})"
            )
        if r.tilt_deg > MAX_TILT_DEG:
            raise AlignError(f"{name} is not level: tilted {r.tilt_deg:.1f} deg")
        yaw = math.remainder(placement.headings_deg[i] - r.heading_deg, 360.0)
        rot = LocalFrame((0.0, 0.0, 0.0), yaw)
        o = placement.positions[i] - rot.position_to_world(r.position)
        frames.append(LocalFrame((float(o[0]), float(o[1]), float(o[2])), yaw))
    return frames[0], frames[1]


def _heading_tilt(q: Vec) -> tuple[float, float]:
    w, x, y, z = (float(c) for c in q)
    heading = math.degrees(math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))
    # The body z axis's angle from up: cos(tilt) = 1 - 2 (x^2 + y^2).
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y)))))
    return heading, tilt


@contextlib.asynccontextmanager
async def _raw_links(links: LinksConfig, timeout_s: float) -> AsyncIterator[Sequence[Any]]:
    """Both vehicles with identity frames: what each reports in its own local frame."""
    from groundstation.flight.ground_routers import GroundRouters
    from groundstation.flight.vehicle_link import VehicleLinks

    async with contextlib.AsyncExitStack() as stack:
        urls = list(links.vehicles)
        if links.ground_routers:
            routers = await stack.enter_async_context(GroundRouters(links))
            urls = routers.mavsdk_urls
        vehicles = await stack.enter_async_context(
            VehicleLinks(urls, links.system_ids, timeout_s=timeout_s, frames=(IDENTITY, IDENTITY))
        )
        yield vehicles


async def measure(links: LinksConfig, seconds: float, timeout_s: float) -> list[VehicleReading]:
    """Read both vehicles' local positions and attitudes for ``seconds``."""
    async with _raw_links(links, timeout_s) as vehicles:
        deadline = time.monotonic() + timeout_s
        while any(v.state is None or v.attitude is None for v in vehicles):
            if time.monotonic() > deadline:
                raise AlignError("no position or attitude telemetry from both vehicles")
            await asyncio.sleep(0.05)
        for v in vehicles:
            v.state_history.clear()
            v.attitude_history.clear()
        await asyncio.sleep(seconds)
        out = []
        for v in vehicles:
            states = list(v.state_history)
            atts = list(v.attitude_history)
            if not states or not atts:
                raise AlignError(f"vehicle {v.index + 1}: no telemetry while measuring")
            p = np.array([s.position for s in states])
            speed = max(float(np.linalg.norm(s.velocity)) for s in states)
            heading, tilt = _heading_tilt(atts[-1].q_enu_flu)
            tilt = max(_heading_tilt(a.q_enu_flu)[1] for a in atts)
            out.append(
                VehicleReading(
                    p.mean(axis=0),
                    heading,
                    float(p.std(axis=0).max()),
                    speed,
                    tilt,
                    len(states),
                )
            )
        return out


def _vec3(text: str) -> Vec:
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z in metres, got {text!r}") from None
    if len(v) != 3 or not all(math.isfinite(x) for x in v):
        raise argparse.ArgumentTypeError(f"expected X,Y,Z (3 finite numbers), got {text!r}")
    return np.array(v)


def _finite(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(x):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return x


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``groundstation align``."""
    parser.add_argument("mission", help="built-in mission name or a TOML file (its [links])")
    where = parser.add_mutually_exclusive_group()
    where.add_argument(
        "--positions",
        nargs=2,
        type=_vec3,
        metavar="X,Y,Z",
        help="where vehicle 1 and vehicle 2 stand in the world, ENU m "
        "(default: the mission's [start] xi1, xi2)",
    )
    where.add_argument(
        "--spacing",
        type=_finite,
        metavar="M",
        help="no surveyed positions: the vehicles stand M m apart, and the world is theirs "
        "(origin under vehicle 1, x axis towards vehicle 2, headings from that axis)",
    )
    parser.add_argument(
        "--headings-deg",
        nargs=2,
        type=_finite,
        metavar="DEG",
        help="which way each faces, ENU deg from the world x axis (default: start.yaw_deg; "
        "with --spacing: 0 0, both facing along the line from vehicle 1 to vehicle 2)",
    )
    parser.add_argument(
        "--height",
        type=_finite,
        default=0.0,
        metavar="M",
        help="with --spacing: both vehicles' height in that world (default 0: on its floor)",
    )
    parser.add_argument(
        "--seconds", type=_finite, default=2.0, help="how long to average (default 2)"
    )
    parser.add_argument(
        "--out",
        help="calibration file to write (default: frames.toml beside the mission file, "
        "or in the current directory for a built-in mission)",
    )
    parser.add_argument("--insecure", action="store_true", help="no MAVLink signing")


def run(args: argparse.Namespace) -> int:
    """``groundstation align``."""
    from groundstation.errors import MissionError
    from groundstation.flight.fly_cli import with_insecure
    from groundstation.missions import load_mission

    try:
        mission = load_mission(args.mission)
        config = with_insecure(FlightConfig.from_raw(mission.raw, mission.source), args.insecure)
    except (MissionError, FlightConfigError) as e:
        print(f"groundstation align: {e}", file=sys.stderr)
        return 2
    start = mission.start
    if not 0.2 <= args.seconds <= 60.0:
        print("groundstation align: --seconds must be within [0.2, 60]", file=sys.stderr)
        return 2
    if args.spacing is not None:
        try:
            placement = spacing_placement(
                args.spacing, tuple(args.headings_deg or (0.0, 0.0)), args.height
            )
        except AlignError as e:
            print(f"groundstation align: --spacing: {e}", file=sys.stderr)
            return 2
    else:
        placement = Placement(
            tuple(args.positions) if args.positions else (start.xi1, start.xi2),
            tuple(args.headings_deg) if args.headings_deg else start.yaw_deg,
        )
    out = (
        Path(args.out)
        if args.out
        else (mission.path.parent / "frames.toml" if mission.path else Path("frames.toml"))
    )
    try:
        check_placement(mission, placement)
        readings = asyncio.run(measure(config.links, args.seconds, config.links.connect_timeout_s))
        frames = solve_frames(placement, readings)
    except TwinLiftError as e:
        print(f"groundstation align: refused: {e}", file=sys.stderr)
        return 1
    measured = {
        f"vehicle{i + 1}": {
            "placed": [float(c) for c in placement.positions[i]],
            "placed_heading_deg": float(placement.headings_deg[i]),
            "local_position": [float(c) for c in r.position],
            "local_heading_deg": r.heading_deg,
            "spread_m": r.spread_m,
            "tilt_deg": r.tilt_deg,
        }
        for i, r in enumerate(readings)
    }
    try:
        out.write_text(frames_file_text(frames, measured), encoding="utf-8")
    except OSError as e:
        print(f"groundstation align: cannot write {out}: {e.strerror or e}", file=sys.stderr)
        return 1
    for i, f in enumerate(frames):
        print(
            f"vehicle {i + 1}: local origin {[round(c, 3) for c in f.origin]} m, "
            f"yaw {f.yaw_deg:.2f} deg"
        )
    if args.spacing is not None:
        p1, p2 = placement.positions
        print(
            f"the world is the placement's: vehicle 1 at {[round(c, 3) for c in p1]}, vehicle 2 "
            f"at {[round(c, 3) for c in p2]} m; give the mission's positions in it"
        )
    print(f"wrote {out}; in the mission: [frames] calibration = {str(out)!r}")
    return 0
