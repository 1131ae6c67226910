"""The ground station's process for the length of a flight: its scheduling.

A context manager that restores what it changed. (The thread switch interval is
left at Python's default: the flight log's writer runs in a process of its own,
:mod:`groundstation.flightlog.recorder_process`, so no writer thread holds the
interpreter lock when a tick wakes.)
"""

from __future__ import annotations

import contextlib
import gc
import os
from collections.abc import Iterator

__all__ = ["realtime_priority"]


@contextlib.contextmanager
def realtime_priority(priority: int) -> Iterator[str]:
    """Run this thread (and the threads it starts, e.g. MAVSDK's) SCHED_FIFO at ``priority``.

    Yields a note for the log ("" when off). Without the privilege it says so and
    the flight runs at normal priority. The previous policy is restored on exit.
    """
    if priority <= 0 or not hasattr(os, "sched_setscheduler"):
        yield ""
        return
    old_policy, old_param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as e:
        yield f"realtime priority {priority} refused ({e}); flying at normal priority"
        return
    # Objects alive now are never garbage: keep the collector from walking them mid-flight.
    gc.freeze()
    try:
        yield f"ground station runs SCHED_FIFO priority {priority}"
    finally:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, old_policy, old_param)
        gc.unfreeze()
