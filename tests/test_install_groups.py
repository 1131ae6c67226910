"""Lean installs: each optional dependency group alone in a fresh virtual environment.

One wheel of TwinLift is built for the module; each group (``swing-sensor``, ``onboard``,
``groundstation``, ``sim``) is installed alone into its own new venv with pip (from the
machine's configured package indexes; pip's cache makes reruns quick). In each venv the
component's CLI runs (``--help`` of it and of every subcommand), every module of its
package imports, and what the machine must not carry is absent (the cargo Pi has no
numpy, scipy, matplotlib or MAVSDK). ``swing-sensor`` and ``onboard`` are also checked on
Python 3.10 (the companion computer's Ubuntu 22.04 / JetPack 6) when an interpreter is
found (``TWINLIFT_PY310``, ``python3.10`` on PATH, or pyenv's), else skipped saying so.
The two daemons' venvs are made by their own installer (``install-service --root``), as on
the Pi and the companion computer, so its venv path is what these tests run.

Slow (a few minutes on first run, mostly the ground station's numeric wheels): marked
``install``; ``-m "not install"`` leaves them out, ``TWINLIFT_SKIP_INSTALL_TESTS=1`` too.
"""

from __future__ import annotations

import glob
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = [
    pytest.mark.install,
    pytest.mark.timeout(900),
    pytest.mark.skipif(
        os.environ.get("TWINLIFT_SKIP_INSTALL_TESTS") == "1",
        reason="TWINLIFT_SKIP_INSTALL_TESTS=1",
    ),
]

#: group -> (console script, its package, modules that must NOT be importable there)
GROUPS = {
    "swing-sensor": ("swing-sensor", "swing_sensor", ("numpy", "scipy", "matplotlib", "mavsdk")),
    "onboard": ("onboard", "onboard", ("numpy", "scipy", "matplotlib", "mavsdk")),
    "groundstation": ("groundstation", "groundstation", ("numba", "dask")),
    "sim": ("sim-bridge", "sim_bridge", ("numba", "dask")),
}
#: Modules of a package that need another group (imported only by those commands).
NEEDS_OTHER = {
    # The embedded fallback broker: the laptop's (groundstation), never the Pi's.
    "swing_sensor": {"swing_sensor.broker"},
    # Deriving the model again needs sympy (a [test] tool); campaigns need [campaign].
    "groundstation": {"groundstation.core.derivation"},
    "sim_bridge": {"sim_bridge.campaign"},
}
LEAN = ("swing-sensor", "onboard")


def _py310() -> str | None:
    for c in (
        os.environ.get("TWINLIFT_PY310"),
        *sorted(glob.glob(os.path.expanduser("~/.pyenv/versions/3.10*/bin/python"))),
        shutil.which("python3.10"),
    ):
        if not c or not Path(c).exists():
            continue
        # A pyenv shim exists even where the version is not selected: it must run.
        probe = subprocess.run(
            [c, "-c", "import sys, venv; print(sys.version_info[:2])"],
            capture_output=True,
            text=True,
        )
        if probe.returncode == 0 and probe.stdout.strip() == "(3, 10)":
            return c
    return None


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(out), str(ROOT)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    (whl,) = out.glob("twinlift-*.whl")
    return whl


def _venv(python: str, where: Path, wheel: Path, group: str) -> Path:
    subprocess.run([python, "-m", "venv", str(where)], check=True, timeout=120)
    py = where / "bin" / "python"
    p = subprocess.run(
        [str(py), "-m", "pip", "install", "-q", f"twinlift[{group}] @ {wheel.as_uri()}"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    return py


def _installed(python: str, root: Path, wheel: Path, group: str) -> Path:
    """``SCRIPT install-service`` creates the daemon's venv (staged below ``root``)."""
    script = GROUPS[group][0]
    argv = [
        str(Path(sys.executable).parent / script), "install-service", "--root", str(root),
        "--source", str(wheel), "--python", python,
    ]  # fmt: skip
    p = subprocess.run(argv, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout + p.stderr[-3000:]
    (unit,) = (root / "etc/systemd/system").glob("*.service")
    assert f"ExecStart=/opt/twinlift/.venv/bin/{script} " in unit.read_text()
    assert list((root / "etc/twinlift").glob("*.toml")), "no config written"
    return root / "opt/twinlift/.venv/bin/python"


def _check(py: Path, group: str) -> None:
    script, package, absent = GROUPS[group]
    exe = py.parent / script
    p = subprocess.run([str(exe), "--help"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and "usage:" in p.stdout, p.stderr
    skip = sorted(NEEDS_OTHER.get(package, ()))
    code = f"""
import importlib, pkgutil, sys
import {package} as pkg
bad = []
for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
    if any(m.name == s or m.name.startswith(s + ".") for s in {skip!r}):
        continue
    if m.name.endswith(".__main__"):
        continue
    try:
        importlib.import_module(m.name)
    except Exception as e:
        bad.append(f"{{m.name}}: {{type(e).__name__}}: {{e}}")
present = []
for name in {list(absent)!r}:
    try:
        importlib.import_module(name)
        present.append(name)
    except ImportError:
        pass
print("BAD", bad)
print("PRESENT", present)
sys.exit(1 if bad or present else 0)
"""
    p = subprocess.run([str(py), "-c", code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr[-2000:]
    # Every subcommand's --help imports its module: a missing dependency fails here.
    sub = subprocess.run(
        [str(py), "-c", f"import {package}.cli as c, sys; print(c.__name__)"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert sub.returncode == 0, sub.stderr


def _subcommands(exe: Path) -> list[str]:
    p = subprocess.run([str(exe), "--help"], capture_output=True, text=True, timeout=60)
    text = p.stdout
    start = text.find("{")
    if start < 0:
        return []
    return text[start + 1 : text.index("}", start)].split(",")


@pytest.mark.parametrize("group", list(GROUPS))
def test_group_alone_runs_its_cli(group, wheel, tmp_path):
    if group in LEAN:
        py = _installed(sys.executable, tmp_path / "root", wheel, group)
    else:
        py = _venv(sys.executable, tmp_path / "venv", wheel, group)
    _check(py, group)
    exe = py.parent / GROUPS[group][0]
    for name in _subcommands(exe):
        p = subprocess.run([str(exe), name, "--help"], capture_output=True, text=True, timeout=60)
        assert p.returncode == 0, f"{exe.name} {name} --help: {p.stderr[-2000:]}"


@pytest.mark.parametrize("group", LEAN)
def test_lean_group_on_python_310(group, wheel, tmp_path):
    py310 = _py310()
    if py310 is None:
        pytest.skip("no Python 3.10 interpreter here (set TWINLIFT_PY310): 3.10 path not checked")
    py = _installed(py310, tmp_path / "root", wheel, group)
    v = subprocess.run(
        [str(py), "-c", "import sys; print(sys.version_info[:2])"],
        text=True,
        capture_output=True,
        check=True,
    )
    assert v.stdout.strip() == "(3, 10)"
    _check(py, group)
    exe = py.parent / GROUPS[group][0]
    for name in _subcommands(exe):
        p = subprocess.run([str(exe), name, "--help"], capture_output=True, text=True, timeout=60)
        assert p.returncode == 0, f"{exe.name} {name} --help (3.10): {p.stderr[-2000:]}"
