"""``groundstation fly``: fly a mission on real (or already running emulated) vehicles.

:func:`fly` runs one :class:`~groundstation.flight.runner.MissionRunner` with
Ctrl-C and SIGTERM wired to a safe end; :func:`print_result` and
:func:`result_doc` print how it ended and Table I from the flight's log. The
emulated stack's ``groundstation sim`` (``sim_bridge.stack``) prints its results
with the same functions.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import signal
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

from groundstation.errors import TwinLiftError
from groundstation.flight.config import FlightConfig, FlightConfigError
from groundstation.flight.phases import Phase
from groundstation.flight.runner import FlightResult, MissionRunner
from groundstation.missions import Mission

if TYPE_CHECKING:
    from groundstation.core.metrics import TableOne

__all__ = [
    "fly",
    "table_from_log",
    "result_doc",
    "print_result",
    "add_realtime_argument",
    "with_realtime",
    "with_insecure",
    "add_arguments",
    "run",
]


def table_from_log(path: str | Path) -> dict[str, TableOne]:
    """Table I of a flight log per source (``measured``, ``truth``), as ``replay`` prints it."""
    from groundstation.flightlog.replay import flight_tables

    return dict(flight_tables(path).tables)


async def fly(
    mission: Mission,
    controller: str,
    *,
    log_dir: str | Path | None = "logs",
    view: bool = True,
    config: FlightConfig | None = None,
    install_signals: bool = True,
) -> FlightResult:
    """Fly ``mission`` with ``controller``; Ctrl-C and SIGTERM end the flight safely."""
    runner = MissionRunner(mission, controller, config=config, log_dir=log_dir, view=view)
    loop = asyncio.get_running_loop()
    installed = []
    if install_signals:
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, runner.request_stop, f"operator stop ({sig.name})")
                installed.append(sig)
            except (NotImplementedError, RuntimeError):
                pass
    try:
        return await runner.run()
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)


def add_realtime_argument(parser: argparse.ArgumentParser) -> None:
    """``--realtime-priority N``: overrides ``flight.realtime_priority``."""
    parser.add_argument(
        "--realtime-priority",
        type=int,
        metavar="N",
        help="run the ground station SCHED_FIFO at priority N (1..99; needs root or CAP_SYS_NICE)",
    )


def with_realtime(config: FlightConfig, priority: int | None) -> FlightConfig:
    """``config`` with ``flight.realtime_priority`` replaced when ``priority`` is given."""
    if priority is None:
        return config
    if not 0 <= priority <= 99:
        raise FlightConfigError("--realtime-priority", f"must be 0..99, got {priority}")
    return dataclasses.replace(
        config, flight=dataclasses.replace(config.flight, realtime_priority=priority)
    )


def with_insecure(config: FlightConfig, insecure: bool) -> FlightConfig:
    """``config`` flying without signing if ``insecure``; either way, checked that it can fly.

    Signing is on by default: without ``--insecure`` the mission's ``[links]`` must name a
    key file per vehicle (present, mode 0600, a key).

    Raises
    ------
    FlightConfigError
        Naming ``links.keys`` (or ``links.keys[i]``) and what is wrong.
    """
    if insecure:
        config = dataclasses.replace(
            config, links=dataclasses.replace(config.links, insecure=True, keys=None)
        )
    problem = config.links.signing_problem()
    if problem is not None:
        raise problem
    return config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``groundstation fly``."""
    parser.add_argument("mission", help="built-in mission name (indoor, outdoor) or a TOML file")
    parser.add_argument("--controller", choices=("adaptive", "pid"), default="adaptive")
    parser.add_argument("--log-dir", default="logs", help="directory of the flight log (MCAP)")
    parser.add_argument("--no-view", action="store_true", help="no live terminal view")
    parser.add_argument("--json", action="store_true", help="print the result and Table I as JSON")
    parser.add_argument(
        "--insecure",
        action="store_true",
        help="no MAVLink signing: the ground routers run --insecure (shown and logged; "
        "the vehicles' routers must run --insecure too)",
    )
    add_realtime_argument(parser)


def _tables(result: FlightResult) -> dict[str, TableOne]:
    if result.log_path is None or Phase.TRANSPORT not in result.phases:
        return {}
    try:
        return table_from_log(result.log_path)
    except (TwinLiftError, OSError, KeyError, ValueError) as e:
        print(f"groundstation: no Table I from {result.log_path}: {e}", file=sys.stderr)
        return {}


def result_doc(result: FlightResult, tables: dict[str, TableOne] | None = None) -> dict[str, Any]:
    """JSON form of a flight's result, with Table I from its log."""
    tables = _tables(result) if tables is None else tables
    st = result.stats
    return {
        "outcome": result.outcome,
        "reason": result.reason,
        "controller": result.controller,
        "log": str(result.log_path) if result.log_path else None,
        "phases": result.phases,
        "loop": {
            "ticks": st.ticks,
            "missed_deadlines": st.missed_deadlines,
            "stale": st.stale,
            "saturations": st.saturations,
            "max_lateness_s": st.max_lateness_s,
            "swing_not_ok": st.swing_not_ok,
            "long_dt_ticks": st.long_dt_ticks,
        },
        "table_one": {k: v.to_json() for k, v in tables.items()},
    }


def print_result(
    result: FlightResult, *, as_json: bool = False, stream: TextIO | None = None
) -> None:
    """Print how the flight ended and its Table I (from the log)."""
    from groundstation.core.metrics import format_table

    stream = stream or sys.stdout
    tables = _tables(result)
    if as_json:
        print(json.dumps(result_doc(result, tables), indent=2), file=stream)
        return
    st = result.stats
    print(f"flight {result.outcome}" + (f": {result.reason}" if result.reason else ""), file=stream)
    print(f"log: {result.log_path}", file=stream)
    print(
        f"loop: {st.ticks} ticks, {st.missed_deadlines} missed deadlines, "
        f"stale {st.stale}, {st.saturations} saturated ticks",
        file=stream,
    )
    if tables:
        rows = {f"{result.controller} ({k})": v for k, v in tables.items()}
        print(format_table(rows), file=stream)


def run(args: argparse.Namespace) -> int:
    """``groundstation fly``."""
    from groundstation.errors import MissionError
    from groundstation.missions import load_mission

    try:
        mission = load_mission(args.mission)
        config = FlightConfig.from_raw(mission.raw, mission.source)
        config = with_realtime(config, args.realtime_priority)
        config = with_insecure(config, args.insecure)
    except (MissionError, FlightConfigError) as e:
        print(f"groundstation fly: {e}", file=sys.stderr)
        return 2
    result = asyncio.run(
        fly(mission, args.controller, log_dir=args.log_dir, view=not args.no_view, config=config)
    )
    print_result(result, as_json=args.json)
    return 0 if result.ok else 1
