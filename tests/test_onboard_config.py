"""Endpoint syntax, [router] tables and the CLI's error messages."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from onboard.cli import add_router_arguments, config_from_args
from onboard.config import Role, RouterConfig, load_config
from onboard.endpoints import EndpointSpec, parse_endpoint
from onboard.errors import ConfigError, EndpointError
from onboard.watchdog import Failsafe

DEPLOY = Path(__file__).resolve().parents[1] / "onboard" / "deploy"


@pytest.mark.parametrize(
    ("text", "side", "expected"),
    [
        ("udpin:127.0.0.1:14580", "fc", EndpointSpec("udpin", "127.0.0.1", 14580)),
        ("udpout:10.0.0.2:14540", "gcs", EndpointSpec("udpout", "10.0.0.2", 14540)),
        ("udp:0.0.0.0:14580", "fc", EndpointSpec("udpin", "0.0.0.0", 14580)),
        ("udp:127.0.0.1:14540", "gcs", EndpointSpec("udpout", "127.0.0.1", 14540)),
        ("udpin:127.0.0.1:0", "gcs", EndpointSpec("udpin", "127.0.0.1", 0)),
        ("serial:/dev/ttyTHS1:921600", "fc", EndpointSpec("serial", device="/dev/ttyTHS1")),
        (
            "serial:/dev/ttyUSB0:57600",
            "fc",
            EndpointSpec("serial", device="/dev/ttyUSB0", baud=57600),
        ),
        ("serial:/dev/ttyACM0", "fc", EndpointSpec("serial", device="/dev/ttyACM0")),
    ],
)
def test_endpoint_syntax(text: str, side: str, expected: EndpointSpec) -> None:
    spec = parse_endpoint(text, side=side)  # type: ignore[arg-type]
    assert spec == expected
    assert parse_endpoint(str(spec), side=side) == spec  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("tcp:127.0.0.1:5760", "unknown endpoint type 'tcp'"),
        ("udpin:localhost:14540", "IPv4"),
        ("udpout:127.0.0.1:0", "port out of range"),
        ("udpin:127.0.0.1:70000", "port out of range"),
        ("udpin:127.0.0.1", "expected udpin://HOST:PORT"),
        ("serial:", "expected"),
        ("14540", "expected"),
    ],
)
def test_bad_endpoint_names_the_option(text: str, fragment: str) -> None:
    with pytest.raises(EndpointError) as err:
        parse_endpoint(text, side="fc", key="--fc")
    assert err.value.key == "--fc"
    assert fragment in str(err.value)


def test_router_table_round_trip() -> None:
    cfg = RouterConfig.from_dict(
        {
            "fc": "serial:/dev/ttyTHS1:921600",
            "gcs": ["udp:192.168.1.10:14540", "udpout:192.168.1.10:14550"],
            "name": "q2",
            "watchdog": {"setpoint_timeout_s": 0.25, "failsafe": "land"},
        }
    )
    assert cfg.local == EndpointSpec("serial", device="/dev/ttyTHS1")
    assert [g.kind for g in cfg.network] == ["udpout", "udpout"]
    assert cfg.watchdog.setpoint_timeout_s == 0.25
    assert cfg.watchdog.failsafe is Failsafe.LAND
    assert cfg.watchdog.heartbeat_timeout_s == 2.5  # default kept


@pytest.mark.parametrize(
    ("table", "key", "problem"),
    [
        ({"fcc": "udpin:127.0.0.1:1"}, "router.fcc", "unknown key (did you mean 'fc'?)"),
        ({"gcs": ["udpout:127.0.0.1:1", "bogus"]}, "router.gcs[1]", "expected udpin://HOST:PORT"),
        ({"gcs": 5}, "router.gcs", "must be a string or a list of strings, got 5"),
        ({"sysid": 300}, "router.sysid", "300 is outside the allowed range [0, 255]"),
        ({"status_mqtt": "http://x:1"}, "router.status_mqtt", "expected mqtt://HOST:PORT"),
        (
            {"watchdog": {"setpoint_timeout_s": -1}},
            "router.watchdog.setpoint_timeout_s",
            "-1 is outside the allowed range [0.05, 10] s",
        ),
        (
            {"watchdog": {"setpoint_timeout_s": 0.04}},
            "router.watchdog.setpoint_timeout_s",
            "0.04 is outside the allowed range [0.05, 10] s",
        ),
        (
            {"watchdog": {"heartbeat_timeout_s": 1.0}},
            "router.watchdog.heartbeat_timeout_s",
            "1 is outside the allowed range [1.5, 60] s",
        ),
        (
            {"status_interval_s": 0.05},
            "router.status_interval_s",
            "0.05 is outside the allowed range [0.1, 3600] s",
        ),
        (
            {"watchdog": {"failsafe": "rtl"}},
            "router.watchdog.failsafe",
            "must be one of hold, land, got 'rtl'",
        ),
        (
            {"watchdog": {"failsafe": "hodl"}},
            "router.watchdog.failsafe",
            "got 'hodl' (did you mean 'hold'?)",
        ),
        (
            {"watchdog": {"timeout": 0.3}},
            "router.watchdog.timeout",
            "unknown key (known: enabled, failsafe, fresh_setpoints, heartbeat_timeout_s,",
        ),
        (
            {"watchdog": {"setpoint_timout_s": 0.3}},
            "router.watchdog.setpoint_timout_s",
            "unknown key (did you mean 'setpoint_timeout_s'?)",
        ),
        ({"watchdog": {"enabled": "yes"}}, "router.watchdog.enabled", "must be true or false"),
        ({"watchdog": 3}, "router.watchdog", "must be a table, got int"),
    ],
)
def test_bad_router_table_names_the_key(table: dict, key: str, problem: str) -> None:
    with pytest.raises(ConfigError) as err:
        RouterConfig.from_dict(table)
    assert err.value.key == key
    assert str(err.value).startswith(key + ":")
    assert problem in err.value.message


def test_failsafe_is_case_insensitive() -> None:
    cfg = RouterConfig.from_dict({"watchdog": {"failsafe": "LAND"}})
    assert cfg.watchdog.failsafe is Failsafe.LAND


def test_errors_in_a_file_name_the_file_and_the_key(tmp_path: Path) -> None:
    path = tmp_path / "r.toml"
    path.write_text('[router]\nfc = "tcp:1.2.3.4:5"\n')
    with pytest.raises(EndpointError) as err:
        load_config(path)
    assert err.value.key == "router.fc"
    assert str(err.value).startswith(f"{path}: router.fc: unknown endpoint type 'tcp'")
    path.write_text("[router.watchdog]\nretry_interval_s = 0.001\n")
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert err.value.key == "router.watchdog.retry_interval_s"
    assert str(err.value).startswith(f"{path}: router.watchdog.retry_interval_s: 0.001 is outside")


def test_example_config_loads() -> None:
    cfg = load_config(DEPLOY / "onboard.toml")
    assert cfg.local is not None and cfg.local.kind == "serial"
    assert len(cfg.network) == 2
    assert cfg.watchdog.enabled
    # Signing on, from a key file (never key material in the file).
    assert cfg.signing.key == Path("/etc/twinlift/q1.key")
    assert not cfg.signing.insecure
    cfg.check()


def test_bad_toml_file_is_named(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[router\nfc = 1\n")
    with pytest.raises(ConfigError) as err:
        load_config(bad)
    assert str(bad) in str(err.value)
    assert "not valid TOML" in str(err.value)
    missing = tmp_path / "none.toml"
    missing.write_text("[other]\n")
    with pytest.raises(ConfigError) as err:
        load_config(missing)
    assert err.value.key == "router"
    assert str(err.value) == f"{missing}: router: missing table"
    with pytest.raises(ConfigError) as err:
        load_config(tmp_path / "absent.toml")
    assert err.value.key == "--config"
    assert "cannot read" in str(err.value)


def test_options_override_the_file(tmp_path: Path) -> None:
    import argparse

    path = tmp_path / "r.toml"
    path.write_text(
        '[router]\nfc = "udpin:127.0.0.1:5000"\ngcs = "udpout:127.0.0.1:6000"\n'
        '[router.watchdog]\nfailsafe = "land"\n'
    )
    parser = argparse.ArgumentParser()
    add_router_arguments(parser)
    args = parser.parse_args(["--config", str(path), "--watchdog-timeout", "0.2", "--insecure"])
    cfg = config_from_args(args)
    assert str(cfg.local) == "udpin://127.0.0.1:5000"
    assert cfg.watchdog.setpoint_timeout_s == 0.2
    assert cfg.watchdog.failsafe is Failsafe.LAND


OUTSIDE = "is outside the allowed range"


@pytest.mark.parametrize(
    ("option", "value", "problem"),
    [
        ("--watchdog-timeout", "0.04", f"0.04 {OUTSIDE} [0.05, 10] s"),
        ("--watchdog-timeout", "11", f"11 {OUTSIDE} [0.05, 10] s"),
        ("--watchdog-timeout", "nan", "must be finite, got nan"),
        ("--heartbeat-timeout", "1.0", f"1 {OUTSIDE} [1.5, 60] s"),
        ("--heartbeat-timeout", "0.5", f"0.5 {OUTSIDE} [1.5, 60] s"),
        ("--status-interval", "0.05", f"0.05 {OUTSIDE} [0.1, 3600] s"),
        ("--status-interval", "0", f"0 {OUTSIDE} [0.1, 3600] s"),
        ("--sysid", "0", f"0 {OUTSIDE} [1, 255]"),
    ],
)
def test_options_are_validated_like_the_file(option: str, value: str, problem: str) -> None:
    import argparse

    parser = argparse.ArgumentParser()
    add_router_arguments(parser)
    args = parser.parse_args(
        ["--fc", "udpin:127.0.0.1:0", "--gcs", "udpout:127.0.0.1:6000", option, value]
    )
    with pytest.raises(ConfigError) as err:
        config_from_args(args)
    assert err.value.key == option
    assert str(err.value) == f"{option}: {problem}"


def test_options_at_the_lower_bounds_are_accepted() -> None:
    import argparse

    parser = argparse.ArgumentParser()
    add_router_arguments(parser)
    args = parser.parse_args(
        ["--fc", "udpin:127.0.0.1:0", "--gcs", "udpout:127.0.0.1:6000", "--insecure"]
        + ["--watchdog-timeout", "0.05", "--heartbeat-timeout", "1.5", "--status-interval", "0.1"]
    )
    cfg = config_from_args(args)
    assert cfg.watchdog.setpoint_timeout_s == 0.05
    assert cfg.watchdog.heartbeat_timeout_s == 1.5
    assert cfg.status_interval_s == 0.1


def test_cli_reports_a_bad_endpoint_and_exits_2() -> None:
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "onboard.cli",
            "router",
            "--fc",
            "tcp:1.2.3.4:5",
            "--gcs",
            "udp:127.0.0.1:1",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "--fc" in proc.stderr and "tcp" in proc.stderr
    proc = subprocess.run(
        [sys.executable, "-m", "onboard.cli", "router", "--fc", "udpin:127.0.0.1:0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "--gcs" in proc.stderr


# -- roles, sides and signing (issue 12) ---------------------------------------------------


def test_ground_example_config_loads() -> None:
    cfg = load_config(DEPLOY / "ground-q1.toml")
    assert cfg.role is Role.GROUND
    assert cfg.local == EndpointSpec("udpout", "127.0.0.1", 14640)
    assert cfg.network == (EndpointSpec("udpin", "0.0.0.0", 14540),)
    assert cfg.signing.key == Path("~/.config/twinlift/q1.key").expanduser()
    assert (cfg.own_compid, cfg.link_id) == (240, 2)
    cfg.check()


def test_udp_means_what_the_role_needs() -> None:
    vehicle = RouterConfig.from_dict({"local": "udp:127.0.0.1:1", "network": "udp:127.0.0.1:2"})
    assert (vehicle.local.kind, vehicle.network[0].kind) == ("udpin", "udpout")  # type: ignore[union-attr]
    ground = RouterConfig.from_dict(
        {"role": "ground", "local": "udp:127.0.0.1:1", "network": "udp:127.0.0.1:2"}
    )
    assert (ground.local.kind, ground.network[0].kind) == ("udpout", "udpin")  # type: ignore[union-attr]
    assert (vehicle.own_compid, vehicle.link_id) == (191, 1)


@pytest.mark.parametrize(
    ("table", "key", "problem"),
    [
        ({"role": "laptop"}, "router.role", "must be one of vehicle, ground"),
        ({"role": "ground", "fc": "udpin:127.0.0.1:1"}, "router.fc", "use local"),
        ({"fc": "udpin:127.0.0.1:1", "local": "udpin:127.0.0.1:2"}, "router.local", "not both"),
        ({"signing": {"link_id": 256}}, "router.signing.link_id", "outside the allowed range"),
        ({"signing": {"insecure": "yes"}}, "router.signing.insecure", "must be true or false"),
        ({"signing": {"key": ""}}, "router.signing.key", "path of a key file"),
        ({"signing": {"keyfile": "/k"}}, "router.signing.keyfile", "did you mean 'key'?"),
    ],
)
def test_bad_role_side_or_signing_names_the_key(table: dict, key: str, problem: str) -> None:
    with pytest.raises(ConfigError) as err:
        RouterConfig.from_dict(table)
    assert err.value.key == key
    assert problem in err.value.message


def test_sign_local_only_on_the_vehicle_and_with_a_key() -> None:
    ends = {"local": "udpout:127.0.0.1:1", "network": "udpin:127.0.0.1:0"}
    cfg = RouterConfig.from_dict(
        {"role": "ground", **ends, "signing": {"key": "/k", "sign_local": True}}
    )
    with pytest.raises(ConfigError) as err:
        cfg.check()
    assert err.value.key == "--sign-local"


def test_options_pick_the_role_sides_and_signing(tmp_path: Path) -> None:
    import argparse

    parser = argparse.ArgumentParser()
    add_router_arguments(parser)
    args = parser.parse_args(
        ["--role", "ground", "--local", "udp:127.0.0.1:5", "--network", "udp:0.0.0.0:6"]
        + ["--key", str(tmp_path / "k"), "--link-id", "9"]
    )
    cfg = config_from_args(args)
    assert cfg.role is Role.GROUND
    assert str(cfg.local) == "udpout://127.0.0.1:5" and str(cfg.network[0]) == "udpin://0.0.0.0:6"
    assert cfg.signing.key == tmp_path / "k" and cfg.link_id == 9
    # --insecure on the command line wins over a key in the file.
    path = tmp_path / "r.toml"
    path.write_text(
        '[router]\nfc = "udpin:127.0.0.1:1"\ngcs = "udpout:127.0.0.1:2"\n'
        '[router.signing]\nkey = "q.key"\n'
    )
    cfg = config_from_args(parser.parse_args(["--config", str(path), "--insecure"]))
    assert cfg.signing.insecure and cfg.signing.key is None
    for bad, option in (
        (["--fc", "udpin:127.0.0.1:1", "--local", "udpin:127.0.0.1:2"], "--local"),
        (["--role", "ground", "--gcs", "udpin:127.0.0.1:1"], "--gcs"),
        (
            ["--fc", "udpin:127.0.0.1:1", "--gcs", "udpout:127.0.0.1:2", "--link-id", "300"],
            "--link-id",
        ),
        (["--fc", "udpin:127.0.0.1:1", "--gcs", "udpout:127.0.0.1:2", "--key", "ab" * 32], "--key"),
    ):
        with pytest.raises(ConfigError) as err:
            config_from_args(parser.parse_args(bad))
        assert err.value.key == option, bad


def test_launch_helpers_build_the_command_and_read_the_ready_line(tmp_path: Path) -> None:
    import argparse

    from onboard.launch import parse_ready_line, router_argv

    argv = router_argv(
        role="ground",
        local="udpout:127.0.0.1:14640",
        network=["udpin:127.0.0.1:0"],
        key=tmp_path / "q1.key",
        name="gs-q1",
        sysid=1,
        status_file=tmp_path / "s.json",
        status_interval_s=0.5,
    )
    parser = argparse.ArgumentParser()
    add_router_arguments(parser)
    cfg = config_from_args(parser.parse_args(argv))
    assert cfg.role is Role.GROUND and cfg.sysid == 1 and cfg.name == "gs-q1"
    assert cfg.signing.key == tmp_path / "q1.key" and cfg.status_interval_s == 0.5
    insecure = router_argv(
        role="vehicle", local="udpin:127.0.0.1:0", network=["udpout:1.2.3.4:5"], key=None
    )
    assert config_from_args(parser.parse_args(insecure)).signing.insecure
    vehicle = parse_ready_line(
        "onboard: ready fc=udpin:127.0.0.1:41234 gcs=udpout:127.0.0.1:1,udpout:127.0.0.1:2 "
        "role=vehicle signing=on"
    )
    assert vehicle is not None and vehicle.role == "vehicle" and vehicle.signing
    assert vehicle.local_port == 41234 and vehicle.network_ports == [1, 2]
    ground = parse_ready_line(
        "onboard: ready local=udpout:127.0.0.1:14640 network=udpin:0.0.0.0:14540 "
        "role=ground signing=off"
    )
    assert ground is not None and not ground.signing and ground.network_ports == [14540]
    assert ground.local_socket is None  # an older router: no setpoint socket to send to
    bound = parse_ready_line(
        "onboard: ready local=udpout://127.0.0.1:14640 network=udpin://0.0.0.0:14540 "
        "local_socket=127.0.0.1:40001 role=ground signing=on"
    )
    assert bound is not None and bound.local_socket == ("127.0.0.1", 40001)
    assert parse_ready_line("onboard: something else") is None
