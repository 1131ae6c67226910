"""Table I and the transport metrics as terminal tables (rich) that fit 80 columns.

Vectors are printed without their leading zeros (``.08 .08 .07``, metres) so that a
row fits; ``-`` is a value the record does not reach (Table I's error window not
covered), ``never`` a time that never came. :func:`print_tables` writes to any
stream: with colours on a terminal, plain text into a pipe or a file, never wider
than 80 columns (or the terminal, if narrower).
"""

from __future__ import annotations

import math
import shutil
import sys
from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING, TextIO

from rich import box
from rich.console import Console
from rich.table import Table
from rich.text import Text

if TYPE_CHECKING:
    from groundstation.core.metrics import FlightMetrics, TableOne

__all__ = ["MAX_WIDTH", "table_one_table", "metrics_table", "console_for", "print_tables"]

MAX_WIDTH = 80


def _num(v: float | None, spec: str = ".2f") -> str:
    if v is None:
        return "never"
    if isinstance(v, float) and math.isnan(v):
        return "-"
    return format(v, spec)


def _vec(values: Iterable[float | None]) -> str:
    out = []
    for v in values:
        text = _num(v)
        if text.startswith("0."):
            text = text[1:]
        elif text.startswith("-0."):
            text = "-" + text[2:]
        out.append(text)
    return " ".join(out)


def _table(title: str) -> Table:
    return Table(
        title=title,
        box=box.SIMPLE_HEAD,
        pad_edge=False,
        padding=(0, 0, 0, 1),
        show_edge=False,
        title_justify="left",
        header_style="bold",
    )


def table_one_table(rows: Mapping[str, TableOne], title: str = "Table I") -> Table:
    """Table I, one row per label (``|θs|max``, mean, ``t_s``, ``ē`` per vehicle, final)."""
    t = _table(title)
    t.add_column("flight", overflow="fold", min_width=19)
    for name in ("θmax°", "θmean°", "t_s s"):
        t.add_column(name, justify="right", no_wrap=True)
    for name in ("ē ξ1 m", "ē ξ2 m", "final"):
        t.add_column(name, justify="right", no_wrap=True)
    for label, r in rows.items():
        t.add_row(
            Text(label),
            _num(r.theta_max_deg),
            _num(r.theta_mean_deg),
            _num(r.t_s),
            _vec(r.e_xi1),
            _vec(r.e_xi2),
            _vec(r.final_error_m),
        )
    t.caption = "m; ē: mean |error| x y z over 6-17 s; final: distance; -: not covered"
    t.caption_justify = "left"
    return t


def metrics_table(rows: Mapping[str, FlightMetrics], title: str = "transport metrics") -> Table:
    """:class:`~groundstation.core.metrics.FlightMetrics`, one row per label."""
    t = _table(title)
    t.add_column("flight", overflow="fold", min_width=19)
    heads = ("arrive s", ">5° s", "RMS m", "Tmin N", "tilt°", "thrust", "effort")
    for name in heads:
        t.add_column(name, justify="right", no_wrap=True)
    for label, m in rows.items():
        t.add_row(
            Text(label),
            _num(m.arrival_s),
            _num(m.time_above_5_deg_s),
            _vec(m.rms_tracking_m),
            _num(m.min_tension_n),
            _num(m.peak_tilt_deg, ".1f"),
            _num(m.peak_thrust),
            _num(m.control_effort_n),
        )
    return t


def console_for(stream: TextIO | None = None) -> Console:
    """A console on ``stream`` (stdout) no wider than 80 columns or the terminal."""
    stream = stream or sys.stdout
    width = min(MAX_WIDTH, shutil.get_terminal_size((MAX_WIDTH, 24)).columns)
    return Console(file=stream, width=width, highlight=False, soft_wrap=False)


def print_tables(*tables: Table, stream: TextIO | None = None) -> None:
    """Print ``tables`` to ``stream`` (see the module docstring)."""
    console = console_for(stream)
    for i, table in enumerate(tables):
        if i:
            console.print()
        console.print(table)
