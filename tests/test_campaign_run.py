"""Campaigns run: the same rows on every engine and in any order, resume after a kill,
failures recorded, a dead worker's flights retried, a real scheduler and workers on loopback.

Flights are short (1 to 3 s simulated) and few: the engines, not the physics, are tested.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from sim_bridge.campaign import load_campaign
from sim_bridge.campaign.engine import Engine, open_engine
from sim_bridge.campaign.run import run_campaign
from sim_bridge.campaign.store import META_KEY, read_results
from twinlift.procs import ChildProcess, free_tcp_port

CAMPAIGN = """
[campaign]
name = "small"
mission = "indoor"
controllers = ["adaptive", "pid"]
samples = 3
seed = 11
duration_s = {duration}
wall_limit_s = {limit}

[plant]
"world.cargo.mass" = {{ dist = "uniform", low = 0.35, high = 0.52 }}
"world.wind.gust_std" = {{ dist = "uniform", low = 0.0, high = [0.3, 0.3, 0.1] }}
"sensors.latency_s" = {{ dist = "uniform", low = 0.0, high = 0.02 }}

[belief]
"system.mo" = {{ dist = "normal", mean = 0.43, std = 0.01, bounds = [0.4, 0.46] }}

[scenario]
"start.theta_s_deg" = {{ dist = "uniform", low = -4.0, high = 4.0 }}
"""


def write(tmp_path: Path, duration: float = 1.0, limit: float = 60.0, extra: str = "") -> Path:
    path = tmp_path / "small.toml"
    path.write_text(CAMPAIGN.format(duration=duration, limit=limit) + extra)
    return path


def same(rows):
    """The rows less what may differ between runs (wall time)."""
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


def parquet_rows(out: Path):
    rows, _ = read_results(out / "results.parquet")
    return same(rows)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The small campaign flown in this process: the rows every other run must give."""
    tmp = tmp_path_factory.mktemp("reference")
    c = load_campaign(write(tmp))
    r = run_campaign(c, tmp / "out", workers=0)
    assert r.flown == 6 and {row["outcome"] for row in r.rows} == {"completed"}
    return c, same(r.rows)


class Reversed(Engine):
    """Flies the flights last first: completion order must not matter."""

    def run(self, campaign, flights):
        yield from super().run(campaign, list(reversed(flights)))


def test_the_same_seed_gives_the_same_rows_in_any_order_of_completion(reference, tmp_path):
    c, rows = reference
    r = run_campaign(c, tmp_path / "reversed", engine=Reversed())
    assert same(r.rows) == rows
    assert parquet_rows(tmp_path / "reversed") == rows  # and the file is sorted the same
    assert [(x["sample"], x["controller"]) for x in rows] == [
        (i, ctrl) for i in range(3) for ctrl in ("adaptive", "pid")
    ]
    other = run_campaign(c, tmp_path / "seed12", seed=12, workers=0)
    assert same(other.rows) != rows


def test_a_local_cluster_gives_the_same_rows_and_survives_a_dead_worker(reference, tmp_path):
    c, rows = reference
    engine = open_engine(2, None)
    try:
        assert engine.workers == 2
        victim = next(iter(engine.pids.values()))
        killed = []

        def kill_one(row):
            if not killed:
                os.kill(victim, signal.SIGKILL)  # its flights go to the other worker
                killed.append(victim)

        r = run_campaign(c, tmp_path / "dask", engine=engine, on_row=kill_one)
        memory = engine.memory_mb()
    finally:
        engine.close()
    assert killed and same(r.rows) == rows
    assert all(mb < 300.0 for mb in memory.values()), memory


def test_a_killed_campaign_keeps_its_rows_and_resume_flies_the_rest(reference, tmp_path):
    c, _ = reference
    path = write(tmp_path, duration=3.0)
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "groundstation.cli", "campaign", str(path), "--samples", "8"]
    argv += ["--workers", "0", "--out", str(out)]
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    journal = out / "results.journal"
    deadline = time.monotonic() + 120.0
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if journal.exists() and journal.read_text().count("\n") >= 4:  # meta + 3 rows
                break
            time.sleep(0.02)
        assert proc.poll() is None, "the campaign finished before it could be killed"
    finally:
        proc.kill()
        proc.wait()
    kept = [json.loads(x) for x in journal.read_text().splitlines()[1:] if x.endswith("}")]
    assert len(kept) >= 3
    # a second run must be told to resume
    again = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert again.returncode == 2 and "--resume" in again.stderr
    done = subprocess.run([*argv, "--resume"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    flown = re.search(r"(\d+) flights flown \((\d+) were there already\)", done.stdout)
    assert (
        flown
        and int(flown.group(2)) >= len(kept)
        and int(flown.group(1)) == 16 - int(flown.group(2))
    )
    assert not journal.exists()
    fresh = run_campaign(load_campaign(path), tmp_path / "fresh", samples=8, workers=0)
    assert parquet_rows(out) == same(fresh.rows)
    # resuming another campaign's folder is refused
    other = subprocess.run(
        [*argv, "--resume", "--seed", "5"], capture_output=True, text=True, timeout=120
    )
    assert other.returncode == 2 and "another campaign or seed" in other.stderr


def test_failed_flights_are_recorded_and_the_campaign_finishes(tmp_path):
    extra = '"target.xi2" = { dist = "choice", values = [[1.4, 0.6, 1.8], [1.4, 4.6, 1.8]] }\n'
    c = load_campaign(write(tmp_path, duration=20.0, limit=0.2, extra=extra))
    r = run_campaign(c, tmp_path / "out", samples=4, workers=0)
    outcomes = {row["outcome"] for row in r.rows}
    assert outcomes == {"timeout", "unreachable"}, outcomes
    timeouts = [row for row in r.rows if row["outcome"] == "timeout"]
    assert all(row["outcome_t_s"] < 20.0 and row["theta_max_deg"] is not None for row in timeouts)
    assert len(r.rows) == 8
    text = (tmp_path / "out" / "summary.md").read_text()
    assert "timeout" in text and "unreachable" in text


def test_a_scheduler_and_two_workers_on_loopback_give_the_same_rows(reference, tmp_path):
    c, rows = reference
    dask = str(Path(sys.executable).parent / "dask")
    port = free_tcp_port()
    address = f"tcp://127.0.0.1:{port}"
    scheduler = ChildProcess(
        "scheduler",
        [dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"]
        + ["--dashboard-address", "127.0.0.1:0"],
        cwd=tmp_path,
    )
    workers = [
        ChildProcess(
            f"worker{i}",
            [dask, "worker", address, "--nthreads", "1", "--no-dashboard", "--name", f"w{i}"]
            + ["--dashboard-address", "127.0.0.1:0", "--local-directory", str(tmp_path / f"w{i}")],
            cwd=tmp_path,
        )
        for i in (1, 2)
    ]
    with scheduler:
        scheduler.wait_line(re.compile(r"Scheduler at:\s+tcp://"), 60)
        with workers[0], workers[1]:
            for w in workers:
                w.wait_line(re.compile(r"Registered to:"), 60)
            r = run_campaign(c, tmp_path / "cluster", scheduler=address)
    assert r.engine == f"scheduler {address}" and r.workers == 2
    assert same(r.rows) == rows


def test_cli_runs_a_campaign_and_writes_its_results(tmp_path):
    path = write(tmp_path)
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "groundstation.cli", "campaign", str(path), "--samples", "2"]
    done = subprocess.run(
        [*argv, "--workers", "0", "--out", str(out)], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert "# Campaign 'small': 2 samples, seed 11" in done.stdout
    assert "## Paired differences" in done.stdout and "4 flights flown" in done.stdout
    table = pq.read_table(out / "results.parquet")
    assert table.num_rows == 4 and "controller" in table.column_names
    assert json.loads(table.schema.metadata[META_KEY])["seed"] == 11
    assert (out / "summary.md").read_text().startswith("# Campaign 'small'")
    assert (out / "figures" / "cdf_theta_max_deg.png").stat().st_size > 1000
    bad = tmp_path / "bad.toml"
    bad.write_text(path.read_text().replace('"world.cargo.mass"', '"world.cargo.mas"'))
    wrong = subprocess.run(
        [sys.executable, "-m", "groundstation.cli", "campaign", str(bad), "--workers", "0"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert wrong.returncode == 2 and "plant.world.cargo.mas" in wrong.stderr
    assert "did you mean 'mass'" in wrong.stderr
