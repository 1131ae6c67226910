"""The recorder in its own process: every record arrives, exits close the log, deaths are seen.

The writer process is real (``python -m groundstation.flightlog.recorder_process``);
a "ground station" that gets SIGKILLed is a real process too. Waits are for
explicit progress lines or process exits, each with a deadline.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from groundstation.flight.config import PolicyAction, PolicyConfig
from groundstation.flightlog import schema as logschema
from groundstation.flightlog.errors import UnknownTopicError
from groundstation.flightlog.provenance import Provenance
from groundstation.flightlog.reader import read_log
from groundstation.flightlog.recorder_process import RecorderProcess


def _provenance() -> Provenance:
    return Provenance("proc", "pid", None, None, None, 100.0, {})


def _tick(rec: RecorderProcess, k: int) -> None:
    pos = np.array([0.01 * k, 0.0, 1.5])
    rec.record(
        logschema.CONTROL_INPUT_TOPIC,
        None,
        {
            "t": k * 0.01,
            "tick": k,
            "xi1": pos,
            "xi2": pos,
            "v1": np.zeros(3),
            "v2": np.zeros(3),
            "swing_angle": np.float64(0.001 * k),
            "swing_rate": 0.0,
        },
    )
    rec.record(logschema.CONTROL_TIMING_TOPIC, None, {"tick": k, "missed_deadlines": np.int64(0)})


def test_every_record_reaches_the_log_in_order_and_close_ends_it(tmp_path):
    with RecorderProcess(tmp_path / "a.mcap", provenance=_provenance()) as rec:
        assert rec.path == tmp_path / "a.mcap"
        for k in range(500):
            _tick(rec, k)
            if k % 7 == 0:
                rec.pump()
        rec.event("phase", phase="transport")
    assert rec.error is None and rec.dropped == 0
    log = read_log(tmp_path / "a.mcap")
    assert log.complete
    ticks = [m["tick"] for m in log.topic(logschema.CONTROL_INPUT_TOPIC).messages]
    assert ticks == list(range(500))
    first = log.topic(logschema.CONTROL_INPUT_TOPIC).messages[3]
    assert first["xi1"] == [0.03, 0.0, 1.5] and first["swing_angle"] == pytest.approx(0.003)
    assert log.metadata[logschema.END_METADATA_NAME]["reason"] == "normal"
    assert rec.remote["messages"] == 1001


def test_an_aborted_flight_closes_the_log_with_the_reason(tmp_path):
    with (
        pytest.raises(RuntimeError),
        RecorderProcess(log_dir=tmp_path, provenance=_provenance()) as rec,
    ):
        _tick(rec, 0)
        raise RuntimeError("boom")
    log = read_log(rec.path)
    assert log.complete
    assert "boom" in log.metadata[logschema.END_METADATA_NAME]["reason"]
    assert len(log.topic(logschema.CONTROL_TIMING_TOPIC).messages) == 1


def test_unknown_topic_raises_in_the_caller(tmp_path):
    rec = RecorderProcess(tmp_path / "u.mcap", provenance=_provenance()).open()
    try:
        with pytest.raises(UnknownTopicError):
            rec.record("/nope", None, {})
    finally:
        rec.close()


def test_a_dead_recorder_is_reported_and_later_records_are_counted(tmp_path, capsys):
    rec = RecorderProcess(tmp_path / "d.mcap", provenance=_provenance()).open()
    assert rec.pid is not None
    os.kill(rec.pid, signal.SIGKILL)
    deadline = time.monotonic() + 10.0
    while rec.error is None and time.monotonic() < deadline:
        _tick(rec, 1)
        rec.pump()
        time.sleep(0.01)
    assert rec.error is not None and "died" in str(rec.error)
    before = rec.dropped
    _tick(rec, 2)
    assert rec.dropped == before + 2
    rec.close()
    assert "flight log" in capsys.readouterr().err


GROUND_STATION = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from groundstation.flightlog.provenance import Provenance
    from groundstation.flightlog.recorder_process import RecorderProcess

    rec = RecorderProcess(sys.argv[1], provenance=Provenance("k", "pid", None, None, None,
                          100.0, {})).open()
    k = 0
    while True:
        rec.record("/control/timing", None, {"tick": k})
        k += 1
        if k % 10 == 0:
            rec.pump()
            print(f"sent {k}", flush=True)
        time.sleep(0.001)
    """
)


def test_a_killed_ground_station_leaves_a_complete_log(tmp_path):
    path = tmp_path / "k.mcap"
    gs = subprocess.Popen(
        [sys.executable, "-c", GROUND_STATION, str(path)],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        sent = 0
        assert gs.stdout is not None
        deadline = time.monotonic() + 30.0
        while sent < 300 and time.monotonic() < deadline:
            line = gs.stdout.readline()
            if line.startswith("sent "):
                sent = int(line.split()[1])
        assert sent >= 300
        gs.kill()
        gs.wait(10.0)
    finally:
        if gs.poll() is None:
            gs.kill()
    # The recorder sees the end of its channel and closes the file: wait for its end record.
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        log = read_log(path)
        if log.complete:
            break
        time.sleep(0.05)
    assert log.complete, log.note
    ticks = [m["tick"] for m in log.topic(logschema.CONTROL_TIMING_TOPIC).messages]
    assert ticks[:sent] == list(range(sent))
    assert "ground station gone" in log.metadata[logschema.END_METADATA_NAME]["reason"]


def test_log_lost_policy_is_a_mission_setting():
    assert PolicyConfig().log_lost is PolicyAction.CONTINUE
    assert PolicyConfig(log_lost="abort").log_lost is PolicyAction.ABORT


def test_the_runner_turns_a_lost_log_into_the_policy_verdict(tmp_path):
    from groundstation.flight.config import FlightConfig
    from groundstation.flight.runner import MissionRunner
    from groundstation.missions import load_mission

    m = load_mission("indoor")
    config = FlightConfig.from_raw(
        {**m.raw, "policy": {**m.raw.get("policy", {}), "log_lost": "abort"}}, m.source
    )
    runner = MissionRunner(m, "pid", config=config, log_dir=None, view=False)

    class Monitor:
        def decision(self, now):
            return None

    class Sink:
        error: BaseException | None = None

    class Log:
        sink = Sink()

    verdict = runner._link_or_log(Monitor(), Log())  # type: ignore[arg-type]
    assert verdict(0.0) is None
    Log.sink.error = RuntimeError("recorder died")
    kind, reason = verdict(0.0)
    assert kind is PolicyAction.ABORT and "flight log lost" in reason


def test_recorder_module_runs_as_a_script():
    # The recorder's entry point refuses a stream that does not start with an open frame.
    out = subprocess.run(
        [sys.executable, "-m", "groundstation.flightlog.recorder_process"],
        input=b"",
        capture_output=True,
        timeout=60,
        cwd=Path(__file__).parent,
    )
    assert out.returncode == 2
