"""Replay benchmark: Table I of a long flight log, peak memory and log MB per second.

Run: ``.venv/bin/python bench/bench_replay.py [--minutes 60] [--log PATH] [--keep]``

1. Writes a synthetic flight log with the real recorder (the 100 Hz channel mix of
   ``bench_recorder.tick_messages``: both telemetries, swing, control input, output
   and timing, truth; a transport phase event at the start) of ``--minutes`` of flight,
   unless ``--log`` names an existing one.
2. Runs ``flight_tables`` (what ``groundstation replay`` and the end of ``fly`` run) in a
   fresh process and prints its wall time, the log's size, MB of log per second and the
   process's peak resident memory, against the goals: <= 200 MB for a 1-hour log,
   >= 30 MB/s. The peak is the process's own high-water mark (``VmHWM``, Linux):
   ``ru_maxrss`` of a child starts at its parent's resident size at the fork (Linux keeps
   it across ``exec``), here the writer's, which is what "imports alone" showed.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))


def write_log(path: Path, minutes: float, seed: int = 0) -> int:
    from bench_recorder import tick_messages

    from groundstation.flightlog.recorder import FlightRecorder

    rng = np.random.default_rng(seed)
    ticks = int(minutes * 60 * 100)
    # Messages of a block of ticks, reused (rotating): the content is realistic, the time
    # to write an hour stays short.
    block = [tick_messages(k, rng) for k in range(500)]
    with FlightRecorder(
        path, mission="indoor", controller="adaptive", background=False, validate=False
    ) as rec:
        t0 = rec.now_ns()
        targets = {"target_xi1": [1.0, -0.7, 1.8], "target_xi2": [1.4, 0.6, 1.8]}
        rec.event("phase", t0, phase="transport", **targets)
        for k in range(ticks):
            t_ns = t0 + (k + 1) * 10_000_000
            for topic, msg in block[k % len(block)]:
                rec.record(topic, t_ns, msg)
    return ticks


def peak_rss_mb() -> float:
    """This process's peak resident memory, MB (``VmHWM``; else ``ru_maxrss``)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _measure(path: str) -> None:
    from groundstation.flightlog.replay import flight_tables

    t, cpu = time.perf_counter(), time.process_time()
    r = flight_tables(path)
    wall, cpu = time.perf_counter() - t, time.process_time() - cpu
    rss_mb = peak_rss_mb()
    print(
        json.dumps(
            {
                "wall_s": wall,
                "cpu_s": cpu,
                "peak_rss_mb": rss_mb,
                "rms_mm": r.tables["measured"].to_json().get("rms_tracking_mm"),
            }
        )
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--log", help="an existing log to replay (no log is written)")
    ap.add_argument("--keep", action="store_true", help="keep the written log")
    ap.add_argument("--measure", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.measure:
        _measure(args.measure)
        return 0
    tmp = tempfile.mkdtemp(prefix="twinlift-bench-replay-")
    path = Path(args.log) if args.log else Path(tmp) / "long.mcap"
    if not args.log:
        t = time.perf_counter()
        ticks = write_log(path, args.minutes)
        print(
            f"wrote {path}: {ticks} ticks ({args.minutes:g} min) in {time.perf_counter() - t:.1f} s"
        )
    size_mb = path.stat().st_size / 1e6
    base = subprocess.run(
        [
            sys.executable,
            "-c",
            "import groundstation.flightlog.replay, bench_replay; "
            "print(bench_replay.peak_rss_mb())",
        ],
        capture_output=True,
        text=True,
        check=True,
        cwd=Path(__file__).resolve().parent,
    )
    p = subprocess.run(
        [sys.executable, __file__, "--measure", str(path)], capture_output=True, text=True
    )
    if p.returncode != 0:
        print(p.stderr, file=sys.stderr)
        return 1
    r = json.loads(p.stdout.strip().splitlines()[-1])
    rate = size_mb / r["wall_s"]
    print(
        f"log {size_mb:.1f} MB; flight_tables {r['wall_s']:.2f} s = {rate:.1f} MB/s "
        f"(goal >= 30; CPU {r['cpu_s']:.2f} s = {size_mb / r['cpu_s']:.1f} MB per CPU s); "
        f"peak RSS {r['peak_rss_mb']:.0f} MB (goal <= 200 for 1 h; "
        f"imports alone {float(base.stdout):.0f} MB)"
    )
    print(
        f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}"
    )
    if not args.log and not args.keep:
        path.unlink()
        os.rmdir(tmp)
    return 0


if __name__ == "__main__":
    sys.exit(main())
