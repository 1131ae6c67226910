"""``groundstation replay LOG``: Table I, rates and plots of flight logs, from the command line.

The data comes from :mod:`groundstation.flightlog.replay` (Table I of a log),
:mod:`groundstation.flightlog.reader` (channel rates) and
:mod:`groundstation.flightlog.plots` (the figures); this module only prints.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from groundstation.flightlog import schema as logschema
from groundstation.flightlog.errors import LogReadError, ReplayError
from groundstation.flightlog.figures import plot_comparison
from groundstation.flightlog.live import DEFAULT_PORT
from groundstation.flightlog.plots import plot_flight
from groundstation.flightlog.reader import FlightLog, channel_rates, check_channel_rates
from groundstation.flightlog.replay import ReplayResult, flight_tables
from groundstation.flightlog.tables import metrics_table, print_tables, table_one_table
from twinlift.cli import polish

if TYPE_CHECKING:
    from groundstation.core.metrics import FlightMetrics, TableOne

__all__ = ["add_arguments", "run", "main"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``groundstation replay``."""
    parser.add_argument("logs", nargs="+", metavar="LOG", help="flight log(s) (.mcap)")
    parser.add_argument(
        "--json",
        action="store_true",
        help="print Table I as JSON: {measured: {...}, truth: {...}, log: {...}} "
        "(several logs: an object keyed by path)",
    )
    parser.add_argument(
        "--plot",
        metavar="DIR",
        help="write figures: every log on the same axes, one colour per controller, as PNG "
        "and PDF (swing, positions, errors, estimates, tensions, timing, top view; like the "
        "paper's Figs. 4 and 5), and each log's own PNGs in DIR/<log name>/",
    )
    parser.add_argument(
        "--rates",
        action="store_true",
        help="also list every channel's messages and rate against its expected rate",
    )
    parser.add_argument(
        "--foxglove",
        nargs="?",
        type=int,
        const=DEFAULT_PORT,
        default=None,
        metavar="PORT",
        help=f"serve the (first) log over Foxglove's WebSocket protocol on 127.0.0.1:PORT "
        f"(PORT defaults to {DEFAULT_PORT}) at its recorded pace, over and over, until Ctrl-C",
    )
    parser.add_argument(
        "--rerun",
        action="store_true",
        help="also feed the logged controller inputs through a fresh controller (the logged "
        "one, with the logged references) and report how far its outputs are from the log's",
    )


def _describe(result: ReplayResult) -> str:
    info = result.log.info
    s = result.log.summary_dict()
    lines = [
        f"log {result.log.path}: mission {info.get('mission_name', '?')}, "
        f"controller {info.get('controller', '?')}, {s['duration_s']:.1f} s, "
        f"{s['messages']} messages, {'complete' if result.log.complete else 'INCOMPLETE'}"
    ]
    lines += [f"  note: {n}" for n in result.notes]
    if result.status is not None:
        lines += [f"  WARNING: {c}" for c in result.status.caveats]
    lines.append(
        f"  t=0 at the {result.t0_source}; record {(result.t_end_ns - result.t0_ns) * 1e-9:.1f} s;"
        f" targets from {result.target_source}"
    )
    return "\n".join(lines)


def _rates_text(log: FlightLog) -> str:
    try:
        control = float(log.info.get("control_rate_hz") or 100.0)
    except ValueError:
        control = 100.0
    expected = logschema.expected_rates(control)
    rates = channel_rates(log)
    lines = [f"  {'channel':<22}{'messages':>9}{'msg/s':>9}{'expected':>10}"]
    for topic in logschema.TOPICS:
        want = expected.get(topic)
        lines.append(
            f"  {topic:<22}{len(log.topic(topic)):>9}{rates.get(topic, 0.0):>9.1f}"
            f"{'event' if want is None else f'{want:g}':>10}"
        )
    for problem in check_channel_rates(log, control_rate_hz=control):
        lines.append(f"  RATE: {problem}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """``groundstation replay``: 0, 1 (a log without what Table I needs) or 2 (unreadable)."""
    if getattr(args, "foxglove", None) is not None:
        return _serve(args.logs, args.foxglove)
    results: list[ReplayResult] = []
    status = 0
    for path in args.logs:
        try:
            results.append(flight_tables(path, for_plots=bool(args.plot)))
        except (LogReadError, ReplayError) as exc:
            print(f"groundstation replay: {exc}", file=sys.stderr)
            status = 2 if isinstance(exc, LogReadError) else 1
    if args.plot and results:
        out = sys.stderr if args.json else sys.stdout
        # Every log on the same axes, then each log's own figures in a folder of its own.
        for path in plot_comparison(results, args.plot):
            print(f"wrote {path}", file=out)
        for r in results:
            for png in plot_flight(r, Path(args.plot) / r.log.path.stem):
                print(f"wrote {png}", file=out)
    if args.json:
        if len(args.logs) == 1 and results:
            print(json.dumps(_json_safe(results[0].to_json())))
        elif results:
            print(json.dumps({str(r.log.path): _json_safe(r.to_json()) for r in results}))
        return status
    rows: dict[str, TableOne] = {}
    metrics: dict[str, FlightMetrics] = {}
    missions = {r.log.info.get("mission_name", "?") for r in results}
    # One mission: it goes in the title, the rows name the controllers (they fit 80 columns).
    title = f"Table I ({next(iter(missions))})" if len(missions) == 1 else "Table I"
    for r in results:
        print(_describe(r))
        if args.rates:
            print(_rates_text(r.log))
        if getattr(args, "rerun", False):
            print(_rerun_text(r.log))
        tag = f" [{r.status.short}]" if r.status is not None and r.status.short else ""
        name = r.log.info.get("controller", "?") if len(missions) == 1 else r.label
        for src, table in r.tables.items():
            rows[f"{name} ({src}){tag}"] = table
        for src, m in r.metrics.items():
            metrics[f"{name} ({src}){tag}"] = m
    if rows:
        print()
        sys.stdout.flush()
        print_tables(table_one_table(rows, title), metrics_table(metrics))
    return status


def _serve(logs: Sequence[str], port: int) -> int:
    """``replay LOG --foxglove``: serve the log until stopped (Ctrl-C: 0; unreadable: 2)."""
    from groundstation.flightlog.live import FoxgloveServer, load_flight, serve_log

    try:
        flight = load_flight(logs[0])
    except LogReadError as exc:
        print(f"groundstation replay: {exc}", file=sys.stderr)
        return 2
    if len(logs) > 1:
        print(f"groundstation replay: serving {logs[0]} only", file=sys.stderr)
    with FoxgloveServer(port) as server:
        derived = " (Foxglove channels derived: an older log)" if flight.derived else ""
        print(
            f"groundstation replay: serving {logs[0]}{derived} at {server.url}; Ctrl-C stops",
            file=sys.stderr,
            flush=True,
        )
        with contextlib.suppress(KeyboardInterrupt):
            serve_log(flight, server)
    return 0


def _rerun_text(log: FlightLog) -> str:
    from groundstation.errors import TwinLiftError
    from groundstation.flightlog.replay import RERUN_TOLERANCE_N, rerun_controller

    try:
        rr = rerun_controller(log)
    except TwinLiftError as exc:
        return f"  re-run: not possible: {exc}"
    # antiswing's gains come from LAPACK, whose last bit may differ between processes (the
    # flight designs in its planner process): equal to 1e-9 N is the same controller.
    if rr.max_abs_difference_n == 0.0:
        same = "identical"
    elif rr.max_abs_difference_n <= RERUN_TOLERANCE_N:
        same = "identical to rounding"
    else:
        same = "DIFFERENT"
    return (
        f"  re-run through {rr.controller}: {rr.ticks} ticks, outputs {same} "
        f"(max |du| {rr.max_abs_difference_n:.3g} N)"
    )


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``replay`` alone (``python -m groundstation.flightlog.replay_cli LOG``)."""
    parser = argparse.ArgumentParser(
        prog="groundstation replay", description=__doc__.splitlines()[0]
    )
    add_arguments(parser)
    return run(polish(parser).parse_args(argv))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
