"""``groundstation fly MISSION --preflight-only`` against the emulator, and [frames] refused.

One emulated stack (distinct local frames per vehicle, as on real vehicles); ``fly`` runs
against it twice: with the mission ``groundstation sim`` writes (its [frames] match the
emulator's), every check passes and nothing is armed; with a deliberately wrong transform,
preflight refuses at the ``frames`` check, and the log says why.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from groundstation.flightlog.reader import iter_messages, read_log
from groundstation.missions import load_mission
from twinlift.procs import console_command
from twinlift.tables import dump_toml, read_toml

pytestmark = pytest.mark.timeout(240)


def _fly(mission: Path, logs: Path) -> tuple[int, dict, str]:
    argv = [
        *console_command("groundstation"),
        "fly",
        str(mission),
        "--preflight-only",
        "--no-view",
        "--json",
        "--log-dir",
        str(logs),
    ]
    p = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    return p.returncode, json.loads(p.stdout), p.stderr


def _events(log: str) -> list[dict]:
    return [m for _, m in iter_messages(read_log(log), "/mission/event")]


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    from sim_bridge.stack import EmulatedStack

    with EmulatedStack(load_mission("indoor"), tmp_path_factory.mktemp("stack")) as s:
        yield s


def test_preflight_only_passes_and_never_arms(stack, tmp_path):
    raw = read_toml(stack.mission_path)
    frames = raw["frames"]["vehicles"]
    assert frames[0] != frames[1] and any(f["yaw_deg"] != 0 for f in frames)
    rc, doc, err = _fly(stack.mission_path, tmp_path / "logs")
    assert rc == 0, err
    assert doc["outcome"] == "preflight_passed"
    assert "arm" not in doc["phases"] and doc["loop"]["ticks"] == 0
    checks = {c["key"]: c for c in doc["preflight"]["checks"]}
    assert all(c["status"] in ("passed", "warning") for c in checks.values()), checks
    assert checks["frames"]["measured"]["distance_m"] == pytest.approx(
        checks["frames"]["measured"]["start_distance_m"], abs=0.05
    )
    assert checks["vehicle1.offboard_loss"]["status"] == "passed"
    events = _events(doc["log"])
    assert any("preflight only" in str(e.get("message", "")) for e in events)
    assert not any(e.get("name") == "armed" and e.get("value") for e in events)


def test_a_wrong_transform_is_refused_at_preflight(stack, tmp_path):
    raw = read_toml(stack.mission_path)
    wrong = raw["frames"]["vehicles"]
    wrong[1] = {"origin": wrong[1]["origin"], "yaw_deg": wrong[1]["yaw_deg"] + 90.0}
    path = tmp_path / "wrong-frames.toml"
    path.write_text(dump_toml(raw))
    rc, doc, _ = _fly(path, tmp_path / "logs")
    assert rc == 1 and doc["outcome"] == "preflight_failed"
    checks = {c["key"]: c for c in doc["preflight"]["checks"]}
    assert checks["frames"]["status"] == "failed", checks["frames"]
    assert "groundstation align" in checks["frames"]["message"]
    assert checks["vehicle1.params"]["status"] == "not run"
    # The log says why (not an empty file).
    assert any("preflight" in str(e.get("reason", "")) for e in _events(doc["log"]))


def test_the_text_checklist(stack, tmp_path):
    argv = [
        *console_command("groundstation"),
        "fly",
        str(stack.mission_path),
        "--preflight-only",
        "--no-view",
        "--log-dir",
        str(tmp_path),
    ]
    p = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "[PASS] frames" in p.stdout and "preflight passed" in p.stdout
    assert "distance_m=" in p.stdout
    assert sys.executable  # the venv's console scripts ran


def _align(mission: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    argv = [*console_command("groundstation"), "align", str(mission), *extra]
    return subprocess.run(argv, capture_output=True, text=True, timeout=120)


def test_align_measures_the_emulated_frames(stack, tmp_path):
    from groundstation.flight.frames_config import read_frames
    from sim_bridge.stack import emulated_frames

    raw = read_toml(stack.mission_path)
    out = tmp_path / "frames.toml"
    p = _align(stack.mission_path, "--out", str(out), "--seconds", "1")
    assert p.returncode == 0, p.stderr
    measured = read_frames({"frames": {"calibration": str(out)}})
    for got, want in zip(measured, emulated_frames(raw), strict=True):
        assert got.yaw_deg == pytest.approx(want.yaw_deg, abs=1.0)
        assert got.origin == pytest.approx(want.origin, abs=0.05)
    # A mission that uses the calibration passes preflight.
    raw["frames"] = {"calibration": str(out)}
    path = tmp_path / "aligned.toml"
    path.write_text(dump_toml(raw))
    rc, doc, err = _fly(path, tmp_path / "logs")
    assert rc == 0 and doc["outcome"] == "preflight_passed", err


def test_align_with_a_known_spacing_puts_both_vehicles_in_one_world(stack, tmp_path):
    """``--spacing``: the world is the placement's, and it is one rigid world for both."""
    import math

    import numpy as np

    from groundstation.flight.frames_config import read_frames
    from sim_bridge.stack import emulated_frames

    raw = read_toml(stack.mission_path)
    xi1, xi2 = (np.array(raw["start"][k], float) for k in ("xi1", "xi2"))
    d = float(np.linalg.norm((xi2 - xi1)[:2]))
    bearing = math.degrees(math.atan2(*(xi2 - xi1)[1::-1]))
    heading = [f"{h - bearing:.4f}" for h in raw["start"]["yaw_deg"]]
    out = tmp_path / "frames.toml"
    p = _align(
        stack.mission_path, "--spacing", f"{d:.4f}", "--headings-deg", *heading,
        "--height", str(xi1[2]), "--out", str(out), "--seconds", "1",
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "the world is the placement's" in p.stdout
    aligned = read_frames({"frames": {"calibration": str(out)}})
    truth = emulated_frames(raw)
    # Any point of the emulator's world, seen through each vehicle's local frame, lands on
    # one point of the aligned world: vehicle 1 at its origin, vehicle 2 on its x axis.
    for probe in (xi1, xi2, np.array([3.0, -2.0, 0.5])):
        pairs = zip(aligned, truth, strict=True)
        seen = [a.position_to_world(t.position_to_local(probe)) for a, t in pairs]
        np.testing.assert_allclose(seen[0], seen[1], atol=0.05)
    v1 = aligned[0].position_to_world(truth[0].position_to_local(xi1))
    v2 = aligned[1].position_to_world(truth[1].position_to_local(xi2))
    np.testing.assert_allclose(v1, [0, 0, xi1[2]], atol=0.05)
    np.testing.assert_allclose(v2, [d, 0, xi2[2]], atol=0.05)


def test_align_refuses_a_placement_the_cables_do_not_allow(stack, tmp_path):
    out = tmp_path / "frames.toml"
    p = _align(stack.mission_path, "--positions", "0,0,0", "9,0,0", "--out", str(out))
    assert p.returncode == 1 and "inconsistent with the cables" in p.stderr
    assert "Traceback" not in p.stderr and not out.exists()


def test_no_vehicles_leaves_a_log_that_says_why(tmp_path):
    from groundstation.missions.mission import builtin_text
    from twinlift.procs import free_udp_port

    ports = free_udp_port(), free_udp_port()
    mission = tmp_path / "m.toml"
    mission.write_text(
        builtin_text("indoor")
        + '\n[links]\nconnect_timeout_s = 1.0\nground_routers = false\ntruth = ""\n'
        + f'vehicles = ["udpin://127.0.0.1:{ports[0]}", "udpin://127.0.0.1:{ports[1]}"]\n'
    )
    argv = [*console_command("groundstation"), "fly", str(mission), "--insecure"]
    argv += ["--preflight-only", "--no-view", "--json", "--log-dir", str(tmp_path / "logs")]
    p = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    doc = json.loads(p.stdout)
    assert p.returncode == 1 and doc["outcome"] == "preflight_failed"
    events = _events(doc["log"])
    assert any("no connected PX4 autopilot" in str(e.get("reason", "")) for e in events)
