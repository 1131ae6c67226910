"""Latency and CPU added by the onboard router at 200 messages/s each way, signed and not.

Run: ``.venv/bin/python bench/bench_onboard_latency.py [--duration 20] [--rate 200]``

A router process sits between two bench sockets on loopback: its *local* side
(the flight controller in the vehicle role, MAVSDK in the ground role) and its
*network* side (the signed WiFi hop). Each side sends ``--rate`` frames per
second, every frame unique (ATTITUDE one way, SET_ATTITUDE_TARGET the other).
Three router configurations are measured:

* ``vehicle, --insecure``: forwarding only (watchdog on, FC not in OFFBOARD), the
  figure of issue 6;
* ``vehicle, signed``: the router signs the FC's frames and verifies the ground
  station's (which the bench signs with the fleet key, as the laptop's router would);
* ``ground, signed``: the laptop's router, one per vehicle: it signs MAVSDK's
  frames and verifies the vehicle's;
* ``ground, as fly starts it``: the same with the command line ``groundstation fly``
  and ``sim`` give it (``onboard.launch.router_argv``: ``--sysid``, ``--name``, a
  status file rewritten every 0.5 s), at their scheduling (default; with ``fly
  --realtime-priority N`` the routers inherit SCHED_FIFO, the realtime runs).

Each frame's latency is measured two ways:

* ``kernel``: from just before ``sendto`` to the kernel's receive timestamp
  on the destination socket (``SO_TIMESTAMPNS``, same CLOCK_REALTIME): the
  path through the router without the wake-up delay of the bench's own
  receiving thread;
* ``app``: to when the receiving thread got the datagram (includes that
  wake-up, which is noise on a loaded machine).

Frames are matched by their payload (signing changes the header, the CRC and
the length, never the payload). The same traffic sent socket to socket (no
router) is the baseline; the router's *added* latency is the difference of the
percentiles. CPU is the router's utime + stime from /proc over the measurement
window. With root rights each configuration runs a second time with the router
at SCHED_FIFO (what the systemd unit asks for). The load average is printed
before and after each run: on a shared machine the tails follow it.

A last part measures the watchdog (``--trips N``, 0 to skip): a fake PX4 in
OFFBOARD with a live, signed 100 Hz stream that then freezes, N times. It reports
the trip latency as the router measures it (``last_trip_latency_s`` in its status:
last changed setpoint received -> failsafe command sent) and as seen at the
fake flight controller (last changed setpoint sent -> command received).

Goals: added latency p99 <= 0.5 ms (issue 6; issue 12: in the ground role too);
router CPU <= 5 % of one core; watchdog trip within timeout + 50 ms.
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
from collections.abc import Callable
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
    key_file,
    wait_until,
)

from onboard.endpoints import Link  # noqa: E402
from onboard.signing import FrameSigner, SigningClock  # noqa: E402
from twinlift.px4 import FlightMode  # noqa: E402

GOAL_P99_MS = 0.5
GOAL_CPU_PCT = 5.0
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)


def _cpu_seconds(pid: int) -> tuple[float, float]:
    """(user, system) CPU seconds of process ``pid``."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    tck = os.sysconf("SC_CLK_TCK")
    return int(fields[11]) / tck, int(fields[12]) / tck


def payload(raw: bytes) -> bytes:
    """What identifies a frame across the router: its payload (signing keeps it)."""
    header = 10 if raw[0] == 0xFD else 6
    return raw[header : header + raw[1]]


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
            t = self.sent.pop(payload(data), None)
            if t is None:
                continue
            for level, kind, extra in anc:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                    sec, nsec = struct.unpack("qq", extra[:16])
                    self.kernel.append(sec * 1_000_000_000 + nsec - t)
            self.app.append(now - t)


def _frames(n: int, role: str = "vehicle") -> tuple[list[bytes], list[bytes]]:
    """(local side's frames, network side's frames), unsigned, every payload unique.

    The vehicle (sysid 1) sends ATTITUDE, the ground station (245) SET_ATTITUDE_TARGET:
    in the vehicle role the vehicle is on the local side, in the ground role on the
    network side (a ground router drops other system ids from the network: ``foreign``).
    """
    fc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    gcs = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    local, network = [], []
    for i in range(n):
        a = mavlink.MAVLink_attitude_message(i, 0.01 * i, 0.0, 1.0, 0.0, 0.0, 0.0)
        local.append(bytes(a.pack(fc)))
        fc.seq = (fc.seq + 1) % 256
        sp = mavlink.MAVLink_set_attitude_target_message(
            i, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.5 + 1e-6 * i
        )
        network.append(bytes(sp.pack(gcs)))
        gcs.seq = (gcs.seq + 1) % 256
    return (local, network) if role == "vehicle" else (network, local)


class Run:
    """Latencies (ms) of one run, both directions pooled."""

    def __init__(self, receivers: list[Receiver], n: int) -> None:
        self.n = n
        self.kernel = np.concatenate([np.array(r.kernel, float) for r in receivers]) / 1e6
        self.app = np.concatenate([np.array(r.app, float) for r in receivers]) / 1e6
        self.received = sum(len(r.app) for r in receivers)


def run_traffic(
    local_sock: socket.socket,
    local_dest: tuple[str, int],
    net_sock: socket.socket,
    net_dest: tuple[str, int],
    duration: float,
    rate: float,
    sign: Callable[[bytes], bytes] | None = None,
    role: str = "vehicle",
) -> Run:
    """Send ``rate`` frames/s each way for ``duration`` s (network frames signed with ``sign``)."""
    n = int(duration * rate)
    local, network = _frames(n, role)
    if sign is not None:
        # Signed now, after the router started (it refuses streams from before its start).
        network = [sign(f) for f in network]
    sent_local: dict[bytes, int] = {}
    sent_net: dict[bytes, int] = {}
    receivers = [Receiver(net_sock, sent_local), Receiver(local_sock, sent_net)]
    for r in receivers:
        r.start()
    period = 1.0 / rate
    t0 = time.perf_counter()
    for i in range(n):
        target = t0 + i * period
        while (delay := target - time.perf_counter()) > 0:
            time.sleep(min(delay, 0.002))
        sent_local[payload(local[i])] = time.time_ns()
        local_sock.sendto(local[i], local_dest)
        sent_net[payload(network[i])] = time.time_ns()
        net_sock.sendto(network[i], net_dest)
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
    a, b = _udp(), _udp()
    try:
        return run_traffic(a, b.getsockname(), b, a.getsockname(), duration, rate)
    finally:
        a.close()
        b.close()


#: name -> (role, signed)
CONFIGS = {
    "vehicle, --insecure": ("vehicle", False),
    "vehicle, signed": ("vehicle", True),
    "ground, signed": ("ground", True),
    "ground, as fly starts it": ("fly", True),
}


def measure_router(
    duration: float, rate: float, role: str, key: tuple[Path, bytes] | None, realtime: bool
) -> tuple[Run, float, float]:
    """Traffic through a router process: the run, user % and system % of one core."""
    local_sock, net_sock = _udp(), _udp()
    signing = ["--key", str(key[0])] if key is not None else ["--insecure"]
    if role == "vehicle":
        # The FC sends to the router's udpin; the router sends to the GCS socket.
        sides = [
            "--fc",
            f"udpin:{LOOPBACK}:0",
            "--gcs",
            f"udpout:{LOOPBACK}:{net_sock.getsockname()[1]}",
        ]
    elif role == "fly":
        from onboard.launch import router_argv

        assert key is not None
        status = Path(tempfile.mkdtemp(prefix="bench-gs-")) / "gs-q1.json"
        sides = router_argv(
            role="ground",
            local=f"udpout:{LOOPBACK}:{local_sock.getsockname()[1]}",
            network=[f"udpin:{LOOPBACK}:0"],
            key=key[0],
            name="gs-q1",
            sysid=1,
            status_file=status,
            status_interval_s=0.5,
        )
        signing = []
    else:
        # The router sends to MAVSDK's socket; the vehicle sends to the router's udpin.
        sides = ["--role", "ground", "--local", f"udpout:{LOOPBACK}:{local_sock.getsockname()[1]}"]
        sides += ["--network", f"udpin:{LOOPBACK}:0"]
    try:
        with RouterProcess([*sides, *signing]) as router:
            pid = router.pid
            assert pid is not None
            if realtime:
                os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(20))
            sign = None
            if key is not None:
                signer = FrameSigner(
                    key[1], 9, SigningClock(time.monotonic, time.time()), resequence=False
                )
                sign = signer.sign
            hb = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)
            if role == "vehicle":
                local_dest = (LOOPBACK, router.local_port)
                # The router's udpin learns the FC from its first datagram; the GCS answers
                # to where the router's datagrams come from (its udpout socket).
                local_sock.sendto(bytes(hb.pack(mavlink.MAVLink(None, 1, 1))), local_dest)
                net_sock.settimeout(5)
                _, net_dest = net_sock.recvfrom(65535)
            else:
                net_dest = (LOOPBACK, router.network_port)
                # The vehicle speaks first (signed: a udpin on the signed side follows only
                # verified senders); MAVSDK answers where the router's datagrams come from.
                first = bytes(hb.pack(mavlink.MAVLink(None, 1, 1)))
                net_sock.sendto(sign(first) if sign else first, net_dest)
                local_sock.settimeout(5)
                _, local_dest = local_sock.recvfrom(65535)
            cpu0, wall0 = _cpu_seconds(pid), time.monotonic()
            run = run_traffic(
                local_sock, local_dest, net_sock, net_dest, duration, rate, sign, role
            )
            cpu1, wall = _cpu_seconds(pid), time.monotonic() - wall0
    finally:
        local_sock.close()
        net_sock.close()
    user, system = ((b - a) / wall * 100 for a, b in zip(cpu0, cpu1, strict=True))
    return run, user, system


class _NullLink(Link):
    """A link for the in-process measurement: bytes go in by hand, sends go nowhere."""

    async def open(self) -> None:
        pass

    def send(self, data: bytes) -> bool:
        return True

    def close(self) -> None:
        pass


def measure_per_frame(n: int = 20_000) -> list[tuple[str, float, float]]:
    """CPU per frame in the router's callbacks, in-process, tight loop: (label, p50, p99) µs.

    Also pymavlink's own signing and checking of the same frame, for comparison: the
    router signs and verifies with hashlib on the bytes instead.
    """
    from onboard.config import Role, RouterConfig, SigningConfig
    from onboard.endpoints import parse_endpoint
    from onboard.router import Router

    out: list[tuple[str, float, float]] = []
    key = os.urandom(32)
    for name, (role_name, signed) in CONFIGS.items():
        if role_name == "fly":
            continue  # the ground role's code, already measured in process
        role = Role(role_name)
        local_frames, network_frames = _frames(n, role_name)
        links: list[Link] = []

        def make(spec, on_data, on_state, links=links, **kw):  # type: ignore[no-untyped-def]
            links.append(_NullLink(spec, on_data, on_state))
            return links[-1]

        local, network = (
            ("udpin:127.0.0.1:0", "udpout:127.0.0.1:9")
            if role is Role.VEHICLE
            else ("udpout:127.0.0.1:9", "udpin:127.0.0.1:0")
        )
        cfg = RouterConfig(
            role=role,
            local=parse_endpoint(local, side=role.local_side),
            network=(parse_endpoint(network, side=role.network_side),),
            signing=SigningConfig(insecure=not signed),
        )
        router = Router(cfg, link_factory=make, key=key if signed else None)
        local_link, net_link = links
        net_in = network_frames
        if signed:
            signer = FrameSigner(
                key, 9, SigningClock(time.monotonic, time.time()), resequence=False
            )
            net_in = [signer.sign(f) for f in network_frames]
        for label, link, frames in (
            ("local -> network", local_link, local_frames),
            ("network -> local", net_link, net_in),
        ):
            times = np.empty(len(frames))
            clock = time.perf_counter_ns
            for i, f in enumerate(frames):
                t0 = clock()
                link.deliver(f)
                times[i] = clock() - t0
            p50, p99 = np.percentile(times / 1000, [50, 99])
            out.append((f"{name}: {label}", p50, p99))
        assert router.hop.rejected_total == 0 and router.from_network.foreign == 0
    # pymavlink, for comparison: pack and sign, and decode and check, the same frames.
    tx = mavlink.MAVLink(None, 245, 190)
    tx.signing.secret_key = key
    tx.signing.sign_outgoing = True
    tx.signing.timestamp = 1 << 40
    msg = mavlink.MAVLink_attitude_message(1, 0.1, 0.0, 1.0, 0.0, 0.0, 0.0)
    times = np.empty(n)
    signed = []
    for i in range(n):
        t0 = time.perf_counter_ns()
        signed.append(bytearray(msg.pack(tx)))
        times[i] = time.perf_counter_ns() - t0
    out.append(("pymavlink: pack and sign", *np.percentile(times / 1000, [50, 99])))
    rx = mavlink.MAVLink(None)
    rx.signing.secret_key = key
    for i, f in enumerate(signed):
        t0 = time.perf_counter_ns()
        rx.decode(f)
        times[i] = time.perf_counter_ns() - t0
    out.append(("pymavlink: decode and check", *np.percentile(times / 1000, [50, 99])))
    return out


WATCHDOG_TIMEOUT_S = 0.3
GOAL_TRIP_SLACK_S = 0.05


def _one_trip(status: Path, key: tuple[Path, bytes]) -> tuple[float, float]:
    """One live-then-frozen signed flight: (router-measured, end-to-end) trip latency in s."""
    offboard = FlightMode.OFFBOARD.custom_mode

    def tripped() -> dict | None:
        try:
            s = json.loads(status.read_text())
        except (OSError, ValueError):
            return None
        return s if s["watchdog"]["trips"] else None

    with FakeGroundStation(key=key[1]) as gcs:
        args = ["--fc", f"udpin:{LOOPBACK}:0", "--gcs", f"udpout:{LOOPBACK}:{gcs.port}"]
        args += ["--key", str(key[0])]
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


def measure_watchdog(trips: int, key: tuple[Path, bytes]) -> tuple[list[float], list[float]]:
    """Freeze a live stream ``trips`` times: (router-measured, end-to-end) latencies in s."""
    measured: list[float] = []
    e2e: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(trips):
            m, e = _one_trip(Path(tmp) / f"status{i}.json", key)
            measured.append(m)
            e2e.append(e)
    return measured, e2e


def _verdict(ok: bool) -> str:
    return "met" if ok else "MISSED"


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.2f} (5 min {five:.2f})"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="seconds per run")
    parser.add_argument("--rate", type=float, default=200.0, help="messages/s each way")
    parser.add_argument(
        "--no-realtime", action="store_true", help="skip the runs with the router at SCHED_FIFO"
    )
    parser.add_argument(
        "--only", choices=list(CONFIGS), action="append", help="measure only these configurations"
    )
    parser.add_argument("--trips", type=int, default=10, help="watchdog trials (0: skip)")
    args = parser.parse_args()

    print(f"onboard router benchmark: {args.rate:g} msg/s each way, {args.duration:g} s per run")
    print(f"  machine: {os.cpu_count()} cores, {_load()}")
    schedules = [("default scheduling", False)]
    if not args.no_realtime:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            schedules.append(("SCHED_FIFO 20", True))
        except (PermissionError, AttributeError):
            print("  (no permission for SCHED_FIFO: realtime runs skipped)")

    print(f"in-process CPU per frame, tight loop ({_load()}):")
    for label, p50, p99 in measure_per_frame():
        print(f"  {label:<44} p50 {p50:6.1f} µs  p99 {p99:6.1f} µs")
    with tempfile.TemporaryDirectory() as tmp:
        key = key_file(Path(tmp) / "bench.key")
        base = measure_direct(args.duration, args.rate)
        print(f"direct, no router (baseline; {_load()}):")
        print(_row("kernel timestamp", base.kernel))
        print(_row("receiving thread", base.app))
        results = []
        for sched, realtime in schedules:
            for name, (role, signed) in CONFIGS.items():
                if args.only and name not in args.only:
                    continue
                before = _load()
                run, user, system = measure_router(
                    args.duration, args.rate, role, key if signed else None, realtime
                )
                cpu = user + system
                print(f"router {name}, {sched} ({before}; after: {_load()}):")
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
                    f"  router CPU: {cpu:.2f} % of one core (user {user:.2f}, system "
                    f"{system:.2f}) (goal <= {GOAL_CPU_PCT} %: {_verdict(cpu <= GOAL_CPU_PCT)})"
                )
                print(f"  frames lost through the router: {run.n - run.received} of {run.n}")
                results.append((f"{name}, {sched}", a50, a99, cpu, run.n - run.received))
        print("summary (added latency from kernel timestamps, router CPU):")
        for label, a50, a99, cpu, lost in results:
            print(
                f"  {label:<42} p50 {a50:+.3f} ms  p99 {a99:+.3f} ms  CPU {cpu:5.2f} %  lost {lost}"
            )
        if args.trips > 0:
            measured, e2e = measure_watchdog(args.trips, key)
            bound = WATCHDOG_TIMEOUT_S + GOAL_TRIP_SLACK_S
            print(
                f"watchdog (signed), timeout {WATCHDOG_TIMEOUT_S} s, stream frozen "
                f"{args.trips} times:"
            )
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
    print(f"  {_load()} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
