"""The swing link against a real broker (mosquitto, else amqtt) on a free loopback port."""

from __future__ import annotations

import asyncio
import time

import aiomqtt
import pytest

from groundstation.flight.swing_link import SwingLink, SwingLinkError
from swing_sensor.broker import Broker
from swing_sensor.payload import (
    SAMPLE_TOPIC,
    STATUS_TOPIC,
    SwingSample,
    SwingStatus,
    encode_sample,
    encode_status,
)

pytestmark = pytest.mark.timeout(60)


@pytest.fixture(scope="module")
def broker():
    with Broker() as b:
        yield b


def _sample(seq: int, angle: float, quality: str = "ok") -> bytes:
    return encode_sample(
        SwingSample(t=time.time(), seq=seq, swing_angle=angle, swing_rate=-angle, quality=quality)
    )


async def _wait(pred, timeout=5.0):
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, "condition not met in time"
        await asyncio.sleep(0.01)


def test_valid_samples_bad_payloads_and_gaps(broker):
    async def main():
        async with (
            SwingLink(broker.url, client_id="gs-test-1") as link,
            aiomqtt.Client(broker.host, broker.port, identifier="sensor-test-1") as pub,
        ):
            await pub.publish(
                STATUS_TOPIC, encode_status(SwingStatus("online", calibrated=True)), qos=1
            )
            await pub.publish(SAMPLE_TOPIC, _sample(0, 0.10))
            await pub.publish(SAMPLE_TOPIC, b"{not json")
            await pub.publish(SAMPLE_TOPIC, b'{"v": 2, "t": 1, "seq": 1}')
            await pub.publish(SAMPLE_TOPIC, _sample(4, -0.25))  # seq 1..3 lost
            await _wait(lambda: link.received == 2 and link.bad_payloads == 2)
            assert link.latest.sample.swing_angle == pytest.approx(-0.25)
            assert link.latest.sample.swing_rate == pytest.approx(0.25)
            assert 0 <= time.monotonic() - link.latest.t_mono < 2.0
            assert link.seq_gaps == 3
            assert "version" in link.last_error and SAMPLE_TOPIC in link.last_error
            await _wait(lambda: link.status is not None)
            assert link.calibrated
            assert [r.sample.seq for r in link.history] == [0, 4]

    asyncio.run(main())


def test_uncalibrated_quality_without_status(broker):
    link = SwingLink(broker.url)
    link.handle(SAMPLE_TOPIC, _sample(0, 0.0, quality="uncalibrated"), t_mono=1.0)
    assert link.latest is not None and not link.calibrated
    link.handle(SAMPLE_TOPIC, 12345)  # not bytes: rejected, named
    assert link.bad_payloads == 1 and "int" in link.last_error


def test_wait_live_times_out_with_reason(broker):
    async def main():
        async with SwingLink(broker.url, client_id="gs-test-2") as link:
            link.handle(SAMPLE_TOPIC, b"[]")
            with pytest.raises(SwingLinkError, match="not live: 0 samples.*last bad payload"):
                await link.wait_live(0.3)

    asyncio.run(main())


def test_unreachable_broker_is_a_clear_error():
    from swing_sensor.broker import free_port

    async def main():
        url = f"mqtt://127.0.0.1:{free_port()}"
        with pytest.raises(SwingLinkError, match="cannot connect"):
            async with SwingLink(url, connect_timeout_s=1.0):
                pass

    asyncio.run(main())


def _settle(
    link: SwingLink, n: int = 25, t0: float = 100.0, s0: float = 1.7e9
) -> tuple[float, float]:
    """Feed ``n`` ok samples 10 ms apart (arrival = sensor time + 100 s): the clock settles."""
    for k in range(n):
        sample = SwingSample(t=s0 + 0.05 * k, seq=k, swing_angle=0.0, swing_rate=0.0, quality="ok")
        link.handle(SAMPLE_TOPIC, encode_sample(sample), t_mono=t0 + 0.05 * k)
    return t0 + 0.05 * n, s0 + 0.05 * n


def test_quality_counts_and_latest_ok(broker):
    link = SwingLink(broker.url)
    t, s = _settle(link)
    seq = 25
    for q in ("ok", "degraded", "uncalibrated"):
        sample = SwingSample(t=s, seq=seq, swing_angle=0.1, swing_rate=0.0, quality=q)
        link.handle(SAMPLE_TOPIC, encode_sample(sample), t_mono=t)
        t, s, seq = t + 0.01, s + 0.01, seq + 1
    assert link.latest.sample.seq == 27
    # The loop feeds only ok samples as fresh: the last ok one keeps its own (older) time.
    assert link.latest_ok.sample.seq == 25
    assert link.latest_ok.t_mono == pytest.approx(t - 0.03, abs=1e-6)
    assert link.quality_counts == {"ok": 26, "degraded": 1, "uncalibrated": 1}


def test_swing_input_is_stale_until_the_sensor_clock_settles(broker):
    link = SwingLink(broker.url)
    sample = SwingSample(t=1.7e9, seq=0, swing_angle=0.1, swing_rate=0.0, quality="ok")
    link.handle(SAMPLE_TOPIC, encode_sample(sample), t_mono=100.0)
    assert link.latest is not None and link.latest_ok is None  # accepted, not yet fresh input
    _settle(link, t0=100.05, s0=1.7e9 + 0.05)
    assert link.latest_ok is not None and link.health()["clock_settled"]


def test_age_is_judged_by_the_sensors_clock_not_by_arrival(broker):
    """A broker that stalls 1 s then delivers its backlog: the backlog keeps its age."""
    link = SwingLink(broker.url)
    t, s = _settle(link)
    seq = 25
    # 100 samples stamped 10 ms apart while the broker is stalled, all delivered at t + 1.0.
    for k in range(100):
        sample = SwingSample(
            t=s + 0.01 * k, seq=seq + k, swing_angle=0.0, swing_rate=0.0, quality="ok"
        )
        link.handle(SAMPLE_TOPIC, encode_sample(sample), t_mono=t + 1.0)
    oldest = list(link.history)[25]
    assert oldest.arrival == pytest.approx(t + 1.0)
    assert (t + 1.0) - oldest.t_mono == pytest.approx(1.0, abs=0.01)  # a second old on arrival
    assert link.receiver.counts()["stale"] >= 95


def test_rejections_counted_by_reason_and_the_stream_goes_on(broker):
    link = SwingLink(broker.url)
    t, s = _settle(link)
    ok = SwingSample(t=s, seq=30, swing_angle=0.0, swing_rate=0.0, quality="ok")
    link.handle(SAMPLE_TOPIC, encode_sample(ok), t_mono=t)
    old = SwingSample(t=s - 1.0, seq=29, swing_angle=0.0, swing_rate=0.0, quality="ok")
    link.handle(SAMPLE_TOPIC, encode_sample(old), t_mono=t + 0.01)  # out of order
    future = SwingSample(t=s + 5.0, seq=31, swing_angle=0.0, swing_rate=0.0, quality="ok")
    link.handle(SAMPLE_TOPIC, encode_sample(future), t_mono=t + 0.02)  # from the future
    link.handle(SAMPLE_TOPIC, b"x" * 4096, t_mono=t + 0.03)  # oversized
    link.handle(SAMPLE_TOPIC, b"[" * 50 + b"]" * 50, t_mono=t + 0.04)  # too deep
    link.handle(SAMPLE_TOPIC, b'{"v":1,"t":1,"seq":' + b"9" * 400 + b"}", t_mono=t + 0.05)
    assert link.rejected == {
        "out_of_order": 1,
        "future": 1,
        "oversized": 1,
        "too_deep": 1,
        "huge_number": 1,
    }
    nxt = SwingSample(t=s + 0.06, seq=31, swing_angle=0.0, swing_rate=0.0, quality="ok")
    link.handle(SAMPLE_TOPIC, encode_sample(nxt), t_mono=t + 0.06)
    assert link.latest_ok.sample.seq == 31 and link.bad_payloads == 5


def test_an_exception_while_handling_is_a_fault_event_not_the_end(broker, monkeypatch):
    async def main():
        async with (
            SwingLink(broker.url, client_id="gs-test-fault") as link,
            aiomqtt.Client(broker.host, broker.port, identifier="sensor-test-fault") as pub,
        ):
            real = link.receiver.receive
            calls = []

            def boom(topic, payload, arrival):
                calls.append(1)
                if len(calls) == 1:
                    raise RuntimeError("a bug in the receiver")
                return real(topic, payload, arrival)

            monkeypatch.setattr(link.receiver, "receive", boom)
            await pub.publish(SAMPLE_TOPIC, _sample(0, 0.1))
            await pub.publish(SAMPLE_TOPIC, _sample(1, 0.1))
            await _wait(lambda: link.received == 1)
            assert link.reader_faults == 1
            assert [e.change for e in link.events] == ["fault"]
            assert "a bug in the receiver" in link.events[0].message

    asyncio.run(main())


def test_reconnects_after_the_broker_restarts():
    async def main(first: Broker):
        port = first.port
        async with SwingLink(
            first.url, client_id="gs-test-reconnect", connect_timeout_s=1.0, reconnect_max_s=0.3
        ) as link:
            first.stop()
            await _wait(lambda: link.disconnects == 1, 10)
            assert link.disconnected and "lost" in link.disconnected
            with Broker(port=port) as second:
                await _wait(lambda: link.reconnects == 1, 15)
                assert link.disconnected is None
                async with aiomqtt.Client(second.host, second.port, identifier="pub-r") as pub:
                    await pub.publish(SAMPLE_TOPIC, _sample(7, 0.2))
                    await _wait(lambda: link.received >= 1, 5)
                kinds = [e.change for e in link.events]
                assert kinds == ["disconnected", "reconnected"]

    first = Broker()
    first.start()
    try:
        asyncio.run(main(first))
    finally:
        first.stop()


def test_failed_subscribe_closes_the_client(broker, monkeypatch):
    closed = []

    class FailingClient(aiomqtt.Client):
        async def subscribe(self, *a, **k):
            raise aiomqtt.MqttError("subscribe refused")

        async def __aexit__(self, *exc):
            closed.append(True)
            return await super().__aexit__(*exc)

    monkeypatch.setattr(aiomqtt, "Client", FailingClient)

    async def main():
        with pytest.raises(SwingLinkError, match="cannot subscribe"):
            async with SwingLink(broker.url, client_id="gs-test-sub"):
                pass

    asyncio.run(main())
    assert closed == [True]
