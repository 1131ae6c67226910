"""The public names: importable from ``groundstation`` and wherever a README shows an import."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

import groundstation

ROOT = Path(__file__).resolve().parents[1]
READMES = sorted(
    p
    for p in [ROOT / "README.md", *ROOT.glob("*/README.md")]
    if "tests" not in p.parts and ".venv" not in p.parts
)


def test_every_public_name_resolves():
    for name in groundstation.__all__:
        assert getattr(groundstation, name) is not None, name
    with pytest.raises(AttributeError, match="no attribute 'Nope'"):
        groundstation.Nope  # noqa: B018


def _examples() -> list[tuple[str, str]]:
    found = []
    for path in READMES:
        text = path.read_text(encoding="utf-8")
        for k, block in enumerate(re.findall(r"```python\n(.*?)```", text, re.S)):
            found.append((f"{path.relative_to(ROOT).as_posix()} example {k + 1}", block))
    return found


@pytest.mark.parametrize("where, code", _examples())
def test_readme_examples_run(where, code, capsys):
    """Every ```python block of a README runs as shown (offline, quick).

    A block that needs real hardware says so in its first line (``# needs the vehicle``);
    it is only compiled.
    """
    compiled = compile(code, where, "exec")
    if code.startswith("# needs "):
        return
    exec(compiled, {})  # noqa: S102 - the README's own example
