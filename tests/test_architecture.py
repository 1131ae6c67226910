"""The shape of the code: a strict stack of packages, typed, linted, no oversized class.

The contracts themselves live in ``pyproject.toml`` (``[tool.importlinter]``,
``[tool.mypy]``, ``[tool.ruff]``); these tests run the tools on the tree, so an
upward import, a type error or a lint error fails CI like any other bug.
"""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("twinlift", "swing_sensor", "onboard", "groundstation", "sim_bridge")
#: The one composition root: it maps command names to modules, upward included.
COMPOSITION_ROOT = ROOT / "groundstation" / "cli.py"
MAX_CLASS_LINES = 400
BIN = Path(sys.executable).parent


def _tool(name: str) -> str:
    exe = BIN / name
    if exe.exists():
        return str(exe)
    found = shutil.which(name)
    if found is None:
        pytest.fail(f"{name} is not installed: install the test extras (pip install -e '.[test]')")
    return found


def _run(argv: list[str], timeout: float = 600) -> subprocess.CompletedProcess[str]:
    return subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def _sources() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))


def test_the_stack_of_packages_holds():
    """import-linter: no package imports one above it, inside functions too (grimp reads all)."""
    r = _run([_tool("lint-imports"), "--no-cache"])
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 broken" in r.stdout and "3 kept" in r.stdout


def test_no_module_is_imported_by_name_outside_the_composition_root():
    """``importlib.import_module("sim_bridge...")`` would hide an upward import from the linter."""
    offenders = []
    for path in _sources():
        if path == COMPOSITION_ROOT:
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not isinstance(node, ast.Call):
                continue
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            if name not in ("import_module", "__import__", "find_spec"):
                continue
            for arg in node.args:
                named = isinstance(arg, ast.Constant) and isinstance(arg.value, str)
                if named and arg.value.split(".")[0] in PACKAGES:
                    offenders.append(f"{path.relative_to(ROOT)}:{node.lineno} {arg.value}")
    assert offenders == []


def test_no_class_is_over_400_lines():
    sizes = []
    for path in _sources():
        if path.name == "_model_generated.py":
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ClassDef):
                n = (node.end_lineno or node.lineno) - node.lineno + 1
                if n > MAX_CLASS_LINES:
                    sizes.append(f"{path.relative_to(ROOT)}:{node.name} {n} lines")
    assert sizes == []


def test_installed_packages_hold_no_test_helpers():
    """Fakes and process harnesses live in tests/support, which is not installed."""
    helpers = [
        str(p.relative_to(ROOT))
        for p in _sources()
        if p.name in ("testing.py", "conftest.py", "fakes.py") or p.parent.name == "support"
    ]
    assert helpers == []
    import tomllib

    find = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    assert not any(pattern.startswith("tests") for pattern in find["find"]["include"])


def test_types_check():
    """mypy over the five packages; strict on the pure core (see pyproject.toml)."""
    r = _run([_tool("mypy")])
    assert r.returncode == 0, r.stdout[-6000:] + r.stderr[-2000:]


def test_lint_and_format():
    ruff = _tool("ruff")
    check = _run([ruff, "check", "."])
    assert check.returncode == 0, check.stdout[-6000:]
    fmt = _run([ruff, "format", "--check", "."])
    assert fmt.returncode == 0, fmt.stdout[-6000:]
