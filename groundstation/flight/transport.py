"""The transport's reference: planned and checked before arming, and again where it starts.

:class:`TransportPlan` plans the mission's ``[reference]`` (or the kind ``--reference``
names) with :func:`groundstation.missions.mission_reference`, checked against the limits
(tilt, thrust, taut cables, reachable formations, speed, acceleration, swing) and the
flight's ``[limits]`` geofence:

* in preflight, from the mission's ``[start]``: a reference that breaks a limit is
  refused before anything is armed (:class:`~groundstation.errors.MissionError`, naming
  the time or the waypoint);
* at the transport's start, from the formation the vehicles are measured at, so the
  reference starts exactly where they are (:meth:`TransportPlan.prepare`, run off the
  control loop: planning and the controller's gain designs take up to a few seconds),
  with a fresh controller already following it, which the loop swaps in.

What was flown goes into the log (:meth:`TransportPlan.describe`: kind, parameters,
start, geofence, peaks), so ``groundstation replay`` can plan the same reference again
and re-run a controller through it; with it the whole path sampled
(:meth:`TransportPlan.sampled_path`), which the 3D scene draws from the transport's start.

Under ``kind = "step"`` the older ``[[target.waypoints]]`` are flown as holds, each until
reached (:attr:`TransportPlan.holds`); the other kinds fly the planned reference alone.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import copy
import dataclasses
import multiprocessing
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from groundstation.core.controllers import Controller, make_controller
from groundstation.core.references import Hold, PiecewisePolynomial, PlannedReference
from groundstation.flight.config import FlightConfig
from groundstation.missions import Mission, mission_reference
from groundstation.missions.reference import mission_spec

__all__ = ["PreparedTransport", "ReferencePlanner", "TransportPlan"]

Vec = NDArray[np.float64]
Corner = tuple[float, float, float]

#: The sampled path of :meth:`TransportPlan.sampled_path`: this often (Hz), at most this
#: many points (a 40 s move at 10 Hz), rounded to 0.1 mm (it is drawn, never flown).
PATH_RATE_HZ = 10.0
PATH_MAX_POINTS = 400
_PATH_DECIMALS = 4


@dataclass(frozen=True)
class PreparedTransport:
    """The transport's reference, and a fresh controller already set to follow it."""

    reference: PlannedReference
    controller: Controller | None


@dataclass(frozen=True)
class TransportPlan:
    """How one flight plans its transport (module docstring).

    Attributes
    ----------
    mission
        The mission (its ``[reference]``, ``[start]``, ``[target]``).
    kind
        The reference kind to fly; ``None``: the mission's ``reference.kind``.
    geofence
        ``(min, max)`` corners (ENU, m) of the flight's ``[limits]``, or ``None``.
    controller
        The controller that will fly it: :meth:`prepare` builds a fresh one set to the
        reference (its designs made off the loop).
    """

    mission: Mission
    kind: str | None = None
    geofence: tuple[Corner, Corner] | None = None
    controller: str | None = None

    @classmethod
    def for_flight(
        cls,
        mission: Mission,
        config: FlightConfig,
        kind: str | None = None,
        controller: str | None = None,
    ) -> TransportPlan:
        """The plan of a flight of ``mission`` with the flight tables ``config``."""
        lim = config.limits
        lo, hi = lim.geofence_min, lim.geofence_max
        fence = (
            (float(lo[0]), float(lo[1]), float(lo[2])),
            (float(hi[0]), float(hi[1]), float(hi[2])),
        )
        return cls(mission, kind, fence, controller)

    @property
    def kind_name(self) -> str:
        """The kind flown (the mission's unless overridden)."""
        return self.mission.reference.spec.kind if self.kind is None else self.kind

    @property
    def holds(self) -> tuple[tuple[Vec, Vec], ...]:
        """The ``[[target.waypoints]]`` flown as holds before the target (``step`` only)."""
        return self.mission.target.waypoints if self.kind_name == "step" else ()

    def plan(self, start: ArrayLike | None = None) -> PlannedReference:
        """The checked reference from ``start`` (6; ``None``: the mission's start formation).

        Raises
        ------
        MissionError
            When it cannot be planned or breaks a limit (naming the time or waypoint).
        """
        return mission_reference(self.mission, self.kind, start=start, geofence=self.geofence)

    def prepare(self, start: ArrayLike) -> PreparedTransport:
        """:meth:`plan` from ``start``, and a fresh controller set to follow it.

        Slow (planning, and a Riccati solve per formation for ``antiswing``): call it in a
        worker thread. Under ``step`` the holds the sequencer will give that controller
        are designed too (on a copy, which lands them in the shared cache).
        """
        planned = self.plan(start)
        if self.controller is None:
            return PreparedTransport(planned, None)
        fresh = make_controller(self.controller, self.mission)
        fresh.set_reference(planned)
        if self.holds:  # the sequencer flies them, then holds the target
            spare = copy.deepcopy(fresh)
            for xi1, xi2 in self.holds:
                spare.set_reference(Hold(xi1, xi2))
            spare.set_reference(Hold(self.mission.target.xi1, self.mission.target.xi2))
        return PreparedTransport(planned, fresh)

    def holding(self, xi: ArrayLike) -> Controller | None:
        """A fresh controller holding the formation ``xi`` (6), its designs made; ``None``
        without a controller. Slow for ``antiswing`` (a Riccati solve): off the loop."""
        if self.controller is None:
            return None
        x = np.asarray(xi, dtype=float).reshape(6)
        fresh = make_controller(self.controller, self.mission)
        fresh.set_reference(Hold(x[:3], x[3:]))
        return fresh

    def describe(self, planned: PlannedReference, start: ArrayLike) -> dict[str, Any]:
        """What the log keeps of a planned reference: enough to plan it again exactly."""
        spec = mission_spec(self.mission, self.kind)
        report = planned.report
        return {
            "kind": planned.kind,
            "description": planned.description,
            "start": _floats(start),
            "geofence": None if self.geofence is None else [list(c) for c in self.geofence],
            "duration_s": planned.end_time,
            "parameters": _plain(dataclasses.asdict(spec)),
            "report": None if report is None else dataclasses.asdict(report),
            "holds": [[_floats(a), _floats(b)] for a, b in self.holds],
            "path": self.sampled_path(planned, start),
        }

    def sampled_path(self, planned: PlannedReference, start: ArrayLike) -> list[list[float]]:
        """The formations the transport passes through, in order (6-vectors ``[xi1, xi2]``,
        ENU, m): ``start``, then the reference sampled at :data:`PATH_RATE_HZ` to its end;
        under ``step``, ``start``, each hold, the target (straight segments between).

        Cheap (one vectorised evaluation): it runs on the control loop, at the transport's
        start, inside :meth:`describe`.
        """
        path = planned.path
        points = [np.asarray(start, dtype=float).reshape(6)]
        if isinstance(path, PiecewisePolynomial) and path.end_time > path.start_time:
            span = path.end_time - path.start_time
            n = min(PATH_MAX_POINTS, max(2, int(np.ceil(span * PATH_RATE_HZ)) + 1))
            t = np.linspace(path.start_time, path.end_time, n)
            points.extend(path.sample_many(t)[:, 0, :])
        else:
            points.extend(np.concatenate([a, b]) for a, b in self.holds)
            points.append(np.asarray(path.sample(0.0).xi_d, dtype=float))
        xs = np.round(np.vstack(points), _PATH_DECIMALS)
        # A hold or a pause repeats a point: draw it once.
        moved = np.concatenate([[True], np.any(np.diff(xs, axis=0) != 0.0, axis=1)])
        rounded: list[list[float]] = xs[moved].tolist()
        return rounded


def _floats(x: ArrayLike) -> list[float]:
    return [float(v) for v in np.asarray(x, dtype=float).ravel()]


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, Sequence) and not isinstance(value, str):
        return [_plain(v) for v in value]
    return value


def _prepare(plan: TransportPlan, start: Vec) -> PreparedTransport:
    return plan.prepare(start)


def _holding(plan: TransportPlan, xi: Vec) -> Controller | None:
    return plan.holding(xi)


def _warm() -> int:
    # The planner's process imports everything planning needs before the flight needs it.
    return 0


class ReferencePlanner:
    """Runs :meth:`TransportPlan.prepare` (and :meth:`~TransportPlan.holding`) away from
    the control loop's interpreter.

    Planning and the controller's designs take 0.05-0.5 s of CPU in Python and numpy. In a
    thread of the flight app they hold the interpreter's lock against the event loop, and
    on a loaded machine the swing link's samples queue up until they are stale (measured:
    0.4 s of ticks 28 ms apart and swing samples 0.2 s old, a hover by the stale-swing
    policy). With ``processes`` the work runs in one worker process of its own (spawned,
    warmed while the vehicles are still on the ground by :meth:`start`), and the prepared
    controller comes back pickled with its gains. A ``step`` with waypoints, whose holds'
    designs land in this process's design cache, and a worker that cannot start or breaks
    plan in a thread, as without ``processes``.
    """

    def __init__(self, *, processes: bool = True) -> None:
        self.processes = processes
        self._pool: concurrent.futures.ProcessPoolExecutor | None = None
        #: Why the last plan ran in a thread although processes were asked for, if it did.
        self.fallback: str | None = None

    def start(self) -> None:
        """Spawn and warm the worker process (no-op without ``processes``)."""
        if not self.processes or self._pool is not None:
            return
        try:
            ctx = multiprocessing.get_context("spawn")
            self._pool = concurrent.futures.ProcessPoolExecutor(1, mp_context=ctx)
            self._pool.submit(_warm)
        except (OSError, RuntimeError) as e:
            self.fallback = f"no planner process ({e}): planning in a thread"
            self._pool = None

    async def prepare(self, plan: TransportPlan, start: Vec) -> PreparedTransport:
        """``plan.prepare(start)`` in the worker process (or a thread, class docstring)."""
        if self.processes and self._pool is None and self.fallback is None:
            self.start()
        pool = self._pool
        if pool is None or plan.holds:
            return await asyncio.to_thread(plan.prepare, start)
        try:
            return await asyncio.get_running_loop().run_in_executor(pool, _prepare, plan, start)
        except concurrent.futures.process.BrokenProcessPool as e:
            self.fallback = f"planner process died ({e}): planning in a thread"
            self._pool = None
            return await asyncio.to_thread(plan.prepare, start)

    async def holding(self, plan: TransportPlan, xi: Vec) -> Controller | None:
        """``plan.holding(xi)`` in the worker process (or a thread): the controller the
        control loop starts with, designed before the loop runs."""
        pool = self._pool
        if pool is None:
            return await asyncio.to_thread(plan.holding, xi)
        try:
            return await asyncio.get_running_loop().run_in_executor(pool, _holding, plan, xi)
        except concurrent.futures.process.BrokenProcessPool as e:
            self.fallback = f"planner process died ({e}): planning in a thread"
            self._pool = None
            return await asyncio.to_thread(plan.holding, xi)

    def close(self) -> None:
        """Stop the worker process (a plan still running is dropped)."""
        pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)
