"""Closed loops on the physics world: references, the anti-swing controller, outcomes and warnings.

Every flight is seeded (wind gusts, sensor noise); the margins are set against what
the controllers achieve so that a change of seed does not flip them (two seeds where a
margin is tight).
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest

from groundstation.core.controllers import CONTROLLERS, ControlOutput
from groundstation.core.references import Hold
from groundstation.missions import load_mission
from sim_bridge import simulate as simulate_module
from sim_bridge.plant import make_world, start_swing
from sim_bridge.simulate import simulate

INDOOR = load_mission("indoor")
OUTDOOR = load_mission("outdoor")


def max_swing(r):
    return float(np.degrees(np.abs(r.swing_angle)).max())


def swing_after(r, t):
    return float(np.degrees(np.abs(r.swing_angle[r.t >= t])).max())


def test_the_default_reference_is_the_papers_step():
    a = simulate(INDOOR, "pid", 4.0)
    b = simulate(INDOOR, "pid", 4.0, reference=Hold(INDOOR.target.xi1, INDOOR.target.xi2))
    np.testing.assert_array_equal(a.xi1, b.xi1)
    np.testing.assert_array_equal(a.thrust_vectors, b.thrust_vectors)
    assert a.reference == "step" and a.outcome.ok


@pytest.mark.parametrize("seed", [1, 2])
def test_antiswing_with_a_shaped_reference_halves_the_swing_of_pid_with_a_step(seed):
    pid = simulate(INDOOR, "pid", 15.0, seed, reference="step")
    anti = simulate(INDOOR, "antiswing", 15.0, seed, reference="shaped")
    assert max_swing(anti) < 0.5 * max_swing(pid), (max_swing(anti), max_swing(pid))
    assert max(anti.table.final_error_m) < 0.05
    assert anti.metrics.arrival_s is not None and anti.metrics.arrival_s < 8.0
    assert anti.outcome.ok and pid.outcome.ok


@pytest.mark.parametrize("seed", [1, 2])
def test_antiswing_smooth_transport_meets_the_swing_and_arrival_goals_with_margin(seed):
    r = simulate(INDOOR, "antiswing", 12.0, seed, reference="smooth")
    assert max_swing(r) < 3.3  # goal 3 deg offline
    assert r.metrics.time_above_5_deg_s == 0.0
    assert r.metrics.arrival_s is not None and r.metrics.arrival_s < 5.5  # goal 5 s
    assert max(r.table.final_error_m) < 0.01  # goal 1 cm
    assert set(r.modes) == {"lqr"}


def test_an_initial_swing_is_damped_within_3_s_while_hovering():
    start = dict(INDOOR.table("start"))
    hover = INDOOR.with_tables(
        start={**start, "theta_s_deg": 20.0}, target={"xi1": start["xi1"], "xi2": start["xi2"]}
    )
    anti = simulate(hover, "antiswing", 8.0)
    pid = simulate(hover, "pid", 8.0)
    assert max_swing(anti) == pytest.approx(20.0, abs=0.5)  # it did start swinging
    assert swing_after(anti, 3.0) < 5.0
    assert swing_after(pid, 3.0) > 5.0  # the paper's baseline does not: no reference can
    assert max(anti.table.final_error_m) < 0.05


def windy(speed):
    world = dict(OUTDOOR.table("world"))
    mean = np.asarray(world["wind"]["mean"], dtype=float)
    world["wind"] = {**world["wind"], "mean": (mean / np.linalg.norm(mean) * speed).tolist()}
    return OUTDOOR.with_tables(world=world)


@pytest.mark.parametrize("speed, final_m", [(1.0, 0.02), (3.0, 0.05)])
def test_steady_wind_leaves_no_offset(speed, final_m):
    r = simulate(windy(speed), "antiswing", 15.0, reference="smooth")
    assert max(r.table.final_error_m) < final_m
    assert r.outcome.ok


def test_a_heavier_cargo_than_believed_converges():
    world = dict(INDOOR.table("world"))
    r = simulate(INDOOR.with_tables(world={**world, "cargo": {"mass": 1.0}}), "antiswing", 15.0)
    assert max(r.table.final_error_m) < 0.05
    assert r.outcome.ok


def test_other_cables_with_a_formation_they_can_hold_fly():
    system = dict(INDOOR.table("system"), l1=1.2, l2=2.0)
    # both cables taut at rest need the vehicles at least sqrt(2.0^2 - 1.2^2) = 1.6 m apart
    spread = {}
    for name in ("start", "target"):
        t = dict(INDOOR.table(name))
        a, b = np.asarray(t["xi1"]), np.asarray(t["xi2"])
        t["xi2"] = (a + (b - a) * 2.2 / np.linalg.norm(b - a)).tolist()
        spread[name] = t
    m = INDOOR.with_tables(system=system, **spread)
    r = simulate(m, "antiswing", 15.0, reference="smooth")
    assert r.outcome.ok, r.outcome.describe()
    assert max(r.table.final_error_m) < 0.05 and max_swing(r) < 5.0


def test_start_swing_puts_the_world_at_the_angle_with_both_cables_at_length():
    world = make_world(INDOOR, seed=0)
    start_swing(world, math.radians(-15.0))
    theta, rate = world.swing_angle()
    assert theta == pytest.approx(math.radians(-15.0), abs=1e-6) and rate == pytest.approx(0.0)
    c = np.asarray(world.cargo.position)
    for i, length in enumerate((INDOOR.system.l1, INDOOR.system.l2)):
        assert np.linalg.norm(np.asarray(world.vehicles[i].position) - c) == pytest.approx(length)


def test_the_world_of_a_mission_starts_with_its_initial_swing():
    """make_world applies start.theta_s_deg: the offline simulator and sim-bridge start alike."""
    start = dict(INDOOR.table("start"))
    swung = INDOOR.with_tables(start={**start, "theta_s_deg": 20.0})
    theta, rate = make_world(swung, seed=0).swing_angle()
    assert theta == pytest.approx(math.radians(20.0), abs=1e-6) and rate == pytest.approx(0.0)
    assert make_world(INDOOR, seed=0).swing_angle()[0] == pytest.approx(0.0, abs=1e-9)
    # A landed start (sim-bridge --ground) has the cargo on the ground: no swing to start.
    landed = make_world(swung, seed=0, on_ground=True)
    assert landed.cargo.on_ground


def test_a_cargo_resting_on_the_ground_is_a_warning():
    start = dict(INDOOR.table("start"))
    low = INDOOR.with_tables(start={**start, "xi1": [-1.0, -0.3, 1.40], "xi2": [-0.6, 1.0, 1.40]})
    r = simulate(low, "pid", 3.0)
    assert r.outcome.ok
    assert any(
        w.startswith("the cargo rests on the ground from t = 0.00 s") for w in r.outcome.warnings
    )


class _Boom:
    """A controller that fails half a second in, like a model singularity would."""

    name = "boom"

    def __init__(self, inner):
        self.inner = inner

    def reset(self):
        self.inner.reset()

    def set_reference(self, reference):
        self.inner.set_reference(reference)

    def step(self, t, state) -> ControlOutput:
        if t >= 0.5:
            raise ZeroDivisionError("the model broke down")
        return self.inner.step(t, state)


@pytest.fixture
def boom(monkeypatch):
    monkeypatch.setitem(CONTROLLERS, "boom", lambda m: _Boom(CONTROLLERS["pid"](m)))


def test_one_controllers_failure_is_its_outcome_and_the_others_still_print(boom, capsys):
    r = simulate(INDOOR, "boom", 3.0)
    assert r.outcome.status == "failed" and r.outcome.t_s == pytest.approx(0.5)
    assert "ZeroDivisionError: the model broke down" in r.outcome.cause
    assert r.t[-1] < 0.5 and r.table.theta_max_deg >= 0.0  # what was flown is reported
    args = argparse.Namespace(
        mission="indoor",
        controller=["boom", "pid"],
        reference=None,
        duration=3.0,
        seed=None,
        json=True,
    )
    assert simulate_module.run(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["boom"]["outcome"]["status"] == "failed"
    assert out["pid"]["outcome"] == {
        "status": "completed",
        "t_s": None,
        "cause": None,
        "warnings": [],
    }


def test_cli_lists_controllers_references_and_json_keys(capsys):
    parser = argparse.ArgumentParser()
    simulate_module.add_arguments(parser)
    args = parser.parse_args(
        [
            "indoor",
            "--controller",
            "pid,antiswing",
            "--reference",
            "smooth",
            "--duration",
            "6",
            "--json",
        ]
    )
    assert args.controller == ["pid", "antiswing"]
    assert parser.parse_args(["indoor", "--controller", "both"]).controller == ["adaptive", "pid"]
    assert parser.parse_args(["indoor"]).controller == ["adaptive", "pid"]
    assert simulate_module.run(args) == 0
    out = json.loads(capsys.readouterr().out)
    table_one = {"theta_max_deg", "theta_mean_deg", "t_s", "e_xi1", "e_xi2", "final_error_m"}
    for name in ("pid", "antiswing"):
        assert set(out[name]) == table_one | {"arrival_s", "min_tension_n", "outcome"}
        assert out[name]["min_tension_n"] > 0.5
    with pytest.raises(SystemExit):
        parser.parse_args(["indoor", "--controller", "lqr"])
