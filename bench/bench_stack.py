"""The whole real-time loop on the emulated stack: one table, the one command to quote.

Runs the emulated stack as ``groundstation sim`` does (:func:`sim_bridge.stack.fly_emulated`:
broker, the vehicles' routers, sim-bridge, swing-sensor; the flight app in this process with
its ground routers) for a fixed time at 100 Hz and at 250 Hz, holding the start formation
(target = start) through the transport phase, and prints per configuration:

* CPU of every process of the stack over the transport phase, % of one core and CPU-us per
  control tick, and its wake-ups (context switches) per second (from ``/proc``);
* tick period jitter |period - 1/rate| p50/p99 and missed deadlines (``/control/timing``);
* input age at use p50/p99 per input (``/control/timing`` ``input_ages``) and, when the
  loop predicts, by how much it predicted (``/control/timing`` ``prediction_s``);
* end-to-end loop delay p50/p99: physics time of the state a setpoint was computed from (the
  vehicle's attitude sample time, carried in SET_ATTITUDE_TARGET.time_boot_ms) to the physics
  step that first applies it, from the emulator's truth channel (``/truth`` ``loop_delays``);
* swing sensor -> ground station latency (the sample's sensor time to its arrival, ``/swing``);
* the machine's load average before and after each run (``os.getloadavg``).

CPU-us per tick is the figure to compare across machines; latencies only mean something on a
quiet machine (the load average says how quiet it was).

Usage::

    .venv/bin/python bench/bench_stack.py                 # 100 Hz x 30 s, then 250 Hz x 60 s
    .venv/bin/python bench/bench_stack.py --quick         # 10 s each
    .venv/bin/python bench/bench_stack.py --quick --json before.json
    .venv/bin/python bench/bench_stack.py --quick --only 100 --profile 25   # where it goes
    .venv/bin/python bench/bench_stack.py --quick --only 100 --controller antiswing \\
        --swing-deg 10 --lock none --predict off          # control quality: unlocked, raw

``--profile N`` runs cProfile on the flight app's event-loop thread over the transport
and prints its N costliest functions (own time): where the loop's CPU goes. cProfile
slows Python code by about half again, so its run's CPU figures are not the ones to quote.
"""

from __future__ import annotations

import argparse
import asyncio
import cProfile
import io
import json
import math
import os
import pstats
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_gs_loop import hold_mission  # noqa: E402

from groundstation.flightlog.reader import iter_messages, read_log  # noqa: E402
from groundstation.missions import load_mission  # noqa: E402
from sim_bridge.stack import fly_emulated  # noqa: E402
from twinlift import aio as twinlift_aio  # noqa: E402
from twinlift.tables import dump_toml  # noqa: E402

_CLK_TCK = os.sysconf("SC_CLK_TCK")


# --------------------------------------------------------------------------- /proc


def _children() -> dict[int, list[int]]:
    kids: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        kids.setdefault(ppid, []).append(int(d))
    return kids


def _descendants(root: int) -> list[int]:
    kids, out, todo = _children(), [], [root]
    while todo:
        pid = todo.pop()
        out.append(pid)
        todo.extend(kids.get(pid, ()))
    return out


def _role(pid: int) -> str:
    if pid == os.getpid():
        return "groundstation"
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            argv = [a.decode(errors="replace") for a in f.read().split(b"\0") if a]
    except OSError:
        return "?"
    text = " ".join(argv)
    if "sim-bridge" in text or "sim_bridge" in text:
        return "emulator"
    if "--role ground" in text or "--role=ground" in text:
        return "gs-routers"
    if "router" in text:
        return "vehicle-routers"
    if "swing-sensor" in text or "swing_sensor.cli" in text:
        return "swing-sensor"
    if "mosquitto" in text or "broker" in text:
        return "broker"
    if "recorder" in text:
        return "recorder"
    if "multiprocessing" in text:
        return "planner"  # the transport's reference planner (a spawned pool), idle in flight
    return Path(argv[0]).name if argv else "?"


def _proc_times(pid: int) -> tuple[float, int] | None:
    """(CPU seconds, context switches) of one process, threads included."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        with open(f"/proc/{pid}/status") as f:
            status = f.read()
    except OSError:
        return None
    cpu = (int(fields[11]) + int(fields[12])) / _CLK_TCK
    switches = 0
    for line in status.splitlines():
        if line.startswith(("voluntary_ctxt_switches", "nonvoluntary_ctxt_switches")):
            switches += int(line.split()[1])
    return cpu, switches


def _threads_switches(pid: int) -> int:
    """Context switches of every thread of ``pid`` (the process line counts the main one)."""
    total = 0
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return 0
    for tid in tids:
        try:
            with open(f"/proc/{pid}/task/{tid}/status") as f:
                for line in f:
                    if line.startswith(("voluntary_ctxt", "nonvoluntary_ctxt")):
                        total += int(line.split()[1])
        except OSError:
            continue
    return total


def thread_cpu(pid: int) -> dict[int, float]:
    """tid -> CPU s of each thread of ``pid`` (where the flight app's own time goes)."""
    out = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tids:
        try:
            with open(f"/proc/{pid}/task/{tid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        out[int(tid)] = (int(fields[11]) + int(fields[12])) / _CLK_TCK
    return out


def split_threads(a: dict[int, float], b: dict[int, float], wall: float) -> dict[str, float]:
    """The event loop's thread (the main one) against the others (MAVSDK's, readers)."""
    main = os.getpid()
    used = {t: b[t] - a.get(t, 0.0) for t in b}
    others = sorted((v for t, v in used.items() if t != main), reverse=True)
    return {
        "event_loop_pct": 100.0 * used.get(main, 0.0) / wall,
        "other_threads_pct": 100.0 * sum(others) / wall,
        "busiest_other_pct": 100.0 * (others[0] if others else 0.0) / wall,
        "threads": len(used),
    }


def snapshot_cpu() -> dict[int, tuple[str, float, int]]:
    """pid -> (role, CPU s, wake-ups) for this process and every descendant."""
    out = {}
    for pid in _descendants(os.getpid()):
        t = _proc_times(pid)
        if t is not None:
            out[pid] = (_role(pid), t[0], _threads_switches(pid))
    return out


def cpu_by_role(
    a: dict[int, tuple[str, float, int]], b: dict[int, tuple[str, float, int]], wall: float
) -> dict[str, dict[str, float]]:
    roles: dict[str, dict[str, float]] = {}
    for pid, (role, cpu1, sw1) in b.items():
        _, cpu0, sw0 = a.get(pid, (role, 0.0, 0))
        r = roles.setdefault(role, {"cpu_s": 0.0, "wakes": 0.0, "processes": 0})
        r["cpu_s"] += cpu1 - cpu0
        r["wakes"] += sw1 - sw0
        r["processes"] += 1
    for r in roles.values():
        r["cpu_pct"] = 100.0 * r["cpu_s"] / wall
        r["wakes_per_s"] = r["wakes"] / wall
    return roles


# --------------------------------------------------------------------------- one run


def bench_mission(
    name: str,
    rate_hz: float,
    duration_s: float,
    workdir: Path,
    grace_s: float,
    control: dict[str, Any] | None = None,
    swing_deg: float = 0.0,
) -> Any:
    """Hold the start formation for ``duration_s`` at ``rate_hz``; a loaded machine's late
    sample is measured, not flown into the hold: stale inputs get ``grace_s`` (still a
    defined failsafe after it), a stale swing angle flies on with zero rate."""
    base = hold_mission(name, rate_hz, duration_s, workdir)
    raw = json.loads(json.dumps(base.raw))
    raw.setdefault("policy", {}).update({"stale_grace_s": grace_s, "stale_swing": "continue"})
    raw["control"].update(control or {})
    if swing_deg:
        raw["start"]["theta_s_deg"] = swing_deg  # released swinging: what the loop damps
    path = workdir / f"bench_stack_{rate_hz:g}.toml"
    path.write_text(dump_toml(raw))
    return load_mission(path)


def pct(a: Any, q: float) -> float:
    a = np.asarray(a, float)
    a = a[np.isfinite(a)]
    return float(np.percentile(a, q)) if a.size else float("nan")


async def one_run(
    mission: Any, log_dir: Path, insecure: bool, profile: int = 0, controller: str = "adaptive"
) -> dict[str, Any]:
    marks: dict[str, Any] = {}
    profiler = cProfile.Profile() if profile else None

    def on_runner(runner: Any, _stack: Any) -> None:
        async def watch() -> None:
            while runner.phase != "transport":
                await asyncio.sleep(0.05)  # coarse: a poll must not cost the loop it measures
            marks["t0"], marks["cpu0"] = time.monotonic(), snapshot_cpu()
            marks["thr0"] = thread_cpu(os.getpid())
            if profiler is not None:
                profiler.enable()  # this thread only: the event loop's
            # Coarse until just before the transport's end (a poll must not cost the loop it
            # measures), then fine: the end snapshot must come before the links are torn down,
            # or the threads of MAVSDK that have exited are missing from the split.
            await asyncio.sleep(max(0.0, mission.duration_s - 0.2))
            while runner.phase == "transport":
                await asyncio.sleep(0.001)
            if profiler is not None:
                profiler.disable()
            marks["t1"], marks["cpu1"] = time.monotonic(), snapshot_cpu()
            marks["thr1"] = thread_cpu(os.getpid())

        marks["task"] = asyncio.ensure_future(watch())

    load0 = os.getloadavg()
    result = await fly_emulated(
        mission,
        controller,
        log_dir=log_dir,
        view=False,
        on_runner=on_runner,
        known_zero=True,
        insecure=insecure,
    )
    load1 = os.getloadavg()
    if result.log_path is None or "transport" not in result.phases or "cpu1" not in marks:
        raise SystemExit(f"bench: flight did not reach transport: {result.outcome} {result.reason}")
    wall = marks["t1"] - marks["t0"]
    procs = cpu_by_role(marks["cpu0"], marks["cpu1"], wall)
    if profiler is not None:
        out = io.StringIO()
        stats = pstats.Stats(profiler, stream=out).strip_dirs().sort_stats("tottime")
        stats.print_stats(profile)
        print(f"\nevent-loop thread, {wall:.1f} s of transport, costliest own time:")
        print(out.getvalue().split("\n", 6)[-1] if "ncalls" in out.getvalue() else out.getvalue())

    log = read_log(result.log_path)
    t0 = t1 = None
    for t_ns, ev in iter_messages(log, "/mission/event"):
        if ev.get("event") == "phase":
            if ev.get("phase") == "transport":
                t0 = t_ns
            elif t0 is not None and t1 is None:
                t1 = t_ns
    assert t0 is not None
    end = t1 or 1 << 62
    rows = [m for t, m in iter_messages(log, "/control/timing") if t0 <= t < end]
    rate = mission.control.rate_hz
    period = np.array([r["period_s"] for r in rows[1:] if r.get("period_s") is not None], float)
    ages: dict[str, list[float]] = {}
    predicted: dict[str, list[float]] = {}
    residual: dict[str, list[float]] = {}
    locked = 0
    for r in rows:
        in_ages = r.get("input_ages") or {}
        for k, v in in_ages.items():
            if v is not None:
                ages.setdefault(k, []).append(v)
        for k, v in (r.get("prediction_s") or {}).items():
            if v is not None:
                predicted.setdefault(k, []).append(v)
                if in_ages.get(k) is not None:
                    # What is left unpredicted of the sample's age at the tick.
                    residual.setdefault(k, []).append(in_ages[k] - v)
        locked += bool(r.get("locked"))
    missed = rows[-1]["missed_deadlines"] - rows[0]["missed_deadlines"] if rows else -1
    delays: list[float] = []
    for t, m in iter_messages(log, "/truth"):
        if t0 <= t < end:
            delays.extend(d for _v, d in m.get("loop_delays") or ())
    swing_lat = [m["age_s"] for t, m in iter_messages(log, "/swing/sample") if t0 <= t < end]
    # Control quality (truth): the hold's position error and the swing, over the transport.
    target = np.concatenate([mission.target.xi1, mission.target.xi2])
    errs, swings = [], []
    for t, m in iter_messages(log, "/truth"):
        if t0 <= t < end and m.get("xi1") is not None:
            errs.append(np.linalg.norm(np.concatenate([m["xi1"], m["xi2"]]) - target))
            swings.append(m["swing_angle"])
    ticks = len(rows)
    gcs = procs.get("groundstation", {"cpu_s": float("nan"), "cpu_pct": float("nan")})
    emu = procs.get("emulator", {"cpu_pct": float("nan"), "wakes_per_s": float("nan")})
    return {
        "rate_hz": rate,
        "duration_s": round(wall, 2),
        "ticks": ticks,
        "outcome": str(result.outcome),
        "reason": result.reason,
        "processes": procs,
        "gcs_threads": split_threads(marks["thr0"], marks["thr1"], wall),
        "gcs_cpu_pct": gcs["cpu_pct"],
        "gcs_cpu_us_per_tick": 1e6 * gcs["cpu_s"] / max(ticks, 1),
        "recorder_cpu_pct": procs.get("recorder", {}).get("cpu_pct", 0.0),
        "emulator_cpu_pct": emu["cpu_pct"],
        "emulator_wakes_per_s": emu["wakes_per_s"],
        "missed": int(missed),
        "jitter_p50_ms": 1e3 * pct(np.abs(period - 1.0 / rate), 50),
        "jitter_p99_ms": 1e3 * pct(np.abs(period - 1.0 / rate), 99),
        "input_age_ms": {
            k: {"p50": 1e3 * pct(v, 50), "p99": 1e3 * pct(v, 99)} for k, v in ages.items()
        },
        "prediction_ms": {
            k: {"p50": 1e3 * pct(v, 50), "p99": 1e3 * pct(v, 99)} for k, v in predicted.items()
        },
        "age_after_prediction_ms": {
            k: {"p50": 1e3 * pct(v, 50), "p99": 1e3 * pct(v, 99)} for k, v in residual.items()
        },
        "locked_ticks": locked,
        "loop_delay_p50_ms": 1e3 * pct(delays, 50),
        "loop_delay_p99_ms": 1e3 * pct(delays, 99),
        "loop_delays": len(delays),
        "swing_latency_p50_ms": 1e3 * pct(swing_lat, 50),
        "swing_latency_p99_ms": 1e3 * pct(swing_lat, 99),
        "hold_error_rms_mm": 1e3 * float(np.sqrt(np.mean(np.square(errs)))) if errs else math.nan,
        "swing_rms_deg": float(np.degrees(np.sqrt(np.mean(np.square(swings)))))
        if swings
        else math.nan,
        "lock": mission.control.lock,
        "predict": mission.control.predict,
        "load_avg": [round(x, 2) for x in load0],
        "load_avg_after": [round(x, 2) for x in load1],
    }


def show(results: dict[str, dict[str, Any]]) -> None:
    keys = list(results)
    w = 16

    def row(label: str, cells: list[str]) -> None:
        print(f"{label:<40}" + "".join(f"{c:>{w}}" for c in cells))

    def f(x: float, nd: int = 2) -> str:
        return "n/a" if x != x else f"{x:.{nd}f}"

    print()
    row("", [f"{k} Hz" for k in keys])
    row("ticks (outcome)", [f"{r['ticks']} ({r['outcome'][:4]})" for r in results.values()])
    row(
        "load average (1/5/15 min), before",
        ["/".join(f"{x:.2f}" for x in r["load_avg"]) for r in results.values()],
    )
    row(
        "load average, after",
        ["/".join(f"{x:.2f}" for x in r["load_avg_after"]) for r in results.values()],
    )
    roles = sorted({p for r in results.values() for p in r["processes"]})
    for role in roles:
        row(
            f"CPU % core / us per tick: {role}",
            [
                (
                    f"{p['cpu_pct']:.1f} / {1e6 * p['cpu_s'] / max(r['ticks'], 1):.0f}"
                    if (p := r["processes"].get(role))
                    else "-"
                )
                for r in results.values()
            ],
        )
    row(
        "groundstation: event loop / other threads %",
        [
            f"{t['event_loop_pct']:.1f} / {t['other_threads_pct']:.1f}"
            for t in (r["gcs_threads"] for r in results.values())
        ],
    )
    for role in roles:
        row(
            f"wake-ups /s: {role}",
            [
                f"{p['wakes_per_s']:.0f}" if (p := r["processes"].get(role)) else "-"
                for r in results.values()
            ],
        )
    row(
        "tick jitter p50 / p99 ms",
        [f"{f(r['jitter_p50_ms'])} / {f(r['jitter_p99_ms'])}" for r in results.values()],
    )
    row("missed deadlines", [str(r["missed"]) for r in results.values()])
    inputs = sorted({k for r in results.values() for k in r["input_age_ms"]})
    for k in inputs:
        row(
            f"input age at use p50 / p99 ms: {k}",
            [
                f"{f(a['p50'])} / {f(a['p99'])}" if (a := r["input_age_ms"].get(k)) else "-"
                for r in results.values()
            ],
        )
    pins = sorted({k for r in results.values() for k in r["prediction_ms"]})
    for k in pins:
        row(
            f"predicted by p50 / p99 ms: {k}",
            [
                f"{f(a['p50'])} / {f(a['p99'])}" if (a := r["prediction_ms"].get(k)) else "-"
                for r in results.values()
            ],
        )
    for k in sorted({k for r in results.values() for k in r.get("age_after_prediction_ms", {})}):
        row(
            f"age left after prediction p50/p99 ms: {k}",
            [
                f"{f(a['p50'])} / {f(a['p99'])}"
                if (a := r.get("age_after_prediction_ms", {}).get(k))
                else "-"
                for r in results.values()
            ],
        )
    row(
        "ticks run on the inputs' arrival",
        [str(r.get("locked_ticks", 0)) for r in results.values()],
    )
    row(
        "loop delay p50 / p99 ms (truth)",
        [f"{f(r['loop_delay_p50_ms'])} / {f(r['loop_delay_p99_ms'])}" for r in results.values()],
    )
    row("lock / predict", [f"{r['lock']} / {r['predict']}" for r in results.values()])
    row("hold error RMS mm (truth)", [f(r["hold_error_rms_mm"]) for r in results.values()])
    row("swing RMS deg (truth)", [f(r["swing_rms_deg"], 3) for r in results.values()])
    row(
        "swing sensor -> gs p50 / p99 ms",
        [
            f"{f(r['swing_latency_p50_ms'])} / {f(r['swing_latency_p99_ms'])}"
            for r in results.values()
        ],
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--mission", default="indoor")
    p.add_argument("--quick", action="store_true", help="10 s per configuration")
    p.add_argument("--only", choices=("100", "250"), help="run one configuration")
    p.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    p.add_argument("--insecure", action="store_true", help="every router unsigned")
    p.add_argument("--log-dir", metavar="DIR", help="keep the flight logs there")
    p.add_argument("--lock", choices=("none", "telemetry", "swing", "all"), help="[control] lock")
    p.add_argument(
        "--predict", choices=("on", "off"), help="[control] predict (default: the mission's)"
    )
    p.add_argument(
        "--grace", type=float, default=1.0, metavar="S", help="policy stale_grace_s (default 1)"
    )
    p.add_argument("--controller", default="adaptive", help="who holds the formation")
    p.add_argument(
        "--swing-deg",
        type=float,
        default=0.0,
        metavar="DEG",
        help="start with the cargo swung this far (what locking and prediction buy shows)",
    )
    p.add_argument(
        "--profile",
        type=int,
        default=0,
        metavar="N",
        help="cProfile the event-loop thread over the transport; print its N costliest functions",
    )
    args = p.parse_args(argv)
    runs = [(100.0, 10.0 if args.quick else 30.0), (250.0, 10.0 if args.quick else 60.0)]
    if args.only:
        runs = [r for r in runs if r[0] == float(args.only)]
    results: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory(prefix="twinlift-bench-stack-") as tmp:
        for rate, dur in runs:
            control: dict[str, Any] = {}
            if args.lock:
                control["lock"] = args.lock
            if args.predict:
                control["predict"] = args.predict == "on"
            mission = bench_mission(
                args.mission, rate, dur, Path(tmp), args.grace, control, args.swing_deg
            )
            print(f"(load average {os.getloadavg()[0]:.2f} before the {rate:g} Hz run)", flush=True)
            log_dir = Path(args.log_dir) if args.log_dir else Path(tmp)
            results[f"{rate:g}"] = twinlift_aio.run(
                one_run(mission, log_dir, args.insecure, args.profile, args.controller)
            )
    print(f"\nevent loop: {twinlift_aio.event_loop_kind()}")
    show(results)
    for k, r in results.items():
        if r["reason"]:
            print(f"{k} Hz ended: {r['outcome']}: {r['reason']}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
