"""The one small interface of a reference, and the paper's step (:class:`Hold`).

A reference gives, at controller time ``t`` (s), the desired positions of both
quadrotors and their first four derivatives (world frame ENU, SI units)::

    sample = reference.sample(t)
    sample.xi_d, sample.v_d, sample.a_d, sample.j_d, sample.s_d   # each [x1 .. z2]

Controllers track ``e = xi - xi_d(t)``, ``e' = xi' - v_d(t)``; a controller that
feeds the reference's acceleration forward reads ``a_d``, and one that plans the swing
the acceleration implies reads its derivatives, jerk ``j_d`` and snap ``s_d``.
:class:`Hold` is the paper's behaviour: a constant formation (a step, when it changes).
References are pure: the same ``t`` gives the same sample.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from groundstation.errors import ControllerError

__all__ = ["Hold", "Reference", "ReferenceError", "ReferenceSample", "formation"]

Vec = NDArray[np.float64]

_ZERO6 = np.zeros(6)
_ZERO6.setflags(write=False)


class ReferenceError(ControllerError):
    """A reference that cannot be built or breaks a limit (naming the time or waypoint)."""


class ReferenceSample(NamedTuple):
    """The formation reference at one time (ENU; each a 6-vector ``[xi1, xi2]``).

    A named tuple rather than a frozen dataclass: it is built at every control tick, and
    a tuple is built several times faster.
    """

    xi_d: Vec
    v_d: Vec = _ZERO6
    a_d: Vec = _ZERO6
    #: third derivative (jerk), m/s^3; zero for a hold
    j_d: Vec = _ZERO6
    #: fourth derivative (snap), m/s^4; zero for a hold
    s_d: Vec = _ZERO6

    @property
    def xi1_d(self) -> Vec:
        return self.xi_d[:3]

    @property
    def xi2_d(self) -> Vec:
        return self.xi_d[3:]


@runtime_checkable
class Reference(Protocol):
    """A formation reference ``t -> (xi_d, v_d, a_d, j_d, s_d)``.

    ``end_time`` is the time (s) from which the reference stays constant: the
    formation it ends in is ``sample(end_time).xi_d``; ``0`` for a constant one.
    Before ``t = 0`` a reference holds its first formation.
    """

    @property
    def end_time(self) -> float: ...

    def sample(self, t: float) -> ReferenceSample: ...


def formation(xi1: ArrayLike, xi2: ArrayLike) -> Vec:
    """``[xi1, xi2]`` as one finite 6-vector (ControllerError naming the bad one)."""
    out = np.empty(6)
    for name, v, sl in (("xi1_d", xi1, slice(0, 3)), ("xi2_d", xi2, slice(3, 6))):
        a = np.asarray(v, dtype=float)
        if a.shape != (3,) or not np.all(np.isfinite(a)):
            raise ControllerError(f"{name} must be 3 finite numbers, got {v!r}")
        out[sl] = a
    return out


@dataclass(frozen=True, init=False)
class Hold:
    """A constant formation: the paper's step to a target."""

    xi_d: Vec

    def __init__(self, xi1: ArrayLike, xi2: ArrayLike) -> None:
        xi_d = formation(xi1, xi2)
        xi_d.setflags(write=False)
        object.__setattr__(self, "xi_d", xi_d)
        object.__setattr__(self, "_sample", ReferenceSample(xi_d))

    @property
    def end_time(self) -> float:
        return 0.0

    def sample(self, t: float) -> ReferenceSample:
        return self._sample  # type: ignore[attr-defined,no-any-return]
