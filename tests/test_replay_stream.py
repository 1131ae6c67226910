"""replay's streaming column read: the same numbers as read_log, in bounded memory."""

from __future__ import annotations

import numpy as np
import pytest

from groundstation.flightlog.columns import ColumnsUnavailableError, read_columns
from groundstation.flightlog.reader import read_log
from groundstation.flightlog.recorder import FlightRecorder
from groundstation.flightlog.replay import TABLE_FIELDS, flight_tables, read_for_tables

NS = 1_000_000_000


def _write(path, ticks=3000, seed=5):
    rng = np.random.default_rng(seed)
    with FlightRecorder(path, mission="t", controller="pid", background=False) as rec:
        t0 = rec.now_ns()
        rec.event("phase", t0 + NS, phase="transport", target_xi1=[1, 0, 1], target_xi2=[2, 0, 1])
        for k in range(ticks):
            t = t0 + k * 10_000_000
            p1, p2 = rng.normal(size=3), rng.normal(size=3)
            # Vehicle 2 written out of time order now and then; velocity missing at times.
            rec.record("/vehicle1/telemetry", t, {"vehicle": 1, "position": p1})
            rec.record(
                "/vehicle2/telemetry",
                t + (7_000_000 if k % 97 else -25_000_000),
                {"vehicle": 2, "position": p2},
            )
            rec.record(
                "/swing/sample",
                t + 3_000_000,
                {"swing_angle": float(rng.normal()), "swing_rate": 0.0, "seq": k},
            )
            xi_d = (None, None) if k < 250 else ([1, 0, 1], [2, 0, 1])
            rec.record(
                "/control/input",
                t,
                {
                    "t": k / 100,
                    "xi1": p1,
                    "xi2": p2,
                    "swing_angle": 0.1,
                    "xi1_d": xi_d[0],
                    "xi2_d": xi_d[1],
                },
            )
            ragged = (
                rng.normal(size=6) if k % 50 != 25 else [1.0, 2.0]
            )  # a wrong width now and then
            rec.record(
                "/control/output",
                t,
                {
                    "t": k / 100,
                    "controller": "pid",
                    "thrust_vectors": ragged,
                    "omega_hat": None,
                    "setpoints": [
                        {"vehicle": 1, "tilt_deg": 3.0, "thrust_normalised": 0.5},
                        {"vehicle": 2},
                    ],
                },
            )
            rec.record("/control/timing", t, {"tick": k, "period_s": 0.01})
        rec.event("phase", t0 + 25 * NS, phase="hover")


def test_columns_equal_read_log(tmp_path):
    path = tmp_path / "f.mcap"
    _write(path)
    full, cols = read_log(path), read_columns(path, TABLE_FIELDS)
    assert cols.complete and cols.message_count == full.message_count
    for topic, fields in TABLE_FIELDS.items():
        a, b = full.topic(topic), cols.topic(topic)
        np.testing.assert_array_equal(a.log_time_ns, b.log_time_ns)
        for f in fields:
            np.testing.assert_array_equal(a.field(f), b.field(f), err_msg=f"{topic} {f}")
    # Channels not asked for keep their times (counts, rates), not their messages.
    timing = cols.topic("/control/timing")
    assert len(timing) == 3000 and timing.messages == []
    events = cols.topic("/mission/event")
    assert [m["phase"] for m in events.messages] == ["transport", "hover"]
    ra, rb = flight_tables(full), flight_tables(path)
    assert {k: v.to_json() for k, v in ra.tables.items()} == {
        k: v.to_json() for k, v in rb.tables.items()
    }
    assert {k: v.to_json() for k, v in ra.metrics.items()} == {
        k: v.to_json() for k, v in rb.metrics.items()
    }


def test_a_truncated_log_falls_back_to_read_log(tmp_path):
    path = tmp_path / "f.mcap"
    _write(path, ticks=800)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(ColumnsUnavailableError):
        read_columns(cut, TABLE_FIELDS)
    log = read_for_tables(cut)
    assert not log.complete and "truncated" in (log.note or "")


def _write_mcap(
    path, messages, *, chunk_size, index=True, statistics=True, compact=True, chunked=True
):
    """A JSON MCAP file written with the mcap library directly (chunking chosen here);
    compact JSON as the recorder writes, else with spaces (the locator leaves it to a whole
    decode)."""
    import json

    from mcap.writer import CompressionType, IndexType, Writer

    with open(path, "wb") as f:
        w = Writer(
            f,
            chunk_size=chunk_size,
            compression=CompressionType.ZSTD,
            index_types=IndexType.ALL if index else IndexType.NONE,
            use_statistics=statistics,
            use_summary_offsets=statistics,
            use_chunking=chunked,
        )
        w.start()
        sid = w.register_schema("s", "jsonschema", b"{}")
        ids = {}
        for i, (topic, t, msg) in enumerate(messages):
            if topic not in ids:
                ids[topic] = w.register_channel(topic, "json", sid)
            seps = (",", ":") if compact else (", ", ": ")
            data = msg if isinstance(msg, bytes) else json.dumps(msg, separators=seps).encode()
            w.add_message(ids[topic], log_time=t, data=data, publish_time=t, sequence=i)
        w.finish()


def _messages(n=900):
    rng = np.random.default_rng(2)
    out = []
    for k in range(n):
        t = 1_000 + k * 10_000_000
        pos = rng.normal(size=3).tolist() if k % 37 else None  # null now and then
        out.append(("/vehicle1/telemetry", t, {"position": pos, "note": {"position": [0, k]}}))
        out.append(("/swing/sample", t + 1, {"swing_angle": float(rng.normal()), "s": "[{"}))
        sp = [{"tilt_deg": float(k), "q": [1, 0, 0, 0]}] if k % 5 else []
        out.append(("/control/output", t + 2, {"setpoints": sp, "thrust_vectors": [k] * 6}))
    return out


@pytest.mark.parametrize(
    "how",
    [
        {"chunk_size": 4000},  # chunk boundaries inside every channel's run of messages
        {"chunk_size": 4000, "index": False},  # no message indexes: record by record
        {"chunk_size": 1 << 20, "statistics": False},  # no counts: the columns grow
        {"chunk_size": 4000, "compact": False},  # JSON with spaces: decoded whole
        {"chunk_size": 4000, "chunked": False},  # messages outside chunks
    ],
)
def test_columns_equal_read_log_across_chunks(tmp_path, how):
    path = tmp_path / "f.mcap"
    _write_mcap(path, _messages(), **how)
    fields = {
        "/vehicle1/telemetry": ("position", "note.position"),
        "/swing/sample": ("swing_angle",),
        "/control/output": ("setpoints.0.tilt_deg", "thrust_vectors", "setpoints.1.tilt_deg"),
    }
    full, cols = read_log(path), read_columns(path, fields)
    for topic, names in fields.items():
        a, b = full.topic(topic), cols.topic(topic)
        np.testing.assert_array_equal(a.log_time_ns, b.log_time_ns)
        for f in names:
            np.testing.assert_array_equal(a.field(f), b.field(f), err_msg=f"{topic} {f}")


def test_messages_that_are_not_json_objects_are_counted_and_skipped(tmp_path):
    path = tmp_path / "f.mcap"
    msgs = _messages(50)
    msgs[4] = ("/swing/sample", msgs[4][1], b"not json{")
    msgs[10] = ("/swing/sample", msgs[10][1], b"[1, 2]")
    _write_mcap(path, msgs, chunk_size=1 << 20)
    full, cols = read_log(path), read_columns(path, {"/swing/sample": ("swing_angle",)})
    assert cols.decode_errors == full.decode_errors == 2
    a, b = full.topic("/swing/sample"), cols.topic("/swing/sample")
    assert len(b) == 48
    np.testing.assert_array_equal(a.log_time_ns, b.log_time_ns)
    np.testing.assert_array_equal(a.field("swing_angle"), b.field("swing_angle"))


def test_a_damaged_chunk_falls_back_to_read_log_which_names_it(tmp_path):
    path = tmp_path / "f.mcap"
    _write_mcap(path, _messages(300), chunk_size=4000)
    data = bytearray(path.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 64] = b"\xff" * 64  # inside a compressed chunk
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(ColumnsUnavailableError):
        read_columns(bad, {"/swing/sample": ("swing_angle",)})
    log = read_for_tables(bad)  # what read_log recovers, and says so
    assert log.topic("/swing/sample").log_time_ns.size > 0
