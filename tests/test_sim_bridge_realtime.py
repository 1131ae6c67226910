"""The emulator process: real-time pacing, IMU pty, truth channel, clean shutdown, bad config."""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time

import pytest
import serial
from support.emulator import EmulatorProcess

from groundstation.missions import load_mission
from sim_bridge.bridge import Bridge
from sim_bridge.config import EmulatorConfig
from sim_bridge.physics.world import World
from sim_bridge.truth import decode_truth
from swing_sensor.witmotion import FrameParser, FrameType

pytestmark = pytest.mark.timeout(90)


@pytest.mark.parametrize("factor", [1.0, 2.0])
def test_paced_against_the_clock(factor: float) -> None:
    # The compiled kernel loads (or compiles) on a process's first steps: not pacing's time.
    World().advance(0.002)
    world = World()
    world.reset(((-0.68, 0.0, 2.0), (0.68, 0.0, 2.0)))
    cfg = EmulatorConfig.from_dict({"imu": {"enabled": False}, "truth": {"enabled": False}})
    cfg = cfg.with_overrides(gcs_ports=(9, 9))  # discard port: nobody listens
    with Bridge(world, cfg, on_ground=False, realtime_factor=factor) as bridge:
        t0 = time.monotonic()
        stats = bridge.run(duration=1.0)
        wall = time.monotonic() - t0
    assert stats.steps == 1000 and world.t == pytest.approx(1.0)
    # Deadline pacing: never early; late only by what a busy machine steals.
    assert 1.0 / factor - 0.005 <= wall <= 1.0 / factor + 0.5, wall
    assert stats.sim_s == pytest.approx(1.0)


def test_process_serves_imu_and_truth_and_stops_cleanly(tmp_path) -> None:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.5)
    link = str(tmp_path / "imu")
    try:
        with EmulatorProcess(
            "indoor", ["--hover", "--imu-pty", link], truth_port=rx.getsockname()[1]
        ) as emu:
            assert emu.imu_pty.startswith("/dev/pts/")
            assert os.path.realpath(link) == emu.imu_pty
            parser = FrameParser()
            angles, truths = [], []
            with serial.Serial(link, 115200, timeout=0.05) as port:
                port.reset_input_buffer()
                t0 = time.monotonic()
                while time.monotonic() - t0 < 2.0:
                    for f in parser.feed(port.read(port.in_waiting or 1)):
                        if f.type == FrameType.ANGLE:
                            angles.append(f.payload.pitch)
                    for _ in range(10):
                        try:
                            truths.append(decode_truth(rx.recv(65535)))
                        except (BlockingIOError, TimeoutError):
                            break
                    rx.setblocking(False)
            os.kill(emu.pid, signal.SIGTERM)
            stats = emu.stop()
        assert emu.returncode == 0
        assert not os.path.lexists(link)
        # 100 Hz each over 2 s, give or take the window's edges and a busy machine.
        assert 150 <= len(angles) <= 215, len(angles)
        assert 150 <= len(truths) <= 215, len(truths)
        assert parser.counters.checksum_failures == 0
        rates = [b["t"] - a["t"] for a, b in zip(truths, truths[1:], strict=False)]
        assert sum(rates) / len(rates) == pytest.approx(0.01, abs=0.001)
        # The IMU's pitch is the true swing angle (0.1 deg noise by default).
        theta = truths[-1]["swing_angle"]
        assert abs(angles[-1] - theta) < math.radians(1.0)
        assert stats["imu"]["bytes_written"] > 0 and stats["truth"]["sent"] > 0
    finally:
        rx.close()


def test_bad_emulator_table_is_named(tmp_path) -> None:
    text = load_mission("indoor").source_text + "\n[emulator.imu]\nnoise_dgr = 0.2\n"
    path = tmp_path / "bad.toml"
    path.write_text(text)
    r = subprocess.run(
        [sys.executable, "-m", "sim_bridge", "run", str(path), "--duration", "0.1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert "emulator.imu.noise_dgr" in r.stderr and "unknown key" in r.stderr
    r = subprocess.run(
        [sys.executable, "-m", "sim_bridge", "run", "no-such-mission"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "no-such-mission" in r.stderr


def test_a_failing_handler_does_not_stop_the_loop() -> None:
    from pymavlink.dialects.v20 import common as mavlink

    world = World()
    world.reset(((-0.68, 0.0, 2.0), (0.68, 0.0, 2.0)))
    cfg = EmulatorConfig.from_dict({"imu": {"enabled": False}, "truth": {"enabled": False}})
    cfg = cfg.with_overrides(gcs_ports=(9, 9))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        with Bridge(world, cfg, on_ground=False) as bridge:

            def boom(msg, t):
                raise RuntimeError("boom")

            bridge.autopilots[0].handle = boom
            enc = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
            frame = enc.param_request_read_encode(1, 1, b"MPC_Z_P", -1).pack(enc)
            tx.sendto(frame, bridge.links[0].local_address)  # queued until the loop runs
            warnings: list[str] = []
            stats = bridge.run(duration=0.3, report=warnings.append)
        assert stats.steps == 300
        assert bridge.handler_errors == 1
        assert "PARAM_REQUEST_READ" in warnings[0] and "boom" in warnings[0]
    finally:
        tx.close()


def _sink() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def _drain(sock: socket.socket, parser) -> list:
    out = []
    while True:
        try:
            data = sock.recv(65535)
        except BlockingIOError:
            return out
        out.extend(parser.parse_buffer(data) or [])


def test_sleeps_between_events_and_samples_at_their_own_sim_time() -> None:
    from pymavlink.dialects.v20 import common as mavlink

    world = World()
    world.reset(((-0.68, 0.0, 2.0), (0.68, 0.0, 2.0)))
    sinks = [_sink(), _sink()]
    cfg = EmulatorConfig.from_dict({"imu": {"enabled": False}, "truth": {"enabled": False}})
    cfg = cfg.with_overrides(gcs_ports=tuple(s.getsockname()[1] for s in sinks))
    try:
        with Bridge(world, cfg, on_ground=False) as bridge:
            stats = bridge.run(duration=1.0)
        parser = mavlink.MAVLink(None)
        msgs = [m for s in sinks for m in _drain(s, parser)]
    finally:
        for s in sinks:
            s.close()
    assert stats.steps == 1000
    # Woken per event (100 Hz telemetry, 5-step lag bound), not per 1 ms step.
    assert stats.wakes <= 450, stats.wakes
    assert stats.socket_wakes == 0
    # Each sample carries the sim time of its own step, 10 ms apart, though sent in bursts.
    for sysid in (1, 2):
        stamps = [
            m.time_boot_ms
            for m in msgs
            if m.get_type() == "ATTITUDE_QUATERNION" and m.get_srcSystem() == sysid
        ]
        assert 95 <= len(stamps) <= 101, len(stamps)
        assert {b - a for a, b in zip(stamps, stamps[1:], strict=False)} == {10}


def test_a_setpoint_is_flown_by_the_step_right_after_its_arrival() -> None:
    import threading

    from pymavlink.dialects.v20 import common as mavlink

    world = World()
    world.reset(((-0.68, 0.0, 2.0), (0.68, 0.0, 2.0)))
    sinks = [_sink(), _sink()]
    cfg = EmulatorConfig.from_dict({"imu": {"enabled": False}, "truth": {"enabled": False}})
    cfg = cfg.with_overrides(gcs_ports=tuple(s.getsockname()[1] for s in sinks))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    enc = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
    stop = threading.Event()
    try:
        with Bridge(world, cfg, on_ground=False) as bridge:
            target = bridge.links[0].local_address

            def gcs() -> None:
                # 100 Hz attitude setpoints, then OFFBOARD, on a deadline schedule, until the
                # bridge's run ends (bounded): a stream that ended before the run would let the
                # offboard-loss failsafe fire on a machine where the emulator lags behind.
                t0, k = time.monotonic(), 0
                while not stop.is_set() and k < 1000:
                    sp = enc.set_attitude_target_encode(0, 1, 1, 7, [1.0, 0, 0, 0], 0, 0, 0, 0.5)
                    tx.sendto(sp.pack(enc), target)
                    if k == 5:
                        cmd = enc.command_long_encode(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)
                        tx.sendto(cmd.pack(enc), target)
                    k += 1
                    stop.wait(max(0.0, t0 + k * 0.01 - time.monotonic()))

            sender = threading.Thread(target=gcs, daemon=True)
            sender.start()
            stats = bridge.run(duration=1.5)
            stop.set()
            sender.join(5.0)
            mode = bridge.autopilots[0].mode.name
    finally:
        tx.close()
        for s in sinks:
            s.close()
    assert mode == "OFFBOARD"
    flown = bridge.autopilots[0].counters.setpoints_accepted
    assert flown >= 100
    # Every setpoint received in OFFBOARD was timed to the step that flew it...
    assert len(stats.setpoint_latency_ns) >= flown - 10
    # ...which ran at once (a wake-up and a short burst, not the next 10 ms event),
    # at most _LEAD_STEPS ahead of the clock.
    lat_ms = sorted(x / 1e6 for x in stats.setpoint_latency_ns)
    assert lat_ms[len(lat_ms) // 2] < 3.0, lat_ms[len(lat_ms) // 2]
    assert stats.max_lead_s <= 2 * world.dt + 1e-4, stats.max_lead_s
    assert stats.steps == 1500


def test_a_machine_too_slow_for_the_factor_resyncs_instead_of_bursting_forever() -> None:
    world = World()
    world.reset(((-0.68, 0.0, 2.0), (0.68, 0.0, 2.0)))
    sinks = [_sink(), _sink()]
    cfg = EmulatorConfig.from_dict({"imu": {"enabled": False}, "truth": {"enabled": False}})
    cfg = cfg.with_overrides(gcs_ports=tuple(s.getsockname()[1] for s in sinks))
    try:
        # 100 sim s per wall s: 100k steps/s, far more than this Python world can do.
        with Bridge(world, cfg, on_ground=False, realtime_factor=100.0) as bridge:
            stats = bridge.run(duration=3.0)
    finally:
        for s in sinks:
            s.close()
    assert stats.steps == 3000
    assert stats.resyncs >= 1 and stats.overruns >= stats.resyncs
    # Each resync drops the backlog: never more than the 50 ms threshold (plus a step) behind.
    assert stats.max_lag_s < 0.05 + 0.01, stats.max_lag_s


def test_event_free_steps_in_one_kernel_call_keep_every_sample_on_its_own_step() -> None:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    world = World()
    world.reset(((-0.68, 0.0, 2.0), (0.68, 0.0, 2.0)))
    cfg = EmulatorConfig.from_dict(
        {"imu": {"enabled": False}, "truth": {"port": rx.getsockname()[1], "rate_hz": 100.0}}
    )
    cfg = cfg.with_overrides(gcs_ports=(9, 9))
    try:
        with Bridge(world, cfg, on_ground=False, realtime_factor=2.0) as bridge:
            stats = bridge.run(duration=0.5)
        times = []
        while True:
            try:
                times.append(decode_truth(rx.recv(65536))["t"])
            except BlockingIOError:
                break
    finally:
        rx.close()
    assert stats.steps == 500 and world.t == pytest.approx(0.5)
    # Truth after every 10th step, at its own sim time, none lost to the batching (the
    # first one goes out after the first step, as it always did).
    assert times[0] == pytest.approx(0.001) and len(times) >= 49
    ks = [t * 100 for t in times[1:]]
    assert all(abs(k - round(k)) < 1e-6 for k in ks), times[:5]
    assert [round(k) for k in ks] == list(range(1, len(ks) + 1))
