"""Ground-station control loop against the running emulator: jitter, latency, CPU, missed deadlines.

Flies the emulated stack (``groundstation sim``'s processes: broker, routers,
sim-bridge, swing-sensor) with a mission that holds the start formation
(target = start) for the measured time, then reads the figures back from the
flight log's ``/control/timing`` channel, transport phase only:

* tick period jitter |period - 1/rate| (goal p99 <= 0.5 ms at 100 Hz);
* compute: tick wake-up to both SET_ATTITUDE_TARGET handed to MAVSDK;
* input sample to setpoint sent: age of the newest input sample when both
  setpoints were sent (goal p99 <= 1 ms), and the age of each input;
* ground-station CPU, % of one core, process time over the phase (goal <= 25 %);
* missed deadlines at 250 Hz over 60 s (goal 0).

The stack signs the WiFi hop as ``groundstation sim`` does (the flight app's ground routers
and the vehicles' routers, a key per vehicle); ``--insecure`` runs every router unsigned,
``--compare-signing`` flies each configuration both ways, alternating, and prints them
side by side. ``--compare-foxglove`` flies each configuration with and without the live
Foxglove server (``--foxglove``), with a WebSocket client in another process subscribed to
every channel, alternating.

Usage::

    .venv/bin/python bench/bench_gs_loop.py            # 100 Hz x 30 s, then 250 Hz x 60 s
    .venv/bin/python bench/bench_gs_loop.py --quick    # 100 Hz x 10 s, 250 Hz x 10 s
    .venv/bin/python bench/bench_gs_loop.py --only 100 --compare-signing
    .venv/bin/python bench/bench_gs_loop.py --only 100 --compare-foxglove
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from groundstation.flightlog.reader import iter_messages, read_log
from groundstation.missions import load_mission
from sim_bridge.stack import fly_emulated
from twinlift.tables import dump_toml


def hold_mission(name: str, rate_hz: float, duration_s: float, workdir: Path):
    base = load_mission(name)
    raw = json.loads(json.dumps(base.raw))
    raw["mission"]["duration_s"] = duration_s
    raw["mission"]["name"] = f"bench-{name}-{rate_hz:g}hz"
    raw["target"] = {
        "xi1": list(map(float, base.start.xi1)),
        "xi2": list(map(float, base.start.xi2)),
    }
    raw["control"]["rate_hz"] = rate_hz
    raw["flight"] = {"hover_s": 0.0, "land": False}
    path = workdir / f"bench_{rate_hz:g}.toml"
    path.write_text(dump_toml(raw))
    return load_mission(path)


def pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if len(a) else float("nan")


#: A Foxglove client (another process): subscribes to every channel, counts what arrives.
FOXGLOVE_CLIENT = """
import asyncio, json, sys, websockets
async def main(port):
    n = 0
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"],
                                  max_size=None) as ws:
        async for frame in ws:
            if isinstance(frame, str):
                doc = json.loads(frame)
                if doc["op"] == "advertise":
                    subs = [{"id": c["id"], "channelId": c["id"]} for c in doc["channels"]]
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            else:
                n += 1
                if n % 5000 == 0:
                    print(n, flush=True)
asyncio.run(main(int(sys.argv[1])))
"""


async def one_run(
    mission,
    routers: bool,
    log_dir: Path,
    rt: int | None = None,
    insecure: bool = False,
    foxglove: bool = False,
) -> dict:
    cpu: dict[str, float] = {}
    server = client = None
    if foxglove:
        import subprocess

        from groundstation.flightlog.live import FoxgloveServer

        server = FoxgloveServer(0)
        client = subprocess.Popen(
            [sys.executable, "-c", FOXGLOVE_CLIENT, str(server.port)], stdout=subprocess.PIPE
        )

    def on_runner(runner, _stack):
        runner.live = server

        async def watch():
            while runner.phase != "transport":
                await asyncio.sleep(0.005)
            cpu["t0"], cpu["c0"] = time.monotonic(), time.process_time()
            while runner.phase == "transport":
                await asyncio.sleep(0.005)
            cpu["t1"], cpu["c1"] = time.monotonic(), time.process_time()

        cpu["task"] = asyncio.ensure_future(watch())

    try:
        result = await fly_emulated(
            mission,
            "adaptive",
            log_dir=log_dir,
            view=False,
            routers=routers,
            on_runner=on_runner,
            realtime_priority=rt,
            insecure=insecure,
        )
    finally:
        if client is not None:
            client.kill()
            client.wait()
        if server is not None:
            server.close()
    if result.log_path is None or "transport" not in result.phases:
        raise SystemExit(f"bench: flight did not reach transport: {result.outcome} {result.reason}")
    log = read_log(result.log_path)
    t0 = t1 = None
    for t_ns, ev in iter_messages(log, "/mission/event"):
        if ev.get("event") == "phase":
            if ev.get("phase") == "transport":
                t0 = t_ns
            elif t0 is not None and t1 is None:
                t1 = t_ns
    rows = [m for t, m in iter_messages(log, "/control/timing") if t0 <= t < (t1 or 1 << 62)]
    period = np.array([r["period_s"] for r in rows[1:] if r.get("period_s") is not None])
    nominal = 1.0 / mission.control.rate_hz

    def col(key):
        return np.array([r[key] for r in rows if r.get(key) is not None], float)

    ages = {
        k: np.array([r["input_ages"][k] for r in rows if r["input_ages"].get(k) is not None])
        for k in ("telemetry1", "telemetry2", "swing")
    }
    missed = rows[-1]["missed_deadlines"] - rows[0]["missed_deadlines"] if rows else -1
    cpu_pct = (
        100.0 * (cpu["c1"] - cpu["c0"]) / (cpu["t1"] - cpu["t0"]) if "c1" in cpu else float("nan")
    )
    return {
        "rate_hz": mission.control.rate_hz,
        "duration_s": mission.duration_s,
        "ticks": len(rows),
        "jitter_ms": {q: 1e3 * pct(np.abs(period - nominal), q) for q in (50, 99, 100)},
        "lateness_ms": {q: 1e3 * pct(col("lateness_s"), q) for q in (50, 99, 100)},
        "compute_ms": {q: 1e3 * pct(col("compute_s"), q) for q in (50, 99, 100)},
        "sample_to_send_ms": {q: 1e3 * pct(col("latency_s"), q) for q in (50, 99, 100)},
        "input_age_ms": {k: {q: 1e3 * pct(v, q) for q in (50, 99)} for k, v in ages.items()},
        "missed_deadlines": int(missed),
        "cpu_pct_one_core": cpu_pct,
        "outcome": result.outcome,
        "signing": "off (--insecure)" if insecure else ("on" if routers else "no routers"),
        "foxglove": f"live, {server.published} messages sent" if server is not None else "off",
        "log": str(result.log_path),
    }


def show(r: dict) -> None:
    def q(d):
        return f"p50 {d[50]:.3f}  p99 {d[99]:.3f}  max {d[100]:.3f}"

    print(
        f"\n== {r['rate_hz']:g} Hz, {r['duration_s']:g} s, {r['ticks']} ticks ({r['outcome']}), "
        f"signing {r['signing']}, Foxglove {r.get('foxglove', 'off')}"
    )
    print(f"tick period jitter |T - 1/f| ms : {q(r['jitter_ms'])}")
    print(f"wake-up lateness ms             : {q(r['lateness_ms'])}")
    print(f"compute (wake -> sent) ms       : {q(r['compute_ms'])}")
    print(f"newest sample -> sent ms        : {q(r['sample_to_send_ms'])}")
    for k, v in r["input_age_ms"].items():
        print(f"  age of {k:<10} ms         : p50 {v[50]:.3f}  p99 {v[99]:.3f}")
    print(f"missed deadlines                : {r['missed_deadlines']}")
    print(f"ground-station CPU, % of a core : {r['cpu_pct_one_core']:.1f}")
    print(f"log                             : {r['log']}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mission", default="indoor")
    p.add_argument("--quick", action="store_true", help="10 s runs")
    p.add_argument("--no-routers", action="store_true")
    p.add_argument("--only", choices=("100", "250"), help="run one configuration")
    p.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    p.add_argument(
        "--realtime-priority", type=int, metavar="N", help="fly SCHED_FIFO at priority N (root)"
    )
    p.add_argument("--insecure", action="store_true", help="every router unsigned")
    p.add_argument(
        "--compare-signing", action="store_true", help="each run signed and unsigned, alternating"
    )
    p.add_argument(
        "--compare-foxglove",
        action="store_true",
        help="each run without and with the live Foxglove server (a client subscribed)",
    )
    args = p.parse_args(argv)
    runs = [(100.0, 10.0 if args.quick else 30.0), (250.0, 10.0 if args.quick else 60.0)]
    if args.only:
        runs = [r for r in runs if r[0] == float(args.only)]
    results = []
    with tempfile.TemporaryDirectory(prefix="twinlift-bench-") as tmp:
        ways = [False, True] if args.compare_signing else [args.insecure]
        foxgloves = [False, True] if args.compare_foxglove else [False]
        for rate, dur in runs:
            mission = hold_mission(args.mission, rate, dur, Path(tmp))
            for insecure, fox in [(i, f) for i in ways for f in foxgloves]:
                print(f"(load average {os.getloadavg()} before this run)")
                r = asyncio.run(
                    one_run(
                        mission,
                        not args.no_routers,
                        Path(tmp),
                        args.realtime_priority,
                        insecure,
                        fox,
                    )
                )
                r.pop("log")
                show({**r, "log": "(temporary)"})
                results.append(r)
    print(
        "\ngoals: jitter p99 <= 0.5 ms @100 Hz; sample->sent p99 <= 1 ms; CPU <= 25 %; "
        "0 missed deadlines @250 Hz over 60 s"
    )
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
