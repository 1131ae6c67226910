"""Receiving samples: the clock relation, the stream's order and freshness (pure, simulated).

A simulated link: the sensor stamps sample k at ``T0 + k / 100`` on its clock;
it arrives at ``k / 100 + OFFSET + delay`` on the receiver's clock, the delay
being 0.5 ms plus an exponential jitter (mean 2 ms), as on a quiet WiFi hop.
"""

from __future__ import annotations

import math
import random

import pytest

from swing_sensor.clock import ClockParams, SensorClock
from swing_sensor.payload import SwingSample, encode_sample
from swing_sensor.receiver import SampleReceiver, SampleStream

T0 = 1_765_621_800.0  # sensor: Unix time
OFFSET = -T0 + 5000.0  # receiver (monotonic) minus sensor clock
PERIOD = 0.01


def sample(seq: int, t: float) -> SwingSample:
    return SwingSample(t=t, seq=seq, swing_angle=0.01, swing_rate=0.0, quality="ok")


class Link:
    """Sensor stamps and receiver arrival times of a 100 Hz stream."""

    def __init__(self, seed: int = 1, drift: float = 0.0) -> None:
        self.rng = random.Random(seed)
        self.drift = drift  # the receiver's clock runs (1 + drift) times the sensor's

    def stamp(self, k: int) -> float:
        return T0 + k * PERIOD

    def arrival(self, k: int, extra: float = 0.0) -> float:
        t_true = k * PERIOD * (1.0 + self.drift)
        return t_true + 5000.0 + 0.0005 + self.rng.expovariate(1 / 0.002) + extra


def feed(stream: SampleStream, link: Link, ks, **kw):
    return [stream.check(sample(k, link.stamp(k)), link.arrival(k, **kw)) for k in ks]


# -- the clock ------------------------------------------------------------------------------


def test_the_offset_settles_on_the_fastest_deliveries():
    clock = SensorClock()
    link = Link()
    first = link.arrival(0)
    clock.observe(link.stamp(0), first)
    k = 0
    while not clock.settled:
        k += 1
        a = link.arrival(k)
        clock.observe(link.stamp(k), a)
    # Settled by the first sample that completes a second of arrivals (and 20 samples).
    assert a - first >= clock.params.settle_s and 100 <= k <= 102
    # The floor of the delay (0.5 ms) plus a low quantile of the jitter, not its mean.
    assert 0.0005 <= clock.offset - OFFSET < 0.0008


def test_a_few_mis_stamped_samples_cannot_pull_the_settling_offset_down():
    clock = SensorClock()
    link = Link()
    for k in range(110):
        lie = 30.0 if k in (3, 40, 77) else 0.0  # stamped 30 s in the future
        clock.observe(link.stamp(k) + lie, link.arrival(k))
    assert clock.settled and abs(clock.offset - OFFSET) < 0.001


def test_the_offset_falls_at_once_and_rises_at_most_at_max_drift():
    params = ClockParams(settle_samples=1, settle_s=0.0)
    clock = SensorClock(params)
    clock.observe(100.0, 110.0)
    assert clock.offset == 10.0
    clock.observe(101.0, 111.0 - 0.004)  # a faster delivery
    assert clock.offset == pytest.approx(9.996)
    clock.observe(103.0, 113.0 + 5.0)  # 5 s late: the offset rises at max_drift only
    assert clock.offset == pytest.approx(9.996 + params.max_drift * (118.0 - 110.996))
    assert clock.predicted(123.0) == pytest.approx(clock.offset + params.max_drift * 5.0)


def test_a_sample_ahead_of_the_relation_is_judged_from_the_future():
    clock = SensorClock(ClockParams(settle_samples=1, settle_s=0.0))
    clock.observe(100.0, 110.0)
    tol = clock.params.future_tolerance_s
    assert clock.judge(101.0, 111.0) == "ok"
    assert clock.judge(101.0 + tol * 0.9, 111.0) == "ok"  # within the tolerance
    assert clock.judge(101.0 + tol * 1.1, 111.0) == "future"
    assert clock.offset == 10.0  # judging changes nothing


def test_after_a_long_silence_live_samples_are_not_from_the_future():
    # The envelope rises while nothing arrives; the future check must not follow it.
    link = Link()
    stream = settled_stream(link)
    resumed = feed(stream, link, range(6150, 6200))  # 60 s later: the sensor was away
    assert all(v.accepted and not v.stale for v in resumed)
    assert stream.counters.future == 0 and resumed[0].lost == 6000


@pytest.mark.parametrize("ppm", [-200.0, 150.0])
def test_the_drift_is_estimated_from_the_minima(ppm):
    clock = SensorClock()
    link = Link(seed=3, drift=ppm * 1e-6)
    for k in range(6000):  # 60 s
        clock.observe(link.stamp(k), link.arrival(k))
    assert clock.drift == pytest.approx(ppm * 1e-6, abs=15e-6)
    assert not clock.drift_exceeded


def test_clocks_drifting_apart_beyond_the_bound_are_flagged_and_read_old_not_fresh():
    clock = SensorClock()
    stream = SampleStream(clock=clock)
    link = Link(seed=4, drift=3000e-6)  # 3 ms/s: beyond the 1 ms/s bound
    verdicts = feed(stream, link, range(3000))
    assert clock.drift_exceeded
    # The offset lags the truth upward: ages grow (stale), never shrink below the truth.
    late = verdicts[-1]
    assert late.accepted and late.age_s > 0.03


def test_reset_forgets_the_relation():
    clock = SensorClock(ClockParams(settle_samples=1, settle_s=0.0))
    clock.observe(1.0, 2.0)
    clock.reset()
    assert clock.offset is None and not clock.settled and clock.local_time(1.0) is None


def test_bad_params_are_refused():
    for bad in ({"max_drift": 0.0}, {"future_tolerance_s": math.nan}, {"settle_quantile": 1.0}):
        with pytest.raises(ValueError, match="ClockParams"):
            ClockParams(**bad)


# -- the stream -----------------------------------------------------------------------------


def settled_stream(link: Link, n: int = 150) -> SampleStream:
    stream = SampleStream()
    feed(stream, link, range(n))
    assert stream.clock.settled
    return stream


def test_a_normal_stream_is_accepted_fresh_with_its_sensor_time_age():
    link = Link()
    stream = SampleStream()
    verdicts = feed(stream, link, range(300))
    assert all(v.accepted for v in verdicts)
    unsettled = stream.counters.unsettled
    assert 100 <= unsettled <= 102  # the first second: not fit to be used as fresh
    assert sum(v.stale for v in verdicts) == unsettled
    late = verdicts[150:]
    assert not any(v.stale for v in late)
    assert max(v.age_s for v in late) < 0.02  # the jitter above the fastest delivery
    for k, v in zip(range(150, 300), late, strict=True):
        assert v.t_local == pytest.approx(link.stamp(k) + stream.clock.offset, abs=0.001)
    assert stream.counters.accepted == 300 and stream.counters.stale == 0


def test_t_local_is_never_later_than_the_arrival():
    link = Link(seed=9)
    stream = SampleStream()
    for k in range(500):
        a = link.arrival(k)
        v = stream.check(sample(k, link.stamp(k)), a)
        assert v.accepted and v.t_local <= a and v.age_s >= 0.0  # exactly, despite rounding


def test_a_stalled_then_flushed_backlog_is_stale_by_sensor_time():
    link = Link()
    stream = settled_stream(link)
    # The broker stalls for 2 s: samples 150..349 arrive together when it resumes.
    flush = link.arrival(350)
    verdicts = [
        stream.check(sample(k, link.stamp(k)), flush + (k - 150) * 1e-5) for k in range(150, 350)
    ]
    assert all(v.accepted for v in verdicts)
    stale = [v for v in verdicts if v.stale]
    assert len(stale) >= 190  # all but the last ~50 ms of the backlog
    assert verdicts[0].age_s == pytest.approx(2.0, abs=0.01)
    # By arrival alone every one of them was fresh (arrived within 2 ms of each other).
    assert (349 - 150) * 1e-5 < 0.002
    assert stream.counters.stale == len(stale)
    after = feed(stream, link, range(350, 400))
    assert not any(v.stale for v in after)  # the live stream is fresh again
    now = link.arrival(400)
    assert not stream.fresh(verdicts[0].t_local, now)
    assert stream.fresh(after[-1].t_local, after[-1].t_local + 0.01)


def test_gaps_count_lost_samples():
    link = Link()
    stream = settled_stream(link)
    verdicts = feed(stream, link, [150, 151, 155, 156])
    assert [v.lost for v in verdicts] == [0, 0, 3, 0]
    assert stream.counters.lost == 3


def test_ticks_of_one_serial_read_share_their_time_and_are_in_order():
    # The sensor stamps every tick of one read with the read's time (bench finding:
    # a strict "t must increase" refused about 0.4 % of a real stream).
    link = Link()
    stream = settled_stream(link)
    t = link.stamp(150)
    a = link.arrival(151)
    verdicts = [stream.check(sample(k, t), a + 1e-5 * k) for k in (150, 151, 152)]
    assert all(v.accepted for v in verdicts) and stream.counters.time_backwards == 0
    assert stream.check(sample(152, t), a).reason == "duplicate"
    assert stream.check(sample(153, t - 0.001), a).reason == "time_backwards"


def test_duplicates_are_rejected_even_much_later():
    link = Link()
    stream = settled_stream(link)
    first = link.stamp(140)
    assert stream.check(sample(140, first), link.arrival(150)).reason == "duplicate"
    feed(stream, link, range(150, 900))
    assert stream.check(sample(500, link.stamp(500)), link.arrival(900)).reason == "duplicate"
    assert stream.counters.duplicate == 2


def test_older_samples_are_out_of_order_and_clock_steps_back_are_named():
    link = Link()
    stream = settled_stream(link)
    feed(stream, link, [152])
    assert stream.check(sample(151, link.stamp(151)), link.arrival(153)).reason == "out_of_order"
    # A newer seq stamped before the last one: the sensor's clock went back.
    v = stream.check(sample(153, link.stamp(150)), link.arrival(153))
    assert v.reason == "time_backwards"
    assert stream.check(sample(154, link.stamp(154)), link.arrival(154)).accepted
    c = stream.counters
    assert (c.out_of_order, c.time_backwards) == (1, 1)


def test_one_sample_from_the_future_is_rejected_and_does_not_lock_the_stream_out():
    link = Link()
    stream = settled_stream(link)
    v = stream.check(sample(150, link.stamp(150) + 3600.0), link.arrival(150))
    assert v.reason == "future" and not v.accepted
    verdicts = feed(stream, link, range(151, 200))
    assert all(v.accepted and not v.stale for v in verdicts)
    assert verdicts[0].lost == 1  # the rejected one counts as lost
    assert stream.counters.future == 1 and stream.counters.resyncs == 0


def test_a_restarted_sensor_is_accepted_from_seq_zero():
    link = Link()
    stream = settled_stream(link)
    v = stream.check(sample(0, link.stamp(160)), link.arrival(160))
    assert v.accepted and v.restart and stream.counters.restarts == 1
    assert stream.check(sample(1, link.stamp(161)), link.arrival(161)).accepted


@pytest.mark.parametrize("step", [3.0, -2.0, 0.2])
def test_a_step_of_the_sensor_clock_resynchronises_after_ten_samples(step):
    link = Link()
    stream = settled_stream(link)
    verdicts = [
        stream.check(sample(k, link.stamp(k) + step), link.arrival(k)) for k in range(150, 250)
    ]
    rejected = [v for v in verdicts if not v.accepted]
    assert len(rejected) == 9  # the tenth consistent one makes the new timeline
    assert {v.reason for v in rejected} == {"future" if step > 0 else "time_backwards"}
    assert verdicts[9].resync and stream.counters.resyncs == 1 and stream.clock.steps == 1
    assert not any(v.stale for v in verdicts[10:])  # fresh again on the new timeline
    assert stream.clock.offset == pytest.approx(OFFSET - step, abs=0.005)


def test_a_sensor_rebooted_with_an_earlier_clock_resynchronises():
    link = Link()
    stream = settled_stream(link)
    # seq from 0 again, and stamps 60 s earlier than the last accepted one.
    verdicts = [
        stream.check(sample(k - 150, link.stamp(k) - 60.0), link.arrival(k))
        for k in range(150, 200)
    ]
    assert [v.reason for v in verdicts[:9]] == ["out_of_order"] * 9
    assert verdicts[9].resync and all(v.accepted and not v.stale for v in verdicts[10:])


def test_old_copies_interleaved_with_the_live_stream_never_take_it_over():
    # A bridge loop or a replay: every sample again, 2 s late, between the live ones.
    link = Link()
    stream = settled_stream(link, n=400)
    live = []
    for k in range(400, 1400):
        live.append(stream.check(sample(k, link.stamp(k)), link.arrival(k)))
        old = k - 200
        copy = stream.check(sample(old, link.stamp(old)), link.arrival(k) + 0.0001)
        assert not copy.accepted
    assert all(v.accepted and not v.stale for v in live)
    assert stream.counters.resyncs == 0
    assert stream.counters.duplicate == 1000


def test_accepted_samples_only_move_forward_whatever_the_order_property():
    rng = random.Random(5)
    for trial in range(30):
        link = Link(seed=trial)
        stream = SampleStream()
        events = [(k, link.stamp(k), link.arrival(k)) for k in range(400)]
        # Reorder, duplicate and drop at random, and deliver in arrival order.
        noisy = []
        for k, t, a in events:
            if rng.random() < 0.05:
                continue
            noisy.append((k, t, a + (rng.expovariate(1 / 0.05) if rng.random() < 0.1 else 0.0)))
            if rng.random() < 0.05:
                noisy.append((k, t, a + rng.uniform(0, 0.5)))
        noisy.sort(key=lambda e: e[2])
        last_t = -math.inf
        for k, t, a in noisy:
            v = stream.check(sample(k, t), a)
            if v.accepted:
                assert t > last_t or v.resync or v.restart
                last_t = t
        assert stream.counters.resyncs == 0  # jitter and copies are not a new timeline


def test_bad_stream_params_are_refused():
    with pytest.raises(ValueError, match="SampleStream"):
        SampleStream(resync_samples=1)


# -- the receiver ---------------------------------------------------------------------------


def test_the_receiver_counts_every_rejection_by_reason_and_never_raises():
    link = Link()
    receiver = SampleReceiver()
    for k in range(150):
        got = receiver.receive(
            "twinlift/swing/sample", encode_sample(sample(k, link.stamp(k))), link.arrival(k)
        )
        assert got.kind == "sample" and got.verdict.accepted
    topic = "twinlift/swing/sample"
    bad = {
        "not_json": b"{",
        "oversized": b" " * 600,
        "too_deep": b"[" * 100 + b"]" * 100,
        "huge_number": b'{"v":1,"seq":' + b"9" * 300 + b"}",
        "out_of_range": encode_sample(sample(150, link.stamp(150))).replace(
            b'"swing_angle":0.01', b'"swing_angle":2.0'
        ),
    }
    for reason, data in bad.items():
        got = receiver.receive(topic, data, link.arrival(150))
        assert (got.kind, got.reason) == ("rejected", reason)
        assert got.error.startswith(f"{topic}: swing sample")
    assert receiver.receive(topic, 12345, link.arrival(150)).reason == "not_json"
    dup = receiver.receive(topic, encode_sample(sample(149, link.stamp(149))), link.arrival(150))
    assert dup.reason == "duplicate" and "a copy" in dup.error
    future = encode_sample(sample(151, link.stamp(151) + 60))
    assert receiver.receive(topic, future, link.arrival(151)).reason == "future"
    assert receiver.receive("twinlift/other", b"{", 0.0).kind == "ignored"
    status = receiver.receive("twinlift/swing/status", b'{"v":1,"state":"offline"}', 0.0)
    assert status.kind == "status" and status.status.state == "offline"
    counts = receiver.counts()
    assert counts["accepted"] == 150
    for reason in (*bad, "duplicate", "future"):
        assert counts[f"rejected_{reason}"] >= 1
    assert counts["rejected_not_json"] == 2
    assert receiver.last_error.startswith(topic)
