"""The event loop a TwinLift process runs on: uvloop when it is installed, else the standard one.

``TWINLIFT_EVENT_LOOP`` chooses: ``auto`` (the default: uvloop if it is installed, the
``fast`` extra brings it), ``uvloop`` (the same, with a warning when it is missing) or
``asyncio`` (the standard loop). Measured with ``bench/bench_stack.py`` at 100 Hz
(issue 11): uvloop costs the flight app about 10 % and the routers about 15 % less CPU
per tick than the standard loop.
"""

from __future__ import annotations

import asyncio
import os
import sys
from collections.abc import Coroutine
from typing import Any, TypeVar

__all__ = ["EVENT_LOOP_ENV", "event_loop_kind", "run"]

T = TypeVar("T")
EVENT_LOOP_ENV = "TWINLIFT_EVENT_LOOP"


def event_loop_kind() -> str:
    """``uvloop`` or ``asyncio``: what :func:`run` will use here."""
    want = os.environ.get(EVENT_LOOP_ENV, "auto").strip().lower() or "auto"
    if want not in ("uvloop", "auto"):
        return "asyncio"
    try:
        import uvloop  # noqa: F401
    except ImportError:
        if want == "uvloop":
            print(
                f"twinlift: {EVENT_LOOP_ENV}=uvloop but uvloop is not installed; "
                "running on the standard event loop",
                file=sys.stderr,
            )
        return "asyncio"
    return "uvloop"


def run(main: Coroutine[Any, Any, T]) -> T:
    """``asyncio.run(main)`` on the loop :func:`event_loop_kind` names."""
    if event_loop_kind() == "uvloop":
        import uvloop

        with asyncio.Runner(loop_factory=uvloop.new_event_loop) as runner:
            return runner.run(main)
    return asyncio.run(main)
