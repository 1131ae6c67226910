"""The flight app's mission tables: defaults and errors that name the dotted key."""

from __future__ import annotations

import pytest

from groundstation.errors import TwinLiftError
from groundstation.flight.config import FlightConfig, FlightConfigError, parse_host_port


def test_defaults_fly_the_emulator():
    c = FlightConfig.from_raw({})
    assert c.links.vehicles == ("udpin://0.0.0.0:14540", "udpin://0.0.0.0:14541")
    assert c.limits.telemetry_max_age_s == 0.05 and c.limits.swing_max_age_s == 0.05
    assert c.policy.stale_telemetry == "hover" and c.policy.abort_action == "land"
    assert c.flight.land is True
    # Tilt limit above the setpoint clamp (35 deg) with margin; a dead swing sensor hovers.
    assert c.limits.max_tilt_deg == 45.0 and c.policy.stale_swing == "hover"
    assert c.flight.origin_alt_m == 0.0


def test_origin_altitude_follows_the_emulator_unless_set():
    assert FlightConfig.from_raw({"emulator": {"origin_alt_m": 488.0}}).flight.origin_alt_m == 488
    c = FlightConfig.from_raw({"emulator": {"origin_alt_m": 488.0}, "flight": {"origin_alt_m": 5}})
    assert c.flight.origin_alt_m == 5.0


def test_values_are_read():
    c = FlightConfig.from_raw(
        {
            "links": {"vehicles": ["udpin://127.0.0.1:1", "udpin://127.0.0.1:2"], "truth": ""},
            "limits": {"max_swing_deg": 20},
            "policy": {"stale_swing": "abort", "abort_action": "hold"},
            "flight": {"takeoff": "offboard", "hover_s": 0, "land": False},
        }
    )
    assert c.links.truth == "" and c.limits.max_swing_deg == 20.0
    assert c.policy.stale_swing == "abort" and c.policy.abort_action == "hold"
    assert c.flight.takeoff == "offboard" and c.flight.hover_s == 0.0 and not c.flight.land


@pytest.mark.parametrize(
    ("raw", "key", "words"),
    [
        ({"links": {"vehicles": ["udpin://a:1"]}}, "links.vehicles", "2 URLs"),
        ({"links": {"vehicles": ["x", "udpin://a:1"]}}, "links.vehicles[0]", "MAVSDK URL"),
        ({"links": {"vehicles": ["udpin://a:1", "udpin://a:1"]}}, "links.vehicles", "distinct"),
        ({"links": {"system_ids": [1, 1]}}, "links.system_ids", "distinct"),
        ({"links": {"mqtt": "tcp://x:1"}}, "links.mqtt", "mqtt://"),
        ({"links": {"mqtt": "mqtt://x"}}, "links.mqtt", "HOST:PORT"),
        ({"limits": {"max_tilt_deg": 95}}, "limits.max_tilt_deg", "< 90"),
        ({"limits": {"max_tilt_deg": 35}}, "limits.max_tilt_deg", "setpoint clamp"),
        (
            {"limits": {"max_tilt_deg": 44}, "setpoint": {"max_tilt_deg": 40}},
            "limits.max_tilt_deg",
            "by at least 5",
        ),
        ({"limits": {"swing_max_age_s": -1}}, "limits.swing_max_age_s", "must be positive"),
        ({"limits": {"geofence_min": [0, 0]}}, "limits.geofence_min", "3 numbers"),
        (
            {"limits": {"geofence_min": [5, 0, 0], "geofence_max": [1, 1, 1]}},
            "limits.geofence_max",
            "exceed",
        ),
        ({"policy": {"stale_swing": "panic"}}, "policy.stale_swing", "one of"),
        ({"policy": {"limit": "continue"}}, "policy.limit", "cannot be ignored"),
        (
            {"policy": {"stale_telemetry": "continue"}},
            "policy.stale_telemetry",
            "cannot be ignored",
        ),
        ({"flight": {"takeoff": "jump"}}, "flight.takeoff", "one of"),
        ({"flight": {"land": "yes"}}, "flight.land", "true or false"),
        ({"flight": {"hoverr_s": 1}}, "flight.hoverr_s", "unknown key"),
        ({"flight": 3}, "flight", "must be a table"),
    ],
)
def test_errors_name_the_key(raw, key, words):
    with pytest.raises(FlightConfigError) as info:
        FlightConfig.from_raw(raw)
    assert info.value.key == key
    assert words in str(info.value) and str(info.value).startswith(key)
    assert isinstance(info.value, TwinLiftError) and isinstance(info.value, ValueError)


def test_parse_host_port():
    assert parse_host_port("mqtt://127.0.0.1:1883") == ("127.0.0.1", 1883)
    with pytest.raises(FlightConfigError, match="k: must end in HOST:PORT"):
        parse_host_port("udp://127.0.0.1:99999", "k")


def test_errors_share_twinlifts_wording_and_name_the_file():
    from twinlift.errors import ConfigError

    with pytest.raises(FlightConfigError) as info:
        FlightConfig.from_raw({"flight": {"takeof": "offboard"}}, "my.toml")
    assert str(info.value) == "my.toml: flight.takeof: unknown key (did you mean 'takeoff'?)"
    assert isinstance(info.value, ConfigError) and info.value.source == "my.toml"
    with pytest.raises(FlightConfigError, match=r"^my.toml: links.mqtt: must end in HOST:PORT"):
        FlightConfig.from_raw({"links": {"mqtt": "mqtt://x"}}, "my.toml")
    with pytest.raises(FlightConfigError, match="policy.abort_action: must be one of land, hold"):
        FlightConfig.from_raw({"policy": {"abort_action": "lnd"}})


def test_actions_are_enums_that_read_as_the_same_words():
    from groundstation.flight.config import AbortAction, PolicyAction, PolicyConfig, TakeoffMode

    c = FlightConfig.from_raw({"policy": {"stale_swing": "abort"}})
    assert c.policy.stale_swing is PolicyAction.ABORT and c.policy.stale_swing == "abort"
    assert c.policy.abort_action is AbortAction.LAND and c.flight.takeoff is TakeoffMode.AUTOPILOT
    # Built in code from plain words, they become the enums too; a wrong word is refused.
    assert PolicyConfig(limit="hover").limit is PolicyAction.HOVER
    with pytest.raises(ValueError):
        PolicyConfig(limit="panic")
