"""Paper-style comparison figures of several flight logs on the same axes (like Figs. 4 and 5).

:func:`comparison_figures` draws every log given, one colour per controller, on one
time axis (0 at the start of the transport), sized for a paper column (3.5 in wide,
8 pt) with the legends above the axes, never over the data:

``swing``       the swing angle θs, measured (solid) and truth (dashed), ±5° marked
``positions``   each vehicle's x, y, z against its reference ξd(t) (dotted)
``errors``      tracking errors |ξ - ξd(t)| of both vehicles; Table I's window shaded
``estimates``   the adaptive controller's ω̂ (N·s/m), when a log has them
``tensions``    both cable tensions from the emulator's truth, when recorded
``timing``      the control loop's period and compute time per tick
``top_view``    x-y paths of both vehicles and the cargo (truth), start and target marked

:func:`plot_comparison` writes each as PNG and PDF. A log whose flight did not
complete, was truncated or does not cover Table I's window says so in its legend
entry and in the figure's title (:class:`~groundstation.flightlog.status.FlightStatus`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from groundstation.core.metrics import ERROR_WINDOW_S
from groundstation.flightlog import schema as logschema
from groundstation.flightlog.replay import ReplayResult

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["comparison_figures", "plot_comparison", "COLUMN_WIDTH_IN", "FORMATS"]

#: One column of a two-column paper.
COLUMN_WIDTH_IN = 3.5
FORMATS = ("png", "pdf")
_COLOURS = {"adaptive": "#1f77b4", "pid": "#d62728", "antiswing": "#2ca02c"}
_OTHER = ("#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf")
_RC: dict[Any, Any] = {
    "font.size": 8,
    "axes.titlesize": 8,
    "axes.labelsize": 8,
    "legend.fontsize": 7,
    "xtick.labelsize": 7,
    "ytick.labelsize": 7,
    "lines.linewidth": 0.9,
    "axes.grid": True,
    "grid.linewidth": 0.3,
    "grid.alpha": 0.5,
    "legend.frameon": False,
    "svg.fonttype": "none",
    "pdf.fonttype": 42,
}
_T_LABEL = "t (s) from the start of the transport"


class _Flight:
    """One log as drawn: its colour, label and series on the common time axis."""

    def __init__(self, result: ReplayResult, colour: str, label: str) -> None:
        self.r = result
        self.colour = colour
        status = result.status
        self.name = label
        self.label = label
        if status is not None and not status.ok:
            short = status.outcome if status.outcome != "completed" else "partial"
            if not status.log_complete:
                short += ", truncated"
            self.label = f"{label} ({short})"
        self.end_s = (result.t_end_ns - result.t0_ns) * 1e-9

    def topic(self, name: str) -> tuple[np.ndarray, Any]:
        """Times (s from t0) of ``name``'s messages inside the record, and the topic log."""
        tl = self.r.log.topic(name)
        t = tl.times(self.r.t0_ns)
        return t, tl

    def field(self, topic: str, key: str) -> tuple[np.ndarray, np.ndarray]:
        """``key`` of ``topic`` inside the record ``[0, end]``: (times, values)."""
        t, tl = self.topic(topic)
        if not len(tl):
            return np.zeros(0), np.zeros((0,))
        v = tl.field(key)
        if len(v) != len(t):  # not read (a bounded-memory read without for_plots)
            return np.zeros(0), np.zeros((0,))
        sel = (t >= 0.0) & (t <= self.end_s)
        return t[sel], v[sel]


def _flights(results: Sequence[ReplayResult]) -> list[_Flight]:
    missions = {r.log.info.get("mission_name", "?") for r in results}
    count: dict[str, int] = {}
    out: list[_Flight] = []
    for r in results:
        ctrl = r.log.info.get("controller", "?")
        count[ctrl] = count.get(ctrl, 0) + 1
        colour = _COLOURS.get(ctrl) or _OTHER[len(out) % len(_OTHER)]
        label = ctrl if len(missions) == 1 else f"{r.log.info.get('mission_name', '?')} {ctrl}"
        if count[ctrl] > 1:
            label += f" #{count[ctrl]}"
        out.append(_Flight(r, colour, label))
    return out


def _figure(rows: int, cols: int = 1, height_in: float = 1.3) -> tuple[Figure, np.ndarray]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(COLUMN_WIDTH_IN, 0.7 + height_in * rows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, sharex=True, squeeze=False)
    return fig, axes


def _finish(fig: Figure, flights: list[_Flight], extra: Sequence[Any] = ()) -> None:
    """Legend above the axes (one entry per flight, plus ``extra`` handles), status title."""
    import textwrap

    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=f.colour, label=f.label) for f in flights] + list(extra)
    # As many columns as fit the column's width (7 pt text: about 4 pt a character).
    longest = max(len(str(h.get_label())) for h in handles)
    ncols = max(1, min(3, int(225 // (4.0 * longest + 30))))
    fig.legend(handles=handles, loc="outside upper center", ncols=min(ncols, len(handles)))
    bad = [f for f in flights if f.r.status is not None and not f.r.status.ok]
    if bad:
        text = "; ".join(
            f"{f.name}: {'; '.join(f.r.status.caveats[:2])}" for f in bad if f.r.status
        )
        wrapped = "\n".join(textwrap.wrap(text, 90)[:4])
        # (Below the axes: constrained layout does not stack a title and a legend above them.)
        fig.supxlabel(wrapped, fontsize=5.5, color="#b00000")


def _swing(flights: list[_Flight]) -> Figure:
    from matplotlib.lines import Line2D

    fig, axes = _figure(1, height_in=1.7)
    ax = axes[0, 0]
    for f in flights:
        for src, s in f.r.series.items():
            ls = "--" if src == "truth" else "-"
            ax.plot(
                s.swing_t,
                np.degrees(s.swing_angle),
                ls,
                color=f.colour,
                lw=0.6 if src == "truth" else 0.9,
                label=f"{f.label} {src}",
            )
    for sign in (-1, 1):
        ax.axhline(5.0 * sign, color="grey", lw=0.5, ls=":")
    ax.set_ylabel("θs (°)")
    ax.set_xlabel(_T_LABEL)
    styles = [
        Line2D([], [], color="k", ls="-", label="measured"),
        Line2D([], [], color="k", ls="--", lw=0.6, label="truth"),
    ]
    _finish(fig, flights, styles)
    return fig


def _positions(flights: list[_Flight]) -> Figure:
    from matplotlib.lines import Line2D

    fig, axes = _figure(3, 2, height_in=1.0)
    for f in flights:
        s = f.r.series["measured"]
        t_in, d1 = f.field(logschema.CONTROL_INPUT_TOPIC, "xi1_d")
        _t, d2 = f.field(logschema.CONTROL_INPUT_TOPIC, "xi2_d")
        for col, (xi, d) in enumerate(((s.xi1, d1), (s.xi2, d2))):
            for k in range(3):
                ax = axes[k, col]
                ax.plot(s.t, xi[:, k], color=f.colour, label=f"{f.label} ξ{col + 1}")
                if d.ndim == 2 and d.shape[1] == 3:
                    ax.plot(t_in, d[:, k], ":", color=f.colour, lw=0.8, label=f"{f.label} ξd")
    for k, axis in enumerate("xyz"):
        axes[k, 0].set_ylabel(f"{axis} (m)")
    axes[0, 0].set_title("quadrotor 1")
    axes[0, 1].set_title("quadrotor 2")
    for col in (0, 1):
        axes[-1, col].set_xlabel("t (s)")
    _finish(
        fig,
        flights,
        [
            Line2D([], [], color="k", label="ξ"),
            Line2D([], [], color="k", ls=":", label="reference ξd(t)"),
        ],
    )
    return fig


def _errors(flights: list[_Flight]) -> Figure:
    fig, axes = _figure(2, height_in=1.2)
    for f in flights:
        t, e = f.field(logschema.CONTROL_OUTPUT_TOPIC, "error")
        if e.ndim != 2 or e.shape[1] != 6:
            continue
        for q in (0, 1):
            norm = np.linalg.norm(e[:, 3 * q : 3 * q + 3], axis=1)
            axes[q, 0].plot(t, 100.0 * norm, color=f.colour, label=f.label)
    for q in (0, 1):
        ax = axes[q, 0]
        ax.axvspan(*ERROR_WINDOW_S, color="0.9", zorder=0, lw=0)
        ax.set_ylabel(f"|ξ{q + 1} - ξ{q + 1}d| (cm)")
    axes[-1, 0].set_xlabel(_T_LABEL)
    from matplotlib.patches import Patch

    window = Patch(
        color="0.9", label=f"Table I window {ERROR_WINDOW_S[0]:g}-{ERROR_WINDOW_S[1]:g} s"
    )
    _finish(fig, flights, [window])
    return fig


def _estimates(flights: list[_Flight]) -> Figure | None:
    from matplotlib.lines import Line2D

    have = []
    for f in flights:
        t, w = f.field(logschema.CONTROL_OUTPUT_TOPIC, "omega_hat")
        if w.ndim == 2 and w.shape[1] == 12 and np.any(np.isfinite(w)):
            have.append((f, t, w))
    if not have:
        return None
    fig, axes = _figure(2, 2, height_in=1.2)
    styles = ("-", "--", ":")
    for f, t, w in have:
        for q in (0, 1):
            for k in range(3):
                for j in (0, 1):
                    col = (3 * q + k) * 2 + j
                    axes[q, j].plot(
                        t, w[:, col], styles[k], color=f.colour, label=f"{f.label} {'xyz'[k]}"
                    )
    for q in (0, 1):
        axes[q, 0].set_ylabel(f"quadrotor {q + 1}\n(N·s/m)")
    axes[0, 0].set_title("ω̂: vehicle drag d̂")
    axes[0, 1].set_title("ω̂: cargo drag d̂c")
    for j in (0, 1):
        axes[-1, j].set_xlabel("t (s)")
    axis_styles = [
        Line2D([], [], color="k", ls=styles[k], label=f"{'xyz'[k]} axis") for k in range(3)
    ]
    _finish(fig, [f for f, _, _ in have], axis_styles)
    return fig


def _tensions(flights: list[_Flight]) -> Figure | None:
    from matplotlib.lines import Line2D

    have = [(f, *f.field(logschema.TRUTH_TOPIC, "cable_tensions")) for f in flights]
    have = [(f, t, v) for f, t, v in have if v.ndim == 2 and v.shape[1] == 2 and len(t)]
    if not have:
        return None
    fig, axes = _figure(1, height_in=1.7)
    ax = axes[0, 0]
    for f, t, v in have:
        ax.plot(t, v[:, 0], "-", color=f.colour, label=f"{f.label} T1")
        ax.plot(t, v[:, 1], "--", color=f.colour, label=f"{f.label} T2")
    ax.set_ylabel("cable tension (N), truth")
    ax.set_xlabel(_T_LABEL)
    _finish(
        fig,
        [f for f, _, _ in have],
        [
            Line2D([], [], color="k", label="cable 1"),
            Line2D([], [], color="k", ls="--", label="cable 2"),
        ],
    )
    return fig


def _timing(flights: list[_Flight]) -> Figure:
    fig, axes = _figure(2, height_in=1.1)
    for f in flights:
        t, period = f.field(logschema.CONTROL_TIMING_TOPIC, "period_s")
        _t, compute = f.field(logschema.CONTROL_TIMING_TOPIC, "compute_s")
        if len(t):
            axes[0, 0].plot(t, 1e3 * period, color=f.colour, lw=0.6, label=f.label)
            axes[1, 0].plot(t, 1e3 * compute, color=f.colour, lw=0.6, label=f.label)
    axes[0, 0].set_ylabel("period (ms)")
    axes[1, 0].set_ylabel("compute (ms)")
    axes[-1, 0].set_xlabel(_T_LABEL)
    _finish(fig, flights)
    return fig


def _top_view(flights: list[_Flight]) -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    fig = Figure(figsize=(COLUMN_WIDTH_IN, 3.4), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for f in flights:
        s = f.r.series["measured"]
        ax.plot(s.xi1[:, 0], s.xi1[:, 1], "-", color=f.colour, label=f"{f.label} ξ1")
        ax.plot(s.xi2[:, 0], s.xi2[:, 1], "-.", color=f.colour, label=f"{f.label} ξ2")
        _t, cargo = f.field(logschema.TRUTH_TOPIC, "cargo_position")
        if cargo.ndim == 2 and cargo.shape[1] == 3 and len(cargo):
            ax.plot(cargo[:, 0], cargo[:, 1], ":", color=f.colour, label=f"{f.label} cargo")
    first = flights[0]
    s = first.r.series["measured"]
    for xi in (s.xi1, s.xi2):
        ax.plot(xi[0, 0], xi[0, 1], "o", color="k", ms=3)
    for target in first.r.targets:
        ax.plot(target[0], target[1], "x", color="k", ms=5)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    extra = [
        Line2D([], [], color="k", ls="-", label="quadrotor 1"),
        Line2D([], [], color="k", ls="-.", label="quadrotor 2"),
        Line2D([], [], color="k", ls=":", label="cargo (truth)"),
        Line2D([], [], color="k", ls="", marker="o", ms=3, label="start"),
        Line2D([], [], color="k", ls="", marker="x", ms=5, label="target"),
    ]
    _finish(fig, flights, extra)
    return fig


def comparison_figures(results: Sequence[ReplayResult]) -> dict[str, Figure]:
    """The figures of the module docstring, by name (those a log has data for)."""
    import matplotlib

    if not results:
        return {}
    flights = _flights(results)
    out: dict[str, Figure] = {}
    with matplotlib.rc_context(_RC):
        builders = {
            "swing": _swing,
            "positions": _positions,
            "errors": _errors,
            "estimates": _estimates,
            "tensions": _tensions,
            "timing": _timing,
            "top_view": _top_view,
        }
        for name, build in builders.items():
            fig = build(flights)
            if fig is not None:
                out[name] = fig
    return out


def plot_comparison(
    results: Sequence[ReplayResult], out_dir: str | Path, formats: Sequence[str] = FORMATS
) -> list[Path]:
    """Write :func:`comparison_figures` into ``out_dir`` (created) as ``formats``."""
    import matplotlib

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    with matplotlib.rc_context(_RC):
        for name, fig in comparison_figures(results).items():
            for ext in formats:
                path = out / f"{name}.{ext}"
                fig.savefig(path, dpi=300 if ext == "png" else None)
                written.append(path)
    return written
