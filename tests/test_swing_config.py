"""Config: validation naming the key, broker URLs, writing the calibration back."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

import swing_sensor
from swing_sensor.calibration import Calibration
from swing_sensor.config import (
    SensorConfig,
    load_config,
    parse_broker_url,
    write_calibration,
)
from swing_sensor.errors import ConfigError
from twinlift.tables import parse_toml

EXAMPLE = Path(swing_sensor.__file__).parent / "deploy" / "swing-sensor.toml"


def test_the_shipped_example_config_is_valid():
    config = load_config(EXAMPLE)
    assert config.port == "/dev/ttyUSB0"
    assert config.baud == 115200
    # Secure by default: TLS to the laptop's broker, the password in a file of its own.
    assert config.broker == "mqtts://192.168.1.10:8883"
    assert (config.username, config.password) == ("twinlift-swing", None)
    assert config.password_file == "/etc/twinlift/mqtt-password"
    assert config.ca_file == "/etc/twinlift/mqtt-ca.crt"
    assert config.topics == ("twinlift/swing/sample", "twinlift/swing/status")
    assert config.calibration is None
    assert config.path == EXAMPLE


def test_defaults_without_a_file():
    config = load_config(None)
    assert config == SensorConfig()
    assert config.broker_address().url == "mqtt://127.0.0.1:1883"


@pytest.mark.parametrize(
    ("d", "key", "problem"),
    [
        ({"baud": "fast"}, "baud", "must be an integer, got 'fast'"),
        ({"baud": 0}, "baud", "0 is outside the allowed range [50, inf]"),
        ({"prot": "/dev/ttyUSB0"}, "prot", "unknown key (did you mean 'port'?)"),
        ({"port": ""}, "port", "must not be empty"),
        ({"broker": "http://x"}, "broker", "scheme must be 'mqtt' or 'mqtts' (TLS)"),
        ({"broker": "mqtt://:1883"}, "broker", "missing host"),
        ({"broker": "mqtt://h:99999"}, "broker", "invalid port"),
        ({"topic_prefix": "a/#"}, "topic_prefix", "without wildcards"),
        ({"imu": "mpu6050"}, "imu", "must be one of witmotion, got 'mpu6050'"),
        ({"rate_hz": -100}, "rate_hz", "must be positive, got -100"),
        ({"stillness": {"max_rate_deg_s": "x"}}, "stillness.max_rate_deg_s", "must be a number"),
        (
            {"stillness": {"min_fraction": 1.5}},
            "stillness.min_fraction",
            "1.5 is outside the allowed range [0, 1]",
        ),
        (
            {"stillness": {"duraton_s": 5}},
            "stillness.duraton_s",
            "unknown key (did you mean 'duration_s'?)",
        ),
        ({"stillness": 3}, "stillness", "must be a table, got int"),
        ({"calibration": {"date": "today"}}, "calibration.offset_rad", "missing"),
        (
            {"calibration": {"offset_rad": 4.0}},
            "calibration.offset_rad",
            "4 is outside the allowed range [-3.14159, 3.14159] rad",
        ),
        (
            {"calibration": {"offset_rad": 0.1, "samples": -3}},
            "calibration.samples",
            "-3 is outside the allowed range [0, inf]",
        ),
    ],
)
def test_bad_values_name_the_key(d, key, problem):
    with pytest.raises(ConfigError) as info:
        SensorConfig.from_dict(d, source="test.toml")
    assert info.value.key == key
    assert str(info.value).startswith(f"test.toml: {key}:")
    assert problem in info.value.message


def test_bad_files_are_reported_with_their_path(tmp_path):
    missing = tmp_path / "missing.toml"
    with pytest.raises(ConfigError) as info:
        load_config(missing)
    assert info.value.key == "--config"
    assert str(info.value).startswith(f"--config: cannot read {missing}")
    bad = tmp_path / "bad.toml"
    bad.write_text("port = \n")
    with pytest.raises(ConfigError) as info:
        load_config(bad)
    assert str(info.value).startswith(f"{bad}: not valid TOML")
    latin = tmp_path / "latin.toml"
    latin.write_bytes('port = "/dev/tty\u00e9"\n'.encode("latin-1"))
    with pytest.raises(ConfigError, match=r"latin.toml: not UTF-8 text \(byte 16, line 1\)"):
        load_config(latin)
    wrong = tmp_path / "wrong.toml"
    wrong.write_text("baud = -1\n")
    with pytest.raises(ConfigError) as info:
        load_config(wrong)
    assert info.value.key == "baud"
    assert str(info.value) == f"{wrong}: baud: -1 is outside the allowed range [50, inf]"


def test_broker_url_credentials_and_overrides(tmp_path):
    a = parse_broker_url("mqtt://cargo:p%40ss@10.0.0.2:1884")
    assert (a.host, a.port, a.username, a.password) == ("10.0.0.2", 1884, "cargo", "p@ss")
    assert a.url == "mqtt://10.0.0.2:1884"  # no credentials in logs
    secret = tmp_path / "pw"
    secret.write_text("s3cret\n")
    config = SensorConfig.from_dict(
        {"broker": "mqtt://10.0.0.2", "username": "pi", "password_file": str(secret)}
    )
    b = config.broker_address()
    assert (b.port, b.username, b.password) == (1883, "pi", "s3cret")
    assert config.with_overrides(port="/dev/pts/3", baud=None).port == "/dev/pts/3"
    with pytest.raises(ConfigError, match="--broker"):
        config.with_overrides(broker="tcp://x")


def test_write_calibration_keeps_the_rest_of_the_file(tmp_path):
    path = tmp_path / "sensor.toml"
    path.write_text(EXAMPLE.read_text())
    cal = Calibration(
        offset_rad=0.0123, date="2026-12-13T10:00:00Z", samples=500, angle_std_deg=0.05
    )
    write_calibration(path, cal)
    text = path.read_text()
    assert text.startswith(EXAMPLE.read_text().rstrip())  # comments and keys untouched
    assert load_config(path).calibration == cal
    # A second calibration replaces the first instead of adding a table.
    cal2 = Calibration(offset_rad=-0.5, date="2026-12-14T10:00:00Z", samples=480)
    write_calibration(path, cal2)
    assert re.findall(r"^\[calibration\]", path.read_text(), flags=re.M) == ["[calibration]"]
    assert load_config(path).calibration == cal2
    assert parse_toml(path.read_text())["stillness"]["duration_s"] == 5.0


def test_write_calibration_in_the_middle_and_into_a_new_file(tmp_path):
    path = tmp_path / "mid.toml"
    path.write_text(
        'port = "/dev/x"\n[calibration]\noffset_rad = 0.2\n\n[stillness]\nduration_s = 2.0\n'
    )
    write_calibration(path, Calibration(offset_rad=math.radians(-3.0), date="d"))
    config = load_config(path)
    assert config.calibration.offset_rad == pytest.approx(math.radians(-3.0))
    assert config.stillness.duration_s == 2.0 and config.port == "/dev/x"
    fresh = tmp_path / "new.toml"
    write_calibration(fresh, Calibration(offset_rad=0.1, date="d"))
    assert load_config(fresh).calibration.offset_rad == 0.1


def test_write_calibration_refuses_to_touch_a_broken_file(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("baud = 'x'\n")
    with pytest.raises(ConfigError, match="baud"):
        write_calibration(path, Calibration(offset_rad=0.1, date="d"))
    assert path.read_text() == "baud = 'x'\n"


def test_write_calibration_into_an_unwritable_place_names_the_path(tmp_path):
    # Like a root-owned /etc/twinlift for user twinlift (root may write
    # anywhere, so the parent here is a file: no directory can be created).
    blocker = tmp_path / "etc"
    blocker.write_text("")
    target = blocker / "swing-sensor.toml"
    with pytest.raises(ConfigError, match=re.escape(f"cannot write {target}")):
        write_calibration(target, Calibration(0.01, "d"))


def test_calibrate_command_reports_an_unwritable_config_without_a_traceback(
    tmp_path, capsys, monkeypatch
):
    from swing_sensor import cli

    blocker = tmp_path / "etc"
    blocker.write_text("")
    target = blocker / "s.toml"

    # The write is reached only after a successful measurement; call its path
    # the way the CLI does: the ConfigError ends as exit code 2 and a message.
    def fail(args):
        write_calibration(target, Calibration(0.01, "d"))
        return 0

    monkeypatch.setattr(cli, "_calibrate", fail)
    code = cli.main(["calibrate", "--output", str(target)])
    err = capsys.readouterr().err
    assert code == 2
    assert f"cannot write {target}" in err and "Traceback" not in err


def test_write_calibration_validates_before_replacing_and_keeps_the_mode(tmp_path):
    config = tmp_path / "s.toml"
    config.write_text("baud = 9600\n")
    config.chmod(0o640)
    with pytest.raises(ConfigError, match="calibration.offset_rad: 4 is outside the allowed range"):
        write_calibration(config, Calibration(4.0, "d"))  # beyond +-pi
    assert config.read_text() == "baud = 9600\n"  # untouched
    write_calibration(config, Calibration(0.25, "d"))
    assert load_config(config).calibration.offset_rad == 0.25
    assert config.stat().st_mode & 0o777 == 0o640
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.toml"]  # no temp file left


def test_the_systemd_unit_matches_the_readme():
    unit = (EXAMPLE.parent / "swing-sensor.service").read_text()
    sections: dict[str, list[str]] = {}
    current = ""
    for line in unit.splitlines():
        line = line.strip()
        if line.startswith("[") and line.endswith("]"):
            current = line[1:-1]
        elif line and not line.startswith("#"):
            sections.setdefault(current, []).append(line)
    assert "StartLimitIntervalSec=0" in sections["Unit"]  # restart forever
    assert "After=network-online.target time-sync.target" in sections["Unit"]
    assert not any(line.startswith("Wants=") and "time-sync" in line for line in sections["Unit"])
    service = sections["Service"]
    assert "User=twinlift" in service
    # The daemon never writes its config; calibrate runs outside the unit.
    assert not any(line.startswith(("ReadWritePaths=", "KillSignal=")) for line in service)
    readme = (EXAMPLE.parent.parent / "README.md").read_text()
    assert "install -d -o twinlift /etc/twinlift" in readme
    assert "install -d -o twinlift /etc/twinlift" in unit


# -- credentials and TLS --------------------------------------------------------------------


def test_mqtts_urls_mean_tls_on_8883_and_the_password_stays_out_of_repr():
    a = parse_broker_url("mqtts://gs.local")
    assert (a.port, a.url, a.tls is not None) == (8883, "mqtts://gs.local:8883", True)
    b = parse_broker_url("mqtt://u:hunter2@h")
    assert "hunter2" not in repr(b) and b.password == "hunter2"


def test_the_password_comes_from_file_then_environment_then_config(tmp_path):
    secret = tmp_path / "pw"
    secret.write_text("from-file\n")
    secret.chmod(0o600)
    env = {"TWINLIFT_MQTT_PASSWORD": "from-env", "TWINLIFT_MQTT_USERNAME": "env-user"}
    base = {"broker": "mqtt://url-user:from-url@h"}
    with_file = SensorConfig.from_dict({**base, "password_file": str(secret), "password": "cfg"})
    assert with_file.broker_address(env).password == "from-file"
    in_config = SensorConfig.from_dict({**base, "password": "cfg"})
    assert in_config.broker_address(env).password == "from-env"
    assert in_config.broker_address({}).password == "cfg"
    assert SensorConfig.from_dict(base).broker_address({}).password == "from-url"
    # The username: the config's, then the environment's, then the URL's.
    assert in_config.broker_address(env).username == "env-user"
    assert SensorConfig.from_dict({**base, "username": "u"}).broker_address(env).username == "u"
    assert SensorConfig.from_dict(base).broker_address({}).username == "url-user"


def test_a_password_on_the_command_line_is_refused_without_echoing_it(capsys):
    with pytest.raises(ConfigError) as info:
        SensorConfig().with_overrides(broker="mqtt://cargo:hunter2@10.0.0.2")
    assert info.value.key == "--broker" and "hunter2" not in str(info.value)
    assert "password file" in info.value.message
    from swing_sensor import cli

    assert cli.main(["run", "--broker", "mqtt://cargo:hunter2@10.0.0.2"]) == 2
    err = capsys.readouterr().err
    assert "--broker: a password on the command line" in err and "hunter2" not in err
    # --password is refused without echoing its value ...
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["run", "--password", "hunter2"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "--password: a password on the command line" in err and "hunter2" not in err
    # ... and no abbreviation is ever taken for --password-file (whose errors name the path).
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["monitor", "--passw", "hunter2"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "unrecognized arguments" in err and "cannot read" not in err


def test_secret_files_readable_by_others_are_used_with_a_warning(tmp_path, caplog):
    secret = tmp_path / "pw"
    secret.write_text("s3cret\n")
    secret.chmod(0o644)
    config = SensorConfig.from_dict({"password_file": str(secret)})
    with caplog.at_level("WARNING"):
        assert config.broker_address({}).password == "s3cret"
    assert any(f"chmod 600 {secret}" in r.getMessage() for r in caplog.records)
    caplog.clear()
    secret.chmod(0o600)
    with caplog.at_level("WARNING"):
        config.broker_address({})
    assert not caplog.records
    # A password written into a config file that others can read: said too.
    conf = tmp_path / "s.toml"
    conf.write_text('password = "inline"\n')
    conf.chmod(0o644)
    with caplog.at_level("WARNING"):
        assert load_config(conf).broker_address({}).password == "inline"
    assert any("move it to a password_file" in r.getMessage() for r in caplog.records)


@pytest.mark.parametrize(
    ("d", "key", "problem"),
    [
        ({"ca_file": "/x/ca.crt"}, "ca_file", "is not mqtts://"),
        ({"broker": "mqtts://h", "key_file": "/x/k"}, "key_file", "needs its cert_file"),
        ({"broker": "mqtts://h", "ca_file": "/nonexistent/ca.crt"}, "ca_file", "cannot load"),
        ({"broker": "mqtts://h", "cert_file": "/nonexistent/c.crt"}, "cert_file", "cannot load"),
        ({"password_file": "/nonexistent/pw"}, "password_file", "cannot read"),
    ],
)
def test_bad_credentials_or_tls_files_name_the_key(d, key, problem):
    with pytest.raises(ConfigError) as info:
        SensorConfig.from_dict(d).broker_address({})
    assert info.value.key == key and problem in info.value.message


def test_an_empty_password_file_or_a_ca_that_is_not_a_certificate_is_named(tmp_path):
    empty = tmp_path / "pw"
    empty.write_text("")
    with pytest.raises(ConfigError, match="is empty"):
        SensorConfig.from_dict({"password_file": str(empty)}).broker_address({})
    junk = tmp_path / "ca.crt"
    junk.write_text("not a certificate\n")
    with pytest.raises(ConfigError, match=f"ca_file: cannot load {junk}"):
        SensorConfig.from_dict({"broker": "mqtts://h", "ca_file": str(junk)}).broker_address({})
