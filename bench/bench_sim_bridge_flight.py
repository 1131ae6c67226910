"""Emulator under flight load: CPU share, pacing overruns, setpoint-to-physics latency.

Starts ``sim-bridge run indoor`` (hover start, both vehicles, 100 Hz telemetry,
IMU and truth on), a pymavlink ground station per vehicle that switches both
to OFFBOARD and streams SET_ATTITUDE_TARGET at 100 Hz on a deadline schedule,
and measures over the window:

* emulator CPU (utime + stime from /proc/PID/stat) as % of one core
  (goal <= 15 %), idle (hover, no setpoints) and in offboard flight;
* wake-ups per second, the lag (a step's start after its deadline: by design up
  to the loop's sleep bound) and lead (ahead of it, after a setpoint), and
  overruns (a step more than one period behind the designed lag) per second;
* time from a setpoint's arrival at the vehicle's socket (kernel timestamp)
  to the start of the first physics step flying it: p50/p99/max (goal <= 1.5 ms p99),
  and the operating system's share of it (arrival until ``select`` returned);
* for scale, the CPU share of the physics world alone, paced the same way, measured
  right after (the floor any emulator around this world pays on this machine now).

Run: ``.venv/bin/python bench/bench_sim_bridge_flight.py [--seconds 20]``
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from pymavlink import mavutil

# Test-only helpers live under tests/support (not installed).
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from support.emulator import EmulatorProcess  # noqa: E402

_TICK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / _TICK


def drain(conns) -> None:
    for c in conns:
        while c.recv_msg() is not None:
            pass


def cpu_over(pid: int, conns, seconds: float, send=None) -> float:
    c0, t0 = cpu_seconds(pid), time.monotonic()
    k = 0
    while (now := time.monotonic()) - t0 < seconds:
        if send is not None:
            send()
        drain(conns)
        k += 1
        time.sleep(max(0.0, t0 + k * 0.01 - time.monotonic()))
    return 100.0 * (cpu_seconds(pid) - c0) / (now - t0)


def world_only_cpu(seconds: float) -> float:
    """CPU % of the physics world alone, paced at 1 kHz the same way: the floor."""
    import resource
    import select
    import socket

    from groundstation.missions import load_mission
    from sim_bridge.plant import make_world

    world = make_world(load_mission("indoor"), seed=0, on_ground=False)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
    k = 0
    while time.monotonic() - t0 < seconds:
        deadline = t0 + k * world.dt
        while (timeout := deadline - time.monotonic()) > 0:
            select.select([sock], (), (), timeout)
        world.step()
        k += 1
    r1, t1 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
    sock.close()
    used = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    return 100.0 * used / (t1 - t0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="length of each window")
    args = ap.parse_args()
    with EmulatorProcess("indoor", ["--hover"]) as emu:
        # The measuring client yields to the emulator (started before, at normal priority).
        os.nice(5)
        conns = [
            mavutil.mavlink_connection(f"udpin:127.0.0.1:{p}", source_system=250)
            for p in emu.gcs_ports
        ]
        for c in conns:
            c.wait_heartbeat(timeout=10)
        time.sleep(1.0)  # warm-up: imports done, caches hot
        idle = cpu_over(emu.pid, conns, args.seconds)
        hover = [0.52, 0.52]
        q = [1.0, 0.0, 0.0, 0.0]  # NED level, facing north

        def send() -> None:
            for i, c in enumerate(conns):
                c.mav.set_attitude_target_send(0, i + 1, 1, 7, q, 0, 0, 0, hover[i], [0.0] * 3)

        for _ in range(20):
            send()
            time.sleep(0.01)
        for i, c in enumerate(conns):
            c.mav.command_long_send(i + 1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)
        flight = cpu_over(emu.pid, conns, args.seconds, send)
        for c in conns:
            c.close()
        stats = emu.stop()
    floor = world_only_cpu(min(args.seconds, 10.0))
    b = stats["bridge"]
    modes = [v["mode"] for v in stats["vehicles"]]
    accepted = [v["autopilot"]["setpoints_accepted"] for v in stats["vehicles"]]
    lat = b.get("setpoint_to_step_ms", {})
    print(f"emulator CPU, hover, 100 Hz telemetry x2, IMU + truth: {idle:5.1f} % of one core")
    print(
        f"emulator CPU, offboard, + 100 Hz setpoints x2:        {flight:5.1f} % of one core "
        "(goal <= 15 %)"
    )
    print(
        f"run: {b['sim_s']:.1f} s sim in {b['wall_s']:.1f} s wall, {b['steps']} steps, "
        f"{b['overruns']} overruns ({b['overruns'] / b['wall_s']:.1f}/s), "
        f"max lateness {b['max_lateness_ms']:.2f} ms, {b['resyncs']} resyncs"
    )
    if "wakes" in b:
        print(
            f"loop: {b['wakes'] / b['wall_s']:.0f} wake-ups/s "
            f"({b['socket_wakes'] / b['wall_s']:.0f}/s by datagrams), "
            f"max lag {b['max_lag_ms']:.2f} ms, "
            f"max lead {b['max_lead_ms']:.2f} ms"
        )
    print(f"setpoints flown: {accepted}, modes at exit: {modes}")
    if lat:
        print(
            f"setpoint arrival -> physics step: p50 {lat['p50']:.3f} ms, p99 {lat['p99']:.3f} ms, "
            f"max {lat['max']:.3f} ms over {b['setpoints_timed']} setpoints (goal p99 <= 1.5 ms)"
        )
    wake = b.get("setpoint_to_wake_ms")
    if wake:
        print(
            f"  of which arrival -> loop running (the OS): p50 {wake['p50']:.3f} ms, "
            f"p99 {wake['p99']:.3f} ms, max {wake['max']:.3f} ms"
        )
    work = b["step_work_ms"]
    print(
        f"own work per physics step (wall): p50 {work['p50']:.2f} ms, p99 {work['p99']:.2f} ms, "
        f"p99.9 {work['p99.9']:.2f} ms"
    )
    print(f"same machine, same moment: the physics world alone paced at 1 kHz: {floor:5.1f} %")
    print(f"load average during run: {os.getloadavg()[0]:.2f} ({os.cpu_count()} cores)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
