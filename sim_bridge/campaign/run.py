"""Run a campaign: the flights not yet in its folder, their rows kept, then the summary."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sim_bridge.campaign.engine import Engine, campaign_flights, open_engine
from sim_bridge.campaign.spec import Campaign
from sim_bridge.campaign.store import ResultStore
from sim_bridge.campaign.summary import Summary, summarise

__all__ = ["CampaignResult", "run_campaign"]


@dataclass
class CampaignResult:
    """What a run did: its rows (all of the campaign's, sorted), the summary, the figures."""

    out: Path
    rows: list[dict[str, Any]]
    flown: int  #: flights this run flew
    resumed: int  #: rows that were there already
    wall_s: float
    summary: Summary
    engine: str
    workers: int
    memory_mb: dict[str, float]

    @property
    def rate(self) -> float:
        """Flights per second of this run."""
        return self.flown / self.wall_s if self.wall_s > 0 else 0.0


def run_campaign(
    campaign: Campaign,
    out: Path,
    *,
    samples: int | None = None,
    seed: int | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    progress: bool = False,
    on_row: Callable[[dict[str, Any]], None] | None = None,
    engine: Engine | None = None,
) -> CampaignResult:
    """Fly what is left of ``campaign`` into ``out`` and summarise it.

    Parameters
    ----------
    samples, seed
        The campaign's own unless given.
    workers, scheduler
        Where the flights run (:func:`~sim_bridge.campaign.engine.open_engine`); or
        ``engine``, already open (left open).
    resume
        Continue the results in ``out`` (else ``out`` must hold none).
    progress
        Show a progress bar with rate and ETA (stderr).
    on_row
        Called with each row as it is kept.
    """
    n = campaign.samples if samples is None else samples
    s = campaign.seed if seed is None else seed
    store = ResultStore(out, campaign, s, resume=resume)
    done = store.done()
    todo = campaign_flights(campaign, n, s, lambda i, c, r: (i, c, r) in done)
    total = n * len(campaign.flights())
    resumed = total - len(todo)
    own = engine is None
    wall0 = time.perf_counter()
    finished = False
    memory: dict[str, float] = {}
    try:
        eng = open_engine(workers, scheduler) if engine is None else engine
    except BaseException:
        store.close(finished=False)
        raise
    try:
        with _Progress(progress, total, resumed, eng.name) as bar:
            for row in eng.run(campaign, todo):
                store.add(row)
                bar.advance(row)
                if on_row is not None:
                    on_row(row)
        memory = eng.memory_mb()
        finished = True
    finally:
        store.close(finished=finished)
        if own:
            eng.close()
    wall = time.perf_counter() - wall0
    rows = store.sorted_rows(n)
    summary = summarise(rows, campaign, samples=n, seed=s, figures=out / "figures")
    (out / "summary.md").write_text(summary.markdown(), encoding="utf-8")
    return CampaignResult(
        out, rows, len(todo), resumed, wall, summary, eng.name, eng.workers, memory
    )


class _Progress:
    """A rich progress bar (flights, rate, ETA, failures), or nothing."""

    def __init__(self, show: bool, total: int, done: int, where: str) -> None:
        self.show = show
        self.failed = 0
        if not show:
            return
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            ProgressColumn,
            Task,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )
        from rich.text import Text

        class Rate(ProgressColumn):
            def render(self, task: Task) -> Text:
                speed = task.finished_speed or task.speed
                return Text("-- flights/s" if speed is None else f"{speed:.2f} flights/s")

        self.bar = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            Rate(),
            TextColumn("{task.fields[failed]} failed"),
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            # (a log, not a terminal: wide enough for one readable line)
            console=Console(stderr=True, width=None if sys.stderr.isatty() else 140),
        )
        self.task = self.bar.add_task(f"flights on {where}", total=total, completed=done, failed=0)

    def __enter__(self) -> _Progress:
        if self.show:
            self.bar.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.show:
            self.bar.stop()

    def advance(self, row: dict[str, Any]) -> None:
        if row.get("outcome") != "completed":
            self.failed += 1
        if self.show:
            self.bar.update(self.task, advance=1, failed=self.failed)
