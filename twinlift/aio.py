"""The event loop a TwinLift process runs on: uvloop when it is installed and asked for.

``TWINLIFT_EVENT_LOOP`` chooses: ``asyncio`` (the standard loop, the default) or
``uvloop``; uvloop asked for but not installed falls back to the standard loop with a
warning. (Measured with ``bench/bench_stack.py``: see issue 11's report for why the
standard loop stays the default.)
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
    want = os.environ.get(EVENT_LOOP_ENV, "asyncio").strip().lower() or "asyncio"
    if want != "uvloop":
        return "asyncio"
    try:
        import uvloop  # noqa: F401
    except ImportError:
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
