"""Controllers behind one interface, selected by name.

``make_controller("adaptive" | "pid" | "antiswing", mission)`` builds a controller with what
the mission says the controller believes (``[system]``), its gains
(``[control]``) and its target. Any object with those three attributes will do
(:class:`ControllerInputs`): the core does not depend on how missions are read.
:func:`controller_names` reads the command lines' ``--controller`` lists
(``pid,antiswing``; ``both`` is the paper's two, ``all`` every controller).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

from numpy.typing import ArrayLike

from groundstation.core.controllers.adaptive import AdaptiveController, AdaptiveGains
from groundstation.core.controllers.antiswing import AntiSwingController, AntiSwingSettings
from groundstation.core.controllers.base import (
    Controller,
    ControlOutput,
    ReferenceFollower,
    SystemState,
)
from groundstation.core.controllers.pid import PidController, PidGains
from groundstation.core.model import ModelParams
from groundstation.core.setpoint import SetpointLimits, ThrustModel
from groundstation.errors import ControllerError

__all__ = [
    "CONTROLLERS",
    "GROUPS",
    "AdaptiveController",
    "AdaptiveGains",
    "AntiSwingController",
    "AntiSwingSettings",
    "ControlOutput",
    "Controller",
    "ControllerInputs",
    "PidController",
    "PidGains",
    "ReferenceFollower",
    "SystemState",
    "controller_names",
    "make_controller",
]


class _Gains(Protocol):
    @property
    def adaptive(self) -> AdaptiveGains: ...

    @property
    def pid(self) -> PidGains: ...

    @property
    def antiswing(self) -> AntiSwingSettings: ...

    @property
    def rate_hz(self) -> float: ...


class _Formation(Protocol):
    @property
    def xi1(self) -> ArrayLike: ...

    @property
    def xi2(self) -> ArrayLike: ...


class _Setpoint(Protocol):
    @property
    def limits(self) -> SetpointLimits: ...

    @property
    def thrust_models(self) -> tuple[ThrustModel, ThrustModel]: ...


class ControllerInputs(Protocol):
    """What a controller is built from (a :class:`groundstation.missions.Mission` is one)."""

    @property
    def system(self) -> ModelParams: ...

    @property
    def control(self) -> _Gains: ...

    @property
    def target(self) -> _Formation: ...

    @property
    def setpoint(self) -> _Setpoint: ...


def _adaptive(m: ControllerInputs) -> Controller:
    return AdaptiveController(m.system, m.control.adaptive, m.target.xi1, m.target.xi2)


def _pid(m: ControllerInputs) -> Controller:
    return PidController(m.system, m.control.pid, m.target.xi1, m.target.xi2)


def _antiswing(m: ControllerInputs) -> Controller:
    limits = m.setpoint.limits
    ranges = tuple(
        (tm.thrust(limits.thrust_min), tm.thrust(limits.thrust_max))
        for tm in m.setpoint.thrust_models
    )
    return AntiSwingController(
        m.system,
        m.control.antiswing,
        m.target.xi1,
        m.target.xi2,
        rate_hz=m.control.rate_hz,
        max_tilt_deg=limits.max_tilt_deg,
        thrust_range_n=(ranges[0], ranges[1]),
    )


CONTROLLERS: dict[str, Callable[[ControllerInputs], Controller]] = {
    "adaptive": _adaptive,
    "pid": _pid,
    "antiswing": _antiswing,
}


def make_controller(name: str, mission: ControllerInputs) -> Controller:
    """The controller called ``name`` for ``mission``."""
    try:
        factory = CONTROLLERS[name]
    except KeyError:
        raise ControllerError(
            f"unknown controller {name!r}; choose one of {', '.join(CONTROLLERS)}"
        ) from None
    return factory(mission)


#: ``--controller`` shorthands: the paper's two, and every controller.
GROUPS: dict[str, tuple[str, ...]] = {"both": ("adaptive", "pid"), "all": tuple(CONTROLLERS)}


def controller_names(value: str) -> list[str]:
    """``adaptive``, ``pid,antiswing``, ``both`` (adaptive and pid), ``all``: the names, in order.

    Raises
    ------
    ControllerError
        For an unknown name or an empty list.
    """
    names: list[str] = []
    for part in value.split(","):
        part = part.strip()
        for name in GROUPS.get(part, (part,)):
            if name not in CONTROLLERS:
                known = ", ".join([*CONTROLLERS, *GROUPS])
                raise ControllerError(f"unknown controller {name!r} (choose from {known})")
            if name not in names:
                names.append(name)
    if not names:
        raise ControllerError("no controller given")
    return names
