"""The live view under a real pseudo-terminal (80 x 24, and narrower) and into a pipe."""

from __future__ import annotations

import fcntl
import io
import math
import os
import re
import struct
import termios

import numpy as np
import pytest

from groundstation.flight.view import PANEL_WIDTH, LiveView, ViewSnapshot, panel

ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]|\x1b\][^\x07]*\x07")


def snap(t: float, **kw) -> ViewSnapshot:
    s = ViewSnapshot(
        mission="indoor",
        controller="antiswing",
        phase="transport",
        t=t,
        e_xi1=np.array([0.03, 0.04, 0.0]),
        e_xi2=np.array([0.3, 0.0, 0.0]),
        swing_angle=math.radians(-7.5),
        ticks=int(100 * t),
        missed_deadlines=2,
        stale={"swing": 3, "telemetry1": 0},
        latency_s=0.0012,
        ages={"telemetry1": 0.004, "telemetry2": 0.005, "swing": 0.006},
        modes=("OFFBOARD", "OFFBOARD"),
        links="signing on; q1 loss 0.0%/0.0% rtt 1.2 ms; q2 loss 0.1%/0.0% rtt 1.4 ms; "
        "swing mqtts ok, a very long line that must be cut rather than wrapped onto another row",
        texts=["v1 autopilot: ready"],
        duration_s=20.0,
    )
    for k, v in kw.items():
        setattr(s, k, v)
    return s


def _pty(columns: int, rows: int = 24) -> tuple[int, io.TextIOWrapper]:
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", rows, columns, 0, 0))
    attrs = termios.tcgetattr(slave)
    attrs[1] &= ~termios.OPOST  # no "\n" -> "\r\n" translation: read back what was written
    termios.tcsetattr(slave, termios.TCSANOW, attrs)
    return master, io.TextIOWrapper(os.fdopen(slave, "wb", buffering=0), encoding="utf-8")


def _read_all(master: int) -> str:
    os.set_blocking(master, False)
    chunks = []
    while True:
        try:
            data = os.read(master, 65536)
        except BlockingIOError:
            break
        if not data:
            break
        chunks.append(data)
    return b"".join(chunks).decode("utf-8", "replace")


@pytest.mark.parametrize("columns", [80, 60])
def test_panel_redraws_in_place_within_the_terminal(columns):
    master, stream = _pty(columns)
    try:
        view = LiveView(lambda: snaps.pop(0), stream=stream)
        assert view.tty and view.interval_s == 0.5
        snaps = [snap(2.0), snap(5.0), snap(10.0, phase="hover")]
        for _ in range(3):
            view.draw()
        view.close()
        stream.flush()
        out = _read_all(master)
    finally:
        stream.close()
        os.close(master)
    # Redrawn in place: the cursor goes back up over the panel's lines between frames.
    assert out.count("\x1b[1A") >= 2 * 8
    frames = [ANSI.sub("", line) for line in out.replace("\r", "\n").split("\n")]
    visible = [line for line in frames if line.strip()]
    assert visible and max(len(line) for line in visible) <= columns
    text = "\n".join(visible)
    assert "TwinLift indoor / antiswing" in text
    assert "transport" in text and "hover" in text
    assert " 25 % of 20 s" in text and "100 % of 20 s" in text  # the progress bar's figures
    assert "θs  -7.50°" in text and "|e2|  0.300 m" in text
    assert "missed 2" in text and "stale swing:3" in text
    assert "OFFBOARD" in text and "…" in text  # the long links line is cut, not wrapped


def test_panel_has_a_fixed_size():
    from rich.console import Console

    for s in (snap(1.0), snap(3.0, links="", texts=[], e_xi1=None, swing_angle=math.nan)):
        console = Console(width=PANEL_WIDTH, file=io.StringIO(), force_terminal=False)
        console.print(panel(s))
        lines = console.file.getvalue().splitlines()
        assert len(lines) == 9 and all(len(line) <= PANEL_WIDTH for line in lines)


def test_off_a_terminal_one_plain_line_every_two_seconds():
    buf = io.StringIO()
    view = LiveView(lambda: snap(4.0), stream=buf)
    assert not view.tty and view.interval_s == 2.0
    view.draw()
    view.draw()
    lines = buf.getvalue().splitlines()
    assert len(lines) == 2
    assert "\x1b" not in buf.getvalue()
    assert "transport" in lines[0] and " 20%" in lines[0] and "θs= -7.50°" in lines[0]
