"""Live terminal view of a flight: phase, progress, position errors, theta_s, modes, loop health.

:func:`snapshot` (the flight's state in, a :class:`ViewSnapshot` out),
:func:`render` (a snapshot in, plain lines out) and :func:`panel` (a snapshot in,
a fixed-size rich panel out, at most 80 columns wide) are pure; :class:`LiveView`
shows a fresh snapshot a few times a second: on a terminal as the panel, redrawn
in place (rich), otherwise (a pipe, a log file, CI) as one plain line every two
seconds.
"""

from __future__ import annotations

import asyncio
import math
import os
import shutil
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TextIO

import numpy as np
from numpy.typing import NDArray
from rich import box
from rich.console import Console
from rich.live import Live
from rich.panel import Panel
from rich.progress_bar import ProgressBar
from rich.table import Table
from rich.text import Text

from groundstation.flight.loop import LoopStats, TickResult

__all__ = ["ViewSnapshot", "snapshot", "render", "panel", "LiveView", "PANEL_WIDTH"]


@dataclass
class ViewSnapshot:
    """What the view shows."""

    mission: str = ""
    controller: str = ""
    phase: str = "idle"
    t: float = 0.0
    e_xi1: NDArray[np.float64] | None = None
    e_xi2: NDArray[np.float64] | None = None
    swing_angle: float = math.nan
    ticks: int = 0
    missed_deadlines: int = 0
    stale: dict[str, int] = field(default_factory=dict)
    saturations: int = 0
    latency_s: float = math.nan
    ages: dict[str, float] = field(default_factory=dict)
    modes: tuple[str, str] = ("?", "?")
    note: str = ""
    #: The links line: signing, each hop's loss, RTT, rejections, the swing link.
    links: str = ""
    #: The latest STATUSTEXT of each vehicle's components.
    texts: list[str] = field(default_factory=list)
    #: The transport's planned duration (the progress bar's end), if known.
    duration_s: float | None = None


def snapshot(
    *,
    mission: str,
    controller: str,
    phase: str,
    stats: LoopStats | None = None,
    last: TickResult | None = None,
    target: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
    transport_t0: float | None = None,
    modes: Sequence[str] = ("?", "?"),
    now: float | None = None,
    links: str = "",
    texts: Sequence[str] = (),
    duration_s: float | None = None,
) -> ViewSnapshot:
    """What the view shows of a flight.

    Parameters
    ----------
    stats, last, target
        The control loop's counters, latest tick and target (None before it runs).
    transport_t0
        Monotonic time the transport started (the view's ``t`` counts from it).
    modes
        Both vehicles' flight modes.
    links, texts
        The links line (:meth:`LinkMonitor.summary`) and the vehicles' latest STATUSTEXTs.
    now
        Monotonic time of the snapshot (default: now).
    """
    s = ViewSnapshot(mission=mission, controller=controller, phase=phase)
    if stats is not None:
        s.ticks = stats.ticks
        s.missed_deadlines = stats.missed_deadlines
        s.stale = dict(stats.stale)
        s.saturations = stats.saturations
        s.latency_s = stats.last_latency_s
        s.ages = dict(stats.last_ages)
    if transport_t0 is not None:
        s.t = (time.monotonic() if now is None else now) - transport_t0
    if last is not None and last.state is not None and target is not None:
        s.e_xi1 = last.state.xi1 - target[0]
        s.e_xi2 = last.state.xi2 - target[1]
        s.swing_angle = last.state.swing_angle
    s.modes = (modes[0], modes[1])
    s.links = links
    s.texts = list(texts)
    s.duration_s = duration_s
    return s


def _err(e: NDArray[np.float64] | None) -> str:
    if e is None:
        return "   --  "
    return f"{float(np.linalg.norm(e)):6.3f}m"


def _ms(x: float) -> str:
    return "  -- " if not math.isfinite(x) else f"{x * 1e3:5.1f}"


def render(s: ViewSnapshot) -> list[str]:
    """The text lines describing ``s``: the flight, the loop, the links (and texts)."""
    stale = " ".join(f"{k}:{v}" for k, v in s.stale.items() if v)
    ages = " ".join(
        f"{k[0]}{k[-1]}={_ms(v)}" for k, v in s.ages.items() if k.startswith(("tel", "sw"))
    )
    theta = (
        "  --  " if not math.isfinite(s.swing_angle) else f"{math.degrees(s.swing_angle):+6.2f}°"
    )
    line1 = (
        f"[{s.mission}/{s.controller}] {s.phase:<10} t={s.t:6.2f}s {100 * _progress(s):3.0f}% "
        f"|e1|={_err(s.e_xi1)} |e2|={_err(s.e_xi2)} θs={theta} modes={s.modes[0]}/{s.modes[1]}"
    )
    line2 = (
        f"  loop: ticks={s.ticks} missed={s.missed_deadlines} sat={s.saturations} "
        f"latency={_ms(s.latency_s)}ms ages(ms) {ages}"
        + (f" stale {stale}" if stale else "")
        + (f"  {s.note}" if s.note else "")
    )
    lines = [line1, line2]
    if s.links:
        lines.append(f"  links: {s.links}")
    if s.texts:
        lines.append("  said: " + " | ".join(t[:70] for t in s.texts))
    return lines


#: The panel's width: it fits an 80-column terminal.
PANEL_WIDTH = 80
#: Its height (rows inside the border): fixed, so that it redraws in place.
PANEL_ROWS = 7
_LATE_PHASES = ("hover", "land", "disarm", "hold", "hover_hold")


def _progress(s: ViewSnapshot) -> float:
    """Fraction of the transport flown (0 before it, 1 after it)."""
    if s.phase in _LATE_PHASES:
        return 1.0
    if s.phase != "transport" or not s.duration_s or s.duration_s <= 0:
        return 0.0
    return max(0.0, min(1.0, s.t / s.duration_s))


def panel(s: ViewSnapshot, width: int = PANEL_WIDTH) -> Panel:
    """The view as a rich panel of :data:`PANEL_ROWS` rows, ``width`` columns at most."""
    inner = max(20, min(width, PANEL_WIDTH) - 4)
    grid = Table.grid(padding=(0, 1), expand=True)
    grid.add_column(style="bold", width=6, no_wrap=True)
    grid.add_column(ratio=1, no_wrap=True, overflow="ellipsis")
    frac = _progress(s)
    bar_width = max(10, inner - 40)
    bar = Table.grid(padding=(0, 1))
    bar.add_row(
        Text(f"{s.phase:<10.10}", style="bold cyan"),
        Text(f"t {s.t:6.2f} s"),
        ProgressBar(total=1.0, completed=frac, width=bar_width),
        Text(f"{100 * frac:3.0f} %" + (f" of {s.duration_s:g} s" if s.duration_s else "")),
    )
    grid.add_row("phase", bar)

    def err(e: NDArray[np.float64] | None) -> Text:
        if e is None:
            return Text("   --  ", style="dim")
        n = float(np.linalg.norm(e))
        return Text(f"{n:6.3f} m", style="red" if n > 0.1 else "green")

    theta = s.swing_angle
    th = (
        Text("  --  ", style="dim")
        if not math.isfinite(theta)
        else Text(
            f"{math.degrees(theta):+6.2f}°",
            style="red" if abs(theta) > math.radians(5) else "green",
        )
    )
    grid.add_row(
        "error", Text.assemble("|e1| ", err(s.e_xi1), "   |e2| ", err(s.e_xi2), "   θs ", th)
    )
    grid.add_row("modes", Text(f"vehicle 1 {s.modes[0]}   vehicle 2 {s.modes[1]}"))
    stale = " ".join(f"{k}:{v}" for k, v in s.stale.items() if v)
    names = {"telemetry1": "vehicle 1", "telemetry2": "vehicle 2", "swing": "swing"}
    ages = "  ".join(f"{names[k]} {_ms(v).strip()}" for k, v in s.ages.items() if k in names)
    loop = Text.assemble(
        f"ticks {s.ticks}  ",
        ("missed ", ""),
        (str(s.missed_deadlines), "red" if s.missed_deadlines else "green"),
        f"  saturated {s.saturations}",
        (f"  stale {stale}" if stale else "", "red"),
        (f"  {s.note}" if s.note else "", "yellow"),
    )
    grid.add_row("loop", loop)
    grid.add_row(
        "ages", Text(f"{ages or '--'} ms;  sample to setpoint {_ms(s.latency_s).strip()} ms")
    )
    grid.add_row("links", Text(s.links or "-"))
    grid.add_row("said", Text(" | ".join(t[:70] for t in s.texts) or "-"))
    return Panel(
        grid,
        title=f"TwinLift {s.mission} / {s.controller}",
        title_align="left",
        width=min(width, PANEL_WIDTH),
        height=PANEL_ROWS + 2,
        box=box.ROUNDED,
    )


def _columns(stream: TextIO) -> int:
    """Width of the terminal ``stream`` writes to (at most :data:`PANEL_WIDTH`)."""
    try:
        columns = os.get_terminal_size(stream.fileno()).columns
    except (AttributeError, OSError, ValueError):
        columns = shutil.get_terminal_size((PANEL_WIDTH, 24)).columns
    return max(20, min(PANEL_WIDTH, columns))


class LiveView:
    """Shows ``snapshot()`` periodically until cancelled (see the module docstring).

    Parameters
    ----------
    snapshot
        Returns the current :class:`ViewSnapshot`.
    stream
        Where to print (stderr by default, so stdout stays for results).
    interval_s
        Refresh period on a terminal; off a terminal a line every ``4 * interval_s``.
    """

    def __init__(
        self,
        snapshot: Callable[[], ViewSnapshot],
        stream: TextIO | None = None,
        interval_s: float = 0.5,
    ) -> None:
        self.snapshot = snapshot
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval_s = interval_s if self.tty else 4 * interval_s
        self._live: Live | None = None

    def draw(self) -> None:
        """Show one refresh."""
        s = self.snapshot()
        if self.tty:
            if self._live is None:
                console = Console(
                    file=self.stream, width=_columns(self.stream), force_terminal=True
                )
                self._live = Live(
                    console=console,
                    auto_refresh=False,
                    redirect_stdout=False,
                    redirect_stderr=False,
                    transient=False,
                )
                self._live.start()
            self._live.update(panel(s, self._live.console.width), refresh=True)
        else:
            self.stream.write(f"{time.strftime('%H:%M:%S')} " + " | ".join(render(s)) + "\n")
            self.stream.flush()

    def close(self) -> None:
        """Leave the last panel on the screen and give the terminal back."""
        if self._live is not None:
            self._live.stop()
            self._live = None

    async def run(self) -> None:
        """Refresh until cancelled."""
        try:
            while True:
                self.draw()
                await asyncio.sleep(self.interval_s)
        finally:
            self.close()
