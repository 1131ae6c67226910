"""The [emulator] table: defaults, validation naming the dotted key, command-line overrides."""

from __future__ import annotations

import pytest

from sim_bridge.config import EmulatorConfig
from sim_bridge.errors import EmulatorConfigError


def test_defaults_are_px4_sitl_like() -> None:
    cfg = EmulatorConfig.from_dict(None)
    assert cfg == EmulatorConfig()
    v1, v2 = cfg.vehicles
    assert (v1.sysid, v1.gcs_host, v1.gcs_port) == (1, "127.0.0.1", 14540)
    assert (v2.sysid, v2.gcs_port) == (2, 14541)
    assert cfg.telemetry.attitude_quaternion_hz == 100 and cfg.telemetry.heartbeat_hz == 1
    assert (cfg.truth.host, cfg.truth.port, cfg.truth.rate_hz) == ("127.0.0.1", 14650, 100)
    assert cfg.failsafe.offboard_loss_timeout_s == 0.5 and cfg.failsafe.action_code == 5
    assert cfg.imu.rate_hz == 100


def test_full_table() -> None:
    cfg = EmulatorConfig.from_dict(
        {
            "vehicle1": {"sysid": 11, "gcs_host": "10.0.0.5", "gcs_port": 15000, "bind_port": 0},
            "vehicle2": {"sysid": 12, "bind_host": "0.0.0.0", "bind_port": 18571},
            "telemetry": {"odometry_hz": 0, "local_position_ned_hz": 50},
            "vio": {"latency_s": 0.05, "position_bias_m": [0.1, 0, 0]},
            "imu": {"noise_deg": 0.0, "mounting_offset_deg": 2.0, "link": "/tmp/x"},
            "truth": {"enabled": False},
            "failsafe": {"offboard_loss_timeout_s": 1.0, "offboard_loss_action": "land"},
            "params": {"MPC_XY_P": 1.2},
        }
    )
    assert cfg.vehicles[0].sysid == 11 and cfg.vehicles[1].gcs_port == 14541
    assert cfg.vio.position_bias_m == (0.1, 0.0, 0.0)
    assert cfg.failsafe.action_code == 4 and cfg.params == {"MPC_XY_P": 1.2}


@pytest.mark.parametrize(
    ("table", "key", "problem"),
    [
        (
            {"imu": {"noise_dgr": 1.0}},
            "emulator.imu.noise_dgr",
            "unknown key (did you mean 'noise_deg'?)",
        ),
        ({"imu": {"noise_deg": "lots"}}, "emulator.imu.noise_deg", "must be a number, got 'lots'"),
        (
            {"imu": {"noise_deg": -1.0}},
            "emulator.imu.noise_deg",
            "-1 is outside the allowed range [0, 90] deg",
        ),
        (
            {"vehicle1": {"gcs_port": 70000}},
            "emulator.vehicle1.gcs_port",
            "70000 is outside the allowed range [1, 65535]",
        ),
        (
            {"vehicle2": {"gcs_host": "localhost"}},
            "emulator.vehicle2.gcs_host",
            "must be an IPv4 address",
        ),
        (
            {"vehicle2": {"sysid": 1}},
            "emulator.vehicle2.sysid",
            "both vehicles have the same sysid",
        ),
        (
            {"vio": {"position_bias_m": [0, 0]}},
            "emulator.vio.position_bias_m",
            "must be a list of 3 numbers",
        ),
        (
            {"vio": {"rate_hz": 0.5}},
            "emulator.vio.rate_hz",
            "0.5 is outside the allowed range [1, 1000] Hz",
        ),
        (
            {"failsafe": {"offboard_loss_action": "rtl"}},
            "emulator.failsafe.offboard_loss_action",
            "must be one of position, land, hold, got 'rtl'",
        ),
        (
            {"truth": {"enabled": "yes"}},
            "emulator.truth.enabled",
            "must be true or false, got 'yes'",
        ),
        (
            {"params": {"MPC_XY_P": "fast"}},
            "emulator.params.MPC_XY_P",
            "must be a number, got 'fast'",
        ),
        ({"params": 3}, "emulator.params", "must be a table, got int"),
        ({"vehicle3": {}}, "emulator.vehicle3", "unknown key (did you mean 'vehicle"),
        ({"telemetry": 5}, "emulator.telemetry", "must be a table, got int"),
    ],
)
def test_errors_name_the_dotted_key_and_the_problem(table, key, problem) -> None:
    with pytest.raises(EmulatorConfigError) as e:
        EmulatorConfig.from_dict(table)
    assert e.value.key == key
    assert problem in e.value.message, e.value.message
    assert str(e.value) == f"{key}: {e.value.message}"


def test_errors_name_the_file_when_told() -> None:
    with pytest.raises(EmulatorConfigError) as e:
        EmulatorConfig.from_dict({"imu": {"rate": 5}}, source="m.toml")
    assert str(e.value).startswith(
        "m.toml: emulator.imu.rate: unknown key (did you mean 'rate_hz'?)"
    )


def test_integer_parameters_stay_integers() -> None:
    # ``sim-bridge config`` prints them as written.
    assert EmulatorConfig.from_dict({"params": {"COM_OBL_RC_ACT": 4}}).params == {
        "COM_OBL_RC_ACT": 4
    }
    assert (
        type(EmulatorConfig.from_dict({"params": {"COM_OBL_RC_ACT": 4}}).params["COM_OBL_RC_ACT"])
        is int
    )


def test_command_line_overrides() -> None:
    cfg = EmulatorConfig().with_overrides(
        gcs_host="127.0.0.2", gcs_ports=(1000, 1001), imu_link="/tmp/imu", truth=("127.0.0.1", 9)
    )
    assert [v.gcs_port for v in cfg.vehicles] == [1000, 1001]
    assert all(v.gcs_host == "127.0.0.2" for v in cfg.vehicles)
    assert cfg.imu.link == "/tmp/imu" and cfg.truth.port == 9
    assert EmulatorConfig().with_overrides(truth_enabled=False).truth.enabled is False
