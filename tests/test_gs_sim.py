"""The sim supervisor's pieces: TOML writing, child processes and their teardown; the live view."""

from __future__ import annotations

import io
import math
import os
import re
import sys
import time

import numpy as np
import pytest
import tomllib

from groundstation.flight.truth import truth_message
from groundstation.flight.view import LiveView, ViewSnapshot, render
from groundstation.missions import load_mission
from twinlift.errors import ConfigError
from twinlift.procs import ChildProcess, ChildProcessError
from twinlift.tables import dump_toml

pytestmark = pytest.mark.timeout(60)


def test_dump_toml_round_trips_a_mission():
    raw = load_mission("indoor").raw
    raw = {**raw, "links": {"vehicles": ["udpin://127.0.0.1:1", "udpin://127.0.0.1:2"]}}
    raw["emulator"] = {"vehicle1": {"gcs_port": 5}, "telemetry": {"heartbeat_hz": 20.0}}
    text = dump_toml(raw)
    assert tomllib.loads(text) == raw
    with pytest.raises(ConfigError, match="world.x: cannot write nan"):
        dump_toml({"world": {"x": math.nan}})


def test_child_wait_line_and_its_errors():
    c = ChildProcess("talker", [sys.executable, "-c", "print('hello 42', flush=True)"]).start()
    try:
        assert c.wait_line(re.compile(r"hello (\d+)"), 10).group(1) == "42"
        assert c.wait_line("hello 4", 10)  # a str is literal
        with pytest.raises(
            ChildProcessError, match="talker exited with 0 before printing 'never':\nhello 42"
        ):
            c.wait_line("never", 10)
    finally:
        c.stop()
    silent = ChildProcess("mute", [sys.executable, "-c", "import time; time.sleep(30)"]).start()
    try:
        with pytest.raises(ChildProcessError, match="mute: no 'ready' within 0.3 s"):
            silent.wait_line("ready", 0.3)
    finally:
        silent.stop()


def test_child_stop_kills_its_whole_group_even_if_it_ignores_sigterm(tmp_path):
    pidfile = tmp_path / "grandchild.pid"
    code = (
        "import os, signal, subprocess, sys, time\n"
        "signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
        "p = subprocess.Popen([sys.executable, '-c', "
        "'import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); time.sleep(60)'])\n"
        f"open({str(pidfile)!r}, 'w').write(str(p.pid))\n"
        "print('up', flush=True)\n"
        "time.sleep(60)\n"
    )
    c = ChildProcess("stubborn", [sys.executable, "-c", code]).start()
    c.wait_line("up", 10)
    grandchild = int(pidfile.read_text())
    t0 = time.monotonic()
    rc = c.stop(timeout_s=0.5)
    assert rc == -9 and time.monotonic() - t0 < 5
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        try:
            os.kill(grandchild, 0)
        except ProcessLookupError:
            break
        # A zombie until its parent (already gone) is reaped by init: check its state.
        try:
            with open(f"/proc/{grandchild}/stat") as f:
                if f.read().split()[2] == "Z":
                    break
        except FileNotFoundError:
            break
        time.sleep(0.05)
    else:
        pytest.fail(f"grandchild {grandchild} survived the group kill")


def test_missing_program_is_a_clear_error():
    with pytest.raises(ChildProcessError, match="nope: cannot start /nonexistent/prog"):
        ChildProcess("nope", ["/nonexistent/prog"]).start()


def test_truth_record_becomes_the_logs_truth_message():
    rec = {
        "truth": True,
        "seq": 3,
        "t": 1.5,
        "vehicles": [
            {
                "position": [1, 2, 3],
                "velocity": [0, 0, 0],
                "attitude": [1, 0, 0, 0],
                "body_rates": [0, 0, 0],
                "thrust": 0.5,
                "on_ground": False,
            },
            {
                "position": [4, 5, 6],
                "velocity": [0, 0, 1],
                "attitude": [1, 0, 0, 0],
                "body_rates": [0, 0, 0],
                "thrust": 0.4,
                "on_ground": False,
            },
        ],
        "cargo": {"position": [2, 3, 0.5], "velocity": [0, 0, 0], "on_ground": False},
        "swing_angle": 0.1,
        "swing_rate": -0.2,
        "cable_tensions": [3.0, 2.5],
    }
    m = truth_message(rec)
    assert m["xi1"] == [1, 2, 3] and m["xi2"] == [4, 5, 6] and m["v2"] == [0, 0, 1]
    assert m["t_sim_s"] == 1.5 and m["swing_angle"] == 0.1 and m["cable_tensions"] == [3.0, 2.5]
    assert m["cargo_position"] == [2, 3, 0.5] and m["truth"] is True
    assert truth_message({"xi1": [0, 0, 0]}) == {"xi1": [0, 0, 0]}


def test_view_renders_phase_errors_swing_and_health():
    s = ViewSnapshot(
        mission="indoor",
        controller="pid",
        phase="transport",
        t=3.25,
        e_xi1=np.array([0.03, 0.04, 0.0]),
        e_xi2=None,
        swing_angle=math.radians(-4.5),
        ticks=325,
        missed_deadlines=2,
        stale={"swing": 3, "telemetry1": 0},
        saturations=1,
        latency_s=0.0012,
        ages={"telemetry1": 0.004, "swing": 0.006},
        modes=("OFFBOARD", "HOLD"),
    )
    line1, line2 = render(s)
    assert "[indoor/pid] transport" in line1 and "t=  3.25s" in line1
    assert "|e1|= 0.050m" in line1 and "|e2|=   --" in line1 and "θs= -4.50°" in line1
    assert "modes=OFFBOARD/HOLD" in line1
    assert "missed=2" in line2 and "sat=1" in line2 and "latency=  1.2ms" in line2
    assert "stale swing:3" in line2 and "telemetry1:0" not in line2
    buf = io.StringIO()
    LiveView(lambda: s, stream=buf).draw()
    assert buf.getvalue().count("\n") == 1 and "transport" in buf.getvalue()


def test_sim_and_fly_take_controller_lists_and_a_reference(tmp_path, capsys):
    from groundstation.cli import build_parser, main

    def parse(*argv):
        return build_parser(list(argv)).parse_args(list(argv))

    assert parse("sim", "indoor", "--controller", "all").controller == [
        "adaptive",
        "pid",
        "antiswing",
    ]
    assert parse("sim", "indoor", "--controller", "both").controller == ["adaptive", "pid"]
    args = parse("sim", "indoor", "--controller", "pid,antiswing", "--reference", "shaped")
    assert args.controller == ["pid", "antiswing"] and args.reference == "shaped"
    assert parse("sim", "indoor").reference is None  # the mission's
    fly = parse("fly", "indoor", "--controller", "antiswing", "--reference", "smooth")
    assert (fly.controller, fly.reference) == ("antiswing", "smooth")
    for argv in (
        ("sim", "indoor", "--controller", "pid,lqr"),
        ("sim", "indoor", "--reference", "zigzag"),
        ("fly", "indoor", "--controller", "all"),
    ):
        with pytest.raises(SystemExit):
            parse(*argv)
    # A reference that cannot fly is refused before any process starts (exit 2).
    raw = load_mission("indoor").raw
    raw = {**raw, "limits": {"geofence_max": [10.0, 10.0, 1.7]}}
    path = tmp_path / "low.toml"
    path.write_text(dump_toml(raw))
    capsys.readouterr()
    for command in ("sim", "fly"):
        argv = [command, str(path), "--reference", "smooth", "--no-view", "--insecure"]
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert f"groundstation {command}: " in err and "above the geofence maximum" in err


def test_a_calibration_refused_every_time_flies_with_the_emulated_imus_zero(
    tmp_path, monkeypatch, capsys
):
    """Three refusals (cargo not still) write the zero the emulated IMU's mounting implies."""
    import math
    import sys

    import sim_bridge.stack as stack
    from swing_sensor.config import load_config

    tries = tmp_path / "tries"
    script = (
        "import sys, pathlib; p = pathlib.Path(sys.argv[1]); "
        "p.write_text(p.read_text() + 'x' if p.exists() else 'x'); "
        "print('calibration refused: cargo not still: angle std 0.343 deg > 0.3 deg'); "
        "sys.exit(3)"
    )
    monkeypatch.setattr(
        stack, "console_command", lambda _name: [sys.executable, "-c", script, str(tries)]
    )
    mission = load_mission("indoor")
    s = stack.EmulatedStack(mission, tmp_path, routers=False)
    s.imu_pty = "/dev/null"

    class Emu:
        returncode = None

    cfg = tmp_path / "swing-sensor.toml"
    s._calibrate(cfg, Emu())  # type: ignore[arg-type]
    assert tries.read_text() == "x" * stack.CALIBRATION_ATTEMPTS
    from sim_bridge.config import EmulatorConfig

    imu = EmulatorConfig.from_dict(mission.raw.get("emulator"), source=mission.source).imu
    want = math.radians(imu.mounting_offset_deg + imu.bias_deg)
    assert load_config(cfg).calibration.offset_rad == pytest.approx(want)
    err = capsys.readouterr().err
    assert "calibration refused 3 times" in err and "cargo not still" in err
