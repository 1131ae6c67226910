"""TwinLift's ground station: the paper's model and controllers, missions, the flight app, logs.

The parts, bottom to top:

- :mod:`groundstation.core` -- the pure control core (model, controllers, references,
  setpoints, frames, metrics): no I/O, no clock, no asyncio;
- :mod:`groundstation.missions` -- mission files;
- :mod:`groundstation.flightlog` -- the MCAP flight log, replay and plots;
- :mod:`groundstation.flight` -- the flight application (``groundstation fly``).

The names most code needs are importable from here::

    from groundstation import DualLiftModel, ModelParams, load_mission, make_controller
"""

from __future__ import annotations

import importlib
from typing import Any

# name -> module that defines it (imported on first use, so the CLI starts fast)
_PUBLIC = {
    "DualLiftModel": "groundstation.core.model",
    "ModelParams": "groundstation.core.model",
    "Controller": "groundstation.core.controllers",
    "ControlOutput": "groundstation.core.controllers",
    "SystemState": "groundstation.core.controllers",
    "CONTROLLERS": "groundstation.core.controllers",
    "make_controller": "groundstation.core.controllers",
    "Reference": "groundstation.core.references",
    "ReferenceSample": "groundstation.core.references",
    "Hold": "groundstation.core.references",
    "thrust_to_setpoint": "groundstation.core.setpoint",
    "ThrustModel": "groundstation.core.setpoint",
    "SetpointLimits": "groundstation.core.setpoint",
    "table_one": "groundstation.core.metrics",
    "TableOne": "groundstation.core.metrics",
    "Mission": "groundstation.missions",
    "load_mission": "groundstation.missions",
    "mission_reference": "groundstation.missions",
    "GroundStationError": "groundstation.errors",
    "MissionError": "groundstation.errors",
    "ModelSingularityError": "groundstation.errors",
}

__all__ = sorted(_PUBLIC)


def __getattr__(name: str) -> Any:
    module = _PUBLIC.get(name)
    if module is None:
        raise AttributeError(f"module 'groundstation' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_PUBLIC])
