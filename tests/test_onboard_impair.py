"""The userspace impairment relay (tests/support/impair.py) on its own."""

from __future__ import annotations

import socket
import statistics
import threading
import time
from collections.abc import Iterator

import pytest
from support.impair import Impairment, ImpairmentRelay, RelayProcess
from support.mavfakes import wait_until

pytestmark = pytest.mark.timeout(60)

LOOPBACK = "127.0.0.1"


class Echo:
    """A UDP endpoint that records (arrival time, payload) and can answer."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, 0))
        self.sock.settimeout(0.05)
        self.address = self.sock.getsockname()
        self.got: list[tuple[float, bytes]] = []
        self.last_from: tuple[str, int] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            self.got.append((time.monotonic(), data))
            self.last_from = addr

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.sock.close()


@pytest.fixture
def ends() -> Iterator[tuple[Echo, Echo]]:
    client, server = Echo(), Echo()
    yield client, server
    client.close()
    server.close()


def _send(sock: socket.socket, to: tuple[str, int], n: int, period: float = 0.0005) -> list[float]:
    sent = []
    for i in range(n):
        sent.append(time.monotonic())
        sock.sendto(i.to_bytes(4, "big"), to)
        if period:
            time.sleep(period)
    return sent


def _indices(got: list[tuple[float, bytes]]) -> list[int]:
    return [int.from_bytes(d, "big") for _, d in got]


def test_clean_relay_passes_everything_both_ways_in_order(ends) -> None:
    client, server = ends
    with ImpairmentRelay((LOOPBACK, 0), server.address, Impairment()) as relay:
        _send(client.sock, relay.address, 200)
        wait_until(lambda: len(server.got) == 200, 5, "200 datagrams up")
        assert _indices(server.got) == list(range(200))
        # The answers go back to the client through the relay.
        assert server.last_from is not None
        _send(server.sock, server.last_from, 100)
        wait_until(lambda: len(client.got) == 100, 5, "100 datagrams down")
        assert _indices(client.got) == list(range(100))
        assert relay.stats_dict()["up"]["sent"] == 200


def _lost_indices(seed: int, loss: float, ends: tuple[Echo, Echo], n: int = 1000) -> set[int]:
    client, server = ends
    server.got.clear()
    with ImpairmentRelay((LOOPBACK, 0), server.address, Impairment(loss=loss, seed=seed)) as relay:
        _send(client.sock, relay.address, n)
        wait_until(lambda: relay.stats_dict()["up"]["received"] == n, 5, "all datagrams seen")
        stats = relay.stats_dict()["up"]
        wait_until(lambda: len(server.got) == stats["sent"], 5, "the survivors")
    return set(range(n)) - set(_indices(server.got))


def test_loss_is_seeded_and_about_right(ends) -> None:
    n = 1000
    lost = _lost_indices(7, 0.2, ends, n)
    # Binomial(1000, 0.2): mean 200, sd 12.6; +-5 sd.
    assert 137 <= len(lost) <= 263
    assert _lost_indices(7, 0.2, ends, n) == lost  # same seed, same fates
    assert _lost_indices(8, 0.2, ends, n) != lost


def test_one_way_loss(ends) -> None:
    client, server = ends
    imp = Impairment(loss_up=0.0, loss_down=1.0)
    with ImpairmentRelay((LOOPBACK, 0), server.address, imp) as relay:
        _send(client.sock, relay.address, 50)
        wait_until(lambda: len(server.got) == 50, 5, "everything up")
        assert server.last_from is not None
        _send(server.sock, server.last_from, 50)
        wait_until(lambda: relay.stats_dict()["down"]["lost"] == 50, 5, "everything down lost")
        assert client.got == []


def test_delay_and_jitter(ends) -> None:
    client, server = ends
    imp = Impairment(delay_s=0.02, jitter_s=0.01, seed=3)
    with ImpairmentRelay((LOOPBACK, 0), server.address, imp) as relay:
        sent = _send(client.sock, relay.address, 200, period=0.005)
        wait_until(lambda: len(server.got) == 200, 10, "all delayed datagrams")
    order = _indices(server.got)
    assert order == list(range(200)), "jitter alone must keep the order"
    delays = [t - sent[i] for (t, _), i in zip(server.got, order, strict=True)]
    assert min(delays) >= 0.0095  # 20 - 10 ms (FIFO can only add)
    assert statistics.median(delays) == pytest.approx(0.02, abs=0.006)
    assert statistics.pstdev(delays) > 0.003  # it does jitter


def test_reordering_and_duplicates(ends) -> None:
    client, server = ends
    imp = Impairment(reorder=0.1, reorder_gap_s=0.01, duplicate=0.1, seed=5)
    with ImpairmentRelay((LOOPBACK, 0), server.address, imp) as relay:
        _send(client.sock, relay.address, 500, period=0.001)
        stats = wait_until(
            lambda: (s := relay.stats_dict()["up"])["sent"] == 500 + s["duplicated"] and s,
            10,
            "everything sent",
        )
    order = _indices(server.got)
    assert stats["reordered"] > 20 and stats["duplicated"] > 20
    assert len(order) == 500 + stats["duplicated"]
    assert len(set(order)) == 500
    overtaken = sum(1 for a, b in zip(order, order[1:], strict=False) if b < a)
    assert overtaken > 10


def test_blackout_windows(ends) -> None:
    client, server = ends
    with ImpairmentRelay((LOOPBACK, 0), server.address, Impairment()) as relay:
        _send(client.sock, relay.address, 10)
        wait_until(lambda: len(server.got) == 10, 5, "before the blackout")
        relay.blackout(0.3)
        _send(client.sock, relay.address, 10)
        wait_until(lambda: relay.stats_dict()["up"]["blacked_out"] == 10, 5, "blacked out")
        time.sleep(0.35)  # the window is wall-clock time: wait it out
        _send(client.sock, relay.address, 10)
        wait_until(lambda: len(server.got) == 20, 5, "after the blackout")
    # Scheduled windows count from the start.
    server.got.clear()
    with ImpairmentRelay((LOOPBACK, 0), server.address, Impairment(blackouts=((0, 0.2),))) as relay:
        _send(client.sock, relay.address, 5)
        wait_until(lambda: relay.stats_dict()["up"]["blacked_out"] == 5, 5, "scheduled blackout")
        assert server.got == []


def test_as_a_process_with_the_same_fates(ends) -> None:
    client, server = ends
    lost_in_process = _lost_indices(1, 0.5, ends, 200)
    server.got.clear()
    with RelayProcess(server.address, ["--loss", "0.5", "--seed", "1"]) as relay:
        _send(client.sock, relay.address, 200)
        survivors = 200 - len(lost_in_process)
        wait_until(lambda: len(server.got) == survivors, 5, "the same survivors")
    assert set(range(200)) - set(_indices(server.got)) == lost_in_process
    stats = relay.stats
    assert stats is not None
    assert stats["up"] == {
        "received": 200,
        "lost": len(lost_in_process),
        "blacked_out": 0,
        "duplicated": 0,
        "reordered": 0,
        "sent": survivors,
    }


def test_bad_probability_is_refused() -> None:
    with pytest.raises(ValueError, match="loss"):
        Impairment(loss=1.5)
