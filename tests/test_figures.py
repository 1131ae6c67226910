"""Comparison figures from real flight logs, and logs that say how incomplete they are."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from groundstation.cli import main as cli_main
from groundstation.flightlog.figures import COLUMN_WIDTH_IN, comparison_figures, plot_comparison
from groundstation.flightlog.recorder import FlightRecorder
from groundstation.flightlog.replay import flight_tables
from groundstation.missions import load_mission
from twinlift.tables import dump_toml

NS = 1_000_000_000
VENV_BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def sim_logs(tmp_path_factory) -> list[Path]:
    """Two short ``groundstation sim`` flights, adaptive and pid (a real flight app's logs)."""
    tmp = tmp_path_factory.mktemp("figs")
    raw = json.loads(json.dumps(load_mission("indoor").raw))
    raw["mission"].update(name="indoor-figs", duration_s=8.0)
    raw.setdefault("flight", {}).update(hover_s=0.0, land=False)
    mission = tmp / "indoor-figs.toml"
    mission.write_text(dump_toml(raw))
    proc = subprocess.run(
        [str(VENV_BIN / "groundstation"), "sim", str(mission), "--controller", "adaptive,pid"]
        + ["--no-view", "--json", "--log-dir", str(tmp / "logs")],
        cwd=tmp,
        capture_output=True,
        text=True,
        timeout=400,
    )
    docs = json.loads(proc.stdout)
    assert [d["controller"] for d in docs] == ["adaptive", "pid"], proc.stderr[-2000:]
    return [Path(d["log"]) for d in docs]


def _labels(fig) -> list[str]:
    return [t.get_text() for legend in fig.legends for t in legend.get_texts()]


def test_comparison_figures_of_real_flights(sim_logs, tmp_path):
    results = [flight_tables(p, for_plots=True) for p in sim_logs]
    figs = comparison_figures(results)
    assert {"swing", "positions", "errors", "estimates", "tensions", "timing", "top_view"} == set(
        figs
    )
    for name, fig in figs.items():
        # A paper column, the legend above the axes and none inside them (never over data).
        assert fig.get_figwidth() == pytest.approx(COLUMN_WIDTH_IN), name
        assert fig.legends, name
        assert all(ax.get_legend() is None for ax in fig.axes), name
        labels = _labels(fig)
        below = fig.get_supxlabel().replace("\n", " ")
        for r in results:
            ctrl = r.log.info["controller"]
            if name != "estimates" or ctrl == "adaptive":
                # One entry per flight; a flight that is not whole says so in its entry,
                # and why below the axes.
                entry = next(label for label in labels if label.startswith(ctrl))
                assert ("(" in entry) == (not r.status.ok), (name, entry)
                if not r.status.ok:
                    assert f"{ctrl}: {r.status.caveats[0]}" in below, (name, below)

    swing = figs["swing"].axes[0]
    assert swing.get_ylabel() == "θs (°)" and "start of the transport" in swing.get_xlabel()
    lines = {line.get_label(): line for line in swing.get_lines()}
    for ctrl in ("adaptive", "pid"):
        measured = [v for k, v in lines.items() if k.startswith(ctrl) and k.endswith("measured")]
        truth = [v for k, v in lines.items() if k.startswith(ctrl) and k.endswith("truth")]
        assert len(measured) == len(truth) == 1
        # One time axis: 0 at the transport's start; one colour per controller.
        assert min(measured[0].get_xdata()) >= 0.0 and min(measured[0].get_xdata()) < 0.1
        assert measured[0].get_color() == truth[0].get_color()
    assert lines_colour(swing, "adaptive") != lines_colour(swing, "pid")
    pos = figs["positions"]
    assert len(pos.axes) == 6 and [a.get_ylabel() for a in pos.axes[::2]] == [
        "x (m)",
        "y (m)",
        "z (m)",
    ]
    # Estimates with units; only the adaptive controller has them.
    est = figs["estimates"]
    assert "N·s/m" in est.axes[0].get_ylabel()
    assert all("pid" not in line.get_label() for ax in est.axes for line in ax.get_lines())
    assert figs["tensions"].axes[0].get_ylabel() == "cable tension (N), truth"
    top = figs["top_view"].axes[0]
    assert top.get_xlabel() == "x east (m)" and top.get_ylabel() == "y north (m)"
    assert any(line.get_label().endswith("cargo") for line in top.get_lines())

    written = plot_comparison(results, tmp_path / "out")
    assert {p.suffix for p in written} == {".png", ".pdf"} and len(written) == 14
    for p in written:
        assert p.read_bytes().startswith(b"\x89PNG\r\n\x1a\n" if p.suffix == ".png" else b"%PDF")


def lines_colour(ax, prefix: str) -> str:
    return next(line.get_color() for line in ax.get_lines() if line.get_label().startswith(prefix))


def test_cli_plots_several_logs_and_reports_each_status(sim_logs, tmp_path, capsys):
    out = tmp_path / "plots"
    assert cli_main(["replay", *map(str, sim_logs), "--plot", str(out), "--json"]) in (0, 1)
    doc = json.loads(capsys.readouterr().out)
    assert set(doc) == {str(p) for p in sim_logs}
    for entry in doc.values():
        st = entry["status"]
        assert st["error_window_s"] == [6.0, 17.0]
        # An 8 s transport reaches 2 s into the 6-17 s window at most: marked, never silent.
        assert not st["ok"] and st["error_window_covered_s"] != [6.0, 17.0]
    assert (out / "swing.png").exists() and (out / "top_view.pdf").exists()
    for p in sim_logs:
        assert (out / p.stem / "swing_angle.png").exists()


# ------------------------------------------------------------------ aborted and truncated logs


def _aborted_log(path: Path) -> Path:
    with FlightRecorder(path, mission="indoor", controller="pid", background=False) as rec:
        t0 = rec.now_ns()
        rec.event("phase", t0, phase="transport", target_xi1=[1, 0, 2], target_xi2=[1, 1, 2])
        for k in range(300):
            t = t0 + k * 10_000_000
            for i in (1, 2):
                rec.record(
                    f"/vehicle{i}/telemetry",
                    t,
                    {"vehicle": i, "position": [0.01 * k, i - 1, 2], "velocity": [0, 0, 0]},
                )
            rec.record("/swing/sample", t, {"swing_angle": 0.01})
            if k % 100 == 99:
                rec.flush()  # chunks a truncation can keep
        rec.event("abort", t0 + 3 * NS, reason="operator stop (SIGINT)")
        rec.event("end", t0 + 3 * NS + 1, message="aborted: operator stop (SIGINT)")
    return path


def test_an_aborted_flight_says_so_in_table_one_json_and_figures(tmp_path, capsys):
    path = _aborted_log(tmp_path / "aborted.mcap")
    r = flight_tables(path)
    assert r.status is not None and not r.status.ok
    assert r.status.outcome == "aborted" and r.status.window_covered_s is None
    assert r.status.tag == "ABORTED, NO ERROR WINDOW"
    assert cli_main(["replay", str(path)]) == 0
    text = capsys.readouterr().out
    assert "WARNING: flight ABORTED: operator stop (SIGINT)" in text
    assert "error window 6-17 s not covered" in text
    row = next(line for line in text.splitlines() if line.startswith("pid (measured)"))
    assert "[aborted," in row  # the row's mark (", ē none]" may wrap onto the next line)
    assert cli_main(["replay", str(path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["status"]["outcome"] == "aborted" and doc["log"]["status"] == r.status.tag
    fig = comparison_figures([r])["swing"]
    assert "pid (aborted)" in _labels(fig)
    assert "ABORTED" in fig.get_supxlabel()


def test_a_truncated_log_says_so_everywhere(tmp_path, capsys):
    whole = _aborted_log(tmp_path / "whole.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole[: int(len(whole) * 0.9)])
    r = flight_tables(cut)
    assert not r.status.log_complete and "TRUNCATED" in r.status.tag
    assert any(c.startswith("TRUNCATED log") for c in r.status.caveats)
    assert cli_main(["replay", str(cut), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["status"]["log_complete"] is False
    assert "truncated" in _labels(comparison_figures([r])["swing"])[0]
