"""Telemetry rate accuracy of the emulator, as a ground station receives it.

Starts ``sim-bridge run indoor`` (hover start) and listens with pymavlink on
both vehicles' ports for a window; per vehicle and stream: received rate
against the configured one, and the spread of the inter-arrival period
(p1/p50/p99) at the receiver. Also checks the sim-time stamps
(time_boot_ms) advance by exactly one period.

Run: ``.venv/bin/python bench/bench_sim_bridge_telemetry.py [--seconds 10]``
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
from pymavlink import mavutil

from sim_bridge.autopilot import STREAMS as AUTOPILOT_STREAMS
from sim_bridge.config import TelemetryConfig

# Test-only helpers live under tests/support (not installed).
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from support.emulator import EmulatorProcess  # noqa: E402

#: stream name -> its [emulator.telemetry] rate field (the autopilot's own table)
STREAMS = {name: cfg_field for name, (_, cfg_field) in AUTOPILOT_STREAMS.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    args = ap.parse_args()
    tel = TelemetryConfig()
    arrivals: dict[tuple[int, str], list[float]] = defaultdict(list)
    stamps: dict[tuple[int, str], list[int]] = defaultdict(list)
    with EmulatorProcess("indoor", ["--hover"]) as emu:
        conns = [
            mavutil.mavlink_connection(f"udpin:127.0.0.1:{p}", source_system=250)
            for p in emu.gcs_ports
        ]
        for c in conns:
            c.wait_heartbeat(timeout=10)
        time.sleep(0.5)
        for c in conns:
            while c.recv_msg() is not None:
                pass
        t0 = time.monotonic()
        while time.monotonic() - t0 < args.seconds:
            for i, c in enumerate(conns):
                while (m := c.recv_msg()) is not None:
                    kind = m.get_type()
                    if kind in STREAMS:
                        arrivals[(i, kind)].append(time.monotonic())
                        if hasattr(m, "time_boot_ms"):
                            stamps[(i, kind)].append(m.time_boot_ms)
            time.sleep(0.0005)
        for c in conns:
            c.close()
        stats = emu.stop()
    print(f"window {args.seconds:.1f} s; emulator overruns {stats['bridge']['overruns']}")
    print(
        f"{'veh':>3} {'stream':<20} {'goal Hz':>8} {'got Hz':>8} {'err %':>6} "
        f"{'period p1/p50/p99 ms':>24} {'sim-stamp step ok':>18}"
    )
    for i in range(2):
        for kind, field in STREAMS.items():
            goal = getattr(tel, field)
            ts = np.array(arrivals[(i, kind)])
            rate = len(ts) / args.seconds
            per = np.diff(ts) * 1e3 if len(ts) > 2 else np.array([np.nan])
            st = np.diff(np.array(stamps[(i, kind)], dtype=float))
            ok = f"{np.mean(np.abs(st - 1000 / goal) <= 1.0) * 100:5.1f} %" if st.size else "-"
            p = np.percentile(per, [1, 50, 99])
            print(
                f"{i + 1:>3} {kind:<20} {goal:8.1f} {rate:8.2f} {100 * (rate - goal) / goal:6.2f} "
                f"{p[0]:7.2f}/{p[1]:6.2f}/{p[2]:7.2f} {ok:>18}"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
