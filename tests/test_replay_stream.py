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
