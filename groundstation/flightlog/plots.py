"""PNG plots of a replayed flight, like the paper's Fig. 4 (headless, matplotlib Agg).

:func:`plot_flight` writes ``swing_angle.png``, ``position_errors.png``,
``control_inputs.png`` and, when the controller recorded them,
``drag_estimates.png``. Figures are built with :class:`matplotlib.figure.Figure`
and the Agg canvas directly, so no GUI backend and no global pyplot state.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from groundstation.flightlog import schema as logschema
from groundstation.flightlog.replay import ReplayResult

if TYPE_CHECKING:
    from matplotlib.figure import Figure
    from numpy.typing import NDArray

__all__ = ["plot_flight"]

_AXES = ("x", "y", "z")
_STYLE = {"measured": "-", "truth": "--"}


def _figure(rows: int, cols: int = 1, height: float = 2.4) -> tuple[Figure, NDArray[np.object_]]:
    """A figure of ``rows`` x ``cols`` axes sharing x (``axes[row, col]``: :class:`Axes`)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.0, 1.0 + height * rows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, sharex=True, squeeze=False)
    return fig, axes


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=110)
    return path


def _title(result: ReplayResult, what: str) -> str:
    return f"{result.label}: {what}"


def plot_flight(result: ReplayResult, out_dir: str | Path) -> list[Path]:
    """Write the flight's plots into ``out_dir`` (created); returns the files written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = [
        _swing(result, out / "swing_angle.png"),
        _position_errors(result, out / "position_errors.png"),
    ]
    for fn in (_control_inputs, _drag_estimates):
        path = fn(result, out)
        if path is not None:
            written.append(path)
    return written


def _swing(result: ReplayResult, path: Path) -> Path:
    fig, axes = _figure(1)
    ax = axes[0, 0]
    for src, s in result.series.items():
        ax.plot(s.swing_t, np.degrees(s.swing_angle), _STYLE.get(src, "-"), lw=1.0, label=src)
    for sign in (-1, 1):
        ax.axhline(sign * 5.0, color="grey", lw=0.6, ls=":")
    ax.set_ylabel("θs (°)")
    ax.set_xlabel("t (s) from the start of the transport")
    ax.set_title(_title(result, "spatial swing angle"))
    ax.legend(loc="upper right")
    return _save(fig, path)


def _position_errors(result: ReplayResult, path: Path) -> Path:
    fig, axes = _figure(2)
    for row, (name, target) in enumerate(zip(("xi1", "xi2"), result.targets, strict=True)):
        ax = axes[row, 0]
        for src, s in result.series.items():
            err = getattr(s, name) - target
            for k, axis in enumerate(_AXES):
                ax.plot(
                    s.t,
                    err[:, k],
                    _STYLE.get(src, "-"),
                    color=f"C{k}",
                    lw=1.0,
                    label=f"{axis} ({src})",
                )
        ax.set_ylabel(f"ξ{row + 1} - ξ{row + 1}d (m)")
        ax.legend(loc="upper right", ncol=2, fontsize="small")
    axes[0, 0].set_title(_title(result, "position errors"))
    axes[-1, 0].set_xlabel("t (s)")
    return _save(fig, path)


def _control_inputs(result: ReplayResult, out: Path) -> Path | None:
    outputs = result.log.topic(logschema.CONTROL_OUTPUT_TOPIC)
    if not len(outputs):
        return None
    t = outputs.times(result.t0_ns)
    u = outputs.field("thrust_vectors")
    if u.ndim != 2 or u.shape[1] != 6:
        return None
    fig, axes = _figure(2)
    for q in (0, 1):
        ax = axes[q, 0]
        for k, axis in enumerate(_AXES):
            ax.plot(t, u[:, 3 * q + k], color=f"C{k}", lw=1.0, label=f"u{axis}{q + 1}")
        ax.set_ylabel(f"u{q + 1} (N)")
        ax.legend(loc="upper right", ncol=3, fontsize="small")
    axes[0, 0].set_title(_title(result, "control inputs (thrust vectors, world frame)"))
    axes[-1, 0].set_xlabel("t (s) from the start of the transport")
    return _save(fig, out / "control_inputs.png")


def _drag_estimates(result: ReplayResult, out: Path) -> Path | None:
    outputs = result.log.topic(logschema.CONTROL_OUTPUT_TOPIC)
    if not len(outputs):
        return None
    t = outputs.times(result.t0_ns)
    omega = outputs.field("omega_hat")
    label, values = "ω̂", omega
    if omega.ndim != 2 or not np.any(np.isfinite(omega)):
        phi = outputs.field("Phi_hat")
        if phi.ndim != 2 or not np.any(np.isfinite(phi)):
            return None  # e.g. the PID controller: nothing to show
        label, values = "Φ̂ (N)", phi
    n = values.shape[1]
    per_axis = n // 6 if n % 6 == 0 and n >= 6 else 0
    fig, axes = _figure(2)
    for q in (0, 1):
        ax = axes[q, 0]
        if per_axis:
            for k, axis in enumerate(_AXES):
                for j in range(per_axis):
                    col = (3 * q + k) * per_axis + j
                    ax.plot(
                        t,
                        values[:, col],
                        color=f"C{k}",
                        ls=("-", "--", ":")[j % 3],
                        lw=1.0,
                        label=f"{axis}{q + 1}[{j}]",
                    )
        else:
            half = math.ceil(n / 2)
            for col in range(q * half, min(n, (q + 1) * half)):
                ax.plot(t, values[:, col], lw=1.0, label=f"[{col}]")
        ax.set_ylabel(f"{label}, quadrotor {q + 1}")
        ax.legend(loc="upper right", ncol=3, fontsize="small")
    axes[0, 0].set_title(_title(result, "estimates of the air drag coefficients"))
    axes[-1, 0].set_xlabel("t (s) from the start of the transport")
    return _save(fig, out / "drag_estimates.png")
