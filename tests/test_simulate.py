"""The offline simulator: both controllers fly both paper missions against the physics world."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from groundstation.missions import load_mission
from sim_bridge.plant import world_config
from sim_bridge.simulate import simulate


@pytest.fixture(scope="module", params=["indoor", "outdoor"])
def mission(request):
    return load_mission(request.param)


def calm(mission):
    """The mission with its mean wind removed (gusts kept)."""
    world = dict(mission.table("world"))
    world["wind"] = {**world.get("wind", {}), "mean": [0.0, 0.0, 0.0]}
    return mission.with_tables(world=world)


@pytest.mark.parametrize("controller", ["adaptive", "pid"])
def test_reaches_targets_with_decaying_swing(mission, controller):
    if controller == "adaptive":
        # As printed, (35) has no integral action: a steady wind leaves an offset (next test).
        mission = calm(mission)
    r = simulate(mission, controller, 25.0)
    assert r.table.final_error_m[0] < 0.05 and r.table.final_error_m[1] < 0.05
    theta = np.abs(np.degrees(r.swing_angle))
    early = theta[r.t <= 8.0].max()
    late = theta[r.t >= 20.0].max()
    assert early > 3.0, "the transport must excite a swing, or this test proves nothing"
    assert late < 0.5 * early, f"swing did not decay: {early:.1f} deg -> {late:.1f} deg"
    # the metrics are those of the recorded signals
    assert r.table.theta_max_deg == pytest.approx(theta.max())
    assert r.t[-1] == pytest.approx(25.0)


def test_deterministic_for_a_seed():
    m = load_mission("outdoor")  # wind gusts and sensor noise are random
    a = simulate(m, "adaptive", 3.0, seed=5)
    b = simulate(m, "adaptive", 3.0, seed=5)
    c = simulate(m, "adaptive", 3.0, seed=6)
    np.testing.assert_array_equal(a.xi1, b.xi1)
    assert not np.array_equal(a.xi1, c.xi1)


def test_cli_json():
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "groundstation.cli",
            "simulate",
            "indoor",
            "--controller",
            "pid",
            "--duration",
            "18",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    data = json.loads(out.stdout)
    # Today's keys stay; the newer metrics and the run's outcome are added.
    assert set(data) == {
        "theta_max_deg",
        "theta_mean_deg",
        "t_s",
        "e_xi1",
        "e_xi2",
        "final_error_m",
        "arrival_s",
        "min_tension_n",
        "outcome",
    }
    assert data["outcome"]["status"] == "completed" and data["min_tension_n"] > 0
    assert len(data["e_xi1"]) == 3 and len(data["final_error_m"]) == 2
    assert all(isinstance(v, float) for v in data["e_xi1"])


def test_cli_bad_mission_names_key(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text(load_mission("indoor").source_text.replace("mo = 0.43", "mo = -1"))
    out = subprocess.run(
        [sys.executable, "-m", "groundstation.cli", "simulate", str(p)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2
    assert "system.mo" in out.stderr and "positive" in out.stderr


def test_adaptive_controller_as_printed_is_blown_off_target_by_steady_wind():
    """Phi_hat is proportional to velocities: at rest only Kp e opposes the wind's drag."""
    m = load_mission("outdoor")
    wind = np.asarray(world_config(m).wind.mean)
    assert np.linalg.norm(wind) > 0.5
    r = simulate(m, "adaptive", 25.0)
    cfg = world_config(m)
    kp = np.asarray(m.control.adaptive.kp)
    for i, xi, target in ((0, r.xi1, m.target.xi1), (1, r.xi2, m.target.xi2)):
        offset = xi[r.t >= 20.0].mean(axis=0) - target
        # blown downwind, by about the rotor drag over the stiffness (the cargo's share adds to it)
        assert offset[:2] @ wind[:2] > 0
        predicted = cfg.drag.rotor_drag[0] * wind[:2] / kp[3 * i : 3 * i + 2]
        ratio = np.linalg.norm(offset[:2]) / np.linalg.norm(predicted)
        assert 0.8 < ratio < 2.0, (offset, predicted)
    # PID's integrator removes the same offset
    p = simulate(m, "pid", 25.0)
    assert max(p.table.final_error_m) < 0.05
