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
import contextlib
import dataclasses
import json
import signal
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

from groundstation.errors import TwinLiftError
from groundstation.flight.config import FlightConfig, FlightConfigError
from groundstation.flight.phases import Outcome, Phase
from groundstation.flight.runner import FlightResult, MissionRunner
from groundstation.flightlog.live import DEFAULT_PORT, FoxgloveServer
from groundstation.flightlog.sink import LiveTap
from groundstation.missions import Mission
from twinlift import aio as twinlift_aio

if TYPE_CHECKING:
    from groundstation.core.metrics import FlightMetrics, TableOne

__all__ = [
    "fly",
    "add_reference_argument",
    "check_reference",
    "table_from_log",
    "FlightFigures",
    "figures_from_log",
    "flight_figures",
    "result_doc",
    "print_result",
    "add_realtime_argument",
    "add_foxglove_argument",
    "announce_waiting",
    "foxglove_server",
    "with_realtime",
    "with_insecure",
    "add_arguments",
    "run",
]


def table_from_log(path: str | Path) -> dict[str, TableOne]:
    """Table I of a flight log per source (``measured``, ``truth``), as ``replay`` prints it."""
    return figures_from_log(path).tables


async def fly(
    mission: Mission,
    controller: str,
    *,
    reference: str | None = None,
    log_dir: str | Path | None = "logs",
    view: bool = True,
    config: FlightConfig | None = None,
    install_signals: bool = True,
    live: LiveTap | None = None,
    preflight_only: bool = False,
) -> FlightResult:
    """Fly ``mission`` with ``controller`` (``reference``: the transport's kind, else the
    mission's); Ctrl-C and SIGTERM end the flight safely; ``live``: also stream it there."""
    runner = MissionRunner(
        mission,
        controller,
        reference=reference,
        config=config,
        log_dir=log_dir,
        view=view,
        preflight_only=preflight_only,
    )
    runner.live = live
    loop = asyncio.get_running_loop()
    installed = []
    if install_signals:
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, runner.request_stop, f"operator stop ({sig.name})")
                installed.append(sig)
            except (NotImplementedError, RuntimeError):
                pass
    waiting = asyncio.create_task(announce_waiting(runner))
    try:
        return await runner.run()
    finally:
        waiting.cancel()
        for sig in installed:
            loop.remove_signal_handler(sig)


async def announce_waiting(
    runner: MissionRunner, stream: TextIO | None = None, prog: str = "groundstation fly"
) -> None:
    """Say at once what the flight waits for (both vehicles, the swing sensor's broker), then
    count down the connect timeout once a second (in place on a terminal; otherwise
    after a second, then every 5 s) until the links are up and the preflight starts."""
    stream = stream or sys.stderr
    links = runner.config.links
    broker = links.mqtt
    timeout = links.connect_timeout_s
    print(
        f"{prog}: waiting for vehicle 1 at {links.vehicles[0]}, vehicle 2 at "
        f"{links.vehicles[1]} and the swing sensor's broker at {broker} (up to {timeout:g} s)",
        file=stream,
        flush=True,
    )
    tty = bool(getattr(stream, "isatty", lambda: False)())
    t0 = loop_time = asyncio.get_running_loop().time()
    n = 0
    while runner.state.phase == Phase.IDLE:
        await asyncio.sleep(1.0)
        n += 1
        loop_time = asyncio.get_running_loop().time()
        left = max(0.0, timeout - (loop_time - t0))
        if runner.state.phase != Phase.IDLE:
            break
        if tty:
            stream.write(f"\r{prog}: still waiting, {left:3.0f} s left ")
            stream.flush()
        elif n == 1 or n % 5 == 0:
            print(f"{prog}: still waiting, {left:.0f} s left", file=stream, flush=True)
    if tty:
        stream.write("\r\x1b[2K")
    print(f"{prog}: links up after {loop_time - t0:.1f} s", file=stream, flush=True)


def add_foxglove_argument(parser: argparse.ArgumentParser) -> None:
    """``--foxglove[=PORT]``: stream the flight live to Foxglove."""
    parser.add_argument(
        "--foxglove",
        nargs="?",
        type=int,
        const=DEFAULT_PORT,
        default=None,
        metavar="PORT",
        help=f"stream the flight live over Foxglove's WebSocket protocol on 127.0.0.1:PORT "
        f"(PORT defaults to {DEFAULT_PORT}); open ws://127.0.0.1:PORT in Foxglove",
    )


@contextlib.contextmanager
def foxglove_server(port: int | None, prog: str) -> Iterator[FoxgloveServer | None]:
    """The live Foxglove server of ``--foxglove`` (None without it); says where it listens."""
    if port is None:
        yield None
        return
    server = FoxgloveServer(port)
    print(f"{prog}: Foxglove live at {server.url}", file=sys.stderr, flush=True)
    try:
        yield server
    finally:
        server.close()


def add_realtime_argument(parser: argparse.ArgumentParser) -> None:
    """``--realtime-priority N``: overrides ``flight.realtime_priority``."""
    parser.add_argument(
        "--realtime-priority",
        type=int,
        metavar="N",
        help="run the ground station SCHED_FIFO at priority N (1..99; needs root or "
        "CAP_SYS_NICE; default: the mission's flight.realtime_priority)",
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


def add_reference_argument(parser: argparse.ArgumentParser) -> None:
    """``--reference NAME``: the transport's reference kind instead of the mission's."""
    from groundstation.core.references import KINDS

    parser.add_argument(
        "--reference",
        choices=KINDS,
        default=None,
        help="reference the transport follows, instead of the mission's [reference] kind "
        "(the built-in missions: step, the paper's)",
    )


def check_reference(
    mission: Mission, config: FlightConfig, reference: str | None, command: str
) -> str | None:
    """Plan the transport's reference from the mission's start: the error, or None if fine.

    The flight plans it again in preflight and at the transport's start; this says at once,
    before any link or process is started, when it cannot fly.
    """
    from groundstation.flight.transport import TransportPlan

    try:
        TransportPlan.for_flight(mission, config, reference).plan()
    except TwinLiftError as e:
        return f"groundstation {command}: {e}"
    return None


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
    from groundstation.core.controllers import CONTROLLERS

    parser.add_argument("mission", help="built-in mission name (indoor, outdoor) or a TOML file")
    parser.add_argument("--controller", choices=tuple(CONTROLLERS), default="adaptive")
    add_reference_argument(parser)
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
    add_foxglove_argument(parser)
    parser.add_argument(
        "--preflight-only",
        action="store_true",
        help="run every preflight check against the vehicles, print the checklist with the "
        "measured values, and stop: never arms",
    )


@dataclasses.dataclass(frozen=True)
class FlightFigures:
    """Table I and the transport metrics of one flight, per source (measured, truth)."""

    tables: dict[str, TableOne] = dataclasses.field(default_factory=dict)
    metrics: dict[str, FlightMetrics] = dataclasses.field(default_factory=dict)


def figures_from_log(path: str | Path) -> FlightFigures:
    """Table I and the transport metrics of a flight log, as ``replay`` computes them."""
    from groundstation.flightlog.replay import flight_tables

    r = flight_tables(path)
    return FlightFigures(dict(r.tables), dict(r.metrics))


def flight_figures(result: FlightResult) -> FlightFigures:
    """The figures of ``result`` from its log (none if it never reached the transport)."""
    if result.log_path is None or Phase.TRANSPORT not in result.phases:
        return FlightFigures()
    try:
        return figures_from_log(result.log_path)
    except (TwinLiftError, OSError, KeyError, ValueError) as e:
        print(f"groundstation: no Table I from {result.log_path}: {e}", file=sys.stderr)
        return FlightFigures()


def result_doc(result: FlightResult, figures: FlightFigures | None = None) -> dict[str, Any]:
    """JSON form of a flight's result, with Table I and the metrics from its log."""
    figures = flight_figures(result) if figures is None else figures
    st = result.stats
    return {
        "outcome": result.outcome,
        "reason": result.reason,
        "controller": result.controller,
        "reference": result.reference,
        "log": str(result.log_path) if result.log_path else None,
        "phases": result.phases,
        "preflight": result.preflight.to_json() if result.preflight is not None else None,
        "loop": {
            "ticks": st.ticks,
            "missed_deadlines": st.missed_deadlines,
            "stale": st.stale,
            "saturations": st.saturations,
            "max_lateness_s": st.max_lateness_s,
            "swing_not_ok": st.swing_not_ok,
            "long_dt_ticks": st.long_dt_ticks,
        },
        "table_one": {k: v.to_json() for k, v in figures.tables.items()},
        "metrics": {k: v.to_json() for k, v in figures.metrics.items()},
    }


def print_result(
    result: FlightResult, *, as_json: bool = False, stream: TextIO | None = None
) -> FlightFigures:
    """Print how the flight ended, its Table I and metrics (from the log); returns them."""
    from groundstation.flight.preflight import format_checklist
    from groundstation.flightlog.tables import metrics_table, print_tables, table_one_table

    stream = stream or sys.stdout
    figures = flight_figures(result)
    if as_json:
        print(json.dumps(result_doc(result, figures), indent=2), file=stream)
        return figures
    st = result.stats
    print(
        f"flight {result.outcome}"
        + (f": {result.reason}" if result.reason else "")
        + f" ({result.controller}, reference {result.reference})",
        file=stream,
    )
    print(f"log: {result.log_path}", file=stream)
    if result.preflight is not None and (
        result.outcome in (Outcome.PREFLIGHT_PASSED, Outcome.PREFLIGHT_FAILED)
    ):
        print(format_checklist(result.preflight), file=stream)
        return figures
    stale = ", ".join(f"{k} {v}" for k, v in st.stale.items() if v) or "none"
    print(
        f"loop: {st.ticks} ticks, {st.missed_deadlines} missed deadlines, "
        f"stale inputs: {stale}, {st.saturations} saturated ticks",
        file=stream,
    )
    if figures.tables:
        rows = {f"{result.controller} ({k})": v for k, v in figures.tables.items()}
        metrics = {f"{result.controller} ({k})": v for k, v in figures.metrics.items()}
        stream.flush()
        print_tables(table_one_table(rows), metrics_table(metrics), stream=stream)
    return figures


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
    problem = check_reference(mission, config, args.reference, "fly")
    if problem is None and args.log_dir:
        from twinlift.cli_checks import writable_dir_problem

        log_problem = writable_dir_problem(args.log_dir)
        if log_problem is not None:
            problem = f"groundstation fly: --log-dir {log_problem}"
    if problem is not None:
        print(problem, file=sys.stderr)
        return 2
    with foxglove_server(args.foxglove, "groundstation fly") as live:
        result = twinlift_aio.run(
            fly(
                mission,
                args.controller,
                reference=args.reference,
                log_dir=args.log_dir,
                view=not args.no_view,
                config=config,
                live=live,
                preflight_only=args.preflight_only,
            )
        )
    print_result(result, as_json=args.json)
    return 0 if result.ok else 1
