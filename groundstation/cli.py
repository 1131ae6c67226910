"""``groundstation``: the mission CLI, and TwinLift's one composition root.

Each subcommand lives in its own module exposing ``add_arguments(parser)`` and
``run(args) -> int``; this file only maps command names to modules, importing
lazily so that ``groundstation simulate`` does not pay for MAVSDK or MQTT imports.
It is the one place where a lower package names a higher one: ``simulate``, ``sim`` and
``campaign`` put controller and plant together, so they live in :mod:`sim_bridge`.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from twinlift.cli import polish

# name -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("sim_bridge.simulate", "fly a mission offline against the physics world"),
    "sim": ("sim_bridge.stack", "fly a mission on the emulated stack (broker, emulator, sensor)"),
    "campaign": (
        "sim_bridge.campaign.cli",
        "Monte Carlo campaign: every controller over many perturbed offline flights (Dask)",
    ),
    "fly": (
        "groundstation.flight.fly_cli",
        "fly real or emulated vehicles at the mission's addresses",
    ),
    "align": (
        "groundstation.flight.align",
        "measure each vehicle's local frame on the ground; write the mission's [frames]",
    ),
    "replay": ("groundstation.flightlog.replay_cli", "Table I and plots from a flight log (MCAP)"),
    "missions": ("groundstation.missions.mission", "list the built-in missions or print one"),
}


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="groundstation", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    wanted = next((a for a in argv if not a.startswith("-")), None)
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        # Only the chosen subcommand's module is imported.
        if name == wanted:
            module = importlib.import_module(module_name)
            module.add_arguments(p)
            p.set_defaults(_run=module.run)
    return polish(parser)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
