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


def test_quality_counts_and_latest_ok(broker):
    link = SwingLink(broker.url)
    link.handle(SAMPLE_TOPIC, _sample(0, 0.1), t_mono=1.0)
    link.handle(SAMPLE_TOPIC, _sample(1, 0.2, quality="degraded"), t_mono=1.01)
    link.handle(SAMPLE_TOPIC, _sample(2, 0.3, quality="uncalibrated"), t_mono=1.02)
    assert link.latest.sample.seq == 2
    # The loop feeds only ok samples as fresh: the last ok one keeps its own (older) time.
    assert link.latest_ok.sample.seq == 0 and link.latest_ok.t_mono == 1.0
    assert link.quality_counts == {"ok": 1, "degraded": 1, "uncalibrated": 1}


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
