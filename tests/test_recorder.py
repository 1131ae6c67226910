"""Flight recorder and log reader: round trip, schemas, validation, names, truncation, bad files."""

from __future__ import annotations

import json
import math
import re
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from groundstation.flightlog import scene
from groundstation.flightlog import schema as logschema
from groundstation.flightlog.encoding import validate_message
from groundstation.flightlog.errors import (
    LogReadError,
    MessageValidationError,
    NotMcapError,
    RecorderError,
    UnknownTopicError,
)
from groundstation.flightlog.reader import channel_rates, check_channel_rates, read_log
from groundstation.flightlog.recorder import FlightRecorder, default_log_path

RNG = np.random.default_rng(5)


def _vec(n: int) -> np.ndarray:
    return RNG.normal(size=n)


def example_messages() -> dict[str, dict]:
    """One valid message per channel, with the types the flight app hands over."""
    q = np.array([1.0, 0.0, 0.0, 0.0])
    setpoints = [
        {
            "vehicle": i,
            "q_enu_flu": q,
            "q_ned_frd": np.array([0.0, 0.7071, 0.7071, 0.0]),
            "thrust_normalised": np.float64(0.52),
            "collective_thrust_n": 20.1,
            "tilt_saturated": np.bool_(False),
            "thrust_saturated": False,
        }
        for i in (1, 2)
    ]
    return {
        "/vehicle1/telemetry": {
            "vehicle": 1,
            "position": _vec(3),
            "velocity": _vec(3),
            "attitude": q,
            "armed": True,
            "flight_mode": "OFFBOARD",
        },
        "/vehicle2/telemetry": {"vehicle": 2, "position": _vec(3), "velocity": _vec(3)},
        "/swing/sample": {"swing_angle": np.float32(0.125), "swing_rate": -0.5, "seq": 17},
        "/control/input": {
            "t": 1.25,
            "tick": np.int64(125),
            "phase": "transport",
            "xi1": _vec(3),
            "xi2": _vec(3),
            "v1": _vec(3),
            "v2": _vec(3),
            "swing_angle": 0.1,
            "swing_rate": float("nan"),  # no rate yet: must become null
            "xi1_d": None,
            "xi2_d": [1.0, 2.0, 3.0],
        },
        "/control/output": {
            "t": 1.25,
            "controller": "adaptive",
            "thrust_vectors": _vec(6),
            "error": _vec(6),
            "G_t": _vec(6),
            "Phi_hat": _vec(6),
            "omega_hat": RNG.normal(size=(6, 2)),
            "setpoints": setpoints,
            "saturated": False,
            "internals": {"energy": 3.5},
        },
        "/control/timing": {
            "tick": 125,
            "period_s": 0.01,
            "lateness_s": 1e-4,
            "latency_s": 6e-4,
            "input_ages": {"telemetry1": 0.004, "telemetry2": 0.006, "swing": math.inf},
            "missed_deadlines": 0,
            "stale_inputs": {"telemetry": 0, "swing": 3},
        },
        "/mission/event": {
            "event": "phase",
            "phase": "transport",
            "target_xi1": [1.0, -0.7, 1.8],
            "target_xi2": [1.4, 0.6, 1.8],
        },
        "/link/health": {
            "signing": "on",
            "vehicles": [{"vehicle": 1, "loss_down": 0.01}, {"vehicle": 2, "loss_down": None}],
            "ground_routers": [{"name": "gs-q1", "alive": True}],
            "degraded": None,
            "swing": {"counts": {"accepted": 10}, "clock_settled": True},
        },
        "/truth": {
            "t_sim_s": 3.0,
            "xi1": _vec(3),
            "xi2": _vec(3),
            "cargo_position": _vec(3),
            "swing_angle": 0.09,
            "cable_tensions": [5.0, 5.5],
        },
    }


def _plain(obj):
    """What the recorder should have written: numpy converted, NaN/inf as null."""
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.generic):
        return _plain(obj.item())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    return obj


def test_every_catalogue_channel_has_an_example():
    assert set(example_messages()) == set(logschema.TOPICS)


def test_schemas_are_valid_jsonschema_and_examples_fit():
    import jsonschema

    for spec in logschema.CATALOGUE:
        cls = jsonschema.validators.validator_for(spec.schema)
        cls.check_schema(spec.schema)
        validate_message(spec, _plain(example_messages()[spec.topic]))


def test_optional_fields_may_be_null_required_ones_may_not():
    spec = logschema.channel("/vehicle1/telemetry")
    early = {"vehicle": 1, "position": [0, 0, 0], "velocity": [0, 0, 0]}
    validate_message(spec, early | {"attitude": None, "flight_mode": None, "armed": None})
    with pytest.raises(MessageValidationError, match="'vehicle'"):
        validate_message(spec, early | {"vehicle": None})
    # A required number may be null: JSON's stand-in for NaN.
    validate_message(logschema.channel("/swing/sample"), {"swing_angle": None})


def test_round_trip_of_every_channel(tmp_path: Path):
    path = tmp_path / "flight.mcap"
    messages = example_messages()
    sent: dict[str, list[tuple[int, dict]]] = {t: [] for t in messages}
    toml = '[mission]\nname = "x"  # verbatim, with a comment\n'
    with FlightRecorder(
        path,
        mission="indoor",
        controller="adaptive",
        mission_toml=toml,
        targets=([1, 2, 3], np.array([4.0, 5.0, 6.0])),
        control_rate_hz=100,
        validate=True,
    ) as rec:
        t0 = rec.now_ns()
        for k in range(3):
            for topic, msg in messages.items():
                t = t0 + k * 10_000_000 + hash(topic) % 1000
                rec.record(topic, t, msg)
                sent[topic].append((t, _plain(msg)))
    log = read_log(path)
    assert log.complete and log.note is None
    assert log.message_count == 3 * len(messages)
    for topic, expected in sent.items():
        tl = log.topic(topic)
        assert tl.log_time_ns.tolist() == [t for t, _ in expected], topic
        assert tl.messages == [m for _, m in expected], topic
        assert tl.sequence.tolist() == [1, 2, 3], topic
        assert tl.schema_name == logschema.channel(topic).schema_name
    info = log.info
    assert info["mission_toml"] == toml
    assert info["controller"] == "adaptive" and info["mission_name"] == "indoor"
    assert json.loads(info["target_xi2"]) == [4.0, 5.0, 6.0]
    assert float(info["control_rate_hz"]) == 100.0
    assert re.fullmatch(r"[0-9a-f]{40}|unknown", info["git_revision"])
    for key in ("version_twinlift", "version_mavsdk", "version_pymavlink", "version_python"):
        assert info[key], key
    assert abs(int(info["start_time_ns"]) - time.time_ns()) < 60e9
    end = log.metadata[logschema.END_METADATA_NAME]
    assert end["reason"] == "normal" and end["dropped"] == "0"
    assert json.loads(end["message_counts"])["/truth"] == 3


def test_file_is_plain_mcap_json_with_jsonschema_for_foxglove(tmp_path: Path):
    path = tmp_path / "f.mcap"
    with FlightRecorder(path, validate=True) as rec:
        for topic, msg in example_messages().items():
            rec.record(topic, None, msg)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        every = {c.topic: c for c in summary.channels.values()}
        # Every TwinLift channel as JSON, and Foxglove's well-known ones beside them (protobuf).
        derived = {t for t, c in every.items() if c.metadata.get("derived") == "true"}
        assert derived == {ch.topic for ch in scene.DERIVED}
        channels = {t: c for t, c in every.items() if t not in derived}
        assert set(channels) == set(logschema.TOPICS)
        for s in summary.schemas.values():
            assert " " not in s.name, s.name
        for ch in channels.values():
            assert ch.message_encoding == "json"
            schema = summary.schemas[ch.schema_id]
            assert schema.encoding == "jsonschema"
            assert json.loads(schema.data)["title"] == schema.name
        truth = channels["/truth"]
        assert truth.metadata["truth"] == "true"
        assert "truth" in summary.schemas[truth.schema_id].name.lower()
        assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)
        for _schema, channel, message in reader.iter_messages():
            if channel.topic not in derived:
                json.loads(message.data)  # strict JSON: no NaN tokens


@pytest.mark.parametrize(
    ("topic", "patch", "field"),
    [
        ("/vehicle1/telemetry", {"position": [1.0, 2.0]}, "position"),
        ("/vehicle1/telemetry", {"velocity": None}, "velocity"),
        ("/vehicle2/telemetry", {"vehicle": "two"}, "vehicle"),
        ("/swing/sample", {"swing_angle": "0.1"}, "swing_angle"),
        ("/control/output", {"thrust_vectors": [0.0] * 5}, "thrust_vectors"),
        ("/control/timing", {"missed_deadlines": -1}, "missed_deadlines"),
        ("/mission/event", {"event": 3}, "event"),
        ("/truth", {"xi2": [0, 0, "z"]}, "xi2[2]"),
    ],
)
def test_wrong_message_is_rejected_naming_the_field(tmp_path, topic, patch, field):
    msg = {**example_messages()[topic], **patch}
    with (
        FlightRecorder(tmp_path / "v.mcap", validate=True) as rec,
        pytest.raises(MessageValidationError) as err,
    ):
        rec.record(topic, None, msg)
    assert err.value.topic == topic and err.value.field == field
    assert topic in str(err.value) and repr(field) in str(err.value)


def test_missing_required_field_and_nested_field_are_named(tmp_path):
    msgs = example_messages()
    telemetry = dict(msgs["/vehicle1/telemetry"])
    del telemetry["position"]
    output = dict(msgs["/control/output"])
    output["setpoints"] = [dict(sp) for sp in output["setpoints"]]
    output["setpoints"][1]["thrust_normalised"] = "high"
    with FlightRecorder(tmp_path / "v.mcap", validate=True) as rec:
        with pytest.raises(MessageValidationError, match="'position' is a required") as e1:
            rec.record("/vehicle1/telemetry", None, telemetry)
        with pytest.raises(MessageValidationError) as e2:
            rec.record("/control/output", None, output)
    assert e1.value.field == "position"
    assert e2.value.field == "setpoints[1].thrust_normalised"


def test_validation_is_off_by_default_and_on_by_environment(tmp_path, monkeypatch):
    bad = {"vehicle": 1, "position": [0.0], "velocity": [0.0, 0.0, 0.0]}
    monkeypatch.delenv("TWINLIFT_LOG_VALIDATE", raising=False)
    with FlightRecorder(tmp_path / "a.mcap") as rec:
        assert not rec.validate
        rec.record("/vehicle1/telemetry", None, bad)  # cheap path: written as is
    assert read_log(tmp_path / "a.mcap").topic("/vehicle1/telemetry").messages == [bad]
    monkeypatch.setenv("TWINLIFT_LOG_VALIDATE", "1")
    with (
        FlightRecorder(tmp_path / "b.mcap") as rec,
        pytest.raises(MessageValidationError, match="position"),
    ):
        rec.record("/vehicle1/telemetry", None, bad)


def test_unknown_topic_and_unencodable_message(tmp_path):
    with FlightRecorder(tmp_path / "u.mcap") as rec:
        with pytest.raises(UnknownTopicError, match="/vehicle3/telemetry"):
            rec.record("/vehicle3/telemetry", None, {})
        with pytest.raises(MessageValidationError, match="cannot encode object"):
            rec.record("/mission/event", None, {"event": "info", "details": {"x": object()}})
        with pytest.raises(MessageValidationError, match="expected a JSON object"):
            rec.record("/mission/event", None, ["event"])  # type: ignore[arg-type]


def test_log_times_are_coerced_or_rejected_in_the_caller(tmp_path):
    path = tmp_path / "times.mcap"
    with FlightRecorder(path) as rec:
        rec.record("/swing/sample", np.int64(5), {"swing_angle": 0.0})
        rec.record("/swing/sample", 7.9, {"swing_angle": 0.0})
        with pytest.raises(RecorderError, match=r"/swing/sample: log time must be >= 0"):
            rec.record("/swing/sample", -1, {"swing_angle": 0.0})
    assert read_log(path).topic("/swing/sample").log_time_ns.tolist() == [5, 7]


def test_record_before_open_and_bad_arguments(tmp_path):
    rec = FlightRecorder(tmp_path / "x.mcap")
    with pytest.raises(RecorderError, match="before open"):
        rec.record("/swing/sample", None, {"swing_angle": 0.0})
    with pytest.raises(RecorderError, match="path or a log_dir"):
        FlightRecorder()
    with pytest.raises(RecorderError, match="flush_interval_s"):
        FlightRecorder(tmp_path / "y.mcap", flush_interval_s=0)


def test_never_overwrites_an_existing_log(tmp_path):
    path = tmp_path / "exists.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(RecorderError, match="exists"):
        FlightRecorder(path).open()
    assert path.read_bytes() == b"precious"


def test_file_name_from_log_dir_mission_and_controller(tmp_path):
    from groundstation.missions import load_mission

    mission = load_mission("indoor")
    with (
        FlightRecorder.for_mission(mission, "adaptive", log_dir=tmp_path / "logs") as a,
        FlightRecorder.for_mission(mission, "adaptive", log_dir=tmp_path / "logs") as b,
    ):
        pass
    assert a.path is not None and b.path is not None and a.path != b.path
    assert re.fullmatch(r"\d{8}-\d{6}_indoor_adaptive(-\d+)?\.mcap", a.path.name)
    assert re.fullmatch(r"\d{8}-\d{6}_indoor_adaptive(-\d+)?\.mcap", b.path.name)
    info = read_log(a.path).info
    assert info["mission_toml"] == mission.source_text
    assert json.loads(info["target_xi1"]) == pytest.approx(list(mission.target.xi1))
    assert float(info["control_rate_hz"]) == mission.control.rate_hz
    import datetime as dt

    when = dt.datetime(2026, 1, 2, 3, 4, 5, tzinfo=dt.UTC)
    assert default_log_path("logs", "my mission/1", "pid", when) == Path(
        "logs/20260102-030405_my-mission-1_pid.mcap"
    )


def test_exception_in_block_still_closes_the_log(tmp_path):
    path = tmp_path / "abort.mcap"
    with pytest.raises(RuntimeError), FlightRecorder(path) as rec:
        rec.event("phase", phase="transport")
        raise RuntimeError("geofence")
    log = read_log(path)
    assert log.complete
    assert log.metadata["twinlift.end"]["reason"] == "exception: RuntimeError: geofence"
    assert log.topic("/mission/event").messages == [{"event": "phase", "phase": "transport"}]


def test_messages_after_close_are_dropped_and_counted(tmp_path):
    rec = FlightRecorder(tmp_path / "c.mcap").open()
    rec.record("/swing/sample", None, {"swing_angle": 0.0})
    rec.close()
    rec.close()  # idempotent
    rec.record("/swing/sample", None, {"swing_angle": 1.0})
    assert rec.stats.dropped == 1 and rec.closed
    assert len(read_log(tmp_path / "c.mcap").topic("/swing/sample")) == 1


def test_request_close_while_a_write_is_in_progress_is_deferred(tmp_path):
    rec = FlightRecorder(tmp_path / "s.mcap", background=False).open()
    rec.record("/swing/sample", None, {"swing_angle": 0.0})
    # A signal handler runs between bytecodes, possibly while this thread is
    # inside the MCAP writer: it must not re-enter it. _locked() stands for that.
    with rec._locked():
        rec.request_close("signal")
        assert not rec.closed
    assert rec.closed  # closed as soon as the write in progress was done
    log = read_log(tmp_path / "s.mcap")
    assert log.complete and log.metadata["twinlift.end"]["reason"] == "signal"
    assert len(log.topic("/swing/sample")) == 1


def test_background_writer_writes_pending_data_within_the_interval(tmp_path):
    path = tmp_path / "idle.mcap"
    with FlightRecorder(path, flush_interval_s=0.2) as rec:
        rec.event("info", message="waiting for vehicles")
        # No further record() call: only the writer thread can write it out.
        deadline = time.monotonic() + 5.0
        while True:
            log = read_log(path)  # the open file: read as a truncated one
            if log.has("/mission/event"):
                break
            assert time.monotonic() < deadline, "queued data not written by the writer thread"
            time.sleep(0.02)
        assert not log.complete and "summary missing" in (log.note or "")
        assert rec.stats.flushes >= 1


def test_a_failing_disk_stops_the_recording_not_the_caller(tmp_path, caplog):
    path = tmp_path / "full.mcap"
    rec = FlightRecorder(path, background=False).open()
    rec.record("/swing/sample", None, {"swing_angle": 0.0})
    rec.flush()

    def disk_full() -> None:
        raise OSError(28, "No space left on device")

    rec._mcap.writer.flush = disk_full
    rec.record("/swing/sample", None, {"swing_angle": 1.0})
    rec.flush()  # must not raise
    assert rec.closed and isinstance(rec.error, OSError)
    assert "No space left on device" in caplog.text
    rec.record("/swing/sample", None, {"swing_angle": 2.0})  # dropped, counted
    assert rec.stats.dropped >= 1
    rec.close()
    log = read_log(path)  # what reached the disk before the failure
    assert not log.complete and len(log.topic("/swing/sample")) == 1


def test_record_never_waits_for_a_stuck_writer_and_bounds_its_queue(tmp_path):
    import threading

    path = tmp_path / "stuck.mcap"
    rec = FlightRecorder(path, max_queued=10).open()
    stuck = threading.Event()
    release = threading.Event()

    def slow_disk() -> None:  # the writer thread, blocked in a write for a long time
        with rec._locked():
            stuck.set()
            release.wait(30)

    holder = threading.Thread(target=slow_disk)
    holder.start()
    try:
        assert stuck.wait(10)
        t0 = time.perf_counter()
        for k in range(15):
            rec.record("/swing/sample", None, {"swing_angle": 0.0, "seq": k})
        assert time.perf_counter() - t0 < 1.0  # queued, not waiting for the lock
        assert rec.stats.dropped == 5  # beyond max_queued: dropped and counted
    finally:
        release.set()
        holder.join(10)
    rec.close()
    seqs = read_log(path).topic("/swing/sample").field("seq")
    np.testing.assert_array_equal(seqs, np.arange(10))


def test_concurrent_record_from_several_threads(tmp_path):
    import threading

    path = tmp_path / "threads.mcap"
    topics = ["/vehicle1/telemetry", "/vehicle2/telemetry", "/swing/sample"]
    msgs = example_messages()
    with FlightRecorder(path, flush_interval_s=0.05) as rec:

        def writer(topic: str) -> None:
            for _ in range(2000):
                rec.record(topic, None, msgs[topic])

        threads = [threading.Thread(target=writer, args=(t,)) for t in topics]
        for t in threads:
            t.start()
        for _ in range(20):
            rec.flush()
        for t in threads:
            t.join(60)
    log = read_log(path)
    assert log.complete
    for topic in topics:
        np.testing.assert_array_equal(np.sort(log.topic(topic).sequence), np.arange(1, 2001))


def test_record_flushes_by_time(tmp_path):
    path = tmp_path / "t.mcap"
    with FlightRecorder(path, flush_interval_s=0.05, background=False) as rec:
        t_end = time.monotonic() + 0.3
        n = 0
        while time.monotonic() < t_end:
            rec.record("/swing/sample", None, {"swing_angle": 0.0, "seq": n})
            n += 1
            time.sleep(0.005)
        flushes = rec.stats.flushes
    assert flushes >= 3  # ~0.3 s / 0.05 s, with slack for a busy machine
    assert len(read_log(path).topic("/swing/sample")) == n


def test_channel_rates_of_a_100_hz_log(tmp_path):
    path = tmp_path / "r.mcap"
    with FlightRecorder(path) as rec:
        t0 = rec.now_ns()
        for k in range(501):
            t = t0 + k * 10_000_000
            rec.record("/swing/sample", t, {"swing_angle": 0.0})
            if k % 2 == 0:
                rec.record("/truth", t, {"xi1": [0, 0, 0], "xi2": [0, 0, 0], "swing_angle": 0})
    rates = channel_rates(read_log(path))
    assert rates["/swing/sample"] == pytest.approx(100.0, rel=1e-6)
    assert rates["/truth"] == pytest.approx(50.0, rel=1e-6)
    assert rates["/control/output"] == 0.0
    expected = logschema.expected_rates(250.0)
    assert expected["/control/output"] == 250.0 and expected["/swing/sample"] == 100.0
    assert "/mission/event" not in expected


def test_check_channel_rates_names_the_channels_off_their_rate(tmp_path):
    path = tmp_path / "rates.mcap"
    msgs = example_messages()
    with FlightRecorder(path, control_rate_hz=100.0) as rec:
        t0 = rec.now_ns()
        for k in range(300):
            t = t0 + k * 10_000_000
            for topic in ("/vehicle1/telemetry", "/swing/sample", "/control/input"):
                rec.record(topic, t, msgs[topic])
            if k % 2 == 0:  # half rate: a loop that cannot keep up
                for topic in ("/control/output", "/control/timing"):
                    rec.record(topic, t, msgs[topic])
    log = read_log(path)
    problems = check_channel_rates(log)
    assert problems == [
        "/vehicle2/telemetry: no messages, expected 100 msg/s",
        "/control/output: 50.0 msg/s, expected 100 (+-10 %)",
        "/control/timing: 50.0 msg/s, expected 100 (+-10 %)",
    ]  # and no word about /truth: not an emulated flight
    assert check_channel_rates(log, control_rate_hz=50.0, topics=["/control/output"]) == []
    assert "/truth" in check_channel_rates(log, topics=["/truth"])[0]


def test_field_access_with_nulls_nested_and_missing(tmp_path):
    path = tmp_path / "f.mcap"
    with FlightRecorder(path) as rec:
        rec.record("/control/timing", 1, {"tick": 0, "period_s": None, "missed_deadlines": 0})
        rec.record(
            "/control/timing",
            2,
            {"tick": 1, "period_s": 0.01, "missed_deadlines": 0, "input_ages": {"swing": 0.002}},
        )
        rec.record(
            "/control/output",
            3,
            {"t": 0, "controller": "pid", "thrust_vectors": np.arange(6.0), "setpoints": []},
        )
    log = read_log(path)
    timing = log.topic("/control/timing")
    np.testing.assert_array_equal(timing.field("period_s"), [np.nan, 0.01])
    np.testing.assert_array_equal(timing.field("input_ages.swing"), [np.nan, 0.002])
    out = log.topic("/control/output").field("thrust_vectors")
    assert out.shape == (1, 6) and out[0, 5] == 5.0
    assert np.all(np.isnan(log.topic("/control/output").field("omega_hat")))


# ----------------------------------------------------------------- bad and truncated files


def _write_flight(path: Path, seconds: float = 3.0, flush_every: int = 50) -> int:
    """A 100 Hz log with explicit flushes every ``flush_every`` ticks; returns messages written."""
    n = 0
    with FlightRecorder(path, flush_interval_s=3600, background=False) as rec:
        t0 = rec.now_ns()
        for k in range(int(seconds * 100)):
            t = t0 + k * 10_000_000
            rec.record("/swing/sample", t, {"swing_angle": 0.01 * k, "seq": k})
            rec.record(
                "/vehicle1/telemetry",
                t,
                {"vehicle": 1, "position": [k, 0, 0], "velocity": [0, 0, 0]},
            )
            n += 2
            if (k + 1) % flush_every == 0:
                rec.flush()
    return n


def test_non_mcap_file_gets_a_clear_error(tmp_path):
    text = tmp_path / "notes.txt"
    text.write_text("this is not a flight log\n")
    with pytest.raises(NotMcapError) as err:
        read_log(text)
    assert str(err.value) == f"not an MCAP file: {text} (bad magic)"
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(NotMcapError, match=r"not an MCAP file: .*empty\.mcap \(empty file\)"):
        read_log(empty)
    short = tmp_path / "short.mcap"
    short.write_bytes(b"\x89MCA")
    with pytest.raises(NotMcapError, match="only 4 bytes"):
        read_log(short)
    with pytest.raises(LogReadError, match="no such log file"):
        read_log(tmp_path / "missing.mcap")
    with pytest.raises(LogReadError, match="a directory"):
        read_log(tmp_path)


def _chunks(path: Path) -> list:
    with open(path, "rb") as f:
        return sorted(
            make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset
        )


def test_truncated_log_is_read_as_far_as_it_goes(tmp_path):
    path = tmp_path / "full.mcap"
    n = _write_flight(path, seconds=3.0, flush_every=50)  # 6 chunks of 0.5 s, 100 messages each
    full = read_log(path)
    assert full.complete and full.message_count == n == 600
    chunks = _chunks(path)
    assert len(chunks) == 6
    data = path.read_bytes()
    fourth = chunks[3]
    # Cut in the footer (all data there), in the middle of the 4th chunk (3 chunks left).
    for cut, expected in (
        (len(data) - 30, n),
        (fourth.chunk_start_offset + fourth.chunk_length // 2, 300),
    ):
        cut_path = tmp_path / f"cut{cut}.mcap"
        cut_path.write_bytes(data[:cut])
        log = read_log(cut_path)
        assert not log.complete
        assert log.message_count == expected, cut
        assert log.note is not None and log.note.startswith("log truncated after t=")
        assert f"{expected} messages recovered" in log.note
        assert "summary missing" in log.note
        # What is recovered is a prefix: complete chunks in order, no holes.
        seqs = log.topic("/swing/sample").field("seq")
        np.testing.assert_array_equal(seqs, np.arange(expected // 2))
        t_note = float(re.search(r"t=([0-9.]+) s", log.note).group(1))
        assert t_note == pytest.approx((log.end_ns - log.start_ns) * 1e-9, abs=0.01)
    header_only = tmp_path / "header.mcap"
    header_only.write_bytes(data[: chunks[0].chunk_start_offset + 10])
    log = read_log(header_only)
    assert log.message_count == 0 and "0 messages recovered" in (log.note or "")
    assert log.info["mission_name"] == "mission"  # the metadata precedes the first chunk


def test_corrupt_chunk_stops_the_read_there(tmp_path):
    path = tmp_path / "c.mcap"
    _write_flight(path, seconds=2.0, flush_every=50)  # 4 chunks of 50 ticks
    with open(path, "rb") as f:
        chunks = sorted(
            make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset
        )
    assert len(chunks) == 4
    data = bytearray(path.read_bytes())
    third = chunks[2]
    # Flip a byte inside the third chunk's compressed records: CRC or zstd fails there.
    data[third.chunk_start_offset + third.chunk_length - 20] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    log = read_log(bad)
    assert not log.complete
    assert log.note is not None and log.note.startswith("log damaged after t=")
    assert "200 messages recovered, the rest of the file is unreadable" in log.note
    seqs = log.topic("/swing/sample").field("seq")
    np.testing.assert_array_equal(seqs, np.arange(100))  # the two chunks before it


def test_recorder_is_a_log_sink_on_its_own_clock(tmp_path):
    from groundstation.flightlog.sink import LogClock

    rec = FlightRecorder(tmp_path / "sink.mcap")
    with pytest.raises(RecorderError, match="clock starts at open"):
        rec.now_ns()
    with rec:
        clock = rec.clock  # (that it is a LogSink, mypy checks where the runner uses it)
        t = time.monotonic()
        assert rec.log_time_ns(t) == clock.log_time_ns(t)
        rec.record("/swing/sample", clock.log_time_ns(t), {"swing_angle": 0.0})
        assert rec.dropped == 0 and rec.error is None
    log = read_log(tmp_path / "sink.mcap")
    assert int(log.info["start_time_ns"]) == clock.wall0_ns  # the log's time zero is the clock's
    assert log.topic("/swing/sample").log_time_ns.tolist() == [clock.log_time_ns(t)]
    later = LogClock(clock.wall0_ns, clock.mono0_ns - 1_000_000_000)
    assert later.log_time_ns(t) - clock.log_time_ns(t) == 1_000_000_000


def test_a_recorder_can_write_on_the_producers_clock(tmp_path):
    from groundstation.flightlog.sink import LogClock

    clock = LogClock(1_700_000_000_000_000_000, time.monotonic_ns())
    with FlightRecorder(tmp_path / "c.mcap", clock=clock) as rec:
        assert rec.clock is clock
        rec.record("/swing/sample", clock.now_ns(), {"swing_angle": 0.0})
    log = read_log(tmp_path / "c.mcap")
    assert log.start_ns == clock.wall0_ns == int(log.info["start_time_ns"])
