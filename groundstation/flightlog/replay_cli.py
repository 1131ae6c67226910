"""``groundstation replay LOG``: Table I, rates and plots of flight logs, from the command line.

The data comes from :mod:`groundstation.flightlog.replay` (Table I of a log),
:mod:`groundstation.flightlog.reader` (channel rates) and
:mod:`groundstation.flightlog.plots` (the figures); this module only prints.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from groundstation.flightlog import schema as logschema
from groundstation.flightlog.errors import LogReadError, ReplayError
from groundstation.flightlog.plots import plot_flight
from groundstation.flightlog.reader import FlightLog, channel_rates, check_channel_rates
from groundstation.flightlog.replay import ReplayResult, flight_tables

if TYPE_CHECKING:
    from groundstation.core.metrics import TableOne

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
    parser.add_argument("--plot", metavar="DIR", help="write PNG plots (like the paper's Fig. 4)")
    parser.add_argument(
        "--rates",
        action="store_true",
        help="also list every channel's messages and rate against its expected rate",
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
    from groundstation.core.metrics import format_table

    results: list[ReplayResult] = []
    status = 0
    for path in args.logs:
        try:
            results.append(flight_tables(path, for_plots=bool(args.plot)))
        except (LogReadError, ReplayError) as exc:
            print(f"groundstation replay: {exc}", file=sys.stderr)
            status = 2 if isinstance(exc, LogReadError) else 1
    if args.plot and results:
        for r in results:
            sub = Path(args.plot) if len(results) == 1 else Path(args.plot) / r.log.path.stem
            for png in plot_flight(r, sub):
                print(f"wrote {png}", file=sys.stderr if args.json else sys.stdout)
    if args.json:
        if len(args.logs) == 1 and results:
            print(json.dumps(_json_safe(results[0].to_json())))
        elif results:
            print(json.dumps({str(r.log.path): _json_safe(r.to_json()) for r in results}))
        return status
    rows: dict[str, TableOne] = {}
    for r in results:
        print(_describe(r))
        if args.rates:
            print(_rates_text(r.log))
        if getattr(args, "rerun", False):
            print(_rerun_text(r.log))
        for src, table in r.tables.items():
            rows[f"{r.label} ({src})"] = table
    if rows:
        print()
        print(format_table(rows))
    return status


def _rerun_text(log: FlightLog) -> str:
    from groundstation.errors import TwinLiftError
    from groundstation.flightlog.replay import rerun_controller

    try:
        rr = rerun_controller(log)
    except TwinLiftError as exc:
        return f"  re-run: not possible: {exc}"
    same = "identical" if rr.max_abs_difference_n == 0.0 else "DIFFERENT"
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
    return run(parser.parse_args(argv))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
