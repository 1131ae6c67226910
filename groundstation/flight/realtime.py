"""The ground station's process for the length of a flight: scheduling and thread switching.

Both are context managers that restore what they changed.
"""

from __future__ import annotations

import contextlib
import gc
import os
import sys
from collections.abc import Iterator

__all__ = ["GIL_SWITCH_INTERVAL_S", "realtime_priority", "short_gil_switch"]

#: Thread switch interval during a flight (Python's default is 5 ms).
GIL_SWITCH_INTERVAL_S = 0.0005


@contextlib.contextmanager
def short_gil_switch(interval_s: float = GIL_SWITCH_INTERVAL_S) -> Iterator[None]:
    """Shorten the interpreter's thread switch interval for the flight (restored after).

    A control tick that wakes while another Python thread (the recorder's writer,
    MAVSDK's callbacks) holds the GIL waits up to the switch interval for it: 5 ms
    by default, half a 100 Hz period. A workaround until the recorder runs in a
    process of its own.
    """
    old = sys.getswitchinterval()
    sys.setswitchinterval(interval_s)
    try:
        yield
    finally:
        sys.setswitchinterval(old)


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
