"""How the swing sensor's clock relates to the receiver's, estimated from the stream (pure).

The model
---------
A sample stamped ``s`` on the Pi (``CLOCK_REALTIME``, Unix seconds, the time the
serial bytes were read) arrives at ``a`` on the receiver's clock (the ground
station passes ``time.monotonic()``)::

    a = s + theta + d,        d >= d_min >= 0

``theta`` is the offset between the two clocks. It is constant but for the
clocks' relative drift (two crystals: tens of ppm; NTP slewing: up to 500
ppm) and an occasional step of the Pi's clock (chrony's ``makestep`` at boot, a
manual ``date``). ``d`` is the transport delay (serial read -> broker ->
subscriber), never negative; ``d_min`` is its fastest delivery.

The estimate
------------
``o = a - s`` is ``theta`` plus a delay, so the offset is the lower envelope of
``o`` with a bounded slope::

    offset(a) = min(offset(a_prev) + max_drift * (a - a_prev), o)

It falls at once to a faster delivery and rises at most at ``max_drift`` (1000
ppm by default), so that the clocks may drift apart, but a broker that stalls
for ``T`` and then delivers its backlog moves the offset by only
``max_drift * T``: the backlog keeps its age. Until ``settle_samples`` samples
over ``settle_s`` have been seen the offset is not trusted (``settled`` is
false) and is then taken as a low quantile of their ``o``, which a few
mis-stamped samples cannot pull down. The drift is estimated as the slope of
the per-second minima of ``o`` over the last minute, for reporting (clocks
that drift apart faster than ``max_drift`` make samples look older, never
fresher: :attr:`SensorClock.drift_exceeded` says so).

Freshness
---------
A sample's time on the receiver's clock is ``t_local = s + offset`` (never
later than its arrival); its age at ``now`` is ``now - t_local``, which is at
least its age by arrival. A sample is fresh while the clock is settled and
that age is within the limit (the mission's ``swing_max_age_s``). The age
misses the constant part of the path delay (``d_min``, a few ms on WiFi), like
the arrival age misses the whole delay.

Steps and drift
---------------
A sample more than ``future_tolerance_s`` ahead of the offset (``o`` below
it, beyond what drift explains since the last sample) claims to come from the
future: :meth:`SensorClock.judge` says so and the receiver rejects it; a
single mis-stamped sample must not move the offset
(every later sample would look stale). A step of the Pi's clock, either way,
is recognised by :class:`swing_sensor.receiver.SampleStream` from a run of
consistent rejected samples, and :meth:`SensorClock.reanchor` then moves the
offset to the run's floor. A growth of the delay cannot be told apart from the
Pi's clock slewing back: both make samples stale until :meth:`SensorClock.reset`
(a new preflight). That is deliberate: a late sample taken for fresh is the
dangerous mistake. Keep the Pi's clock synchronised (chrony) before a flight.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Literal

__all__ = ["ClockJudgement", "ClockParams", "SensorClock"]

ClockJudgement = Literal["ok", "future"]


@dataclass(frozen=True, slots=True)
class ClockParams:
    """Tuning of :class:`SensorClock` (the defaults suit 100 Hz over WiFi).

    Attributes
    ----------
    max_drift : float
        Fastest rise of the offset, s/s (1e-3: two crystals and NTP slewing, with margin).
    future_tolerance_s : float
        How far ahead of the offset a sample may be before it is "from the future".
    settle_s, settle_samples : float, int
        Arrival span and sample count before the offset is trusted.
    settle_quantile : float
        The quantile of ``o`` taken as the offset when settling.
    drift_bin_s, drift_window_s, drift_min_bins : float, float, int
        The drift is the slope of per-bin minima of ``o`` over the window.
    """

    max_drift: float = 1e-3
    future_tolerance_s: float = 0.025
    settle_s: float = 1.0
    settle_samples: int = 20
    settle_quantile: float = 0.1
    drift_bin_s: float = 1.0
    drift_window_s: float = 60.0
    drift_min_bins: int = 10

    def __post_init__(self) -> None:
        for name in ("max_drift", "future_tolerance_s", "drift_bin_s", "drift_window_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"ClockParams.{name} must be a positive number, got {value!r}")
        if not (self.settle_s >= 0 and self.settle_samples >= 1):
            raise ValueError("ClockParams: settle_s >= 0 and settle_samples >= 1 are required")
        if not 0.0 <= self.settle_quantile < 1.0:
            raise ValueError("ClockParams.settle_quantile must be in [0, 1)")


class SensorClock:
    """The offset between the sensor's clock and the receiver's, from (sent, arrived) pairs.

    Parameters
    ----------
    params : ClockParams, optional

    Attributes
    ----------
    steps : int
        Re-anchorings after a step of the sensor's clock (:meth:`reanchor`).
    """

    def __init__(self, params: ClockParams | None = None) -> None:
        self.params = params or ClockParams()
        self.steps = 0
        self._offset: float | None = None
        self._at = 0.0  # receiver time of the last update of the offset
        self._settling: list[tuple[float, float]] = []  # (a, o) until settled
        self._bins: deque[tuple[float, float]] = deque()  # (bin start, min o)

    # -- the estimate -----------------------------------------------------------------

    @property
    def settled(self) -> bool:
        """Whether the offset is trusted (enough samples seen since the start or a reset)."""
        return self._offset is not None and not self._settling

    @property
    def offset(self) -> float | None:
        """Receiver time minus sensor time of the fastest recent delivery, s (None: no sample)."""
        return self._offset

    def predicted(self, a: float) -> float | None:
        """The offset at receiver time ``a`` before any new sample (it rises at ``max_drift``)."""
        if self._offset is None:
            return None
        return self._offset + self.params.max_drift * max(0.0, a - self._at)

    def local_time(self, s: float) -> float | None:
        """Sensor time ``s`` on the receiver's clock (``s + offset``), None before any sample."""
        return None if self._offset is None else s + self._offset

    @property
    def drift(self) -> float | None:
        """Estimated rate of change of the offset, s/s (None until enough data)."""
        bins = self._bins
        if len(bins) < self.params.drift_min_bins:
            return None
        n = len(bins)
        mean_a = math.fsum(b[0] for b in bins) / n
        mean_o = math.fsum(b[1] for b in bins) / n
        sxx = math.fsum((b[0] - mean_a) ** 2 for b in bins)
        if sxx <= 0.0:
            return None
        return math.fsum((b[0] - mean_a) * (b[1] - mean_o) for b in bins) / sxx

    @property
    def drift_exceeded(self) -> bool:
        """Whether the clocks drift apart faster than ``max_drift`` (ages read too old)."""
        d = self.drift
        return d is not None and abs(d) > self.params.max_drift

    # -- observations -------------------------------------------------------------------

    def judge(self, s: float, a: float) -> ClockJudgement:
        """Whether a sample stamped ``s`` arriving at ``a`` fits the clock relation.

        ``"future"``: it implies that the offset fell further than drift can
        explain since the last update (``max_drift`` times the time since, either
        way) plus ``future_tolerance_s``. Nothing is changed (see :meth:`observe`).
        """
        if not self.settled or self._offset is None:
            return "ok"
        p = self.params
        lowest = self._offset - p.max_drift * max(0.0, a - self._at) - p.future_tolerance_s
        return "future" if a - s < lowest else "ok"

    def observe(self, s: float, a: float) -> float:
        """Take in an accepted sample; returns its time on the receiver's clock (``t_local``)."""
        o = a - s
        p = self.params
        if self._settling or self._offset is None:
            self._settling.append((a, o))
            self._offset = o if self._offset is None else min(self._offset, o)
            first = self._settling[0][0]
            if len(self._settling) >= p.settle_samples and a - first >= p.settle_s:
                ranked = sorted(x for _, x in self._settling)
                self._offset = ranked[int(p.settle_quantile * len(ranked))]
                self._settling.clear()
        else:
            predicted = self._offset + p.max_drift * max(0.0, a - self._at)
            self._offset = min(predicted, o)
        self._at = max(self._at, a)
        self._add_to_bins(a, o)
        # s is ~1.8e9 (ulp 0.24 us): s + offset may round past a; never later than arrival.
        return min(a, s + self._offset)

    def reanchor(self, offset: float, a: float) -> None:
        """The sensor's clock stepped: the offset is now ``offset`` (from a run of samples)."""
        self._offset = offset
        self._at = a
        self._settling.clear()
        self._bins.clear()  # a step breaks the line the drift is fitted to
        self.steps += 1

    def reset(self) -> None:
        """Forget everything (a new preflight): the next samples settle the offset afresh."""
        self._offset = None
        self._at = 0.0
        self._settling.clear()
        self._bins.clear()

    def _add_to_bins(self, a: float, o: float) -> None:
        p = self.params
        start = math.floor(a / p.drift_bin_s) * p.drift_bin_s
        bins = self._bins
        if bins and bins[-1][0] == start:
            if o < bins[-1][1]:
                bins[-1] = (start, o)
        else:
            bins.append((start, o))
        while bins and bins[0][0] < start - p.drift_window_s:
            bins.popleft()
