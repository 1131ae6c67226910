"""Controllers behind one interface, selected by name.

``make_controller("adaptive" | "pid", mission)`` builds a controller with what
the mission says the controller believes (``[system]``), its gains
(``[control]``) and its target. Any object with those three attributes will do
(:class:`ControllerInputs`): the core does not depend on how missions are read.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

from numpy.typing import ArrayLike

from groundstation.core.controllers.adaptive import AdaptiveController, AdaptiveGains
from groundstation.core.controllers.base import (
    Controller,
    ControlOutput,
    ReferenceFollower,
    SystemState,
)
from groundstation.core.controllers.pid import PidController, PidGains
from groundstation.core.model import ModelParams
from groundstation.errors import ControllerError

__all__ = [
    "CONTROLLERS",
    "AdaptiveController",
    "AdaptiveGains",
    "ControlOutput",
    "Controller",
    "ControllerInputs",
    "PidController",
    "PidGains",
    "ReferenceFollower",
    "SystemState",
    "make_controller",
]


class _Gains(Protocol):
    @property
    def adaptive(self) -> AdaptiveGains: ...

    @property
    def pid(self) -> PidGains: ...


class _Formation(Protocol):
    @property
    def xi1(self) -> ArrayLike: ...

    @property
    def xi2(self) -> ArrayLike: ...


class ControllerInputs(Protocol):
    """What a controller is built from (a :class:`groundstation.missions.Mission` is one)."""

    @property
    def system(self) -> ModelParams: ...

    @property
    def control(self) -> _Gains: ...

    @property
    def target(self) -> _Formation: ...


def _adaptive(m: ControllerInputs) -> Controller:
    return AdaptiveController(m.system, m.control.adaptive, m.target.xi1, m.target.xi2)


def _pid(m: ControllerInputs) -> Controller:
    return PidController(m.system, m.control.pid, m.target.xi1, m.target.xi2)


CONTROLLERS: dict[str, Callable[[ControllerInputs], Controller]] = {
    "adaptive": _adaptive,
    "pid": _pid,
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
