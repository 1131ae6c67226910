"""The flight log survives its writer: SIGKILL loses at most ~1 s, SIGTERM and atexit close it.

Each test runs a real writer process that records the expected channel mix at
100 Hz (as the control loop does) and reports progress on stdout; the test
waits for that progress with a deadline, then stops the process.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from groundstation.flightlog import schema as logschema
from groundstation.flightlog.reader import read_log

WRITER = textwrap.dedent(
    """
    import signal, sys, time
    import numpy as np
    from groundstation.flightlog.recorder import FlightRecorder

    path, mode = sys.argv[1], sys.argv[2]
    rec = FlightRecorder(path, mission="crash", controller="pid").open()
    if mode == "term":
        # What the flight app does on SIGTERM: close the log from the handler, then exit.
        def on_term(signum, frame):
            rec.request_close("signal")
            sys.exit(143)
        signal.signal(signal.SIGTERM, on_term)
    rec.event("phase", phase="transport")
    print("open", flush=True)
    period = 0.01
    t_next = time.monotonic()
    k = 0
    while True:
        now = rec.now_ns()
        pos = np.array([0.01 * k, 0.0, 1.5])
        for i in (1, 2):
            rec.record(f"/vehicle{i}/telemetry", now,
                       {"vehicle": i, "position": pos, "velocity": np.zeros(3)})
        rec.record("/swing/sample", now, {"swing_angle": 0.001 * k, "seq": k})
        rec.record("/control/input", now, {"t": k * period, "xi1": pos, "xi2": pos, "v1": [0, 0, 0],
                   "v2": [0, 0, 0], "swing_angle": 0.0, "swing_rate": 0.0})
        rec.record("/control/output", now, {"t": k * period, "controller": "pid",
                   "thrust_vectors": np.zeros(6), "setpoints": []})
        rec.record("/control/timing", now, {"tick": k, "period_s": period, "missed_deadlines": 0})
        rec.record("/truth", now, {"xi1": pos, "xi2": pos, "swing_angle": 0.0})
        k += 1
        if k % 50 == 0:
            print(f"written {k} {now}", flush=True)
        if mode == "atexit" and k == 120:
            break  # leave without closing: the atexit hook must finish the file
        t_next += period
        time.sleep(max(0.0, t_next - time.monotonic()))
    """
)

# What the writer below writes (every periodic channel but the link health of real links).
PERIODIC = [
    t
    for t in logschema.TOPICS
    if t not in (logschema.MISSION_EVENT_TOPIC, logschema.LINK_HEALTH_TOPIC)
]


@pytest.fixture
def writer(tmp_path: Path) -> Iterator:
    """Start writer processes; every one is killed and reaped at teardown."""
    procs: list[subprocess.Popen] = []
    script = tmp_path / "writer.py"
    script.write_text(WRITER)

    def start(mode: str) -> tuple[subprocess.Popen, Path]:
        log = tmp_path / f"{mode}.mcap"
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        proc = subprocess.Popen(
            [sys.executable, str(script), str(log), mode],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        procs.append(proc)
        return proc, log

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        for stream in (proc.stdout, proc.stderr):
            if stream:
                stream.close()


def _wait_for_ticks(proc: subprocess.Popen, ticks: int, timeout_s: float = 60.0) -> int:
    """Read progress lines until ``ticks`` were written; returns the log time of that line."""
    deadline = time.monotonic() + timeout_s
    assert proc.stdout is not None
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            err = proc.stderr.read() if proc.stderr else ""
            raise AssertionError(f"writer exited early (rc={proc.poll()}): {err}")
        parts = line.split()
        if parts[0] == "written" and int(parts[1]) >= ticks:
            return int(parts[2])
    raise AssertionError(f"writer did not reach {ticks} ticks within {timeout_s} s")


def test_sigkill_loses_at_most_about_one_second(writer):
    proc, path = writer("kill")
    _wait_for_ticks(proc, 300)  # 3 s of 100 Hz writing
    t_kill = time.time_ns()
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    log = read_log(path)
    assert not log.complete
    assert log.note is not None and log.note.startswith("log truncated after t=")
    lost_s = (t_kill - log.end_ns) * 1e-9
    # Flush every 1.0 s; 0.5 s of slack for a busy machine (scheduling, the kill itself).
    assert 0.0 <= lost_s <= 1.5, f"lost {lost_s:.2f} s of data"
    assert log.info["controller"] == "pid"  # metadata is written before any data
    counts = {t: len(log.topic(t)) for t in PERIODIC}
    assert min(counts.values()) >= 150, counts  # at least 2 of the 3 s
    for topic in PERIODIC:
        seq = log.topic(topic).sequence
        # A prefix of what was written: no holes, same count on every channel.
        np.testing.assert_array_equal(seq, np.arange(1, len(seq) + 1))
        assert len(seq) == counts["/swing/sample"]


def test_sigterm_handler_closes_the_log_completely(writer):
    proc, path = writer("term")
    _wait_for_ticks(proc, 100)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=20) == 143
    log = read_log(path)
    assert log.complete and log.note is None
    assert log.metadata[logschema.END_METADATA_NAME]["reason"] == "signal"
    assert len(log.topic("/swing/sample")) >= 100


def test_unclosed_recorder_is_finished_at_exit(writer):
    proc, path = writer("atexit")
    assert proc.wait(timeout=60) == 0, proc.stderr.read() if proc.stderr else ""
    log = read_log(path)
    assert log.complete
    assert log.metadata[logschema.END_METADATA_NAME]["reason"] == "atexit"
    assert all(len(log.topic(t)) == 120 for t in PERIODIC)
