"""Benchmark: IMU frame written to the serial port -> swing sample received over MQTT.

Runs the real daemon (``swing-sensor run``) as a child process between an
emulated IMU on a pseudo-terminal and a loopback mosquitto, writes 100 Hz
IMU ticks for 30 s and measures, per tick, the time from the end of the
write of its angle frame to the arrival of its sample at an aiomqtt
subscriber in this process (both on the system-wide monotonic clock). The
subscriber judges every message as the ground station does
(:class:`swing_sensor.receiver.SampleReceiver`: decoding, ranges, order, the
clock relation) and reports what that costs. ``--secure`` runs the broker as
deployed on the ground-station laptop: TLS, a password per identity, the ACL.

Goals: latency p99 <= 3 ms, loss 0, service CPU <= 5 % of one core.

    .venv/bin/python bench/bench_swing_sensor.py [--duration 30] [--rate 100] [--secure]
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import aiomqtt

from swing_sensor.acl import GROUNDSTATION_USER, SENSOR_USER, identities, make_passwords, render_acl
from swing_sensor.broker import Broker
from swing_sensor.mqtt_address import BrokerAddress
from swing_sensor.payload import SAMPLE_TOPIC, STATUS_TOPIC
from swing_sensor.pty_imu import PtyImu
from swing_sensor.receiver import SampleReceiver
from twinlift.procs import ChildProcess, console_command

ANGLE_LSB = math.pi / 32768
ID_SPAN = 20000  # tick ids encoded in the angle (raw pitch), unique for 200 s at 100 Hz
CLK_TCK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> tuple[float, float, float]:
    """(on-CPU, user, system) time of ``pid`` in s.

    On-CPU time is the scheduler's exact figure (``/proc/PID/schedstat``);
    user/system come from tick sampling (``/proc/PID/stat``) and are coarse
    for a process that wakes 100 times a second.
    """
    exact = int(Path(f"/proc/{pid}/schedstat").read_text().split()[0]) / 1e9
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return exact, int(fields[11]) / CLK_TCK, int(fields[12]) / CLK_TCK


def tick_angle(k: int) -> float:
    """The angle carrying tick id ``k`` (exactly representable in WitMotion raw units)."""
    return ((k % ID_SPAN) - ID_SPAN // 2) * ANGLE_LSB


def tick_id(angle: float) -> int:
    return round(angle / ANGLE_LSB) + ID_SPAN // 2


class Writer(threading.Thread):
    """Writes ticks at ``rate`` Hz, paced by deadline; records when each write ended."""

    def __init__(self, imu: PtyImu, rate: float, count: int) -> None:
        super().__init__(daemon=True)
        self.imu, self.rate, self.count = imu, rate, count
        self.written: dict[int, float] = {}
        self.written_wall: dict[int, float] = {}
        self.stop_flag = threading.Event()

    def run(self) -> None:
        start = time.perf_counter()
        for k in range(self.count):
            if self.stop_flag.is_set():
                return
            self.imu.write_tick(tick_angle(k), 0.0)
            self.written[k % ID_SPAN] = time.perf_counter()
            self.written_wall[k % ID_SPAN] = time.time()
            delay = start + (k + 1) / self.rate - time.perf_counter()
            if delay > 0:
                self.stop_flag.wait(delay)


def percentile(sorted_values: list[float], q: float) -> float:
    if not sorted_values:
        return math.nan
    i = min(len(sorted_values) - 1, max(0, math.ceil(q / 100 * len(sorted_values)) - 1))
    return sorted_values[i]


async def measure(args: argparse.Namespace) -> int:
    with tempfile.TemporaryDirectory(prefix="bench-swing-") as tmp:
        users = [i.username for i in identities()]
        passwords, files = make_passwords(tmp, users) if args.secure else ({}, {})
        secure = {"users": passwords, "acl": render_acl(identities()), "tls": True}
        with Broker(args.broker, **(secure if args.secure else {})) as broker, PtyImu() as imu:
            nice = ["nice", "-n", str(args.nice)] if args.nice else []
            if args.fifo:
                nice = ["chrt", "--fifo", str(args.fifo), *nice]
            argv = [*nice, *console_command("swing-sensor"), "run", "--port", imu.device]
            argv += ["--broker", broker.url, "--log-level", "WARNING"]
            subscriber = broker.address()
            if args.secure:
                argv += ["--ca-file", str(broker.ca_file), "--username", SENSOR_USER]
                argv += ["--password-file", str(files[SENSOR_USER])]
                subscriber = broker.address(GROUNDSTATION_USER, passwords[GROUNDSTATION_USER])
            with ChildProcess("swing-sensor", argv) as service:
                # nice and chrt exec the service: the child's pid is the service's.
                code = await _measure(args, broker, subscriber, imu, service)
                if code:
                    print(service.tail(), file=sys.stderr)
                return code


async def _measure(
    args, broker: Broker, subscriber: BrokerAddress, imu: PtyImu, proc: ChildProcess
) -> int:
    pid = proc.pid
    assert pid is not None
    count = int(args.duration * args.rate)
    received: dict[int, float] = {}
    legs: dict[int, tuple[float, float]] = {}  # sample's read time, receive time (epoch)
    duplicates = 0
    last_status = None
    receiver = SampleReceiver()
    judge_us: list[float] = []  # what validating one sample costs the subscriber
    async with aiomqtt.Client(**subscriber.client_options()) as client:
        await client.subscribe(SAMPLE_TOPIC)
        await client.subscribe(STATUS_TOPIC, qos=1)
        # Ready when the service reports an open serial port.
        deadline = time.monotonic() + 15
        async for message in client.messages:
            if message.topic.matches(STATUS_TOPIC):
                got = receiver.receive(STATUS_TOPIC, message.payload, time.monotonic())
                status = got.status
                if status is not None and status.state == "online" and status.serial_connected:
                    break
            if time.monotonic() > deadline:
                print("service did not come up", file=sys.stderr)
                return 1
        writer = Writer(imu, args.rate, count)
        cpu0, wall0 = cpu_seconds(pid), time.monotonic()
        writer.start()
        end_wait = None
        while True:
            timeout = 0.5
            try:
                message = await asyncio.wait_for(anext(aiter(client.messages)), timeout)
            except TimeoutError:
                message = None
            now = time.perf_counter()
            now_wall = time.time()
            if message is not None:
                topic = str(message.topic)
                j0 = time.perf_counter()
                got = receiver.receive(topic, message.payload, time.monotonic())
                if got.kind == "sample":
                    judge_us.append((time.perf_counter() - j0) * 1e6)
                if got.kind == "status":
                    last_status = got.status
                elif got.kind == "sample" and got.sample is not None:
                    sample = got.sample
                    k = tick_id(sample.swing_angle)
                    if k in received:
                        duplicates += 1
                    else:
                        received[k] = now
                        legs[k] = (sample.t, now_wall)
            if not writer.is_alive():
                if end_wait is None:
                    end_wait = time.monotonic()
                    cpu1, wall1 = cpu_seconds(pid), time.monotonic()
                # Stragglers: wait up to 1 s after the last write.
                if len(received) >= count or time.monotonic() - end_wait > 1.0:
                    break
        writer.join()
    latencies = sorted(
        (received[k] - t_w) * 1000.0 for k, t_w in writer.written.items() if k in received
    )
    lost = len(writer.written) - len(latencies)
    if args.verbose:
        slow = [
            (k, (received[k] - t_w) * 1000.0)
            for k, t_w in sorted(writer.written.items())
            if k in received and (received[k] - t_w) * 1000.0 > 3.0
        ]
        print("  ticks over 3 ms (id, ms):", " ".join(f"{k}:{ms:.1f}" for k, ms in slow))
    cpu, user, system = ((b - a) / (wall1 - wall0) * 100.0 for a, b in zip(cpu0, cpu1, strict=True))
    print(
        f"swing sensor bench: {broker.kind} on {broker.url}"
        f"{' (TLS, users, ACL)' if args.secure else ''}, {args.rate:g} Hz, {args.duration:g} s,"
        f" nice {args.nice}, fifo {args.fifo or 'no'},"
        f" load average {os.getloadavg()[0]:.2f} ({os.cpu_count()} CPUs)"
    )
    print(f"  ticks written      {len(writer.written)}")
    print(f"  samples received   {len(received)} (duplicates {duplicates})")
    print(f"  loss               {lost} ({lost / max(1, len(writer.written)) * 100:.3f} %)  goal 0")
    print(
        "  latency ms         "
        f"p50 {percentile(latencies, 50):.3f}  p90 {percentile(latencies, 90):.3f}  "
        f"p99 {percentile(latencies, 99):.3f}  max {latencies[-1] if latencies else math.nan:.3f}  "
        f"mean {statistics.fmean(latencies) if latencies else math.nan:.3f}  goal p99 <= 3"
    )
    # The sample's own timestamp (when the service read the bytes) splits the path.
    serial_leg = sorted((legs[k][0] - writer.written_wall[k]) * 1e3 for k in legs)
    mqtt_leg = sorted((legs[k][1] - legs[k][0]) * 1e3 for k in legs)
    print(
        f"  of which ms        write->read p50 {percentile(serial_leg, 50):.3f} "
        f"p99 {percentile(serial_leg, 99):.3f}; read->received p50 {percentile(mqtt_leg, 50):.3f} "
        f"p99 {percentile(mqtt_leg, 99):.3f}"
    )
    print(
        f"  service CPU        {cpu:.2f} % of one core (schedstat; ticks: user {user:.1f},"
        f" system {system:.1f})"
        "  goal <= 5"
    )
    judge_us.sort()
    counts = receiver.counts()
    rejected = {k: v for k, v in counts.items() if k.startswith("rejected_")}
    print(
        f"  validation         {counts['accepted']} accepted, rejected {rejected or 0}, "
        f"stale {counts['stale']}, unsettled {counts['unsettled']}; "
        f"cost p50 {percentile(judge_us, 50):.1f} us p99 {percentile(judge_us, 99):.1f} us"
    )
    print(f"  pty bytes dropped  {imu.dropped}")
    if last_status is not None:
        c = last_status.counters
        print(
            "  service counters   "
            + ", ".join(f"{k}={c[k]}" for k in ("frames", "checksum_failures", "samples_unsent"))
        )
    # A real sensor's stream must pass the receiver's checks untouched.
    ok = lost == 0 and percentile(latencies, 99) <= 3.0 and cpu <= 5.0 and not rejected
    print(f"  verdict            {'all goals met' if ok else 'GOAL MISSED'}")
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=30.0, help="seconds of streaming")
    parser.add_argument("--rate", type=float, default=100.0, help="IMU rate, Hz")
    parser.add_argument("--broker", default="mosquitto", choices=["auto", "mosquitto", "amqtt"])
    parser.add_argument(
        "--nice", type=int, default=0, help="run the service at this niceness (the unit uses -5)"
    )
    parser.add_argument(
        "--fifo",
        type=int,
        default=0,
        help="run the service SCHED_FIFO at this priority (root; see the systemd unit)",
    )
    parser.add_argument("--verbose", action="store_true", help="list the ticks over 3 ms")
    parser.add_argument(
        "--secure", action="store_true", help="TLS, users and the ACL, as deployed (mosquitto)"
    )
    args = parser.parse_args()
    return asyncio.run(measure(args))


if __name__ == "__main__":
    sys.exit(main())
