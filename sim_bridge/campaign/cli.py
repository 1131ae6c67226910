"""``groundstation campaign``: a Monte Carlo campaign, flights on Dask, rows to Parquet, a summary.

::

    groundstation campaign CAMPAIGN [--samples N] [--seed S]
                           [--workers K | --scheduler tcp://HOST:PORT] [--out DIR] [--resume]

CAMPAIGN is a built-in campaign (``robustness``) or a campaign file (:mod:`.spec`).
``DIR`` (default ``campaigns/NAME-seedS``) gets ``results.parquet`` (one row per flight
and controller), ``summary.md`` and ``figures/``; the summary is printed too. A killed
campaign keeps the flights it finished; ``--resume`` flies the rest (and more samples,
with a larger ``--samples``).
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path
from types import FrameType

from sim_bridge.campaign.spec import builtin_campaigns, load_campaign
from twinlift.errors import TwinLiftError

__all__ = ["add_arguments", "run"]


def _count(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {n}")
    return n


def _samples(text: str) -> int:
    n = _count(text)
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {n}")
    return n


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "campaign", help=f"built-in campaign ({', '.join(builtin_campaigns())}) or TOML path"
    )
    parser.add_argument(
        "--samples", type=_samples, default=None, help="sampled worlds (default: the file's)"
    )
    parser.add_argument(
        "--seed", type=_count, default=None, help="campaign seed (default: the file's)"
    )
    where = parser.add_mutually_exclusive_group()
    where.add_argument(
        "--workers",
        type=_count,
        default=None,
        help="local worker processes (default: one per core; 0: in this process, no Dask)",
    )
    where.add_argument(
        "--scheduler", metavar="tcp://HOST:PORT", default=None, help="an existing Dask scheduler"
    )
    parser.add_argument(
        "--out", type=Path, default=None, help="output folder (default: campaigns/NAME-seedS)"
    )
    parser.add_argument("--resume", action="store_true", help="continue the results in --out")


def _interrupt(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


def run(args: argparse.Namespace) -> int:
    from sim_bridge.campaign.run import run_campaign

    try:
        campaign = load_campaign(args.campaign)
    except TwinLiftError as exc:
        print(f"groundstation campaign: {exc}", file=sys.stderr)
        return 2
    seed = campaign.seed if args.seed is None else args.seed
    samples = campaign.samples if args.samples is None else args.samples
    out = args.out or Path("campaigns") / f"{campaign.name}-seed{seed}"
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        result = run_campaign(
            campaign,
            out,
            samples=samples,
            seed=seed,
            workers=args.workers,
            scheduler=args.scheduler,
            resume=args.resume,
            progress=True,
        )
    except TwinLiftError as exc:
        print(f"groundstation campaign: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            f"groundstation campaign: interrupted; the finished flights are in {out}, "
            "--resume flies the rest",
            file=sys.stderr,
        )
        return 130
    print(result.summary.markdown(), end="")
    failed = sum(r["outcome"] != "completed" for r in result.rows)
    print(
        f"{result.flown} flights flown ({result.resumed} were there already) in "
        f"{result.wall_s:.1f} s on {result.engine}: {result.rate:.2f} flights/s; "
        f"{failed} of {len(result.rows)} not completed. Results: {out / 'results.parquet'}, "
        f"{out / 'summary.md'}"
    )
    return 0
