"""``onboard install-service`` / ``swing-sensor install-service``: venv, config, systemd unit.

One installer for both daemons (each passes its :class:`Component`). It

1. creates the virtual environment (``PREFIX/.venv``, ``--python``) and installs
   ``twinlift[EXTRA]`` into it from ``--source`` (a wheel, a checkout, or the name on the
   configured package index); ``--venv PATH`` uses an existing one instead;
2. copies the component's example config to ``ETC/<name>.toml`` unless one is there
   (never overwritten: it holds the calibration and the key paths);
3. writes the hardened systemd unit (``systemd-analyze security``: OK) with the venv's
   console script in ``ExecStart``;
4. prints what is left to do as root (the user, the key or password files,
   ``systemctl enable --now``), and does it with ``--enable`` where systemd runs.

``--root DIR`` stages everything below DIR (like ``DESTDIR``) for packaging and tests;
the paths written into the unit stay the real ones.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

__all__ = ["Component", "add_arguments", "install", "render_unit"]


@dataclass(frozen=True)
class Component:
    """One daemon: its package, extra, console script, example config and unit."""

    package: str  #: ``onboard``
    extra: str  #: ``onboard`` (``twinlift[EXTRA]``)
    script: str  #: ``onboard``
    config_name: str  #: example config in ``PACKAGE/deploy``, installed under that name
    unit_name: str  #: unit file in ``PACKAGE/deploy``


def add_arguments(parser: argparse.ArgumentParser, component: Component) -> None:
    """Options of ``install-service``."""
    parser.add_argument("--prefix", default="/opt/twinlift", help="where the venv goes")
    parser.add_argument("--etc", default="/etc/twinlift", help="config directory")
    parser.add_argument("--unit-dir", default="/etc/systemd/system", help="systemd unit dir")
    parser.add_argument(
        "--source",
        default=f"twinlift[{component.extra}]",
        help="what pip installs: a wheel or checkout path (its extra is added), or a "
        f"requirement (default twinlift[{component.extra}] from the package index)",
    )
    parser.add_argument("--python", default=sys.executable, help="interpreter of the venv")
    parser.add_argument("--venv", help="use this existing venv (nothing is installed)")
    parser.add_argument("--root", default="", help="stage everything below this directory")
    parser.add_argument(
        "--enable",
        action="store_true",
        help="also run systemctl daemon-reload and enable --now (needs systemd and root)",
    )


def _requirement(source: str, extra: str) -> str:
    path = Path(source)
    if path.exists():
        return f"twinlift[{extra}] @ {path.resolve().as_uri()}"
    return source


def render_unit(component: Component, venv: str, config: str) -> str:
    """The component's unit with ``ExecStart`` and ``--config`` at the installed paths."""
    text = (
        resources.files(component.package)
        .joinpath("deploy", component.unit_name)
        .read_text(encoding="utf-8")
    )
    return text.replace("/opt/twinlift/.venv", venv.rstrip("/")).replace(
        f"/etc/twinlift/{component.config_name}", config
    )


def install(component: Component, args: argparse.Namespace) -> int:
    """Run the installer; 0 on success, 1 with one line saying what failed."""
    name = f"{component.script} install-service"
    root = Path(args.root) if args.root else None

    def staged(path: str) -> Path:
        return root / path.lstrip("/") if root is not None else Path(path)

    venv = args.venv or f"{args.prefix.rstrip('/')}/.venv"
    config = f"{args.etc.rstrip('/')}/{component.config_name}"
    unit = f"{args.unit_dir.rstrip('/')}/{component.unit_name}"
    try:
        if args.venv is None:
            target = staged(venv)
            print(f"{name}: creating {target} ({args.python})")
            subprocess.run([args.python, "-m", "venv", str(target)], check=True)
            req = _requirement(args.source, component.extra)
            print(f"{name}: installing {req}")
            subprocess.run(
                [str(target / "bin" / "python"), "-m", "pip", "install", "-q", req], check=True
            )
        elif not (Path(venv) / "bin" / component.script).exists():
            print(f"{name}: {venv} has no bin/{component.script}", file=sys.stderr)
            return 1
        cfg = staged(config)
        cfg.parent.mkdir(parents=True, exist_ok=True)
        if cfg.exists():
            print(f"{name}: keeping {cfg}")
        else:
            example = resources.files(component.package).joinpath("deploy", component.config_name)
            cfg.write_text(example.read_text(encoding="utf-8"), encoding="utf-8")
            cfg.chmod(0o640)
            print(f"{name}: wrote {cfg} (edit it: addresses, key and password files)")
        unit_path = staged(unit)
        unit_path.parent.mkdir(parents=True, exist_ok=True)
        unit_path.write_text(render_unit(component, venv, config), encoding="utf-8")
        unit_path.chmod(0o644)
        print(f"{name}: wrote {unit_path}")
    except (OSError, subprocess.CalledProcessError) as e:
        print(f"{name}: failed: {e}", file=sys.stderr)
        return 1
    service = component.unit_name
    steps = [
        "useradd --system --groups dialout twinlift   # once per machine",
        f"chown -R twinlift {args.etc}",
        "systemctl daemon-reload",
        f"systemctl enable --now {service}",
        f"journalctl -u {service} -f",
    ]
    if args.enable and root is None and shutil.which("systemctl"):
        for cmd in (["systemctl", "daemon-reload"], ["systemctl", "enable", "--now", service]):
            if subprocess.run(cmd).returncode != 0:
                print(f"{name}: {' '.join(cmd)} failed", file=sys.stderr)
                return 1
        print(f"{name}: {service} enabled and started")
    else:
        print(f"{name}: left to do as root:")
        for s in steps:
            print(f"  {s}")
    return 0
