"""The one small interface every controller implements.

A controller is pure and deterministic: the same sequence of ``(t, state)``
gives the same outputs, with no I/O and no clock of its own, so the ground
station can select one by name and a flight log can be replayed through it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from groundstation.core.references import Hold, Reference
from groundstation.errors import ControllerError

__all__ = [
    "MAX_STEP_S",
    "ControlOutput",
    "Controller",
    "ReferenceFollower",
    "SystemState",
    "checked_array",
    "step_dt",
]

Vec = NDArray[np.float64]

#: Longest interval a controller integrates its state (estimates, integrators) over in one
#: step. After a stalled loop the next tick must not integrate over the whole stall.
MAX_STEP_S = 0.05


def checked_array(name: str, value: ArrayLike, shape: tuple[int, ...]) -> NDArray[np.float64]:
    """``value`` as a finite float array of ``shape``, or :class:`ControllerError` naming it."""
    a = np.asarray(value, dtype=float)
    if a.shape != shape:
        raise ControllerError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ControllerError(f"{name} must be finite")
    return a


def step_dt(t: float, t_prev: float | None) -> float:
    """Integration interval of a step at ``t``: 0 on the first, at most :data:`MAX_STEP_S`."""
    if t_prev is None:
        return 0.0
    dt = t - t_prev
    if not dt >= 0.0:
        raise ControllerError(f"time went backwards: t={t} after {t_prev}")
    return min(dt, MAX_STEP_S)


@dataclass(frozen=True)
class SystemState:
    """What a controller sees at one tick (world frame ENU, SI units).

    ``swing_angle``/``swing_rate`` are theta_s and its rate (rad, rad/s).
    """

    xi1: Vec
    xi2: Vec
    v1: Vec
    v2: Vec
    swing_angle: float
    swing_rate: float

    @classmethod
    def from_arrays(
        cls,
        xi1: ArrayLike,
        xi2: ArrayLike,
        v1: ArrayLike,
        v2: ArrayLike,
        swing_angle: float,
        swing_rate: float,
    ) -> SystemState:
        p1, p2, w1, w2 = (np.asarray(x, dtype=float).reshape(3) for x in (xi1, xi2, v1, v2))
        return cls(p1, p2, w1, w2, float(swing_angle), float(swing_rate))

    @property
    def q(self) -> Vec:
        """Generalised coordinates [xi1, xi2, theta_s]."""
        return np.concatenate([self.xi1, self.xi2, [self.swing_angle]])

    @property
    def qd(self) -> Vec:
        """Generalised velocities [v1, v2, theta_s rate]."""
        return np.concatenate([self.v1, self.v2, [self.swing_rate]])


@dataclass(frozen=True)
class ControlOutput:
    """Six thrust forces (two world-frame thrust vectors, N) and the internals to log."""

    thrust_vectors: Vec
    internals: dict[str, Any] = field(default_factory=dict)

    @property
    def u1(self) -> Vec:
        return self.thrust_vectors[:3]

    @property
    def u2(self) -> Vec:
        return self.thrust_vectors[3:]


@runtime_checkable
class Controller(Protocol):
    """State and time in, six thrust forces out, following a formation reference.

    ``t`` is the controller's own time (s, monotonic within a run; zero when a
    transport starts), the time base of the reference too.
    """

    name: str

    def reset(self) -> None:
        """Forget every internal state (estimates, integrators, last time); keep the reference."""

    def set_reference(self, reference: Reference) -> None:
        """Follow ``reference`` from now on (a :class:`~groundstation.core.references.Hold`
        for a fixed target); estimates and integrators are kept."""

    def step(self, t: float, state: SystemState) -> ControlOutput:
        """One control tick at time ``t``."""


class ReferenceFollower:
    """The reference bookkeeping every controller shares.

    ``set_target(xi1_d, xi2_d)`` is a :class:`~groundstation.core.references.Hold`.
    """

    reference: Reference

    def set_reference(self, reference: Reference) -> None:
        self.reference = reference
        self._reference_changed()

    def set_target(self, xi1_d: ArrayLike, xi2_d: ArrayLike) -> None:
        """Hold the formation ``(xi1_d, xi2_d)`` (waypoints, targets)."""
        self.set_reference(Hold(xi1_d, xi2_d))

    def _reference_changed(self) -> None:
        """Hook for controllers that precompute from the reference."""
