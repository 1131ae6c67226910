"""A campaign's summary: outcomes, percentiles, paired differences, what explains each metric.

From the rows of ``results.parquet`` (:mod:`.store`), per flown controller (and
reference, when a campaign flies several):

* outcomes: how many flights completed, failure rate with a 95 % Wilson interval, and
  the failures by kind;
* percentiles 50 / 90 / 99 of each metric over the completed flights (nearest rank:
  ``t_s`` and arrival that never happen count as infinitely late, and print ``never``);
* paired differences: each sample's metric of one controller minus the other's in the
  same sampled world (common random numbers), over the samples where both completed
  and both values are finite: mean with a 95 % t interval, median, and how often the
  first is lower;
* what explains each metric: for every sampled parameter the correlation ratio eta^2
  (the share of the metric's variance the parameter's deciles, or a choice's values,
  explain), and the parameter with the largest one;
* figures (PNG, in ``figures/``): CDFs of max |theta_s|, arrival time and final error,
  and each metric against the parameter that explains it most.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sim_bridge.campaign.flight import FAILURES
from sim_bridge.campaign.spec import Campaign

__all__ = ["METRICS", "Summary", "summarise"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Metric:
    """A metric of the summary: its label, unit and how it is read from a row."""

    name: str
    label: str
    unit: str
    columns: tuple[str, ...]  #: the row's columns (several: the largest)
    never_is_inf: bool = False  #: ``None`` on a completed flight: it never happened

    @property
    def plain(self) -> str:
        """The label without Markdown's escapes (for figures)."""
        return self.label.replace("\\|", "|")

    def value(self, row: dict[str, Any]) -> float:
        vals = [row.get(c) for c in self.columns]
        if any(v is None for v in vals):
            return math.inf if self.never_is_inf and row.get("outcome") == "completed" else math.nan
        return float(max(float(v) for v in vals if v is not None))


METRICS = (
    Metric("theta_max_deg", "max \\|θs\\|", "°", ("theta_max_deg",)),
    Metric("theta_mean_deg", "mean \\|θs\\|", "°", ("theta_mean_deg",)),
    Metric("t_s", "anti-swing time t_s", "s", ("t_s",), never_is_inf=True),
    Metric("arrival_s", "arrival", "s", ("arrival_s",), never_is_inf=True),
    Metric(
        "final_error_m", "final error (worse vehicle)", "m", ("final_error_1_m", "final_error_2_m")
    ),
    Metric(
        "rms_tracking_m",
        "RMS tracking (worse vehicle)",
        "m",
        ("rms_tracking_1_m", "rms_tracking_2_m"),
    ),
    Metric("min_tension_n", "min cable tension", "N", ("min_tension_n",)),
    Metric("peak_tilt_deg", "peak tilt", "°", ("peak_tilt_deg",)),
    Metric("control_effort_n", "control effort", "N", ("control_effort_n",)),
)
CDF_METRICS = ("theta_max_deg", "arrival_s", "final_error_m")
PERCENTILES = (50, 90, 99)
_NON_PARAMETERS = {"sample", "seed", "flight_seed", "controller", "reference"}


def _fmt(x: float) -> str:
    if math.isinf(x):
        return "never"
    if math.isnan(x):
        return "-"
    return f"{x:.3g}" if abs(x) < 1000 else f"{x:.0f}"


def percentile(x: Array, q: float) -> float:
    """Nearest-rank percentile (works with ``inf``); ``nan`` for no data."""
    x = np.sort(x[~np.isnan(x)])
    if x.size == 0:
        return math.nan
    k = max(int(math.ceil(q / 100.0 * x.size)) - 1, 0)
    return float(x[k])


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson interval of a proportion ``k / n``."""
    if n == 0:
        return math.nan, math.nan
    p = k / n
    d = 1.0 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, c - h), min(1.0, c + h)


def t_interval(d: Array) -> tuple[float, float, float]:
    """Mean of ``d`` and its 95 % t interval."""
    from scipy.stats import t as student

    n = d.size
    mean = float(d.mean()) if n else math.nan
    if n < 2:
        return mean, math.nan, math.nan
    half = float(student.ppf(0.975, n - 1) * d.std(ddof=1) / math.sqrt(n))
    return mean, mean - half, mean + half


def eta_squared(x: Sequence[Any], y: Array, bins: int = 10) -> float:
    """Share of the variance of ``y`` explained by the groups of ``x`` (deciles, or values)."""
    ok = np.isfinite(y)
    if ok.sum() < 4 or np.var(y[ok]) == 0.0:
        return math.nan
    xs = [x[int(i)] for i in np.nonzero(ok)[0]]
    yy = y[ok]
    if all(isinstance(v, float) for v in xs):
        xv = np.asarray(xs, dtype=float)
        if np.ptp(xv) == 0.0:
            return math.nan
        edges = np.unique(np.quantile(xv, np.linspace(0, 1, bins + 1)))
        groups = np.clip(np.searchsorted(edges, xv, side="right") - 1, 0, len(edges) - 2)
    else:
        labels = sorted({str(v) for v in xs})
        if len(labels) < 2:
            return math.nan
        groups = np.asarray([labels.index(str(v)) for v in xs])
    total = float(np.sum((yy - yy.mean()) ** 2))
    between = 0.0
    for g in np.unique(groups):
        sel = yy[groups == g]
        between += sel.size * float((sel.mean() - yy.mean()) ** 2)
    return between / total


@dataclass
class Summary:
    """What :func:`summarise` found; :meth:`markdown` writes it."""

    title: str
    lines: list[str]
    figures: list[Path]

    def markdown(self) -> str:
        return "\n".join(self.lines) + "\n"


def _kinds(rows: Sequence[dict[str, Any]], campaign: Campaign) -> list[tuple[str, str]]:
    seen = []
    for r in rows:
        k = (str(r["controller"]), str(r["reference"]))
        if k not in seen:
            seen.append(k)
    order = {c: i for i, c in enumerate(campaign.controllers)}
    return sorted(seen, key=lambda k: (order.get(k[0], 99), k[1]))


def summarise(
    rows: Sequence[dict[str, Any]],
    campaign: Campaign,
    *,
    samples: int,
    seed: int,
    figures: Path | None = None,
) -> Summary:
    """The summary of a campaign's ``rows`` (module docstring); figures into ``figures``."""
    kinds = _kinds(rows, campaign)
    several_refs = len({k[1] for k in kinds}) > 1

    def label(k: tuple[str, str]) -> str:
        return f"{k[0]} ({k[1]})" if several_refs else k[0]

    by_kind = {k: [r for r in rows if (r["controller"], r["reference"]) == k] for k in kinds}
    by_sample = {k: {int(r["sample"]): r for r in rs} for k, rs in by_kind.items()}
    title = f"Campaign {campaign.name!r}: {samples} samples, seed {seed}"
    refs = ", ".join(sorted({k[1] for k in kinds}))
    out = [
        f"# {title}",
        "",
        f"Base mission `{campaign.base.name}` ({campaign.duration_s:g} s), reference {refs}; "
        f"{len(rows)} flights: {samples} sampled worlds x {', '.join(label(k) for k in kinds)}. "
        f"{campaign.description}",
        "",
    ]
    out += _parameters_table(campaign)
    out += _outcomes_table(by_kind, label)
    values = {
        k: {m.name: np.array([m.value(r) for r in rs]) for m in METRICS}
        for k, rs in by_kind.items()
    }
    completed = {
        k: np.array([r["outcome"] == "completed" for r in rs]) for k, rs in by_kind.items()
    }
    out += ["## Metrics of the completed flights: P50 / P90 / P99", ""]
    out += ["| metric | " + " | ".join(label(k) for k in kinds) + " |"]
    out += ["|---|" + "---|" * len(kinds)]
    for m in METRICS:
        cells = []
        for k in kinds:
            x = values[k][m.name][completed[k]]
            cells.append(" / ".join(_fmt(percentile(x, q)) for q in PERCENTILES))
        out.append(f"| {m.label} ({m.unit}) | " + " | ".join(cells) + " |")
    out.append("")
    out += _paired_table(kinds, by_sample, label)
    explained = _explained(by_kind, values, completed, campaign)
    out += ["## What explains each metric (eta² of the parameter's deciles)", ""]
    out += ["| metric | parameter | " + " | ".join(label(k) for k in kinds) + " |"]
    out += ["|---|---|" + "---|" * len(kinds)]
    for m in METRICS:
        best = explained.get(m.name)
        if best is None:
            out.append(f"| {m.label} | - |" + " - |" * len(kinds))
            continue
        param, etas = best
        out.append(f"| {m.label} | `{param}` | " + " | ".join(_fmt(e) for e in etas) + " |")
    out.append("")
    figs: list[Path] = []
    if figures is not None and rows:
        figs = _figures(figures, kinds, label, by_kind, values, completed, explained)
        out += ["## Figures", ""]
        out += [f"![{p.stem}](figures/{p.name})" for p in figs]
        out.append("")
    return Summary(title, out, figs)


def _parameters_table(campaign: Campaign) -> list[str]:
    if not campaign.parameters:
        return [
            "No parameter varies: every sample differs only in its wind gusts and sensor noise.",
            "",
        ]
    out = ["## Sampled parameters", "", "| parameter | distribution |", "|---|---|"]
    out += [f"| `{p.name}` | {p.dist.describe()} |" for p in campaign.parameters]
    return [*out, ""]


def _outcomes_table(by_kind: dict[tuple[str, str], list[dict[str, Any]]], label: Any) -> list[str]:
    out = [
        "## Outcomes",
        "",
        "| controller | flights | completed | failure rate (95 % CI) | failures |",
    ]
    out.append("|---|---|---|---|---|")
    for k, rs in by_kind.items():
        n = len(rs)
        counts = {f: sum(r["outcome"] == f for r in rs) for f in FAILURES}
        failed = sum(counts.values())
        lo, hi = wilson(failed, n)
        what = ", ".join(f"{f} {c}" for f, c in counts.items() if c) or "none"
        out.append(
            f"| {label(k)} | {n} | {n - failed} | {100 * failed / max(n, 1):.1f} % "
            f"({100 * lo:.1f}-{100 * hi:.1f} %) | {what} |"
        )
    return [*out, ""]


def _paired_table(
    kinds: list[tuple[str, str]],
    by_sample: dict[tuple[str, str], dict[int, dict[str, Any]]],
    label: Any,
) -> list[str]:
    if len(kinds) < 2:
        return []
    out = [
        "## Paired differences (A - B in the same sampled world)",
        "",
        "| metric | A - B | pairs | mean (95 % CI) | median | A lower in |",
        "|---|---|---|---|---|---|",
    ]
    for m in METRICS:
        for i, a in enumerate(kinds):
            for b in kinds[i + 1 :]:
                common = sorted(set(by_sample[a]) & set(by_sample[b]))
                d = []
                for s in common:
                    ra, rb = by_sample[a][s], by_sample[b][s]
                    if ra["outcome"] != "completed" or rb["outcome"] != "completed":
                        continue
                    va, vb = m.value(ra), m.value(rb)
                    if math.isfinite(va) and math.isfinite(vb):
                        d.append(va - vb)
                arr = np.asarray(d, dtype=float)
                mean, lo, hi = t_interval(arr)
                med = float(np.median(arr)) if arr.size else math.nan
                lower = f"{100 * float(np.mean(arr < 0)):.0f} %" if arr.size else "-"
                out.append(
                    f"| {m.label} ({m.unit}) | {label(a)} - {label(b)} | {arr.size} | "
                    f"{_fmt(mean)} ({_fmt(lo)} to {_fmt(hi)}) | {_fmt(med)} | {lower} |"
                )
    return [*out, ""]


def _explained(
    by_kind: dict[tuple[str, str], list[dict[str, Any]]],
    values: dict[tuple[str, str], dict[str, Array]],
    completed: dict[tuple[str, str], NDArray[np.bool_]],
    campaign: Campaign,
) -> dict[str, tuple[str, list[float]]]:
    """Per metric: the parameter column with the largest mean eta^2, and its eta^2 per kind."""
    prefixes = tuple(f"{s}." for s in ("plant", "belief", "scenario"))
    columns: list[str] = []
    for rs in by_kind.values():
        for r in rs[:1]:
            columns += [c for c in r if c.startswith(prefixes) and c not in columns]
    out: dict[str, tuple[str, list[float]]] = {}
    for m in METRICS:
        best: tuple[float, str, list[float]] | None = None
        for col in columns:
            etas = []
            for k, rs in by_kind.items():
                sel = completed[k]
                x = [r.get(col) for r, ok in zip(rs, sel, strict=True) if ok]
                y = values[k][m.name][sel]
                y = np.where(np.isinf(y), np.nan, y)
                etas.append(eta_squared(x, y))
            finite = [e for e in etas if math.isfinite(e)]
            if not finite:
                continue
            score = float(np.mean(finite))
            if best is None or score > best[0]:
                best = (score, col, etas)
        if best is not None:
            out[m.name] = (best[1], best[2])
    return out


def _figures(
    folder: Path,
    kinds: list[tuple[str, str]],
    label: Any,
    by_kind: dict[tuple[str, str], list[dict[str, Any]]],
    values: dict[tuple[str, str], dict[str, Array]],
    completed: dict[tuple[str, str], NDArray[np.bool_]],
    explained: dict[str, tuple[str, list[float]]],
) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    metric = {m.name: m for m in METRICS}
    paths = []
    for name in CDF_METRICS:
        m = metric[name]
        fig, ax = plt.subplots(figsize=(6, 4))
        for k in kinds:
            x = np.sort(values[k][name][completed[k]])
            n = len(by_kind[k])
            x = x[np.isfinite(x)]
            if n and x.size:
                ax.step(x, np.arange(1, x.size + 1) / n, where="post", label=label(k))
        ax.set_xlabel(f"{m.plain} ({m.unit})")
        ax.set_ylabel("share of flights (failed or never: not reached)")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend()
        fig.tight_layout()
        path = folder / f"cdf_{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    for name, (col, _) in explained.items():
        m = metric[name]
        fig, ax = plt.subplots(figsize=(6, 4))
        for k in kinds:
            sel = completed[k]
            xs = [r.get(col) for r, ok in zip(by_kind[k], sel, strict=True) if ok]
            y = values[k][name][sel]
            pts = [
                (v, y[i]) for i, v in enumerate(xs) if isinstance(v, float) and math.isfinite(y[i])
            ]
            if pts:
                ax.plot([p[0] for p in pts], [p[1] for p in pts], ".", alpha=0.5, label=label(k))
        ax.set_xlabel(col)
        ax.set_ylabel(f"{m.plain} ({m.unit})")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend()
        fig.tight_layout()
        path = folder / f"explain_{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths
