"""WorldConfig: defaults, partial TOML-shaped dicts, and errors that name the key."""

from __future__ import annotations

import math

import pytest

from sim_bridge.physics import (
    CargoConfig,
    WorldConfig,
    WorldConfigError,
    command_from_thrust,
    thrust_from_command,
)


def test_defaults_are_the_papers_vehicles():
    cfg = WorldConfig()
    assert [v.mass for v in cfg.vehicles] == [1.675, 1.675]
    assert cfg.cargo.mass == 0.43
    assert [c.length for c in cfg.cables] == [1.68, 1.71]
    assert cfg.g == 9.8
    assert cfg.dt == 0.001
    # Calm air by default; drag on (it is physics, not a disturbance).
    assert cfg.wind.mean == (0.0, 0.0, 0.0) and cfg.wind.gust_std == (0.0, 0.0, 0.0)
    assert cfg.drag.enabled


def test_hover_thrust_is_realistic():
    v = WorldConfig().vehicles[0]
    weight_loaded = (v.mass + 0.43 / 2) * 9.8
    assert 2.2 <= v.max_thrust / weight_loaded <= 2.5
    s = command_from_thrust(weight_loaded, v.max_thrust, v.thrust_curve)
    assert 0.4 < s < 0.6


def test_partial_dict_overrides_only_what_it_names():
    cfg = WorldConfig.from_dict(
        {
            "cargo": {"mass": 0.5},
            "wind": {"mean": [2, 0, 0]},
            "vehicles": [{}, {"mass": 1.8}],
            "cables": [{"length": 1.5}, {}],
            "ground": {"z": -0.4},
        }
    )
    assert cfg.cargo.mass == 0.5
    assert cfg.cargo.contact_height == WorldConfig().cargo.contact_height
    assert cfg.wind.mean == (2.0, 0.0, 0.0)
    assert isinstance(cfg.wind.mean[0], float)
    assert cfg.vehicles[0].mass == 1.675 and cfg.vehicles[1].mass == 1.8
    assert cfg.cables[0].length == 1.5 and cfg.cables[1].length == 1.71
    assert cfg.ground.z == -0.4


def test_round_trip_through_plain_dict():
    cfg = WorldConfig.from_dict({"wind": {"gust_std": [0.5, 0.5, 0.1]}, "dt": 0.002})
    assert WorldConfig.from_dict(cfg.to_dict()) == cfg


@pytest.mark.parametrize(
    ("d", "key", "problem"),
    [
        ({"cargo": {"mass": 0.0}}, "world.cargo.mass", "must be positive, got 0"),
        ({"cargo": {"mass": -0.43}}, "world.cargo.mass", "must be positive, got -0.43"),
        (
            {"cables": [{"length": 1.68}, {"length": -1.0}]},
            "world.cables[1].length",
            "must be positive",
        ),
        ({"vehicles": [{"mass": 0}, {}]}, "world.vehicles[0].mass", "must be positive"),
        (
            {"vehicles": [{}, {"inertia": [0.02, "x", 0.03]}]},
            "world.vehicles[1].inertia[1]",
            "must be a finite number, got 'x'",
        ),
        ({"vehicles": [{}]}, "world.vehicles", "must be a list of 2 tables, got 1"),
        ({"vehicles": {"mass": 1.0}}, "world.vehicles", "must be a list of tables"),
        ({"cargo": {"weight": 1.0}}, "world.cargo.weight", "unknown key"),
        ({"cargo": {"mas": 1.0}}, "world.cargo.mas", "unknown key (did you mean 'mass'?)"),
        ({"gravity": 9.8}, "world.gravity", "unknown key"),
        ({"wind": {"mean": [1.0, 2.0]}}, "world.wind.mean", "must be a list of 3 numbers"),
        (
            {"wind": {"gust_std": [-1.0, 0.0, 0.0]}},
            "world.wind.gust_std[0]",
            "-1 is outside the allowed range [0, inf]",
        ),
        ({"drag": {"enabled": "yes"}}, "world.drag.enabled", "must be true or false, got 'yes'"),
        ({"dt": "fast"}, "world.dt", "must be a number, got 'fast'"),
        ({"dt": 0.05}, "world.dt", "0.05 is outside the allowed range [0, 0.01] s"),
        ({"g": float("nan")}, "world.g", "must be finite"),
        ({"cargo": 0.43}, "world.cargo", "must be a table, got float"),
        ({"motors": {"time_constant": 0.0}}, "world.motors.time_constant", "must be positive"),
        (
            {"vehicles": [{"thrust_curve": 1.5}, {}]},
            "world.vehicles[0].thrust_curve",
            "1.5 is outside the allowed range [0, 1]",
        ),
        (
            {"inner_loop": {"rate_p": [24.0, 0.0, 12.0]}},
            "world.inner_loop.rate_p[1]",
            "must be positive",
        ),
    ],
)
def test_errors_name_the_dotted_key_and_the_problem(d, key, problem):
    with pytest.raises(WorldConfigError) as info:
        WorldConfig.from_dict(d)
    assert info.value.key == key
    assert problem in info.value.message, info.value.message
    assert str(info.value) == f"{key}: {info.value.message}"
    assert isinstance(info.value, ValueError)


def test_a_config_built_in_python_is_checked_by_the_same_reader():
    with pytest.raises(WorldConfigError) as info:
        WorldConfig(dt=0.5)
    assert info.value.key == "world.dt" and "outside the allowed range" in info.value.message
    with pytest.raises(WorldConfigError, match=r"world\.cargo\.mass: must be positive"):
        WorldConfig(cargo=CargoConfig(mass=-1.0))


def test_errors_name_the_file_when_told():
    with pytest.raises(WorldConfigError) as info:
        WorldConfig.from_dict({"cargo": {"mass": -1}}, source="m.toml")
    assert str(info.value) == "m.toml: world.cargo.mass: must be positive, got -1 kg"


def test_error_prefix_follows_the_caller():
    with pytest.raises(WorldConfigError) as info:
        WorldConfig.from_dict({"cargo": {"mass": -1}}, key="mission.world")
    assert info.value.key == "mission.world.cargo.mass"


def test_thrust_curve_endpoints_monotonic_and_inverse():
    t_max, k = 42.0, 0.3
    assert thrust_from_command(0.0, t_max, k) == 0.0
    assert thrust_from_command(1.0, t_max, k) == pytest.approx(t_max)
    # Clamped like PX4's mixer.
    assert thrust_from_command(1.7, t_max, k) == pytest.approx(t_max)
    assert thrust_from_command(-0.2, t_max, k) == 0.0
    # Quadratic part: half command gives less than half thrust.
    assert thrust_from_command(0.5, t_max, k) == pytest.approx(t_max * (0.35 + 0.075))
    prev = -1.0
    for i in range(101):
        s = i / 100
        t = thrust_from_command(s, t_max, k)
        assert t > prev
        prev = t
        assert command_from_thrust(t, t_max, k) == pytest.approx(s, abs=1e-12)
    assert command_from_thrust(50.0, t_max, k) == 1.0
    assert command_from_thrust(-1.0, t_max, k) == 0.0
    assert math.isclose(command_from_thrust(21.0, t_max, 0.0), 0.5)
