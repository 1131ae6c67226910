"""Flight recorder benchmark: per-message cost, flush cost, file size, read-back speed.

Run: ``.venv/bin/python bench/bench_recorder.py [--seconds 60] [--realtime 10]``

The channel mix is what a 100 Hz flight writes: both vehicles' telemetry, the
swing sample, control input, output (with omega_hat 6x2 and both setpoints),
timing and truth every tick (7 messages per tick), plus a mission event now
and then. Messages carry numpy arrays, as the control loop hands them over.

1. Throughput: ``--seconds`` of flight written as fast as possible, one flush
   per flight second (what the 1 s time-based flush does at 100 Hz); every
   ``record`` and every flush is timed.
2. Real time: ``--realtime`` seconds of a 100 Hz deadline loop, three times:
   without recorder, with the default background writer, with everything
   inline (``background=False``): the recorder's time inside each tick, the
   loop's wake-up lateness (what a writer thread costs the loop through the
   interpreter lock) and the process CPU.
3. Read back: ``read_log`` of the throughput file.
4. SIGKILL: a 100 Hz writer process killed ``--kills`` times at different
   moments of the flush cycle; how much of the flight each log lost.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from groundstation.flightlog.reader import read_log  # noqa: E402
from groundstation.flightlog.recorder import FlightRecorder  # noqa: E402


def tick_messages(k: int, rng: np.random.Generator) -> list[tuple[str, dict]]:
    """The seven messages of one control tick."""
    t = k * 0.01
    p1, p2 = rng.normal(size=3), rng.normal(size=3)
    v1, v2 = rng.normal(size=3), rng.normal(size=3)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    sp = [
        {
            "vehicle": i,
            "q_enu_flu": q,
            "q_ned_frd": q,
            "thrust_normalised": 0.51,
            "collective_thrust_n": 20.3,
            "yaw_enu": 0.0,
            "tilt_saturated": False,
            "thrust_saturated": False,
        }
        for i in (1, 2)
    ]
    return [
        (
            "/vehicle1/telemetry",
            {"vehicle": 1, "position": p1, "velocity": v1, "attitude": q, "armed": True},
        ),
        (
            "/vehicle2/telemetry",
            {"vehicle": 2, "position": p2, "velocity": v2, "attitude": q, "armed": True},
        ),
        ("/swing/sample", {"swing_angle": 0.05 * np.sin(t), "swing_rate": 0.05, "seq": k}),
        (
            "/control/input",
            {
                "t": t,
                "tick": k,
                "phase": "transport",
                "xi1": p1,
                "xi2": p2,
                "v1": v1,
                "v2": v2,
                "swing_angle": 0.05,
                "swing_rate": 0.01,
                "xi1_d": [1.0, -0.7, 1.8],
                "xi2_d": [1.4, 0.6, 1.8],
            },
        ),
        (
            "/control/output",
            {
                "t": t,
                "tick": k,
                "controller": "adaptive",
                "thrust_vectors": rng.normal(size=6),
                "error": rng.normal(size=6),
                "error_rate": rng.normal(size=6),
                "G_t": rng.normal(size=6),
                "Phi_hat": rng.normal(size=6),
                "omega_hat": rng.normal(size=(6, 2)),
                "setpoints": sp,
                "saturated": False,
                "internals": {},
            },
        ),
        (
            "/control/timing",
            {
                "tick": k,
                "period_s": 0.01,
                "lateness_s": 1e-4,
                "compute_s": 3e-4,
                "latency_s": 6e-4,
                "input_ages": {"telemetry1": 0.004, "telemetry2": 0.005, "swing": 0.003},
                "deadline_missed": False,
                "missed_deadlines": 0,
                "stale_inputs": {"telemetry": 0, "swing": 0},
                "saturations": 0,
            },
        ),
        (
            "/truth",
            {
                "t_sim_s": t,
                "xi1": p1,
                "xi2": p2,
                "v1": v1,
                "v2": v2,
                "cargo_position": rng.normal(size=3),
                "swing_angle": 0.05,
                "swing_rate": 0.01,
                "cable_tensions": [5.1, 5.3],
            },
        ),
    ]


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def throughput(seconds: float, out_dir: Path, validate: bool = False) -> Path:
    rng = np.random.default_rng(0)
    ticks = int(seconds * 100)
    messages = [tick_messages(k, rng) for k in range(ticks)]  # built outside the timing
    path = out_dir / f"throughput{'_validate' if validate else ''}.mcap"
    rec_ns: list[int] = []
    flush_s: list[float] = []
    with FlightRecorder(path, flush_interval_s=3600.0, background=False, validate=validate) as rec:
        t0 = rec.now_ns()
        wall0 = time.perf_counter()
        for k, tick in enumerate(messages):
            log_t = t0 + k * 10_000_000
            if k % 1000 == 0:
                rec.event("info", log_t, message=f"tick {k}")
            for topic, msg in tick:
                a = time.perf_counter_ns()
                rec.record(topic, log_t, msg)
                rec_ns.append(time.perf_counter_ns() - a)
            if (k + 1) % 100 == 0:
                a = time.perf_counter()
                rec.flush()
                flush_s.append(time.perf_counter() - a)
        wall = time.perf_counter() - wall0
    size = path.stat().st_size
    tag = " (validate=True)" if validate else ""
    print(
        f"throughput{tag}: {len(rec_ns)} messages, {seconds:g} s of 100 Hz flight in {wall:.2f} s"
    )
    us = [n / 1000 for n in rec_ns]
    print(
        f"  record(): p50 {pct(us, 50):.1f} us, p99 {pct(us, 99):.1f} us, "
        f"max {max(us):.0f} us, mean {statistics.fmean(us):.1f} us per message"
    )
    ms = [s * 1e3 for s in flush_s]
    print(
        f"  flush() of 1 s of data (700 msgs): p50 {pct(ms, 50):.2f} ms, p99 {pct(ms, 99):.2f} ms, "
        f"max {max(ms):.2f} ms"
    )
    per_min = size / seconds * 60 / 1e6
    print(f"  file: {size / 1e6:.2f} MB, {per_min:.2f} MB per minute of flight")
    return path


def realtime(seconds: float, out_dir: Path, mode: str) -> None:
    """100 Hz deadline loop; ``mode``: "none" (no recorder), "background", "inline"."""
    rng = np.random.default_rng(1)
    ticks = int(seconds * 100)
    messages = [tick_messages(k, rng) for k in range(ticks)]
    per_tick_us: list[float] = []
    late_us: list[float] = []
    path = out_dir / f"realtime_{mode}.mcap"
    rec = None if mode == "none" else FlightRecorder(path, background=(mode == "background"))
    with rec if rec is not None else contextlib.nullcontext():
        cpu0, wall0 = time.process_time(), time.perf_counter()
        deadline = time.monotonic()
        for tick in messages:
            deadline += 0.01
            time.sleep(max(0.0, deadline - time.monotonic()))
            late_us.append((time.monotonic() - deadline) * 1e6)
            a = time.perf_counter_ns()
            if rec is not None:
                now = rec.now_ns()
                for topic, msg in tick:
                    rec.record(topic, now, msg)
            per_tick_us.append((time.perf_counter_ns() - a) / 1000)
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    print(f"real time, {seconds:g} s at 100 Hz, recorder {mode}:")
    if rec is not None:
        print(
            f"  recorder time in the loop per tick (7 messages): "
            f"p50 {pct(per_tick_us, 50):.0f} us, "
            f"p99 {pct(per_tick_us, 99):.0f} us, max {max(per_tick_us):.0f} us; "
            f"{rec.stats.flushes} flushes, slowest {rec.stats.flush_s_max * 1e3:.2f} ms"
        )
    print(
        f"  loop wake-up lateness: p50 {pct(late_us, 50):.0f} us, p99 {pct(late_us, 99):.0f} us, "
        f"max {max(late_us):.0f} us; process CPU {100 * cpu / wall:.1f} % of one core"
    )


KILL_WRITER = """
import sys, time
import numpy as np
sys.path.insert(0, sys.argv[3])
from groundstation.flightlog.recorder import FlightRecorder
from bench_recorder import tick_messages
rec = FlightRecorder(sys.argv[1]).open()
rng = np.random.default_rng(2)
deadline, k = time.monotonic(), 0
while True:
    now = rec.now_ns()
    for topic, msg in tick_messages(k, rng):
        rec.record(topic, now, msg)
    k += 1
    if k == int(sys.argv[2]):
        print("ready", flush=True)
    deadline += 0.01
    time.sleep(max(0.0, deadline - time.monotonic()))
"""


def sigkill_loss(runs: int, out_dir: Path) -> None:
    """Kill a 100 Hz writer with SIGKILL at varied moments; how much flight is lost."""
    import subprocess

    script = out_dir / "kill_writer.py"
    script.write_text(KILL_WRITER)
    here = str(Path(__file__).resolve().parent)
    root = str(Path(__file__).resolve().parent.parent)
    losses = []
    for i in range(runs):
        path = out_dir / f"killed{i}.mcap"
        ticks = 300 + 37 * i  # kill at different phases of the 1 s flush cycle
        proc = subprocess.Popen(
            [sys.executable, str(script), str(path), str(ticks), here],
            stdout=subprocess.PIPE,
            text=True,
            cwd=root,
        )
        try:
            assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
            t_kill = time.time_ns()
            proc.kill()
        finally:
            proc.kill()
            proc.wait(10)
            if proc.stdout:
                proc.stdout.close()
        log = read_log(path)
        losses.append((t_kill - log.end_ns) * 1e-9)
    print(
        f"SIGKILL at 100 Hz, {runs} runs: flight lost {min(losses):.2f}-{max(losses):.2f} s "
        f"(mean {statistics.fmean(losses):.2f} s); goal <= ~1 s"
    )


def read_back(path: Path) -> None:
    a = time.perf_counter()
    log = read_log(path)
    dt = time.perf_counter() - a
    print(
        f"read_log: {log.message_count} messages in {dt:.2f} s "
        f"({log.message_count / dt / 1000:.0f} k messages/s), complete={log.complete}"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="flight seconds to write")
    parser.add_argument("--realtime", type=float, default=10.0, help="real-time run, s (0: skip)")
    parser.add_argument("--kills", type=int, default=5, help="SIGKILL runs (0: skip)")
    parser.add_argument("--keep", metavar="DIR", help="keep the logs in DIR")
    args = parser.parse_args()
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.keep) if args.keep else Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        path = throughput(args.seconds, out)
        throughput(min(args.seconds, 5.0), out, validate=True)
        if args.realtime > 0:
            for mode in ("none", "background", "inline"):
                realtime(args.realtime, out, mode)
        read_back(path)
        if args.kills > 0:
            sigkill_loss(args.kills, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
