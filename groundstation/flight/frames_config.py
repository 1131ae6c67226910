"""The mission's ``[frames]`` table: where each vehicle's local frame sits in the world.

Each PX4 estimator reports positions in its own local frame (VIO: where the vehicle
was switched on, with its own heading). ``[frames]`` gives each frame's origin (world
ENU, m) and yaw (deg, counter-clockwise from the world x axis), either inline or in a
calibration file written by ``groundstation align``::

    [frames]
    vehicles = [
      { origin = [0.0, 0.0, 0.0], yaw_deg = 0.0 },   # vehicle 1
      { origin = [0.0, 0.0, 0.0], yaw_deg = 0.0 },   # vehicle 2
    ]
    # or: calibration = "frames.toml"   # relative to the mission; `groundstation align`

Without ``[frames]`` both local frames are the world frame (the shared frame of an
external motion-capture system). :class:`~groundstation.flight.vehicle_link.VehicleLink`
applies the frames at its one MAVLink boundary.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from groundstation.core.local_frame import IDENTITY, LocalFrame
from groundstation.flight.config import FlightConfigError
from twinlift.tables import Table, dump_toml, read_toml

__all__ = ["Frames", "read_frames", "frames_file_text", "frames_from_table"]

Frames = tuple[LocalFrame, LocalFrame]


def _frame(t: Table) -> LocalFrame:
    origin = t.vector("origin", 3, [0.0, 0.0, 0.0], lo=-1e4, hi=1e4)
    yaw = t.number("yaw_deg", 0.0, lo=-360.0, hi=360.0, hint=" deg")
    t.done()
    return LocalFrame((origin[0], origin[1], origin[2]), yaw)


def frames_from_table(t: Table) -> Frames:
    """The two frames of a table with ``vehicles = [{origin, yaw_deg}, {...}]``."""
    vehicles = t.tables("vehicles")
    if len(vehicles) != 2:
        raise t.error("vehicles", f"must list 2 frames (one per vehicle), got {len(vehicles)}")
    return _frame(vehicles[0]), _frame(vehicles[1])


def read_frames(raw: Mapping[str, Any], source: str | None = None) -> Frames:
    """The ``[frames]`` of a parsed mission; both identity without one.

    Raises
    ------
    FlightConfigError
        Naming the dotted key (``frames.vehicles[1].yaw_deg``) or the calibration file.
    """
    if "frames" not in raw:
        return IDENTITY, IDENTITY
    t = Table(raw.get("frames"), "frames", source, error=FlightConfigError)
    calibration = t.string("calibration", "")
    if calibration:
        if t.has("vehicles"):
            raise t.error("calibration", "give either vehicles or calibration, not both")
        t.done()
        path = Path(calibration).expanduser()
        if not path.is_absolute() and source and Path(source).is_file():
            path = Path(source).parent / path
        data = read_toml(path, error=FlightConfigError, key="frames.calibration")
        ct = Table(data, "", str(path), error=FlightConfigError)
        ct.string("written_by", "")
        ct.table("measured")  # what align measured: kept for the record
        frames = frames_from_table(ct)
        return frames
    frames = frames_from_table(t)
    t.done()
    return frames


def frames_file_text(frames: Frames, measured: Mapping[str, Any] | None = None) -> str:
    """A calibration file (TOML) for ``[frames] calibration``."""
    data: dict[str, Any] = {
        "written_by": "groundstation align",
        "vehicles": [f.as_table() for f in frames],
    }
    if measured:
        data["measured"] = dict(measured)
    return dump_toml(data)
