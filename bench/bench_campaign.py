"""Campaign throughput, scaling, memory, and a real scheduler with workers (issue 10's goals).

Run one goal at a time::

    .venv/bin/python bench/bench_campaign.py scaling   # cluster >= 1.8x 1 process, <= 300 MB
    .venv/bin/python bench/bench_campaign.py thousand  # 1000 indoor flights <= 5 min
    .venv/bin/python bench/bench_campaign.py cluster   # scheduler + 2 workers == local rows

The flights are those of the shipped ``robustness`` campaign (the indoor mission with
its uncertainty) with the paper's two controllers, 25 s each. ``scaling`` flies the same
flights in this process and on a local cluster of one worker per core, interleaved
(``--rounds``), each after a warm-up, and compares the rates; it also prints the CPU time
the processes got, because on a shared machine other processes take cores from the
cluster (the load average is printed with every figure). ``cluster`` starts ``dask
scheduler`` and two ``dask worker`` processes on loopback, as a user would on a cluster,
and checks that every parameter and metric of every row equals the local run's.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from sim_bridge.campaign import Campaign, load_campaign  # noqa: E402
from sim_bridge.campaign.engine import Engine, open_engine  # noqa: E402
from sim_bridge.campaign.run import run_campaign  # noqa: E402
from twinlift.procs import ChildProcess, free_tcp_port  # noqa: E402

CONTROLLERS = ("adaptive", "pid")


def the_campaign(samples: int) -> Campaign:
    """``robustness`` with the paper's two controllers (the text the workers rebuild)."""
    base = load_campaign("robustness")
    text = re.sub(
        r"(?m)^controllers = .*$",
        "controllers = [" + ", ".join(f'"{c}"' for c in CONTROLLERS) + "]",
        base.text,
    )
    text = re.sub(r"(?m)^samples = .*$", f"samples = {samples}", text)
    return Campaign.from_text(text, "robustness (adaptive, pid)")


def load() -> str:
    a, b, c = os.getloadavg()
    return f"load average {a:.2f} {b:.2f} {c:.2f}"


def cpu_s(engine: Engine) -> float:
    """CPU seconds used so far by this process and every worker."""

    def mine() -> float:
        t = os.times()
        return t.user + t.system

    total = mine()
    client = getattr(engine, "client", None)
    if client is not None:
        total += sum(client.run(mine).values())
    return total


def timed(campaign: Campaign, engine: Engine, samples: int, seed: int) -> tuple[float, float, int]:
    with tempfile.TemporaryDirectory() as tmp:
        cpu0 = cpu_s(engine)
        r = run_campaign(campaign, Path(tmp) / "out", samples=samples, seed=seed, engine=engine)
        return r.wall_s, cpu_s(engine) - cpu0, r.flown


def scaling(args: argparse.Namespace) -> bool:
    c = the_campaign(args.samples)
    n_workers = os.cpu_count() or 1
    serial, cluster = Engine(), open_engine(n_workers, None)
    try:
        for e in (serial, cluster):  # warm-up: imports, the compiled world's cache
            timed(c, e, max(2, n_workers), seed=99)
        rates: dict[str, list[float]] = {"one process": [], "cluster": []}
        for k in range(args.rounds):
            for name, e in (("one process", serial), ("cluster", cluster)):
                wall, cpu, n = timed(c, e, args.samples, seed=k + 1)
                rates[name].append(n / wall)
                print(
                    f"round {k + 1} {name:11s}: {n} flights in {wall:6.1f} s wall = "
                    f"{n / wall:5.2f} flights/s; {cpu:6.1f} CPU s ({cpu / n:.3f} per flight); "
                    f"{load()}"
                )
        memory = cluster.memory_mb()
    finally:
        cluster.close()
    one = sorted(rates["one process"])[len(rates["one process"]) // 2]
    many = sorted(rates["cluster"])[len(rates["cluster"]) // 2]
    ratio = many / one
    worst = max(v for k, v in memory.items())
    print(
        f"local cluster of {n_workers} workers: {many:.2f} flights/s vs {one:.2f} in one "
        f"process (medians) = {ratio:.2f}x; goal >= 1.8x -> {'met' if ratio >= 1.8 else 'MISSED'}"
    )
    print(
        "memory per worker: "
        + ", ".join(f"{v:.0f} MB" for v in memory.values())
        + f"; goal <= 300 MB -> {'met' if worst <= 300 else 'MISSED'}"
    )
    return ratio >= 1.8 and worst <= 300


def thousand(args: argparse.Namespace) -> bool:
    c = the_campaign(500)
    print(f"1000 flights (500 samples x {', '.join(CONTROLLERS)}), 25 s each; {load()}")
    with tempfile.TemporaryDirectory() as tmp:
        wall0 = time.perf_counter()
        r = run_campaign(c, Path(tmp) / "out", samples=500, seed=1, progress=args.progress)
        total = time.perf_counter() - wall0
    failed = sum(row["outcome"] != "completed" for row in r.rows)
    print(
        f"{r.flown} flights on {r.engine}: {total:.1f} s in all (cluster start included), "
        f"{r.rate:.2f} flights/s; {failed} not completed; {load()}"
    )
    ok = total <= 300.0
    print(f"goal: 1000 flights <= 5 min -> {'met' if ok else 'MISSED'}")
    return ok


def cluster(args: argparse.Namespace) -> bool:
    c = the_campaign(args.samples)
    with tempfile.TemporaryDirectory() as tmp:
        local = run_campaign(c, Path(tmp) / "local", samples=args.samples, workers=2)
        dask = str(Path(sys.executable).parent / "dask")
        port = free_tcp_port()
        address = f"tcp://127.0.0.1:{port}"
        quiet = ["--no-dashboard", "--dashboard-address", "127.0.0.1:0"]
        scheduler = ChildProcess(
            "scheduler", [dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), *quiet]
        )
        workers = [
            ChildProcess(
                f"worker{i}",
                [dask, "worker", address, "--nthreads", "1", *quiet]
                + ["--local-directory", str(Path(tmp) / f"w{i}")],
            )
            for i in (1, 2)
        ]
        with scheduler:
            scheduler.wait_line(re.compile(r"Scheduler at:\s+tcp://"), 60)
            with workers[0], workers[1]:
                for w in workers:
                    w.wait_line(re.compile(r"Registered to:"), 60)
                remote = run_campaign(
                    c, Path(tmp) / "remote", samples=args.samples, scheduler=address
                )
    strip = [
        [{k: v for k, v in r.items() if k != "wall_s"} for r in x.rows] for x in (local, remote)
    ]
    same = strip[0] == strip[1]
    columns = len(strip[0][0]) if strip[0] else 0
    print(
        f"{len(strip[0])} rows x {columns} columns: local cluster {local.rate:.2f} flights/s, "
        f"{remote.engine} with 2 dask workers {remote.rate:.2f} flights/s; {load()}"
    )
    print(f"every parameter and metric identical: {'yes' if same else 'NO'}")
    return same


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("goal", choices=("scaling", "thousand", "cluster"))
    parser.add_argument(
        "--samples", type=int, default=20, help="samples per run (scaling, cluster)"
    )
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds (scaling)")
    parser.add_argument("--progress", action="store_true", help="progress bar (thousand)")
    args = parser.parse_args(argv)
    ok = {"scaling": scaling, "thousand": thousand, "cluster": cluster}[args.goal](args)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
