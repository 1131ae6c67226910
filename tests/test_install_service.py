"""``onboard install-service`` / ``swing-sensor install-service``: config, unit, hardening."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from twinlift.procs import console_command

VENV = str(Path(sys.executable).parent.parent)
#: systemd-analyze's levels, best first; "OK" or better is asked for.
GOOD_LEVELS = ("PERFECT", "SAFE", "OK")


def _install(script: str, root: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    argv = [*console_command(script), "install-service", "--root", str(root), "--venv", VENV]
    return subprocess.run([*argv, *extra], capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize(
    "script, config, unit, keep",
    [
        ("onboard", "onboard.toml", "twinlift-onboard.service", ("CPUSchedulingPolicy=fifo",)),
        ("swing-sensor", "swing-sensor.toml", "swing-sensor.service", ("Nice=-5",)),
    ],
)
def test_install_service_writes_config_and_hardened_unit(script, config, unit, keep, tmp_path):
    p = _install(script, tmp_path)
    assert p.returncode == 0, p.stderr
    cfg = tmp_path / "etc/twinlift" / config
    unit_file = tmp_path / "etc/systemd/system" / unit
    assert cfg.is_file() and unit_file.is_file()
    text = unit_file.read_text()
    assert f"ExecStart={VENV}/bin/{script} " in text
    assert f"--config /etc/twinlift/{config}" in text
    # Serial access and (for the router) real-time priority survive the hardening.
    assert "DeviceAllow=char-ttyUSB rw" in text and "dialout" in text
    for line in keep:
        assert line in text
    assert "systemctl enable --now" in p.stdout
    # The config is never overwritten (it holds the calibration and key paths).
    cfg.write_text("# mine\n")
    assert _install(script, tmp_path).returncode == 0
    assert cfg.read_text() == "# mine\n"
    if shutil.which("systemd-analyze") is None:
        pytest.skip("systemd-analyze not on this machine: exposure not scored")
    score = subprocess.run(
        ["systemd-analyze", "security", "--offline=yes", str(unit_file)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    m = re.search(r"Overall exposure level for \S+: ([\d.]+) (\w+)", score.stdout + score.stderr)
    assert m, score.stdout + score.stderr
    assert m.group(2) in GOOD_LEVELS, m.group(0)
    assert float(m.group(1)) < 4.0


def test_install_service_refuses_a_venv_without_the_script(tmp_path):
    argv = [*console_command("onboard"), "install-service", "--root", str(tmp_path)]
    p = subprocess.run([*argv, "--venv", str(tmp_path / "none")], capture_output=True, text=True)
    assert p.returncode == 1 and "has no bin/onboard" in p.stderr and "Traceback" not in p.stderr
