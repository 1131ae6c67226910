"""Mission files: the paper's built-ins and errors that name the key."""

from __future__ import annotations

import numpy as np
import pytest

from groundstation.errors import MissionError
from groundstation.missions import builtin_names, load_mission
from twinlift.errors import ConfigError


def test_builtins_are_the_papers_experiments():
    assert set(builtin_names()) >= {"indoor", "outdoor"}
    m = load_mission("indoor")
    assert (m.system.m1, m.system.m2, m.system.mo, m.system.l1, m.system.l2, m.system.g) == (
        1.675,
        1.675,
        0.43,
        1.68,
        1.71,
        9.8,
    )
    np.testing.assert_array_equal(m.start.xi1, [-1.0, -0.3, 1.54])
    np.testing.assert_array_equal(m.target.xi2, [1.4, 0.6, 1.8])
    assert m.control.adaptive.ks == 1.2
    assert m.control.adaptive.gamma[1] == (1.4, 1.4)
    assert m.control.pid.ki == (1.0, 1.0, 4.0, 1.0, 1.0, 4.0)
    assert m.control.rate_hz == 100.0
    o = load_mission("outdoor")
    assert o.control.adaptive.ks == 0.9
    assert o.control.adaptive.gamma[2] == (1.5, 1.5)
    np.testing.assert_array_equal(o.target.xi1, [1.75, -1.5, 2.0])
    assert o.control.pid.kd == m.control.pid.kd


@pytest.fixture
def indoor_text():
    from importlib import resources

    return resources.files("groundstation.missions.builtin").joinpath("indoor.toml").read_text()


def write(tmp_path, text):
    p = tmp_path / "m.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    "old, new, key, words",
    [
        ("mo = 0.43", "mo = -0.43", "system.mo", "positive"),
        ("m1 = 1.675", "m1 = 1675", "system.m1", "not g"),
        ("l1 = 1.68", "l1 = 168", "system.l1", "not cm"),
        ("mo = 0.43", "", "system.mo", "missing"),
        ("ks = 1.2", "ks = 1.2\nkz = 3", "control.adaptive.kz", "unknown key"),
        ("rate_hz = 100.0", "rate_hz = 0.01", "control.rate_hz", "not a period"),
        ("xi2 = [1.4, 0.6, 1.8]", "xi2 = [5.0, 0.6, 1.8]", "target.xi2", "cannot reach"),
        ("xi2 = [-0.6, 1.0, 1.54]", "xi2 = [-1.0, -0.3, 3.0]", "start.xi2", "above the other"),
        ("xi1 = [-1.0, -0.3, 1.54]", "xi1 = [-1.0, -0.3]", "start.xi1", "3 numbers"),
        ("on_ground = false", "on_ground = 0", "start.on_ground", "true or false"),
        ("[sensors]", "[sensor]", "sensor", "did you mean 'sensors'"),
        (
            "kp = [3.7, 3.8, 8.0, 3.7, 3.8, 8.0]\nkd",
            "kp = [3.7, 3.8, 8.0, 3.7, 3.8, -8.0]\nkd",
            "control.adaptive.kp[5]",
            "positive",
        ),
    ],
)
def test_wrong_mission_names_the_key(tmp_path, indoor_text, old, new, key, words):
    assert old in indoor_text
    path = write(tmp_path, indoor_text.replace(old, new, 1))
    with pytest.raises(MissionError) as info:
        load_mission(path)
    msg = str(info.value)
    assert key in msg and words in msg and str(path) in msg


def test_world_and_sensor_tables_belong_to_the_emulator(tmp_path, indoor_text):
    from sim_bridge.physics.errors import WorldConfigError
    from sim_bridge.plant import sensor_noise, world_config

    path = write(tmp_path, indoor_text.replace("[world]", "[world]\nbogus_key = 1", 1))
    mission = load_mission(path)  # the mission's own tables are fine
    with pytest.raises(WorldConfigError, match=r"m\.toml: world\.bogus_key: unknown key"):
        world_config(mission)
    path = write(tmp_path, indoor_text.replace("seed = 1", "seed = 1\nsead = 2", 1))
    with pytest.raises(ConfigError, match=r"sensors\.sead: unknown key \(did you mean 'seed'\?\)"):
        sensor_noise(load_mission(path))


def test_not_utf8_mission_is_a_clear_error(tmp_path, indoor_text):
    path = tmp_path / "latin1.toml"
    path.write_bytes(indoor_text.replace("paper", "pap\xe9r").encode("latin-1"))
    with pytest.raises(MissionError, match=r"latin1\.toml: not UTF-8 text \(byte \d+, line 1\)"):
        load_mission(path)


def test_not_toml_and_missing_file(tmp_path):
    with pytest.raises(MissionError, match="not valid TOML"):
        load_mission(write(tmp_path, "[system\nm1 = "))
    with pytest.raises(MissionError, match="no such mission file.*indoor"):
        load_mission(tmp_path / "nope.toml")


def test_path_mission_loads(tmp_path, indoor_text):
    m = load_mission(write(tmp_path, indoor_text.replace('name = "indoor"', 'name = "mine"')))
    assert m.name == "mine" and m.path is not None and "mine" in m.source_text


def test_builtins_carry_the_antiswing_and_reference_tables():
    for name in ("indoor", "outdoor"):
        m = load_mission(name)
        assert m.control.antiswing.lag_s == (0.08, 0.035)
        assert m.control.antiswing.delay_s == (0.04, 0.0)
        assert m.reference.spec.kind == "step"  # the paper's behaviour stays the default
        assert m.reference.spec.profile == "minimum_snap"
        assert m.start.theta_s_deg == 0.0


def test_a_reference_that_breaks_a_limit_is_refused_with_the_mission(tmp_path, indoor_text):
    p = tmp_path / "fast.toml"
    p.write_text(
        indoor_text.replace('kind = "step"', 'kind = "smooth"\nduration_s = 1.5', 1),
        encoding="utf-8",
    )
    with pytest.raises(MissionError) as exc:
        load_mission(p)
    assert exc.value.key == "reference" and "at t = " in str(exc.value)
