"""A userspace UDP impairment relay: WiFi-like faults without netem (this kernel has none).

:class:`ImpairmentRelay` listens on one address (the *front*) and relays every
datagram to a *target*; the target's answers go back to the last sender on the
front, as a NAT would. Each direction -- ``up`` (front -> target) and ``down``
(target -> front) -- is impaired on its own:

* ``loss``: the probability that a datagram is dropped (``loss_up`` /
  ``loss_down`` for one-way loss);
* ``delay_s`` and ``jitter_s``: each datagram waits ``delay_s`` plus a uniform
  draw from ``[-jitter_s, +jitter_s]`` (never below 0). Jitter alone keeps the
  order of each direction (a datagram never leaves before the one ahead of it),
  as a WiFi link mostly does;
* ``reorder``: the probability that a datagram is held back ``reorder_gap_s``
  longer, so the ones behind it overtake it;
* ``duplicate``: the probability that a datagram is sent twice;
* ``blackouts``: windows ``(start_s, duration_s)`` after the relay's start in
  which both directions drop everything, and :meth:`ImpairmentRelay.blackout`
  for one starting now.

Every random choice comes from one :class:`random.Random` per direction, seeded
with ``seed``: the same datagrams in the same order meet the same fate, whatever
the timing. Counters per direction say what happened (``received``, ``lost``,
``blacked_out``, ``duplicated``, ``reordered``, ``sent``).

In-process: ``with ImpairmentRelay(("127.0.0.1", 0), target, Impairment(loss=0.2)) as relay:``
and send to ``relay.address``. As a process (phase 2 runs it between network
namespaces)::

    python tests/support/impair.py --listen 127.0.0.1:0 --target 127.0.0.1:14540 \\
        --loss 0.2 --delay-ms 20 --jitter-ms 10 --seed 1

prints ``impair: ready listen=HOST:PORT target=HOST:PORT`` and, on SIGTERM or
SIGINT, ``impair: stats {json}``; with ``--blackout-on-signal S`` a SIGUSR1 starts a
blackout of S seconds at once. :class:`RelayProcess` does that from Python.
"""

from __future__ import annotations

import argparse
import contextlib
import heapq
import json
import random
import re
import select
import signal
import socket
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from typing import Any

__all__ = ["Impairment", "ImpairmentRelay", "RelayProcess", "main"]

Address = tuple[str, int]


@dataclass(frozen=True)
class Impairment:
    """What the relay does to the datagrams (see the module docstring)."""

    loss: float = 0.0
    loss_up: float | None = None
    loss_down: float | None = None
    delay_s: float = 0.0
    jitter_s: float = 0.0
    reorder: float = 0.0
    reorder_gap_s: float = 0.01
    duplicate: float = 0.0
    blackouts: tuple[tuple[float, float], ...] = ()
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("loss", "loss_up", "loss_down", "reorder", "duplicate"):
            p = getattr(self, name)
            if p is not None and not 0.0 <= p <= 1.0:
                raise ValueError(f"{name}: a probability in [0, 1], got {p}")
        for name in ("delay_s", "jitter_s", "reorder_gap_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must not be negative, got {getattr(self, name)}")

    def loss_for(self, direction: str) -> float:
        """The loss probability of ``up`` or ``down``."""
        one_way = self.loss_up if direction == "up" else self.loss_down
        return self.loss if one_way is None else one_way


@dataclass
class DirectionStats:
    """What happened to one direction's datagrams."""

    received: int = 0
    lost: int = 0
    blacked_out: int = 0
    duplicated: int = 0
    reordered: int = 0
    sent: int = 0


@dataclass(order=True)
class _Pending:
    due: float
    order: int
    data: bytes = field(compare=False)
    direction: str = field(compare=False)


class ImpairmentRelay:
    """Relay UDP between a front address and a target with seeded impairments.

    Parameters
    ----------
    listen
        The front address (port 0: any free one; :attr:`address` says which).
    target
        Where the front's datagrams go.
    impairment
        What to do to them.
    """

    def __init__(self, listen: Address, target: Address, impairment: Impairment) -> None:
        self.target = target
        self.impairment = impairment
        self.stats = {"up": DirectionStats(), "down": DirectionStats()}
        self._rng = {
            "up": random.Random(f"{impairment.seed}/up"),
            "down": random.Random(f"{impairment.seed}/down"),
        }
        self._front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._front.bind(listen)
        self._back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._back.bind(("0.0.0.0", 0))  # any interface: the route to the target decides
        for s in (self._front, self._back):
            s.setblocking(False)
        self.address: Address = self._front.getsockname()
        self._client: Address | None = None
        self._queue: list[_Pending] = []
        self._order = 0
        self._last_due = {"up": 0.0, "down": 0.0}
        self._lock = threading.Lock()
        self._blackouts: list[tuple[float, float]] = []
        self._t0 = time.monotonic()
        self._stop = threading.Event()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._thread = threading.Thread(target=self._run, name="impair", daemon=True)

    # -- lifecycle ----------------------------------------------------------------

    def start(self) -> ImpairmentRelay:
        """Start relaying (the blackout windows count from now)."""
        self._t0 = time.monotonic()
        self._blackouts = [(self._t0 + s, self._t0 + s + d) for s, d in self.impairment.blackouts]
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop relaying and close the sockets (datagrams still waiting are dropped)."""
        self._stop.set()
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")
        if self._thread.is_alive():
            self._thread.join(timeout=2)
        for s in (self._front, self._back, self._wake_r, self._wake_w):
            s.close()

    def __enter__(self) -> ImpairmentRelay:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def blackout(self, duration_s: float) -> None:
        """Drop everything, both ways, for ``duration_s`` from now."""
        now = time.monotonic()
        with self._lock:
            self._blackouts.append((now, now + duration_s))

    def stats_dict(self) -> dict[str, dict[str, int]]:
        """The counters as plain dicts."""
        with self._lock:
            return {d: asdict(s) for d, s in self.stats.items()}

    # -- the relay loop -----------------------------------------------------------------

    def _blacked_out(self, now: float) -> bool:
        return any(start <= now < end for start, end in self._blackouts)

    def _accept(self, data: bytes, direction: str, now: float) -> None:
        imp = self.impairment
        rng = self._rng[direction]
        stats = self.stats[direction]
        stats.received += 1
        # Draw every number for every datagram, so that one datagram's fate does
        # not shift the draws of the next: same seed, same order, same fates.
        lost = rng.random() < imp.loss_for(direction)
        jitter = rng.uniform(-imp.jitter_s, imp.jitter_s) if imp.jitter_s else 0.0
        reorder = rng.random() < imp.reorder
        duplicate = rng.random() < imp.duplicate
        if self._blacked_out(now):
            stats.blacked_out += 1
            return
        if lost:
            stats.lost += 1
            return
        due = now + max(0.0, imp.delay_s + jitter)
        # In order unless told otherwise: no leaving before the one ahead.
        due = max(due, self._last_due[direction])
        self._last_due[direction] = due
        if reorder:
            stats.reordered += 1
            due += imp.reorder_gap_s  # held back; the next ones overtake it
        copies = 2 if duplicate else 1
        if duplicate:
            stats.duplicated += 1
        for i in range(copies):
            self._order += 1
            heapq.heappush(self._queue, _Pending(due + i * 1e-4, self._order, data, direction))

    def _send_due(self, now: float) -> None:
        while self._queue and self._queue[0].due <= now:
            item = heapq.heappop(self._queue)
            try:
                if item.direction == "up":
                    self._back.sendto(item.data, self.target)
                elif self._client is not None:
                    self._front.sendto(item.data, self._client)
                else:
                    continue
            except OSError:
                continue  # nobody listens there (yet): lost, as on a real link
            self.stats[item.direction].sent += 1

    def _run(self) -> None:
        socks = [self._front, self._back, self._wake_r]
        while not self._stop.is_set():
            with self._lock:
                timeout = max(0.0, self._queue[0].due - time.monotonic()) if self._queue else 0.2
            ready, _, _ = select.select(socks, [], [], timeout)
            now = time.monotonic()
            with self._lock:
                for s in ready:
                    if s is self._wake_r:
                        with contextlib.suppress(OSError):
                            s.recv(64)
                        continue
                    while True:
                        try:
                            data, addr = s.recvfrom(65535)
                        except (BlockingIOError, InterruptedError):
                            break
                        except OSError:
                            break  # ICMP unreachable reported on the socket: ignore
                        if s is self._front:
                            self._client = addr
                            self._accept(data, "up", now)
                        else:
                            self._accept(data, "down", now)
                self._send_due(time.monotonic())


# -- as a process ------------------------------------------------------------------------

_READY = "impair: ready"
_STATS = "impair: stats "


def _address(text: str) -> Address:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit():
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host, int(port)


def _blackout(text: str) -> tuple[float, float]:
    start, sep, duration = text.partition("+")
    try:
        return float(start), float(duration)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected START+DURATION (s), got {text!r}") from None


def main(argv: list[str] | None = None) -> int:
    """``impair``: relay until SIGTERM/SIGINT, then print the counters as JSON."""
    p = argparse.ArgumentParser(prog="impair", description=__doc__.splitlines()[0])
    p.add_argument("--listen", type=_address, required=True, help="front HOST:PORT (0: any)")
    p.add_argument("--target", type=_address, required=True, help="where datagrams go")
    p.add_argument("--loss", type=float, default=0.0, help="loss probability, both ways")
    p.add_argument("--loss-up", type=float, help="loss front -> target (one-way)")
    p.add_argument("--loss-down", type=float, help="loss target -> front (one-way)")
    p.add_argument("--delay-ms", type=float, default=0.0)
    p.add_argument("--jitter-ms", type=float, default=0.0)
    p.add_argument("--reorder", type=float, default=0.0, help="probability of being overtaken")
    p.add_argument("--reorder-gap-ms", type=float, default=10.0)
    p.add_argument("--duplicate", type=float, default=0.0)
    p.add_argument(
        "--blackout", type=_blackout, action="append", default=[], help="START+DURATION in s"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--blackout-on-signal",
        type=float,
        metavar="S",
        help="SIGUSR1 starts a blackout of S seconds (both ways), now",
    )
    args = p.parse_args(argv)
    try:
        impairment = Impairment(
            loss=args.loss,
            loss_up=args.loss_up,
            loss_down=args.loss_down,
            delay_s=args.delay_ms / 1000,
            jitter_s=args.jitter_ms / 1000,
            reorder=args.reorder,
            reorder_gap_s=args.reorder_gap_ms / 1000,
            duplicate=args.duplicate,
            blackouts=tuple(args.blackout),
            seed=args.seed,
        )
    except ValueError as exc:
        print(f"impair: error: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    with ImpairmentRelay(args.listen, args.target, impairment) as relay:
        if args.blackout_on_signal:
            seconds = args.blackout_on_signal
            signal.signal(signal.SIGUSR1, lambda *_: relay.blackout(seconds))
        host, port = relay.address
        print(f"{_READY} listen={host}:{port} target={args.target[0]}:{args.target[1]}", flush=True)
        while not stop.wait(0.2):
            pass
        print(_STATS + json.dumps(relay.stats_dict()), flush=True)
    return 0


class RelayProcess:
    """``impair.py`` as a child process (a :class:`twinlift.procs.ChildProcess`).

    Parameters
    ----------
    target
        Where the relay sends.
    args
        More options (``--loss 0.2`` ...).
    listen
        The front address (port 0: any free one).
    prefix
        Run it under this command (``["ip", "netns", "exec", "tl-gs"]``: in a namespace).
    """

    def __init__(
        self,
        target: Address,
        args: list[str] | tuple[str, ...] = (),
        listen: Address = ("127.0.0.1", 0),
        prefix: list[str] | tuple[str, ...] = (),
    ) -> None:
        from twinlift.procs import ChildProcess

        argv = [
            *prefix, sys.executable, __file__,
            "--listen", f"{listen[0]}:{listen[1]}",
            "--target", f"{target[0]}:{target[1]}",
            *args,
        ]  # fmt: skip
        self._child = ChildProcess("impair", argv)
        self.address: Address = ("", 0)
        self.stats: dict[str, Any] | None = None

    def __enter__(self) -> RelayProcess:
        self._child.start()
        try:
            m = self._child.wait_line(re.compile(rf"^{_READY} listen=(\S+):(\d+)"), 20)
        except BaseException:
            self._child.stop()
            raise
        self.address = (m.group(1), int(m.group(2)))
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def blackout(self) -> None:
        """Start the ``--blackout-on-signal`` blackout now (SIGUSR1)."""
        self._child.signal(signal.SIGUSR1)

    @property
    def pid(self) -> int | None:
        return self._child.pid

    def stop(self) -> dict[str, Any] | None:
        """SIGTERM, wait, parse the counters it printed."""
        self._child.stop()
        for line in self._child.output():
            if line.startswith(_STATS):
                self.stats = json.loads(line[len(_STATS) :])
        return self.stats


if __name__ == "__main__":
    sys.exit(main())
