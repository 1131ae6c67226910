"""Acceptance: MAVProxy connects to an emulated vehicle as a user would and shows mode and arming.

The emulator starts on the ground (disarmed, AUTO.LOITER). MAVProxy listens
on vehicle 1's ground-station port and forwards to a second port, where a
pymavlink client arms the vehicle *through* MAVProxy; MAVProxy's console
must then show the mode and the arming.
"""

from __future__ import annotations

import os
import queue
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from support.emulator import EmulatorProcess

from twinlift.procs import free_udp_ports

pytestmark = pytest.mark.timeout(90)


def _mavproxy() -> str:
    exe = Path(sys.executable).with_name("mavproxy.py")
    found = str(exe) if exe.exists() else shutil.which("mavproxy.py")
    if not found:
        pytest.fail("mavproxy.py not installed (PyPI MAVProxy is a test dependency)")
    return found


class Console:
    """MAVProxy's stdout, line by line, with deadline waits."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.lines: list[str] = []
        self._q: queue.Queue[str | None] = queue.Queue()
        self._t = threading.Thread(target=self._pump, args=(proc,), daemon=True)
        self._t.start()

    def _pump(self, proc: subprocess.Popen[str]) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            self._q.put(line.rstrip("\n"))
        self._q.put(None)

    def wait_for(self, text: str, timeout: float) -> str:
        for seen in self.lines:
            if text in seen:
                return seen
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            try:
                line = self._q.get(timeout=left)
            except queue.Empty:
                break
            if line is None:
                break
            self.lines.append(line)
            if text in line:
                return line
        raise AssertionError(f"MAVProxy never printed {text!r}; output: {self.lines[-20:]}")


@pytest.fixture
def mavproxy(tmp_path):
    with EmulatorProcess("indoor", ["--ground", "--no-imu"]) as emu:
        (out_port,) = free_udp_ports(1)
        proc = subprocess.Popen(
            [
                _mavproxy(),
                f"--master=udpin:127.0.0.1:{emu.gcs_ports[0]}",
                f"--out=udpout:127.0.0.1:{out_port}",
                "--daemon",
                "--non-interactive",
                "--default-modules=",
                f"--state-basedir={tmp_path}",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            text=True,
            cwd=tmp_path,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
        )
        try:
            yield emu, Console(proc), out_port
        finally:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
            if proc.stdout is not None:
                proc.stdout.close()


def test_mavproxy_shows_mode_and_arming(mavproxy) -> None:
    emu, console, out_port = mavproxy
    console.wait_for("online system 1", 20.0)
    console.wait_for("Mode LOITER", 10.0)  # PX4's AUTO.LOITER, decoded by MAVProxy
    assert not any(line.strip() == "ARMED" for line in console.lines)
    client = mavutil.mavlink_connection(f"udpin:127.0.0.1:{out_port}", source_system=245)
    try:
        assert client.wait_heartbeat(timeout=10) is not None  # forwarded by MAVProxy
        # Arm through MAVProxy; retried like a GCS would until the vehicle says ARMED.
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            client.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            ack = client.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.0)
            if ack is not None and ack.command == 400:
                assert ack.result == 0
                break
        console.wait_for("ARMED", 5.0)
    finally:
        client.close()
    stats = emu.stop()
    assert stats["vehicles"][0]["armed"] is True
