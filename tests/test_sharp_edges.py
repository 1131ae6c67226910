"""A user's mistakes end in one line saying what is wrong, never a traceback.

Non-UTF-8 files, impossible durations, log directories and output files that cannot be
written (refused before the run), the emulated IMU's angle ranges and the sensor's wrap,
and a mission that names an IMU symlink outside the run directories.
"""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

from sim_bridge.config import EmulatorConfig, EmulatorConfigError, run_directories
from swing_sensor.imu import WitMotionDecoder
from swing_sensor.witmotion import (
    angle_about_y,
    decode_frame,
    encode_angle,
    encode_angular_rate,
    euler_in_range,
)
from twinlift.cli_checks import writable_dir_problem, writable_file_problem
from twinlift.procs import console_command

LATIN1 = b'[mission]\nname = "caf\xe9"\n'


def _run(name: str, *args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*console_command(name), *args], capture_output=True, text=True, timeout=timeout
    )


def _refused(p: subprocess.CompletedProcess[str], *words: str) -> None:
    assert p.returncode != 0, p.stdout
    assert "Traceback" not in p.stderr, p.stderr
    for w in words:
        assert w in p.stderr, p.stderr


@pytest.mark.parametrize(
    "command",
    [
        ("groundstation", "simulate", "{f}"),
        ("groundstation", "fly", "{f}", "--preflight-only"),
        ("groundstation", "align", "{f}"),
        ("sim-bridge", "run", "{f}"),
        ("swing-sensor", "run", "--config", "{f}"),
        ("onboard", "router", "--config", "{f}"),
    ],
)
def test_non_utf8_files(command, tmp_path):
    f = tmp_path / "latin1.toml"
    f.write_bytes(LATIN1)
    p = _run(command[0], *(a.format(f=f) for a in command[1:]))
    _refused(p, "not UTF-8")


@pytest.mark.parametrize("value", ["nan", "-1", "0", "1e12", "inf", "soon"])
def test_simulate_duration(value):
    _refused(_run("groundstation", "simulate", "indoor", "--duration", value), "--duration")


@pytest.mark.parametrize("value", ["nan", "-1", "inf"])
def test_sim_bridge_duration(value):
    _refused(_run("sim-bridge", "run", "indoor", "--duration", value), "--duration")


def test_sim_bridge_stats_json_checked_before_the_run(tmp_path):
    # A file in place of the directory: nothing can be written there (even as root).
    blocker = tmp_path / "file"
    blocker.write_text("")
    p = _run(
        "sim-bridge", "run", "indoor", "--duration", "600", "--stats-json", f"{blocker}/s.json"
    )
    _refused(p, "--stats-json")
    assert "sim-bridge: ready" not in p.stdout + p.stderr  # refused before anything ran
    ok = tmp_path / "stats.json"
    p = _run("sim-bridge", "run", "indoor", "--duration", "0.2", "--stats-json", str(ok))
    assert p.returncode == 0, p.stderr
    assert "bridge" in json.loads(ok.read_text())


@pytest.mark.parametrize("where", ["/proc/twinlift-logs", "{tmp}/file/logs"])
@pytest.mark.parametrize("command", ["fly", "sim"])
def test_log_dir_that_cannot_be_written(command, where, tmp_path):
    (tmp_path / "file").write_text("")
    p = _run(
        "groundstation",
        command,
        "indoor",
        "--insecure",
        "--no-view",
        "--log-dir",
        where.format(tmp=tmp_path),
    )
    _refused(p, "--log-dir")


def test_write_checks(tmp_path):
    assert writable_dir_problem(tmp_path / "new" / "dir") is None
    assert (tmp_path / "new" / "dir").is_dir() and not list((tmp_path / "new" / "dir").iterdir())
    (tmp_path / "f").write_text("x")
    assert "not a directory" in writable_dir_problem(tmp_path / "f")
    assert "is a directory" in writable_file_problem(tmp_path)
    assert "does not exist" in writable_file_problem(tmp_path / "nope" / "x.json")
    assert writable_file_problem(tmp_path / "f") is None
    assert (tmp_path / "f").read_text() == "x"  # untouched


# -- the IMU's angles ------------------------------------------------------------------------
def _decode_angle(roll: float, pitch: float, yaw: float):
    return decode_frame(encode_angle(roll, pitch, yaw)).payload


@pytest.mark.parametrize("theta_deg", np.arange(-179.0, 180.0, 7.0))
def test_witmotion_ranges_and_the_wrap(theta_deg):
    theta = math.radians(theta_deg)
    roll, pitch, yaw = euler_in_range(0.01, theta, 2.0)
    a = _decode_angle(roll, pitch, yaw)
    assert -math.pi / 2 - 1e-9 <= a.pitch <= math.pi / 2 + 1e-9
    assert -math.pi <= a.roll < math.pi and -math.pi <= a.yaw < math.pi
    # The sensor unfolds the wrap: the rotation about y is read back whole.
    got = angle_about_y(a.roll, a.pitch)
    assert math.remainder(got - theta, 2 * math.pi) == pytest.approx(0.0, abs=2e-3)


def test_decoder_reads_a_swing_past_90_degrees():
    dec = WitMotionDecoder()
    angles = []
    for deg in (80.0, 95.0, 120.0, -100.0):
        r, p, y = euler_in_range(0.0, math.radians(deg), 0.0)
        ticks = dec.feed(encode_angular_rate(0.0, 0.1, 0.0) + encode_angle(r, p, y), 0.0)
        angles.append(math.degrees(ticks[0].angle_y))
    assert angles == pytest.approx([80.0, 95.0, 120.0, -100.0], abs=0.05)


def test_emulated_imu_angles_within_witmotion_ranges():
    from sim_bridge.config import ImuConfig
    from sim_bridge.sensors.imu import CargoImu

    imu = CargoImu(ImuConfig(mounting_offset_deg=30.0), np.random.default_rng(3))
    p1, p2 = np.array([-0.8, 0.0, 1.0]), np.array([0.8, 0.0, 1.0])
    for k, theta_deg in enumerate(np.linspace(-170, 170, 35)):
        s = imu.sample(0.01 * k, p1, p2, np.zeros(3), math.radians(theta_deg), 0.0)
        roll, pitch, yaw = s.angle
        assert abs(pitch) <= math.pi / 2 + 1e-12, theta_deg
        assert -math.pi <= roll < math.pi and -math.pi <= yaw < math.pi
        want = math.radians(theta_deg + 30.0)
        assert math.remainder(angle_about_y(roll, pitch) - want, 2 * math.pi) == pytest.approx(
            0.0, abs=0.05
        )


# -- the mission's files -----------------------------------------------------------------
@pytest.mark.parametrize(
    "link", ["/etc/twinlift-imu", "/tmp/../etc/imu", "relative/imu", "/home/someone/.bashrc"]
)
def test_mission_imu_link_outside_run_directories_is_refused(link):
    with pytest.raises(EmulatorConfigError) as e:
        EmulatorConfig.from_dict({"imu": {"link": link}})
    assert e.value.key == "emulator.imu.link"


def test_mission_imu_link_inside_run_directories(tmp_path):
    root = run_directories()[0]
    cfg = EmulatorConfig.from_dict({"imu": {"link": f"{root}/twinlift-imu"}})
    assert Path(cfg.imu.link).parent == Path(root)
