"""Every command line: --version, help with defaults and without reStructuredText; fly says
what it waits for at once, then counts down."""

from __future__ import annotations

import asyncio
import io
import subprocess
import sys
from pathlib import Path

import pytest

from twinlift.cli import plain, version

BIN = Path(sys.executable).parent
COMMANDS = ["groundstation", "sim-bridge", "swing-sensor", "onboard"]


@pytest.mark.parametrize("command", COMMANDS)
def test_every_cli_has_version(command):
    r = subprocess.run([str(BIN / command), "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == f"{command} {version()}"


@pytest.mark.parametrize(
    "argv",
    [
        ["groundstation", "--help"],
        ["groundstation", "fly", "--help"],
        ["groundstation", "sim", "--help"],
        ["groundstation", "replay", "--help"],
        ["sim-bridge", "--help"],
        ["swing-sensor", "--help"],
        ["onboard", "router", "--help"],
    ],
)
def test_help_shows_defaults_and_no_rest(argv):
    r = subprocess.run([str(BIN / argv[0]), *argv[1:]], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "``" not in r.stdout and ":class:" not in r.stdout and ":func:" not in r.stdout
    if argv[1:2] in (["fly"], ["sim"]):
        assert "(default: logs)" in r.stdout  # --log-dir
        assert "default: adaptive" in r.stdout  # --controller, which has no help text
        assert "--foxglove [PORT]" in r.stdout


def test_plain_removes_rest_markup():
    assert plain("``groundstation``: see :class:`~groundstation.flight.runner.MissionRunner`") == (
        "groundstation: see MissionRunner"
    )
    assert plain(":func:`fly` and `x`") == "fly and x"


def test_fly_says_at_once_what_it_waits_for_then_counts_down():
    from groundstation.flight.fly_cli import announce_waiting
    from groundstation.flight.phases import Phase
    from groundstation.flight.runner import MissionRunner
    from groundstation.missions import load_mission

    runner = MissionRunner(load_mission("indoor"), "pid", log_dir=None, view=False)
    out = io.StringIO()

    async def main():
        task = asyncio.create_task(announce_waiting(runner, out))
        await asyncio.sleep(0)  # the first line comes before any waiting
        first = out.getvalue()
        while "still waiting" not in out.getvalue():
            await asyncio.sleep(0.05)
        runner.state.phase = Phase.PREFLIGHT  # links up
        await asyncio.wait_for(task, 5)
        return first

    first = asyncio.run(main())
    assert first.startswith("groundstation fly: waiting for vehicle 1 at udpin://0.0.0.0:14540")
    assert "vehicle 2 at udpin://0.0.0.0:14541" in first and "broker at mqtt://" in first
    lines = out.getvalue().splitlines()
    assert "still waiting, 14 s left" in lines[1]
    assert lines[-1].startswith("groundstation fly: links up after")


@pytest.mark.parametrize(
    ("url", "old"),
    [
        ("udpin://127.0.0.1:14540", "udpin:127.0.0.1:14540"),
        ("udpout://10.0.0.2:14550", "udpout:10.0.0.2:14550"),
        ("udp://0.0.0.0:14555", "udp:0.0.0.0:14555"),
        ("serial:///dev/ttyTHS1:921600", "serial:/dev/ttyTHS1:921600"),
    ],
)
def test_onboard_takes_the_url_form_of_addresses_and_the_old_one(url, old):
    from onboard.endpoints import parse_endpoint

    assert parse_endpoint(url, side="fc") == parse_endpoint(old, side="fc")


def test_sim_bridge_takes_the_truth_address_as_a_url_too():
    from sim_bridge.cli import _host_port

    assert (
        _host_port("udp://127.0.0.1:14650")
        == _host_port("127.0.0.1:14650")
        == (
            "127.0.0.1",
            14650,
        )
    )


@pytest.mark.parametrize(
    ("given", "written"),
    [
        ("udpin:127.0.0.1:14540", "udpin://127.0.0.1:14540"),
        ("udpout://10.0.0.2:14550", "udpout://10.0.0.2:14550"),
        ("udp:0.0.0.0:14555", "udpin://0.0.0.0:14555"),  # udp on the fc side listens
        ("serial:///dev/ttyTHS1", "serial:/dev/ttyTHS1:921600"),
    ],
)
def test_onboard_writes_addresses_in_the_one_syntax(given, written):
    """What the router prints (ready line, status, errors) is the syntax it is given."""
    from onboard.endpoints import parse_endpoint

    assert str(parse_endpoint(given, side="fc")) == written
    assert parse_endpoint(written, side="fc") == parse_endpoint(given, side="fc")


@pytest.mark.parametrize(
    ("argv", "port", "baud"),
    [
        (["--port", "serial:/dev/ttyAMA0:9600"], "/dev/ttyAMA0", 9600),
        (["--port", "serial:///dev/ttyAMA0"], "/dev/ttyAMA0", 115200),
        (["--port", "/dev/ttyAMA0"], "/dev/ttyAMA0", 115200),  # the older bare device
        (["--port", "serial:/dev/ttyAMA0:9600", "--baud", "57600"], "/dev/ttyAMA0", 57600),
    ],
)
def test_swing_sensor_takes_the_serial_address(argv, port, baud):
    from swing_sensor.cli import _config, build_parser

    config = _config(build_parser().parse_args(["calibrate", *argv]))
    assert (config.port, config.baud) == (port, baud)


def test_swing_sensor_config_takes_the_serial_address():
    from swing_sensor.config import SensorConfig
    from swing_sensor.errors import ConfigError

    config = SensorConfig.from_dict({"port": "serial:/dev/ttyS0:9600"})
    assert (config.port, config.baud) == ("/dev/ttyS0", 9600)
    config = SensorConfig.from_dict({"port": "serial:/dev/ttyS0:9600", "baud": 57600})
    assert (config.port, config.baud) == ("/dev/ttyS0", 57600)
    with pytest.raises(ConfigError, match="port"):
        SensorConfig.from_dict({"port": "serial:"})


def test_help_says_each_default_once_and_never_an_empty_one():
    import argparse

    from twinlift.cli import polish

    parser = argparse.ArgumentParser(prog="x")
    parser.add_argument("--seconds", type=float, default=2.0, help="how long (default 2)")
    parser.add_argument("--root", default="", help="stage below this directory")
    parser.add_argument("--count", type=int, default=3, help="how many")
    parser.add_argument("--names", default=["a", "b"], help="names, the default a,b")
    text = " ".join(polish(parser).format_help().split())
    assert "how long (default 2) " in text and "2.0" not in text
    assert "stage below this directory " in text and "(default: )" not in text
    assert "how many (default: 3)" in text
    assert "['a', 'b']" not in text
