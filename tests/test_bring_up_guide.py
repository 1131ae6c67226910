"""docs/bring-up.md: every command it shows exists, with every option it uses.

Each line of the guide's ``sh`` blocks is split into commands (``&&``, ``|``, ``;``);
``sudo`` and paths are stripped. A TwinLift CLI (``groundstation``, ``onboard``,
``swing-sensor``, ``sim-bridge``) must have the subcommand, and ``SUB --help`` must list
each ``--option`` used; the broker script must have its subcommand; ``pip install`` must
name an extra of pyproject.toml. Its TOML blocks parse, and name tables TwinLift reads.
"""

from __future__ import annotations

import functools
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from twinlift.procs import console_command

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
GUIDE = ROOT / "docs" / "bring-up.md"
CLIS = ("groundstation", "onboard", "swing-sensor", "sim-bridge")


def _blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", GUIDE.read_text(encoding="utf-8"), re.S)


def _commands() -> list[list[str]]:
    out = []
    for block in _blocks("sh"):
        for line in block.splitlines():
            line = line.split(" #", 1)[0].strip()
            if not line or line.startswith("#"):
                continue
            for part in re.split(r"&&|\|\||\||;", line):
                part = part.split(">", 1)[0].strip()
                if part:
                    out.append(shlex.split(part))
    return out


def _strip(tokens: list[str]) -> list[str]:
    while tokens and tokens[0] == "sudo":
        tokens = tokens[1:]
        if tokens and tokens[0] == "-u":
            tokens = tokens[2:]
    return tokens


@functools.cache
def _help(cli: str, sub: str) -> str:
    args = [sub, "--help"] if sub != "--help" else ["--help"]
    p = subprocess.run([*console_command(cli), *args], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, f"{cli} {sub} --help: {p.stderr}"
    return p.stdout


CASES = [_strip(c) for c in _commands()]


def test_the_guide_has_commands_of_each_component():
    names = {Path(c[0]).name for c in CASES if c}
    assert set(CLIS) - {"sim-bridge"} <= names, names
    text = " ".join(" ".join(c) for c in CASES)
    for needed in (
        "groundstation align",
        "--preflight-only",
        "swing-sensor calibrate",
        "install-service",
        "twinlift-mqtt-setup install",
    ):
        assert needed in text, needed


@pytest.mark.parametrize("tokens", CASES, ids=[" ".join(c)[:60] for c in CASES])
def test_each_command_exists(tokens):
    name = Path(tokens[0]).name
    if name in CLIS:
        sub = next((t for t in tokens[1:] if not t.startswith("-")), "")
        text = _help(name, sub) if sub else _help(name, "--help")
        for t in tokens[1:]:
            if t.startswith("--"):
                flag = t.split("=", 1)[0]
                assert re.search(rf"(^|[\s\[,]){re.escape(flag)}\b", text), f"{name} {sub} {flag}"
    elif name == "twinlift-mqtt-setup":
        script = ROOT / "deploy" / "groundstation" / "twinlift-mqtt-setup"
        assert script.is_file()
        assert f"twinlift-mqtt-setup {tokens[1]}" in script.read_text()
    elif "pip" in name and "install" in tokens:
        extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
            "optional-dependencies"
        ]
        for t in tokens:
            m = re.fullmatch(r"twinlift\[([\w,-]+)\]", t)
            if m:
                for extra in m.group(1).split(","):
                    assert extra in extras, t
    else:
        allowed = {"bash", "python3", "apt", "install", "systemctl", "journalctl", ".venv"}
        assert name in allowed or tokens[0].startswith((".venv/", "~/")), tokens
        if name == "bash":
            assert (ROOT / tokens[1]).is_file()


@pytest.mark.parametrize("block", _blocks("toml"))
def test_toml_blocks_parse_and_name_known_tables(block):
    from groundstation.missions.mission import FOREIGN_TABLES, KNOWN_TABLES

    data = tomllib.loads(block)
    for table in data:
        assert table in KNOWN_TABLES + FOREIGN_TABLES, table
    if "links" in data or "flight" in data:
        from groundstation.flight.config import FlightConfig

        raw = {k: v for k, v in data.items() if k in ("flight",)}
        FlightConfig.from_raw(raw)
    if "router" in data:
        from onboard.config import watchdog_from_table
        from onboard.errors import ConfigError
        from twinlift.tables import Table

        watchdog_from_table(Table(data["router"]["watchdog"], "router.watchdog", error=ConfigError))
