"""``groundstation replay``: Table I from logs with known signals, windows, targets, CLI, plots."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from groundstation.cli import main as cli_main
from groundstation.core.metrics import table_one
from groundstation.flightlog.reader import read_log
from groundstation.flightlog.recorder import FlightRecorder
from groundstation.flightlog.replay import ReplayError, flight_tables

TARGET1 = np.array([1.0, -0.7, 1.8])
TARGET2 = np.array([1.4, 0.6, 1.8])
OFF1 = np.array([0.10, -0.05, 0.02])  # measured position error of quadrotor 1, constant
OFF2 = np.array([0.03, 0.04, -0.06])
TRUTH_OFF1 = np.array([0.20, 0.0, 0.0])
TRUTH_OFF2 = np.array([0.0, 0.0, 0.05])
THETA0_MEAS = math.radians(10.0)  # theta(t) = theta0 exp(-t / TAU) during the transport
THETA0_TRUTH = math.radians(12.0)
TAU = 2.0
TRANSPORT_S = 20.0
NS = 1_000_000_000


def theta_meas(t):
    return THETA0_MEAS * np.exp(-np.asarray(t) / TAU)


def write_synthetic_flight(
    path: Path,
    *,
    truth: bool = True,
    transport_event: bool = True,
    targets_in_event: bool = True,
    targets_in_metadata: bool = True,
    seed: int = 3,
    controller: str = "adaptive",
    validate: bool = False,
) -> dict:
    """A 100 Hz flight: 2 s takeoff, 20 s transport, 2 s hover, 1 s landing, known signals.

    Outside the transport the signals are far off (swing 20-40 deg, errors of
    1 m), so a wrong time window shows in every metric.
    """
    rng = np.random.default_rng(seed)
    rec = FlightRecorder(
        path,
        mission="indoor",
        controller=controller,
        targets=(TARGET1, TARGET2) if targets_in_metadata else None,
        validate=validate,
        background=False,
    )
    arrays: dict[str, list] = {"t_pos": [], "xi1": [], "xi2": [], "t_sw": [], "th": []}
    with rec:
        base = rec.now_ns()
        t_transport = base + 2 * NS
        t_land = t_transport + int(TRANSPORT_S * NS)
        for k in range(2500):
            t = base + k * 10_000_000
            s = (t - t_transport) / NS
            phase_ok = t_transport <= t < t_land
            if t == t_transport:
                ev = {"event": "phase", "phase": "transport"}
                if targets_in_event:
                    ev |= {"target_xi1": TARGET1, "target_xi2": TARGET2}
                if transport_event:
                    rec.record("/mission/event", t, ev)
            if t == t_land:
                rec.event("phase", t, phase="hover")
            if t == t_land + 2 * NS:
                rec.event("phase", t, phase="land")
            bad = np.array([1.0, 1.0, -1.0])
            p1 = TARGET1 + (OFF1 if phase_ok else bad)
            p2 = TARGET2 + (OFF2 if phase_ok else bad)
            # Vehicle 2 samples 4 ms later than vehicle 1; the swing sensor 3 ms later.
            rec.record(
                "/vehicle1/telemetry",
                t,
                {"vehicle": 1, "position": p1, "velocity": rng.normal(size=3)},
            )
            rec.record(
                "/vehicle2/telemetry",
                t + 4_000_000,
                {"vehicle": 2, "position": p2, "velocity": rng.normal(size=3)},
            )
            ts = t + 3_000_000
            th = float(theta_meas((ts - t_transport) / NS)) if phase_ok else math.radians(20)
            rec.record("/swing/sample", ts, {"swing_angle": th, "swing_rate": 0.0, "seq": k})
            xi_d = (TARGET1, TARGET2) if s >= 0 else (None, None)
            rec.record(
                "/control/input",
                t,
                {
                    "t": s,
                    "xi1": p1,
                    "xi2": p2,
                    "v1": [0, 0, 0],
                    "v2": [0, 0, 0],
                    "swing_angle": th,
                    "swing_rate": 0.0,
                    "xi1_d": xi_d[0],
                    "xi2_d": xi_d[1],
                },
            )
            rec.record(
                "/control/output",
                t,
                {
                    "t": s,
                    "controller": controller,
                    "thrust_vectors": rng.normal(size=6) + [0, 0, 20, 0, 0, 20],
                    "omega_hat": rng.normal(size=(6, 2)) if controller == "adaptive" else None,
                    "setpoints": [
                        {"vehicle": i, "q_ned_frd": [1, 0, 0, 0], "thrust_normalised": 0.5}
                        for i in (1, 2)
                    ],
                },
            )
            if truth:
                th_true = (
                    THETA0_TRUTH * math.exp(-max(s, 0) / TAU) if phase_ok else math.radians(40)
                )
                rec.record(
                    "/truth",
                    t + 1_000_000,
                    {
                        "xi1": TARGET1 + (TRUTH_OFF1 if phase_ok else bad),
                        "xi2": TARGET2 + (TRUTH_OFF2 if phase_ok else bad),
                        "swing_angle": th_true,
                    },
                )
            if phase_ok:
                arrays["t_pos"].append(s)
                arrays["xi1"].append(p1)
                arrays["xi2"].append(p2)
                arrays["t_sw"].append((ts - t_transport) / NS)
                arrays["th"].append(th)
    return {k: np.asarray(v) for k, v in arrays.items()}


@pytest.fixture(scope="module")
def flight(tmp_path_factory) -> tuple[Path, dict]:
    path = tmp_path_factory.mktemp("replay") / "flight.mcap"
    return path, write_synthetic_flight(path, validate=True)  # the writer's messages fit


def test_table_one_from_a_log_matches_the_known_signals(flight):
    path, _ = flight
    result = flight_tables(path)
    assert result.t0_source == "transport phase event"
    assert result.target_source == "mission event"
    assert (result.t_end_ns - result.t0_ns) / NS == pytest.approx(TRANSPORT_S)
    m = result.tables["measured"]
    # Window 6-17 s: the constant offsets; swing from t=0: the exponential's known values.
    np.testing.assert_allclose(m.e_xi1, np.abs(OFF1), atol=1e-9)
    np.testing.assert_allclose(m.e_xi2, np.abs(OFF2), atol=1e-9)
    np.testing.assert_allclose(
        m.final_error_m, [np.linalg.norm(OFF1), np.linalg.norm(OFF2)], atol=1e-9
    )
    t_first = 0.003
    assert m.theta_max_deg == pytest.approx(10.0 * math.exp(-t_first / TAU), rel=1e-9)
    mean_exact = 10.0 * TAU * (1 - math.exp(-TRANSPORT_S / TAU)) / TRANSPORT_S
    assert m.theta_mean_deg == pytest.approx(mean_exact, rel=0.01)
    # |theta| < 5 deg from t = TAU ln 2 on: the first swing sample after it.
    assert TAU * math.log(2) < m.t_s <= TAU * math.log(2) + 0.0101
    t = result.tables["truth"]
    np.testing.assert_allclose(t.e_xi1, np.abs(TRUTH_OFF1), atol=1e-9)
    np.testing.assert_allclose(t.e_xi2, np.abs(TRUTH_OFF2), atol=1e-9)
    assert t.theta_max_deg == pytest.approx(12.0, rel=1e-9)
    assert TAU * math.log(12 / 5) < t.t_s <= TAU * math.log(12 / 5) + 0.0101


def test_table_one_from_a_log_equals_table_one_of_the_signals_written(flight):
    path, arrays = flight
    result = flight_tables(path)
    direct = table_one(
        arrays["t_pos"],
        arrays["th"],
        arrays["xi1"],
        arrays["xi2"],
        TARGET1,
        TARGET2,
        swing_t=arrays["t_sw"],
    )
    got = result.tables["measured"]
    assert got.theta_max_deg == pytest.approx(direct.theta_max_deg, rel=1e-12)
    assert got.theta_mean_deg == pytest.approx(direct.theta_mean_deg, rel=1e-12)
    assert got.t_s == pytest.approx(direct.t_s, abs=1e-6)
    np.testing.assert_allclose(got.e_xi1, direct.e_xi1, atol=1e-12)
    np.testing.assert_allclose(got.e_xi2, direct.e_xi2, atol=1e-12)


def test_fallbacks_for_time_zero_and_targets(tmp_path):
    path = tmp_path / "bare.mcap"
    write_synthetic_flight(
        path, truth=False, transport_event=False, targets_in_event=False, targets_in_metadata=False
    )
    result = flight_tables(path)
    assert "truth" not in result.tables
    assert result.t0_source.startswith("first control output")
    assert result.target_source == "control input (desired positions)"
    np.testing.assert_allclose(result.targets[0], TARGET1)
    # Time zero is the takeoff now, the window reaches into the takeoff's 20 deg swing.
    assert result.tables["measured"].theta_max_deg == pytest.approx(20.0)

    meta = tmp_path / "meta.mcap"
    write_synthetic_flight(meta, truth=False, targets_in_event=False)
    result = flight_tables(meta)
    assert result.target_source == "log metadata"
    np.testing.assert_allclose(result.tables["measured"].e_xi1, np.abs(OFF1), atol=1e-9)


def test_log_without_what_table_one_needs(tmp_path):
    path = tmp_path / "empty.mcap"
    with FlightRecorder(path) as rec:
        rec.event("info", message="nothing flown")
    with pytest.raises(ReplayError, match="no transport phase event and no control output"):
        flight_tables(path)


def test_truncated_log_replays_and_says_what_was_lost(tmp_path, flight, capsys):
    path, _ = flight
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    assert cli_main(["replay", str(cut)]) == 0
    out = capsys.readouterr().out
    assert "INCOMPLETE" in out and "log truncated after t=" in out
    assert "messages recovered" in out
    assert "Table I (indoor)" in out and "adaptive (measured)" in out
    assert cli_main(["replay", str(cut), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["log"]["complete"] is False
    assert doc["log"]["note"].startswith("log truncated after t=")
    assert set(doc["measured"]) >= {"theta_max_deg", "theta_mean_deg", "t_s", "e_xi1", "e_xi2"}


def test_cli_json_matches_the_tables(flight, capsys):
    path, _ = flight
    assert cli_main(["replay", str(path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    result = flight_tables(path)
    assert doc["measured"] == json.loads(json.dumps(result.tables["measured"].to_json()))
    assert doc["truth"] == json.loads(json.dumps(result.tables["truth"].to_json()))
    assert doc["log"]["complete"] is True and doc["log"]["target_source"] == "mission event"
    assert doc["measured"]["e_xi1"] == pytest.approx(list(np.abs(OFF1)), abs=1e-9)


def test_cli_rates_lists_every_channel(flight, capsys):
    path, _ = flight
    assert cli_main(["replay", str(path), "--rates"]) == 0
    out = capsys.readouterr().out
    lines = {
        line.split()[0]: line.split()[1:] for line in out.splitlines() if line.startswith("  /")
    }
    assert lines["/swing/sample"] == ["2500", "100.0", "100"]
    assert lines["/mission/event"][-1] == "event"
    # No control_rate_hz metadata: 100 Hz is assumed; the synthetic flight
    # meets it on every channel it has, and has no loop timing at all.
    assert [line.strip() for line in out.splitlines() if "RATE:" in line] == [
        "RATE: /control/timing: no messages, expected 100 msg/s"
    ]


def test_cli_text_prints_both_sources_and_several_logs(tmp_path, flight, capsys):
    path, _ = flight
    pid = tmp_path / "pid.mcap"
    write_synthetic_flight(pid, truth=False, controller="pid")
    assert cli_main(["replay", str(path), str(pid)]) == 0
    out = capsys.readouterr().out
    # One mission: in the title; the rows name the controllers (fitting 80 columns).
    assert "Table I (indoor)" in out
    for label in ("adaptive (measured)", "adaptive (truth)", "pid (measured)"):
        assert label in out
    assert "pid (truth)" not in out
    assert max(len(line) for line in out.splitlines() if not line.startswith("log ")) <= 80


def test_cli_errors_for_non_mcap_and_missing_files(tmp_path, capsys):
    text = tmp_path / "flight.mcap"
    text.write_text("hello")
    assert cli_main(["replay", str(text)]) == 2
    err = capsys.readouterr().err
    assert f"not an MCAP file: {text} (bad magic)" in err
    empty = tmp_path / "empty.mcap"
    empty.touch()
    assert cli_main(["replay", str(empty), "--json"]) == 2
    assert "(empty file)" in capsys.readouterr().err
    assert cli_main(["replay", str(tmp_path / "nope.mcap")]) == 2
    assert "no such log file" in capsys.readouterr().err


def test_plots_are_written(tmp_path, flight, capsys):
    path, _ = flight
    out_dir = tmp_path / "plots"
    assert cli_main(["replay", str(path), "--plot", str(out_dir)]) == 0
    own = out_dir / path.stem
    names = sorted(p.name for p in own.iterdir())
    assert names == [
        "control_inputs.png",
        "drag_estimates.png",
        "position_errors.png",
        "swing_angle.png",
    ]
    assert (out_dir / "swing.png").exists() and (out_dir / "swing.pdf").exists()
    for png in own.iterdir():
        data = png.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, png.name
    assert "wrote" in capsys.readouterr().out


def test_pid_log_has_no_drag_plot(tmp_path):
    from groundstation.flightlog.plots import plot_flight

    path = tmp_path / "pid.mcap"
    write_synthetic_flight(path, truth=False, controller="pid")
    written = plot_flight(flight_tables(read_log(path)), tmp_path / "p")
    assert sorted(p.name for p in written) == [
        "control_inputs.png",
        "position_errors.png",
        "swing_angle.png",
    ]


def test_console_entry_point_runs_replay(flight):
    path, _ = flight
    done = subprocess.run(
        [sys.executable, "-m", "groundstation.cli", "replay", str(path), "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    theta_max = json.loads(done.stdout)["measured"]["theta_max_deg"]
    assert theta_max == pytest.approx(10.0 * math.exp(-0.003 / TAU), rel=1e-9)


def test_transport_metrics_from_a_log_match_the_known_signals(flight, capsys):
    path, _ = flight
    result = flight_tables(path)
    m, t = result.metrics["measured"], result.metrics["truth"]
    # Off target by OFF1/OFF2 (> 5 cm) all along: never arrives.
    assert m.arrival_s is None and t.arrival_s is None
    # |theta| >= 5 deg until TAU ln 2 (measured, 10 deg at 0) and TAU ln 12/5 (truth, 12 deg).
    assert m.time_above_5_deg_s == pytest.approx(TAU * math.log(2), abs=0.02)
    assert t.time_above_5_deg_s == pytest.approx(TAU * math.log(12 / 5), abs=0.02)
    # Tracking along the reference (/control/input's xi_d: the targets here).
    assert m.rms_tracking_m == pytest.approx((np.linalg.norm(OFF1), np.linalg.norm(OFF2)))
    assert t.rms_tracking_m == pytest.approx(
        (np.linalg.norm(TRUTH_OFF1), np.linalg.norm(TRUTH_OFF2))
    )
    assert m.peak_thrust == pytest.approx(0.5)
    assert math.isnan(m.min_tension_n)  # no cable tensions in this log's truth
    assert cli_main(["replay", str(path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["metrics"]["measured"]["arrival_s"] is None
    assert doc["metrics"]["truth"]["time_above_5_deg_s"] == pytest.approx(t.time_above_5_deg_s)
