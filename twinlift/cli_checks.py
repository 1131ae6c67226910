"""Checks of a user's command-line values, made before a run starts (no tracebacks).

``duration_arg`` is an ``argparse`` type for a finite, positive duration with an upper
bound; :func:`writable_dir_problem` and :func:`writable_file_problem` say in words why
a log directory or an output file cannot be written (or None), so a command refuses
before it flies or runs for an hour, not after.
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

__all__ = ["MAX_DURATION_S", "duration_arg", "writable_dir_problem", "writable_file_problem"]

#: The longest run a duration option accepts (a mission's own ``duration_s`` limit).
MAX_DURATION_S = 3600.0


def duration_arg(hi: float = MAX_DURATION_S) -> Callable[[str], float]:
    """An ``argparse`` type: seconds, finite, > 0 and at most ``hi``."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number of seconds: {text!r}") from None
        if not math.isfinite(value) or not 0.0 < value <= hi:
            raise argparse.ArgumentTypeError(
                f"must be a number of seconds in (0, {hi:g}], got {text!r}"
            )
        return value

    return parse


def _reason(e: OSError) -> str:
    return e.strerror or str(e)


def writable_dir_problem(path: str | os.PathLike[str]) -> str | None:
    """Why directory ``path`` cannot hold new files (created if missing), or None."""
    p = Path(path).expanduser()
    try:
        p.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        return f"{p}: exists and is not a directory"
    except OSError as e:
        return f"{p}: cannot create the directory: {_reason(e)}"
    if not p.is_dir():
        return f"{p}: not a directory"
    try:
        with tempfile.NamedTemporaryFile(dir=p, prefix=".twinlift-write-check-"):
            pass
    except OSError as e:
        return f"{p}: cannot write there: {_reason(e)}"
    return None


def writable_file_problem(path: str | os.PathLike[str]) -> str | None:
    """Why file ``path`` cannot be written (its directory must exist), or None.

    Nothing is left behind: an existing file is only opened for appending.
    """
    p = Path(path).expanduser()
    if p.is_dir():
        return f"{p}: is a directory"
    parent = p.parent
    if not parent.is_dir():
        return f"{p}: directory {parent} does not exist"
    if p.exists():
        try:
            with p.open("a"):
                pass
        except OSError as e:
            return f"{p}: cannot write: {_reason(e)}"
        return None
    try:
        with tempfile.NamedTemporaryFile(dir=parent, prefix=".twinlift-write-check-"):
            pass
    except OSError as e:
        return f"{p}: cannot write in {parent}: {_reason(e)}"
    return None
