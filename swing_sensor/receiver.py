"""Receiving the swing sensor's messages: decode, order, freshness (pure: no I/O, no clock).

Every subscriber (``swing-sensor monitor``, the ground station's swing link)
hands each MQTT message to :meth:`SampleReceiver.receive` with its arrival
time on the subscriber's clock, and gets a :class:`Received` back: the decoded
sample with a :class:`Verdict`, a status, or a rejection naming the topic, the
field and the rule. Nothing a sender does raises out of it.

The stream rules (:class:`SampleStream`), for samples that decoded:

* ``duplicate``: the same ``(seq, t)`` as one of the last 1024 accepted;
* ``out_of_order``: not a newer ``seq`` than the last accepted, and not later (``t``);
* ``time_backwards``: a newer ``seq`` stamped earlier: the sensor's clock went back
  (an equal ``t`` is in order: the ticks of one serial read share its time);
* ``future``: ahead of the clock relation (:meth:`swing_sensor.clock.SensorClock.judge`).

A lower ``seq`` with a later ``t`` is a restart of the sensor (``seq`` starts
at 0): accepted and counted. A gap in ``seq`` counts lost samples. Rejected
samples change nothing, so one bad sample cannot lock the stream out. A new
timeline (the sensor's clock stepped, or it rebooted with an earlier clock)
shows as a run of rejected samples that agree among themselves: ``seq``
increasing, ``t`` never decreasing, their ``arrival - t`` within ``resync_spread_s`` of each
other, nothing accepted in between. After ``resync_samples`` (10: 0.1 s at
100 Hz) such samples the stream resynchronises: it accepts the newest, and
re-anchors the clock to the run's floor (counted as ``resyncs``). Copies of an
old stream interleaved with the live one never form such a run.

Accepted samples carry ``t_local`` (their time on the subscriber's clock,
from the sensor's own timestamp: :mod:`swing_sensor.clock`) and their age at
arrival; ``stale`` counts those already older than ``max_age_s`` when they
arrived (a flushed backlog), ``unsettled`` those received before the clock
settled (the first second): neither kind is fit to be used as fresh.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Literal

from swing_sensor.clock import SensorClock
from swing_sensor.payload import (
    SAMPLE_TOPIC,
    STATUS_TOPIC,
    PayloadError,
    SwingSample,
    SwingStatus,
    decode_sample,
    decode_status,
)

__all__ = [
    "Received",
    "SampleReceiver",
    "SampleStream",
    "StreamCounters",
    "StreamReason",
    "Verdict",
]

StreamReason = Literal["duplicate", "out_of_order", "time_backwards", "future"]
_STREAM_WHY: dict[str, str] = {
    "duplicate": "a copy of a sample already received",
    "out_of_order": "older than the last sample accepted",
    "time_backwards": "newer seq stamped earlier than the last one: the sensor's clock went back",
    "future": "stamped ahead of the sensor's clock relation (from the future)",
}


@dataclass(frozen=True, slots=True)
class Verdict:
    """What the stream made of one decoded sample.

    Attributes
    ----------
    accepted : bool
        In order, not a copy, not from the future.
    reason : str or None
        Why it was rejected (:data:`StreamReason`).
    t_local : float or None
        Accepted samples: the sample's time on the subscriber's clock (from its
        own timestamp; never later than its arrival). Its age is ``now - t_local``.
    age_s : float
        Accepted samples: ``arrival - t_local``, how much later than the
        fastest delivery it came.
    stale : bool
        Accepted, but older than ``max_age_s`` on arrival, or the clock is not settled yet.
    lost : int
        Samples missing just before this one (a gap in ``seq``).
    restart : bool
        The sensor restarted (``seq`` went back while ``t`` advanced).
    resync : bool
        Accepted as the first sample of a new timeline (the sensor's clock stepped).
    """

    accepted: bool
    reason: StreamReason | None = None
    t_local: float | None = None
    age_s: float = 0.0
    stale: bool = False
    lost: int = 0
    restart: bool = False
    resync: bool = False


@dataclass(slots=True)
class StreamCounters:
    """Samples seen by a :class:`SampleStream`, by outcome (``stale``: accepted, but
    older than ``max_age_s`` on arrival; ``unsettled``: accepted before the clock settled)."""

    accepted: int = 0
    stale: int = 0
    unsettled: int = 0
    lost: int = 0
    restarts: int = 0
    resyncs: int = 0
    duplicate: int = 0
    out_of_order: int = 0
    time_backwards: int = 0
    future: int = 0


@dataclass(frozen=True, slots=True)
class _Pending:
    seq: int
    t: float
    offset: float  # arrival - t


class SampleStream:
    """The stateful check of a stream of decoded samples (see the module docstring).

    Parameters
    ----------
    max_age_s
        Age on arrival beyond which an accepted sample counts as stale.
    clock
        The clock relation (default: a fresh :class:`~swing_sensor.clock.SensorClock`).
    resync_samples, resync_spread_s
        The run of consistent rejected samples that makes a new timeline.
    history
        How many accepted ``(seq, t)`` are remembered to recognise duplicates.
    """

    def __init__(
        self,
        *,
        max_age_s: float = 0.05,
        clock: SensorClock | None = None,
        resync_samples: int = 10,
        resync_spread_s: float = 0.05,
        history: int = 1024,
    ) -> None:
        if not max_age_s > 0 or resync_samples < 2 or not resync_spread_s > 0 or history < 1:
            raise ValueError(
                "SampleStream: max_age_s > 0, resync_samples >= 2, resync_spread_s > 0 "
                "and history >= 1 are required"
            )
        self.max_age_s = max_age_s
        self.clock = clock if clock is not None else SensorClock()
        self.resync_samples = resync_samples
        self.resync_spread_s = resync_spread_s
        self.counters = StreamCounters()
        self._history = history
        self._recent: deque[tuple[int, float]] = deque()
        self._recent_set: set[tuple[int, float]] = set()
        self._last: tuple[int, float] | None = None  # (seq, t) of the last accepted
        self._run: list[_Pending] = []

    def check(self, sample: SwingSample, arrival: float) -> Verdict:
        """Judge ``sample``, which arrived at ``arrival`` (the subscriber's clock, s)."""
        seq, t = sample.seq, sample.t
        key = (seq, t)
        if key in self._recent_set:
            # A copy: neither breaks nor extends a run of a new timeline.
            self.counters.duplicate += 1
            return Verdict(False, "duplicate")
        reason: StreamReason | None = None
        restart = False
        last = self._last
        if last is not None:
            if seq > last[0]:
                # Ticks of one serial read share its time: equal is in order, earlier is not.
                if t < last[1]:
                    reason = "time_backwards"
            elif t <= last[1]:
                reason = "out_of_order"
            else:
                restart = True
        if reason is None and self.clock.judge(t, arrival) == "future":
            reason = "future"
        if reason is not None:
            if not self._extend_run(seq, t, arrival):
                setattr(self.counters, reason, getattr(self.counters, reason) + 1)
                return Verdict(False, reason)
            # A new timeline: accept its newest sample and move the clock to the run's floor.
            self.clock.reanchor(min(p.offset for p in self._run), arrival)
            self._run.clear()
            self.counters.resyncs += 1
            return self._accept(seq, t, arrival, lost=0, restart=False, resync=True)
        self._run.clear()
        lost = 0
        if restart:
            self.counters.restarts += 1
        elif last is not None and seq > last[0] + 1:
            lost = seq - last[0] - 1
        return self._accept(seq, t, arrival, lost=lost, restart=restart, resync=False)

    def fresh(self, t_local: float | None, now: float) -> bool:
        """Whether a sample with ``t_local`` (from its :class:`Verdict`) is fresh at ``now``."""
        return t_local is not None and self.clock.settled and now - t_local <= self.max_age_s

    def reset(self) -> None:
        """Forget the stream and the clock (a new preflight)."""
        self._recent.clear()
        self._recent_set.clear()
        self._last = None
        self._run.clear()
        self.clock.reset()

    def _extend_run(self, seq: int, t: float, arrival: float) -> bool:
        """Add a rejected sample to the run; whether the run now makes a new timeline."""
        offset = arrival - t
        run = self._run
        if run:
            prev = run[-1]
            lo = min(offset, *(p.offset for p in run))
            hi = max(offset, *(p.offset for p in run))
            if not (seq > prev.seq and t >= prev.t and hi - lo <= self.resync_spread_s):
                run.clear()
        run.append(_Pending(seq, t, offset))
        return len(run) >= self.resync_samples

    def _accept(
        self, seq: int, t: float, arrival: float, *, lost: int, restart: bool, resync: bool
    ) -> Verdict:
        key = (seq, t)
        self._last = key
        self._recent.append(key)
        self._recent_set.add(key)
        if len(self._recent) > self._history:
            self._recent_set.discard(self._recent.popleft())
        t_local = self.clock.observe(t, arrival)
        age = max(0.0, arrival - t_local)
        settled = self.clock.settled
        stale = not settled or age > self.max_age_s
        c = self.counters
        c.accepted += 1
        c.lost += lost
        if not settled:
            c.unsettled += 1
        elif stale:
            c.stale += 1
        return Verdict(
            True, None, t_local, age, stale=stale, lost=lost, restart=restart, resync=resync
        )


@dataclass(frozen=True, slots=True)
class Received:
    """One message, as a :class:`SampleReceiver` took it.

    Attributes
    ----------
    kind : {"sample", "status", "rejected", "ignored"}
        ``sample`` (decoded; see ``verdict.accepted``), ``status``, ``rejected``
        (did not decode, or the stream refused it) or ``ignored`` (another topic).
    sample, status, verdict
        What was decoded, and the stream's verdict on a sample.
    reason : str or None
        The rule that refused it (a :class:`~swing_sensor.payload.PayloadError`
        reason or a :data:`StreamReason`).
    error : str or None
        For a rejection: the topic and what is wrong, for the log.
    """

    kind: Literal["sample", "status", "rejected", "ignored"]
    sample: SwingSample | None = None
    status: SwingStatus | None = None
    verdict: Verdict | None = None
    reason: str | None = None
    error: str | None = None


class SampleReceiver:
    """Decode and judge every message of the sensor's two topics.

    Parameters
    ----------
    sample_topic, status_topic
        The sensor's topics.
    stream
        The stream check (default: a :class:`SampleStream` with its defaults).

    Attributes
    ----------
    rejected : dict of str to int
        Messages refused, by reason (decoding and stream rules alike).
    last_error : str or None
        The most recent rejection, naming the topic and the field.
    received : int
        Messages handed in (any topic).
    """

    def __init__(
        self,
        sample_topic: str = SAMPLE_TOPIC,
        status_topic: str = STATUS_TOPIC,
        stream: SampleStream | None = None,
    ) -> None:
        self.sample_topic = sample_topic
        self.status_topic = status_topic
        self.stream = stream if stream is not None else SampleStream()
        self.rejected: dict[str, int] = {}
        self.last_error: str | None = None
        self.received = 0

    def receive(self, topic: str, payload: object, arrival: float) -> Received:
        """Take one message that arrived at ``arrival`` (the subscriber's clock, s)."""
        self.received += 1
        if topic not in (self.sample_topic, self.status_topic):
            return Received("ignored")
        if not isinstance(payload, bytes | bytearray | memoryview | str):
            kind = type(payload).__name__
            return self._reject(topic, "not_json", f"payload of type {kind}, expected bytes")
        try:
            if topic == self.status_topic:
                return Received("status", status=decode_status(payload))
            sample = decode_sample(payload)
        except PayloadError as exc:
            return self._reject(topic, exc.reason, str(exc))
        verdict = self.stream.check(sample, arrival)
        if verdict.reason is not None:
            why = _STREAM_WHY[verdict.reason]
            return self._reject(
                topic, verdict.reason, f"swing sample seq {sample.seq} t {sample.t:.6f}: {why}"
            )
        return Received("sample", sample=sample, verdict=verdict)

    def counts(self) -> dict[str, int]:
        """Every counter: ``received``, the stream's outcomes, ``rejected_REASON`` per reason."""
        c = self.stream.counters
        out = {
            "received": self.received,
            "accepted": c.accepted,
            "stale": c.stale,
            "unsettled": c.unsettled,
            "lost": c.lost,
            "restarts": c.restarts,
            "resyncs": c.resyncs,
        }
        for reason, n in sorted(self.rejected.items()):
            out[f"rejected_{reason}"] = n
        return out

    def _reject(self, topic: str, reason: str, message: str) -> Received:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        self.last_error = f"{topic}: {message}"
        return Received("rejected", reason=reason, error=self.last_error)
