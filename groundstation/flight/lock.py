"""Ticks locked to the inputs, and each input predicted to the tick's time.

**Locking** (the mission's ``[control] lock``): a tick runs as soon as the locked
inputs have delivered a sample since the previous tick, or at its deadline if
something is late. The deadline grid stays the safety net (a late input is still
judged stale by its age); it is placed :func:`lock_slack` after the inputs' usual
arrival, so on time the tick follows the samples by the time it takes to wake.

=============  =================================================================
``lock``       the tick waits for
=============  =================================================================
``none``       nothing: the deadline grid alone, placed just after the inputs
``telemetry``  a position sample of both vehicles
``swing``      a swing sample
``all``        both vehicles and the swing sensor
=============  =================================================================

**Prediction** (``[control] predict``): the autopilots and the cargo IMU run on three
clocks, so not every input is fresh at the tick. Each one is carried forward from its
sample's time to the tick's: positions from the velocities, the swing angle from its
rate (:func:`predict_inputs`); how far is logged per tick (``/control/timing``
``prediction_s``). A stale input is not predicted (it is fed as the loop always fed it).
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

__all__ = ["LOCKS", "InputLock", "Prediction", "lock_slack", "predict_inputs"]

Vec = NDArray[np.float64]

#: The ``[control] lock`` choices and the inputs each waits for (0, 1: vehicles; 2: swing).
LOCKS: dict[str, tuple[int, ...]] = {
    "none": (),
    "telemetry": (0, 1),
    "swing": (2,),
    "all": (0, 1, 2),
}
#: A locked tick never runs earlier than this fraction of a period after the previous one.
MIN_SPACING = 0.25


def lock_slack(period: float) -> float:
    """How far the deadline grid sits after the inputs' usual arrival when locked, s."""
    return min(0.3 * period, 0.003)


class Arrivals(Protocol):
    """An input whose receive times the lock watches."""

    @property
    def arrivals(self) -> Sequence[float]: ...


class InputLock:
    """Decides when a tick's inputs are in, and wakes the waiting tick when they arrive.

    ``sources`` are the two vehicle links and the swing link; ``notify`` is what their
    receive paths call (from any thread) after storing a sample (see :meth:`notifier`).
    """

    def __init__(self, kind: str, sources: Sequence[Arrivals]) -> None:
        if kind not in LOCKS:
            raise ValueError(f"lock must be one of {', '.join(LOCKS)}, got {kind!r}")
        self.kind = kind
        self._watch = [sources[i] for i in LOCKS[kind]]
        self._waiter: asyncio.Future[None] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None

    @property
    def enabled(self) -> bool:
        """Whether any input is locked to."""
        return bool(self._watch)

    def fresh(self, since: float) -> bool:
        """Whether every locked input delivered a sample after ``since`` (monotonic s)."""
        for src in self._watch:
            a = src.arrivals
            if not a or a[-1] <= since:
                return False
        return True

    def notifier(self) -> Callable[[], None]:
        """The callback for the links' receive paths (any thread).

        It costs nothing while no tick waits; while one does, it schedules the wake-up
        on the event loop (a spurious one is harmless, a lost one ends at the deadline).
        """

        def notify() -> None:
            loop = self._loop
            if self._waiter is None or loop is None:
                return
            try:
                loop.call_soon_threadsafe(self._wake)
            except RuntimeError:  # the loop closed
                self._loop = None

        return notify

    def _wake(self) -> None:
        fut = self._waiter
        if fut is not None and not fut.done():
            fut.set_result(None)

    async def wait(self, since: float, deadline: float, now: Callable[[], float]) -> bool:
        """Until the locked inputs are fresh after ``since``, or ``deadline``; True if locked.

        ``deadline`` is on :func:`time.monotonic` (the event loop's clock).
        """
        loop = self._loop = asyncio.get_running_loop()
        while True:
            if self.fresh(since):
                return True
            if now() >= deadline:
                return False
            fut = self._waiter = loop.create_future()
            timer = loop.call_at(deadline, self._wake)
            try:
                # A sample stored between the check above and here: its notify sees no
                # waiter; the check after the wake-up (or the deadline) still finds it.
                if self.fresh(since):
                    return True
                await fut
            finally:
                self._waiter = None
                timer.cancel()


@dataclass(frozen=True)
class Prediction:
    """The inputs carried to the tick's time, and by how much (s; 0: not predicted)."""

    positions: tuple[Vec, Vec]
    swing_angle: float
    amounts: dict[str, float]


def predict_inputs(
    now: float,
    states: Sequence[tuple[Vec, Vec, float]],
    swing: tuple[float, float, float] | None,
    *,
    max_s: float,
    fresh: Sequence[bool],
) -> Prediction:
    """Positions from velocities and the swing angle from its rate, each to ``now``.

    ``states``: per vehicle (position, velocity, sample time); ``swing``: (angle, rate,
    sample time) or None; ``fresh``: per input (vehicle 1, vehicle 2, swing) whether it
    is fresh (stale inputs are not predicted). A prediction is at most ``max_s`` long.
    """
    positions = []
    amounts: dict[str, float] = {}
    for i, (pos, vel, t) in enumerate(states):
        dt = min(max(now - t, 0.0), max_s) if fresh[i] else 0.0
        amounts[f"telemetry{i + 1}"] = dt
        positions.append(pos + vel * dt if dt > 0.0 else pos)
    angle = math.nan
    if swing is not None:
        theta, rate, t = swing
        dt = min(max(now - t, 0.0), max_s) if fresh[2] else 0.0
        amounts["swing"] = dt
        angle = theta + rate * dt
    return Prediction((positions[0], positions[1]), angle, amounts)
