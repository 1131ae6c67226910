"""Latency and CPU added by the onboard router at 200 messages/s each way.

Run: ``.venv/bin/python bench/bench_onboard_latency.py [--duration 20] [--rate 200]``

A router process sits between a fake flight controller and a fake ground
station on loopback (watchdog on, FC not in OFFBOARD). The FC sends ATTITUDE
frames, the GCS SET_ATTITUDE_TARGET frames, ``--rate`` per second each, every
frame unique. Each frame's latency is measured two ways:

* ``kernel``: from just before ``sendto`` to the kernel's receive timestamp
  on the destination socket (``SO_TIMESTAMPNS``, same CLOCK_REALTIME): the
  path through the router without the wake-up delay of the bench's own
  receiving thread;
* ``app``: to when the receiving thread got the datagram (includes that
  wake-up, which is noise on a loaded machine).

The same traffic sent socket to socket (no router) is the baseline; the
router's *added* latency is the difference of the percentiles. CPU is the
router's utime + stime from /proc over the measurement window. With root
rights a second run puts the router at SCHED_FIFO (what the systemd unit
asks for).

A last part measures the watchdog (``--trips N``, 0 to skip): a fake PX4 in
OFFBOARD with a live 100 Hz stream that then freezes, N times. It reports the
trip latency as the router measures it (``last_trip_latency_s`` in its status:
last changed setpoint received -> failsafe command sent) and as seen at the
fake flight controller (last changed setpoint sent -> command received).

Goals (issue 6): added latency p99 <= 0.5 ms; router CPU <= 5 % of one core;
watchdog trip within timeout + 50 ms.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import struct
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import all as mavlink

# Test-only fakes live under tests/support (not installed).
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from support.mavfakes import (  # noqa: E402
    LOOPBACK,
    FakeAutopilot,
    FakeGroundStation,
    RouterProcess,
    wait_until,
)

from twinlift.px4 import FlightMode  # noqa: E402

GOAL_P99_MS = 0.5
GOAL_CPU_PCT = 5.0
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)


def _cpu_seconds(pid: int) -> tuple[float, float]:
    """(user, system) CPU seconds of process ``pid``."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    tck = os.sysconf("SC_CLK_TCK")
    return int(fields[11]) / tck, int(fields[12]) / tck


class Receiver(threading.Thread):
    """Receive datagrams, match them with their send time, keep both latencies (ns)."""

    def __init__(self, sock: socket.socket, sent: dict[bytes, int]) -> None:
        super().__init__(daemon=True)
        self.sock, self.sent = sock, sent
        self.kernel: list[int] = []
        self.app: list[int] = []
        self.stop = False
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)

    def run(self) -> None:
        self.sock.settimeout(0.2)
        while not self.stop:
            try:
                data, anc, _, _ = self.sock.recvmsg(65535, 256)
            except TimeoutError:
                continue
            now = time.time_ns()
            t = self.sent.pop(data, None)
            if t is None:
                continue
            for level, kind, payload in anc:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                    sec, nsec = struct.unpack("qq", payload[:16])
                    self.kernel.append(sec * 1_000_000_000 + nsec - t)
            self.app.append(now - t)


def _frames(n: int) -> tuple[list[bytes], list[bytes]]:
    fc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    gcs = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    up, down = [], []
    for i in range(n):
        a = mavlink.MAVLink_attitude_message(i, 0.01 * i, 0.0, 1.0, 0.0, 0.0, 0.0)
        up.append(bytes(a.pack(fc)))
        fc.seq = (fc.seq + 1) % 256
        sp = mavlink.MAVLink_set_attitude_target_message(
            i, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.5 + 1e-6 * i
        )
        down.append(bytes(sp.pack(gcs)))
        gcs.seq = (gcs.seq + 1) % 256
    return up, down


class Run:
    """Latencies (ms) of one run, both directions pooled."""

    def __init__(self, receivers: list[Receiver], n: int) -> None:
        self.n = n
        self.kernel = np.concatenate([np.array(r.kernel, float) for r in receivers]) / 1e6
        self.app = np.concatenate([np.array(r.app, float) for r in receivers]) / 1e6
        self.received = sum(len(r.app) for r in receivers)


def run_traffic(
    fc_sock: socket.socket,
    fc_dest: tuple[str, int],
    gcs_sock: socket.socket,
    gcs_dest: tuple[str, int],
    duration: float,
    rate: float,
) -> Run:
    """Send ``rate`` frames/s each way for ``duration`` s."""
    n = int(duration * rate)
    up, down = _frames(n)
    sent_up: dict[bytes, int] = {}
    sent_down: dict[bytes, int] = {}
    receivers = [Receiver(gcs_sock, sent_up), Receiver(fc_sock, sent_down)]
    for r in receivers:
        r.start()
    period = 1.0 / rate
    t0 = time.perf_counter()
    for i in range(n):
        target = t0 + i * period
        while (delay := target - time.perf_counter()) > 0:
            time.sleep(min(delay, 0.002))
        sent_up[up[i]] = time.time_ns()
        fc_sock.sendto(up[i], fc_dest)
        sent_down[down[i]] = time.time_ns()
        gcs_sock.sendto(down[i], gcs_dest)
    time.sleep(0.3)
    for r in receivers:
        r.stop = True
        r.join()
    return Run(receivers, 2 * n)


def _udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((LOOPBACK, 0))
    return s


def _row(name: str, ms: np.ndarray) -> str:
    p50, p99, p999 = np.percentile(ms, [50, 99, 99.9])
    return (
        f"  {name:<26} p50 {p50:6.3f} ms  p99 {p99:6.3f} ms  "
        f"p99.9 {p999:6.3f} ms  max {ms.max():6.3f} ms"
    )


def measure_direct(duration: float, rate: float) -> Run:
    """The same traffic socket to socket, no router."""
    fc_sock, gcs_sock = _udp(), _udp()
    try:
        return run_traffic(
            fc_sock, gcs_sock.getsockname(), gcs_sock, fc_sock.getsockname(), duration, rate
        )
    finally:
        fc_sock.close()
        gcs_sock.close()


def measure_router(duration: float, rate: float, realtime: bool) -> tuple[Run, float, float]:
    """Traffic through a router process: the run, user % and system % of one core."""
    fc_sock, gcs_sock = _udp(), _udp()
    gcs_port = gcs_sock.getsockname()[1]
    try:
        with RouterProcess(
            ["--fc", f"udpin:{LOOPBACK}:0", "--gcs", f"udpout:{LOOPBACK}:{gcs_port}"]
        ) as router:
            pid = router.pid
            assert pid is not None
            if realtime:
                os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(20))
            fc_dest = (LOOPBACK, router.fc_port)
            # The router's udpin learns the FC's address from its first datagram; the GCS
            # answers to where the router's datagrams come from (its udpout socket).
            hb = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)
            fc_sock.sendto(bytes(hb.pack(mavlink.MAVLink(None, 1, 1))), fc_dest)
            gcs_sock.settimeout(5)
            _, router_gcs_side = gcs_sock.recvfrom(65535)
            cpu0, wall0 = _cpu_seconds(pid), time.monotonic()
            run = run_traffic(fc_sock, fc_dest, gcs_sock, router_gcs_side, duration, rate)
            cpu1, wall = _cpu_seconds(pid), time.monotonic() - wall0
    finally:
        fc_sock.close()
        gcs_sock.close()
    user, system = ((b - a) / wall * 100 for a, b in zip(cpu0, cpu1, strict=True))
    return run, user, system


WATCHDOG_TIMEOUT_S = 0.3
GOAL_TRIP_SLACK_S = 0.05


def _one_trip(status: Path) -> tuple[float, float]:
    """One live-then-frozen flight: (router-measured, end-to-end) trip latency in s."""
    offboard = FlightMode.OFFBOARD.custom_mode

    def tripped() -> dict | None:
        try:
            s = json.loads(status.read_text())
        except (OSError, ValueError):
            return None
        return s if s["watchdog"]["trips"] else None

    with FakeGroundStation() as gcs:
        args = ["--fc", f"udpin:{LOOPBACK}:0", "--gcs", f"udpout:{LOOPBACK}:{gcs.port}"]
        args += ["--watchdog-timeout", str(WATCHDOG_TIMEOUT_S)]
        args += ["--status-file", str(status), "--status-interval", "0.1"]
        with RouterProcess(args) as router, FakeAutopilot(router.fc_port) as fc:
            gcs.wait_for("HEARTBEAT", timeout=5)
            gcs.plan.mode = "live"
            fc.wait_for("SET_ATTITUDE_TARGET", timeout=5)
            gcs.request_offboard()
            wait_until(lambda: fc.mode == offboard, 5, "OFFBOARD")
            t = time.monotonic()
            wait_until(lambda: time.monotonic() - t > 0.5, 1, "healthy flight")
            gcs.plan.mode = "frozen"

            def commands() -> list:
                return [r for r in fc.mode_commands if r.msg.get_header().srcComponent == 191]

            first = wait_until(commands, 3, "failsafe command")[0]
            e2e = first.t - gcs.plan.last_changed_t
            measured = wait_until(tripped, 5, "trip")["watchdog"]["last_trip_latency_s"]
    return measured, e2e


def measure_watchdog(trips: int) -> tuple[list[float], list[float]]:
    """Freeze a live stream ``trips`` times: (router-measured, end-to-end) latencies in s."""
    measured: list[float] = []
    e2e: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(trips):
            m, e = _one_trip(Path(tmp) / f"status{i}.json")
            measured.append(m)
            e2e.append(e)
    return measured, e2e


def _verdict(ok: bool) -> str:
    return "met" if ok else "MISSED"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="seconds per run")
    parser.add_argument("--rate", type=float, default=200.0, help="messages/s each way")
    parser.add_argument(
        "--no-realtime", action="store_true", help="skip the run with the router at SCHED_FIFO"
    )
    parser.add_argument("--trips", type=int, default=10, help="watchdog trials (0: skip)")
    args = parser.parse_args()

    print(f"onboard router benchmark: {args.rate:g} msg/s each way, {args.duration:g} s per run")
    print(f"  machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}")
    runs = [("router, default scheduling", False)]
    if not args.no_realtime:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            runs.append(("router at SCHED_FIFO 20", True))
        except (PermissionError, AttributeError):
            print("  (no permission for SCHED_FIFO: realtime run skipped)")

    base = measure_direct(args.duration, args.rate)
    print("direct, no router (baseline):")
    print(_row("kernel timestamp", base.kernel))
    print(_row("receiving thread", base.app))
    for label, realtime in runs:
        run, user, system = measure_router(args.duration, args.rate, realtime)
        cpu = user + system
        print(f"{label}:")
        print(_row("kernel timestamp", run.kernel))
        print(_row("receiving thread", run.app))
        # Kernel timestamps only: the receiving thread's wake-up is the bench's noise.
        a50 = np.percentile(run.kernel, 50) - np.percentile(base.kernel, 50)
        a99 = np.percentile(run.kernel, 99) - np.percentile(base.kernel, 99)
        print(
            f"  added by the router: p50 {a50:.3f} ms, p99 {a99:.3f} ms "
            f"(goal p99 <= {GOAL_P99_MS} ms: {_verdict(a99 <= GOAL_P99_MS)})"
        )
        print(
            f"  router CPU: {cpu:.2f} % of one core (user {user:.2f}, system {system:.2f}) "
            f"(goal <= {GOAL_CPU_PCT} %: {_verdict(cpu <= GOAL_CPU_PCT)})"
        )
        print(f"  frames lost through the router: {run.n - run.received} of {run.n}")
    if args.trips > 0:
        measured, e2e = measure_watchdog(args.trips)
        bound = WATCHDOG_TIMEOUT_S + GOAL_TRIP_SLACK_S
        print(f"watchdog, timeout {WATCHDOG_TIMEOUT_S} s, stream frozen {args.trips} times:")
        for label, values in (("router-measured", measured), ("at the fake FC", e2e)):
            ms = np.array(values) * 1000
            print(
                f"  {label:16s} trip latency: min {ms.min():.1f} ms, median "
                f"{np.median(ms):.1f} ms, max {ms.max():.1f} ms"
            )
        print(
            f"  goal: router-measured max <= {bound * 1000:.0f} ms: "
            f"{_verdict(max(measured) <= bound)}"
        )
    print(f"  load average at the end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
