"""Where a campaign's flights run: Dask distributed, or this process.

* ``workers=K`` (the default: one per core): a local cluster of ``K`` worker processes
  with one thread each (a flight is pure Python: threads would share one core).
* ``scheduler="tcp://HOST:PORT"``: an existing Dask scheduler and its workers, on any
  number of machines (README, "Campaigns"). Each worker needs the same ``twinlift``
  installed; the driver checks the versions before the first flight.
* ``workers=0``: every flight in this process, one after the other (no Dask at all;
  debugging, profiling, the single-process reference rate).

Flights are submitted a few per worker thread ahead (the driver never holds the whole
campaign in the scheduler) in sample order. A flight's task is :func:`.flight.run_flight`
with plain arguments. A worker that dies takes its flights with it: the scheduler runs
them again elsewhere, and a flight whose workers died ``allowed-failures`` times (Dask's
setting, 3 by default) is recorded as ``lost``; the campaign goes on.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack
from dataclasses import dataclass
from typing import Any

from sim_bridge.campaign.flight import empty_row, fly, run_flight, worker_info
from sim_bridge.campaign.spec import Campaign, CampaignError

__all__ = ["Flight", "Engine", "open_engine"]

#: Flights queued per worker thread beyond the one it runs.
AHEAD = 2


@dataclass(frozen=True)
class Flight:
    """One flight to fly: sample ``index`` of ``seed`` with a controller and a reference."""

    seed: int
    index: int
    controller: str
    reference: str | None


class Engine:
    """Runs flights, yielding their rows as they finish (in any order)."""

    name = "this process"
    workers = 1

    def run(self, campaign: Campaign, flights: Sequence[Flight]) -> Iterator[dict[str, Any]]:
        for f in flights:
            yield fly(campaign, f.seed, f.index, f.controller, f.reference)

    def memory_mb(self) -> dict[str, float]:
        """Resident memory of each worker (MB)."""
        import psutil

        return {"driver": psutil.Process().memory_info().rss / 1e6}

    def close(self) -> None:
        pass


class DaskEngine(Engine):
    """Flights as Dask tasks on a local cluster or an existing scheduler."""

    def __init__(self, workers: int | None, scheduler: str | None) -> None:
        try:
            from distributed import Client, LocalCluster
        except ImportError:  # pragma: no cover - the campaign extra is missing
            raise CampaignError(
                "--workers",
                "campaigns run on Dask: install the campaign extra (pip install "
                "'twinlift[campaign]')",
            ) from None
        self._stack = ExitStack()
        if scheduler is not None:
            try:
                self.client = self._stack.enter_context(
                    Client(scheduler, timeout="15s")  # type: ignore[no-untyped-call]
                )
                self.client.wait_for_workers(1, timeout=60)
            except (OSError, TimeoutError) as exc:
                self._stack.close()
                raise CampaignError(
                    "--scheduler", f"cannot use the scheduler at {scheduler}: {exc}"
                ) from None
            self.name = f"scheduler {scheduler}"
        else:
            n = workers or os.cpu_count() or 1
            cluster = self._stack.enter_context(
                LocalCluster(  # type: ignore[no-untyped-call]
                    n_workers=n,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                    silence_logs=logging.ERROR,
                )
            )
            self.client = self._stack.enter_context(Client(cluster))  # type: ignore[no-untyped-call]
            self.name = f"local cluster of {n} worker processes"
        self._check_workers()

    def _check_workers(self) -> None:
        mine = worker_info()
        try:
            infos: dict[str, Any] = self.client.run(worker_info)
        except Exception as exc:  # noqa: BLE001 - a worker that cannot even run the check
            raise CampaignError(
                "--scheduler",
                f"the workers cannot run TwinLift flights ({type(exc).__name__}: {exc}): "
                "install twinlift on every worker",
            ) from None
        for address, info in infos.items():
            for k in ("twinlift", "python", "numpy", "engine"):
                if info.get(k) != mine[k]:
                    raise CampaignError(
                        "--scheduler",
                        f"worker {address} runs {k} {info.get(k)}, this machine {mine[k]}: "
                        "the same flight would not give the same row",
                    )
        self.workers = sum(self.client.nthreads().values())
        self.pids = {a: int(i["pid"]) for a, i in infos.items()}

    def memory_mb(self) -> dict[str, float]:
        def rss() -> float:
            import psutil

            return float(psutil.Process().memory_info().rss) / 1e6

        out: dict[str, float] = self.client.run(rss)
        return out

    def run(self, campaign: Campaign, flights: Sequence[Flight]) -> Iterator[dict[str, Any]]:
        from distributed import as_completed
        from distributed.scheduler import KilledWorker

        texts = (campaign.text, campaign.source, campaign.mission_text, campaign.mission_source)
        pending = iter(flights)
        window = max(1, self.workers * (1 + AHEAD))
        futures: Any = as_completed()  # type: ignore[no-untyped-call]
        which: dict[str, Flight] = {}

        def submit() -> bool:
            f = next(pending, None)
            if f is None:
                return False
            fut = self.client.submit(
                run_flight, *texts, f.seed, f.index, f.controller, f.reference, pure=False
            )
            which[fut.key] = f
            futures.add(fut)
            return True

        for _ in range(window):
            if not submit():
                break
        for fut in futures:
            f = which.pop(fut.key)
            try:
                row: dict[str, Any] = fut.result()
            except KilledWorker as exc:
                row = empty_row(campaign, f.seed, f.index, f.controller, f.reference)
                row.update(outcome="lost", cause=f"every worker that tried it died ({exc})")
            except Exception as exc:  # noqa: BLE001 - the task itself failed on the worker
                row = empty_row(campaign, f.seed, f.index, f.controller, f.reference)
                row.update(outcome="error", cause=f"{type(exc).__name__}: {exc}")
            fut.release()
            yield row
            submit()

    def close(self) -> None:
        self._stack.close()


def open_engine(workers: int | None, scheduler: str | None) -> Engine:
    """The engine for ``--workers`` / ``--scheduler`` (module docstring)."""
    if scheduler is not None:
        return DaskEngine(None, scheduler)
    if workers == 0:
        return Engine()
    return DaskEngine(workers, None)


def campaign_flights(
    campaign: Campaign, samples: int, seed: int, skip: Callable[[int, str, str], bool]
) -> list[Flight]:
    """The campaign's flights in sample order, less those ``skip`` says are done."""
    out = []
    for i in range(samples):
        for controller, reference in campaign.flights():
            kind = reference or campaign.base.reference.spec.kind
            if not skip(i, controller, kind):
                out.append(Flight(seed, i, controller, reference))
    return out
