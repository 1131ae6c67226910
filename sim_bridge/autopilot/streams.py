"""The telemetry schedule: which stream is due when, in sim time (no I/O).

Each stream has an interval (from ``[emulator.telemetry]``, changed by
SET_MESSAGE_INTERVAL) and a deadline; :meth:`StreamSchedule.due` names the
streams due at a step and moves their deadlines on. The bridge sleeps until
:attr:`StreamSchedule.next_urgent`: streams of :data:`DEFERRABLE_S` or longer
may wait for the loop's next wake-up (their sample still has its own sim time).
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.config import TelemetryConfig

__all__ = ["DEFERRABLE_S", "STREAMS", "StreamSchedule"]

#: stream name -> (message id, :class:`~sim_bridge.config.TelemetryConfig` field)
STREAMS: dict[str, tuple[int, str]] = {
    "HEARTBEAT": (mavlink.MAVLINK_MSG_ID_HEARTBEAT, "heartbeat_hz"),
    "SYS_STATUS": (mavlink.MAVLINK_MSG_ID_SYS_STATUS, "sys_status_hz"),
    "EXTENDED_SYS_STATE": (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, "extended_sys_state_hz"),
    "ATTITUDE_QUATERNION": (mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, "attitude_quaternion_hz"),
    "LOCAL_POSITION_NED": (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, "local_position_ned_hz"),
    "ODOMETRY": (mavlink.MAVLINK_MSG_ID_ODOMETRY, "odometry_hz"),
    "ATTITUDE": (mavlink.MAVLINK_MSG_ID_ATTITUDE, "attitude_hz"),
    "GLOBAL_POSITION_INT": (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, "global_position_int_hz"),
}
#: Streams this slow (<= 40 Hz) may wait for the loop's next wake-up.
DEFERRABLE_S = 0.025
_MIN_INTERVAL_S = 0.001  # at most one message per physics step
_EPS = 1e-9  # s: a deadline this close counts as reached (sums of periods round)


class StreamSchedule:
    """Intervals and deadlines of one vehicle's telemetry streams.

    Parameters
    ----------
    telemetry
        Default rates (Hz; 0 is off).
    """

    def __init__(self, telemetry: TelemetryConfig) -> None:
        self._default: dict[str, float] = {}
        for name, (_, cfg_field) in STREAMS.items():
            hz = getattr(telemetry, cfg_field)
            self._default[name] = 1.0 / hz if hz > 0 else math.inf
        self._intervals = dict(self._default)
        self._next_due: dict[str, float] = {}
        #: Where each stream's grid starts (``stagger``): a changed interval keeps it, so
        #: streams of one rate stay on one step (one wake-up per period, ages in step).
        self._origin: dict[str, float] = {}
        self._ids = {name: msgid for name, (msgid, _) in STREAMS.items()}
        self._names = {msgid: name for name, msgid in self._ids.items()}
        #: Earliest deadline of any stream (most steps send nothing).
        self.next_any = -math.inf
        #: Earliest deadline of a stream that may not wait for a wake-up.
        self.next_urgent = -math.inf

    def name_of(self, msgid: int) -> str | None:
        """The stream of message ``msgid``, or ``None``."""
        return self._names.get(msgid)

    def interval(self, name: str) -> float:
        """Current interval of stream ``name`` (s; inf when off)."""
        return self._intervals[name]

    def due(self, t: float) -> list[int]:
        """Message ids of the streams due at sim time ``t``; their deadlines move on."""
        if t + _EPS < self.next_any:
            return []
        out = []
        for name, iv in self._intervals.items():
            if iv == math.inf:
                continue
            due = self._next_due.get(name, t)
            if t + _EPS >= due:
                # Deadline schedule; after a stall, restart from now instead of bursting.
                self._next_due[name] = due + iv if due + iv > t else t + iv
                out.append(self._ids[name])
        self._recompute(t)
        return out

    def _recompute(self, t: float) -> None:
        due, intervals = self._next_due, self._intervals.items()
        self.next_any = min(
            (due.get(n, t) for n, iv in intervals if iv != math.inf), default=math.inf
        )
        self.next_urgent = min(
            (due.get(n, t) for n, iv in intervals if iv < DEFERRABLE_S), default=math.inf
        )

    def set_interval(self, name: str, interval_us: float, t: float) -> bool:
        """SET_MESSAGE_INTERVAL semantics: -1 off, 0 default, else microseconds; False if bad."""
        if interval_us < -1:
            return False
        if interval_us == -1:
            self._intervals[name] = math.inf
        elif interval_us == 0:
            self._intervals[name] = self._default[name]
        else:
            self._intervals[name] = max(interval_us * 1e-6, _MIN_INTERVAL_S)
        iv, origin = self._intervals[name], self._origin.get(name)
        if origin is None or iv == math.inf:
            due = t
        else:
            # The first deadline at or after t on the stream's own grid (not at t: the
            # request's arrival would set a phase of its own).
            due = origin + math.ceil((t - origin) / iv - 1e-6) * iv
        self._next_due[name] = due
        self.next_any = min(self.next_any, due)
        self.next_urgent = min(self.next_urgent, due)
        return True

    def interval_us(self, name: str) -> int:
        """GET_MESSAGE_INTERVAL's answer for stream ``name`` (us; -1 when off)."""
        iv = self._intervals[name]
        return -1 if math.isinf(iv) else int(round(iv * 1e6))

    def stagger(self, t_first: float, spacing: float) -> None:
        """Deadlines from ``t_first``: ATTITUDE_QUATERNION there, LOCAL_POSITION_NED two
        ``spacing`` later, the other streams three (see :meth:`Autopilot.stagger
        <sim_bridge.autopilot.Autopilot.stagger>`)."""
        offsets = {"ATTITUDE_QUATERNION": 0.0, "LOCAL_POSITION_NED": 2.0 * spacing}
        for name in self._intervals:
            self._next_due[name] = self._origin[name] = t_first + offsets.get(name, 3.0 * spacing)
        self.next_any = t_first
        self.next_urgent = t_first
