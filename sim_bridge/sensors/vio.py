"""Visual-inertial odometry: the position/velocity estimate each autopilot flies on.

Truth is sampled at ``rate_hz`` with white noise and a constant bias added,
and becomes visible ``latency_s`` later (the camera-to-estimate delay of a
VIO pipeline). Pure: the caller passes sim time and the true state.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim_bridge.config import VioConfig

__all__ = ["VioEstimate", "VioSensor"]


@dataclass(frozen=True)
class VioEstimate:
    """One estimate (ENU): the time it describes, position and velocity."""

    t: float
    position: NDArray[np.float64]
    velocity: NDArray[np.float64]


class VioSensor:
    """Delayed, noisy, biased view of one vehicle's position and velocity.

    Parameters
    ----------
    config
        Rate, latency, noise and bias.
    rng
        Seeded generator (each vehicle its own).
    """

    def __init__(self, config: VioConfig, rng: np.random.Generator) -> None:
        self.config = config
        self._rng = rng
        self._period = 1.0 / config.rate_hz
        self._next_sample = -np.inf
        self._pending: deque[VioEstimate] = deque()
        self._latest: VioEstimate | None = None
        self._pos_bias = np.asarray(config.position_bias_m, dtype=float)
        self._vel_bias = np.asarray(config.velocity_bias_mps, dtype=float)
        self._noise: NDArray[np.float64] = np.zeros((0, 6))
        self._k = 0

    def update(self, t: float, position: ArrayLike, velocity: ArrayLike) -> bool:
        """Feed the true state at sim time ``t``; True if a new estimate became visible."""
        c = self.config
        if t >= self._next_sample:
            self._next_sample = max(self._next_sample + self._period, t + 0.5 * self._period)
            n = self._next_noise()
            p = np.asarray(position, dtype=float) + self._pos_bias + n[:3]
            v = np.asarray(velocity, dtype=float) + self._vel_bias + n[3:]
            self._pending.append(VioEstimate(t, p, v))
        fresh = False
        # 1e-9: a sample taken exactly latency_s ago is due now despite rounding.
        while self._pending and self._pending[0].t + c.latency_s <= t + 1e-9:
            self._latest = self._pending.popleft()
            fresh = True
        return fresh

    def _next_noise(self) -> NDArray[np.float64]:
        # Drawn in batches: one generator call per ~10 s of samples instead of two per sample.
        if self._k >= len(self._noise):
            c = self.config
            std = np.array([c.position_noise_m] * 3 + [c.velocity_noise_mps] * 3)
            self._noise = self._rng.standard_normal((1024, 6)) * std
            self._k = 0
        self._k += 1
        row: NDArray[np.float64] = self._noise[self._k - 1]
        return row

    def start_at(self, t: float) -> None:
        """Take the first sample at sim time ``t`` (sets the sampling phase)."""
        self._next_sample = t

    def next_due(self) -> float:
        """Sim time of the next sample or publication (when :meth:`update` has work)."""
        if self._pending:
            return min(self._next_sample, self._pending[0].t + self.config.latency_s - 1e-9)
        return self._next_sample

    def due(self, t: float) -> bool:
        """True if :meth:`update` at ``t`` would take a sample or publish one."""
        return t >= self._next_sample or (
            bool(self._pending) and self._pending[0].t + self.config.latency_s <= t + 1e-9
        )

    @property
    def latest(self) -> VioEstimate | None:
        """The newest visible estimate, or ``None`` before the first one."""
        return self._latest

    def valid(self, t: float, max_age: float = 0.5) -> bool:
        """An estimate exists and describes the state at most ``max_age`` s before ``t``."""
        return self._latest is not None and t - self._latest.t <= max_age
