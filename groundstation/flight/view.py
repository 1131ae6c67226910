"""Live terminal view of a flight: phase, time, position errors, theta_s, loop health.

:func:`snapshot` (the flight's state in, a :class:`ViewSnapshot` out) and
:func:`render` (a snapshot in, lines out) are pure; :class:`LiveView` prints a
fresh snapshot a few times a second: in place on a terminal, one line every
couple of seconds otherwise (logs, CI).
"""

from __future__ import annotations

import asyncio
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TextIO

import numpy as np
from numpy.typing import NDArray

from groundstation.flight.loop import LoopStats, TickResult

__all__ = ["ViewSnapshot", "snapshot", "render", "LiveView"]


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
        f"[{s.mission}/{s.controller}] {s.phase:<10} t={s.t:6.2f}s "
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


class LiveView:
    """Prints :func:`render` of ``snapshot()`` periodically until cancelled.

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
        self._drawn = 0

    def draw(self) -> None:
        """Print one refresh."""
        lines = render(self.snapshot())
        if self.tty:
            if self._drawn:
                self.stream.write(f"\x1b[{self._drawn}F")  # back to the start of the lines
            lines += [""] * (self._drawn - len(lines))  # clear lines no longer shown
            self.stream.write("\n".join("\x1b[2K" + line for line in lines) + "\n")
            self._drawn = len(lines)
        else:
            self.stream.write(f"{time.strftime('%H:%M:%S')} " + " | ".join(lines) + "\n")
            self._drawn = len(lines)
        self.stream.flush()

    async def run(self) -> None:
        """Refresh until cancelled."""
        while True:
            self.draw()
            await asyncio.sleep(self.interval_s)
