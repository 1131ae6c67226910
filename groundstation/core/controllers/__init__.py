"""Controllers behind one interface, selected by name.

``make_controller("adaptive" | "pid", mission)`` builds a controller with the
mission's model parameters, gains and targets.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from groundstation.core.controllers.adaptive import AdaptiveController, AdaptiveGains
from groundstation.core.controllers.base import Controller, ControlOutput, SystemState
from groundstation.core.controllers.pid import PidController, PidGains
from groundstation.errors import ControllerError

if TYPE_CHECKING:
    from groundstation.missions import Mission

__all__ = [
    "CONTROLLERS",
    "AdaptiveController",
    "AdaptiveGains",
    "ControlOutput",
    "Controller",
    "PidController",
    "PidGains",
    "SystemState",
    "make_controller",
]


def _adaptive(mission: Mission) -> Controller:
    return AdaptiveController(
        mission.system, mission.control.adaptive, mission.target.xi1, mission.target.xi2
    )


def _pid(mission: Mission) -> Controller:
    return PidController(
        mission.system, mission.control.pid, mission.target.xi1, mission.target.xi2
    )


CONTROLLERS: dict[str, Callable[[Mission], Controller]] = {"adaptive": _adaptive, "pid": _pid}


def make_controller(name: str, mission: Mission) -> Controller:
    """The controller called ``name`` for ``mission``."""
    try:
        factory = CONTROLLERS[name]
    except KeyError:
        raise ControllerError(
            f"unknown controller {name!r}; choose one of {', '.join(CONTROLLERS)}"
        ) from None
    return factory(mission)
