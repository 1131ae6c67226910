"""The flight's one way into its log: stamp, hand to the sink, never raise; drain the links.

Every producer of a flight (the control tick, the sequencer's events, the truth
channel, the links' sample histories) records through one :class:`LogPump`:

* :meth:`LogPump.record` stamps the message's log time from the sink's clock and
  hands it to the :class:`~groundstation.flightlog.sink.LogSink`. The sink holds
  the one queue in front of the writer and the one drop counter
  (:attr:`LogPump.dropped`); a message the sink refuses (it cannot be encoded)
  is counted per topic in :attr:`LogPump.errors`, never raised into the tick.
* :meth:`LogPump.event` is a ``/mission/event`` in the flight's current phase.
* :meth:`LogPump.drain`, every 20 ms on the event loop, turns what the links
  received since (position samples paired with the newest attitude before them,
  status changes, swing samples, broker outages) into messages stamped with their
  receive times. The drain task restarts itself (and says so) if it ever ends.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol

from groundstation.flight.phases import EventKind
from groundstation.flight.swing_link import LinkChange, LinkEvent, SwingReading
from groundstation.flight.vehicle_link import (
    AttitudeSample,
    StateSample,
    StatusEvent,
    VehicleStatus,
)
from groundstation.flight.vehicle_messages import VehicleMessages, severity_name
from groundstation.flightlog import schema as logschema
from groundstation.flightlog.sink import LogSink

__all__ = ["LogPump", "RecordedVehicle", "RecordedSwing"]


class RecordedVehicle(Protocol):
    """What the pump reads of a vehicle link: everything received since the last drain."""

    @property
    def status(self) -> VehicleStatus: ...

    @property
    def state_history(self) -> deque[StateSample]: ...

    @property
    def attitude_history(self) -> deque[AttitudeSample]: ...

    @property
    def status_events(self) -> deque[StatusEvent]: ...

    @property
    def messages(self) -> VehicleMessages: ...


class RecordedSwing(Protocol):
    """What the pump reads of the swing link."""

    @property
    def history(self) -> deque[SwingReading]: ...

    @property
    def events(self) -> deque[LinkEvent]: ...


class LogPump:
    """Records one flight into ``sink`` (see the module docstring).

    Parameters
    ----------
    sink
        Where the messages go.
    phase
        The flight's current phase (for events that do not name one).
    period_s
        How often :meth:`run` drains the links.
    """

    def __init__(
        self, sink: LogSink, phase: Callable[[], str] = lambda: "idle", *, period_s: float = 0.02
    ) -> None:
        self.sink = sink
        self.phase = phase
        self.period_s = period_s
        #: Messages the sink refused, per topic (``drain``/``drainer``: the pump's own failures).
        self.errors: dict[str, int] = {}
        self.last_error: str | None = None
        self._vehicles: Sequence[RecordedVehicle] = ()
        self._swing: RecordedSwing | None = None
        self._last_attitude: list[AttitudeSample | None] = [None, None]
        self._task: asyncio.Task[None] | None = None
        self._stopping = False

    @property
    def dropped(self) -> int:
        """Messages the sink took but could not write (the flight's one drop counter)."""
        return self.sink.dropped

    def _count(self, key: str, failure: BaseException | str) -> None:
        self.errors[key] = self.errors.get(key, 0) + 1
        if isinstance(failure, str):
            self.last_error = failure
        else:
            self.last_error = f"{key}: {type(failure).__name__}: {failure}"

    # -- producers -------------------------------------------------------------------------

    def record(self, topic: str, message: Mapping[str, Any], t_mono: float | None = None) -> None:
        """Log ``message`` on ``topic`` at ``t_mono`` (monotonic s; None: now). Never raises."""
        clock = self.sink.clock
        t_ns = clock.now_ns() if t_mono is None else clock.log_time_ns(t_mono)
        try:
            self.sink.record(topic, t_ns, message)
        except Exception as e:  # noqa: BLE001 - one bad message must not end the log or the tick
            self._count(topic, e)

    def event(self, kind: str, **fields: Any) -> None:
        """A ``/mission/event`` (``phase``: the flight's current one unless given)."""
        fields.setdefault("phase", self.phase())
        self.record(logschema.MISSION_EVENT_TOPIC, {"event": kind, **fields})

    def health(self) -> dict[str, Any]:
        """The log's health for the flight's end event."""
        error = self.sink.error
        return {
            "log_errors": dict(self.errors),
            "log_last_error": self.last_error,
            "log_dropped": self.dropped,
            "log_writer_error": None if error is None else str(error),
        }

    # -- the links' histories ----------------------------------------------------------------

    def attach(self, vehicles: Sequence[RecordedVehicle], swing: RecordedSwing | None) -> None:
        """Drain these links from now on."""
        self._vehicles = vehicles
        self._swing = swing

    def drain(self) -> None:
        """Log every sample and status change the links received since the last call."""
        for i, v in enumerate(self._vehicles):
            self._drain_vehicle(i, v)
        if self._swing is not None:
            self._drain_swing(self._swing)

    def _drain_vehicle(self, i: int, v: RecordedVehicle) -> None:
        topic = logschema.VEHICLE_TELEMETRY_TOPICS[i]
        att = self._last_attitude[i]
        st = v.status
        while v.state_history:
            s = v.state_history.popleft()
            # Pair each position sample with the newest attitude received before it.
            while v.attitude_history and v.attitude_history[0].t_mono <= s.t_mono:
                att = v.attitude_history.popleft()
            self.record(
                topic,
                {
                    "vehicle": i + 1,
                    "position": s.position,
                    "velocity": s.velocity,
                    "attitude": None if att is None else att.q_enu_flu,
                    "armed": st.armed,
                    "flight_mode": st.flight_mode.name,
                    "landed_state": st.landed_state.value,
                    "health_ok": st.health_ok,
                    "connected": st.connected,
                },
                s.t_mono,
            )
        self._last_attitude[i] = att
        while v.status_events:
            ev = v.status_events.popleft()
            self.event(
                EventKind.INFO,
                message=f"vehicle {i + 1} {ev.name}: {ev.value}",
                details={ev.name: ev.value},
            )
        texts = v.messages.texts
        while texts:
            t = texts.popleft()
            # The autopilot's refusals and failsafes, a router's watchdog or insecure warning.
            self.record(
                logschema.MISSION_EVENT_TOPIC,
                {
                    "event": EventKind.WARNING if t.severity <= 4 else EventKind.INFO,
                    "phase": self.phase(),
                    "message": f"vehicle {i + 1} {t.source}: {t.text}",
                    "details": {
                        "statustext": t.text,
                        "source": t.source,
                        "compid": t.compid,
                        "severity": severity_name(t.severity),
                    },
                },
                t.t_mono,
            )

    def _drain_swing(self, sw: RecordedSwing) -> None:
        while sw.events:
            link = sw.events.popleft()
            if link.change in (LinkChange.DISCONNECTED, LinkChange.FAULT):
                self.event(EventKind.FAULT, reason=f"swing sensor link: {link.message}")
            elif link.change is LinkChange.DRIFT_EXCEEDED:
                self.event(EventKind.WARNING, message=f"swing sensor link: {link.message}")
            else:
                self.event(EventKind.INFO, message=f"swing sensor link: {link.message}")
        wall_minus_mono = time.time() - time.monotonic()
        while sw.history:
            r = sw.history.popleft()
            s = r.sample
            self.record(
                logschema.SWING_TOPIC,
                {
                    "swing_angle": s.swing_angle,
                    "swing_rate": s.swing_rate,
                    "seq": s.seq,
                    "sensor_time_s": s.t,
                    "quality": s.quality,
                    "calibrated": s.quality != "uncalibrated",
                    # By arrival against the sensor's wall clock, and by the sensor clock model.
                    "age_s": (r.arrival + wall_minus_mono) - s.t,
                    "age_sensor_s": r.arrival - r.t_mono,
                },
                r.arrival,
            )

    # -- the drain task ------------------------------------------------------------------------

    async def run(self) -> None:
        """Drain every ``period_s``, forever; a failing drain is counted and retried."""
        pump = getattr(self.sink, "pump", None)  # a writer in another process: send the batch
        while True:
            try:
                self.drain()
                if pump is not None:
                    pump()
            except Exception as e:  # noqa: BLE001 - keep logging whatever else arrives
                self._count("drain", e)
            await asyncio.sleep(self.period_s)

    def start(self) -> None:
        """Run :meth:`run` as a task of the running event loop."""
        self._stopping = False
        self._task = asyncio.create_task(self.run(), name="log-pump")
        self._task.add_done_callback(self._ended)

    def _ended(self, task: asyncio.Task[None]) -> None:
        # The drainer never ends on its own: if it did, the log would silently stop
        # growing. Restart it and say so.
        if self._stopping or task is not self._task:
            return
        why = "cancelled" if task.cancelled() else repr(task.exception())
        self._count("drainer", f"drainer ended: {why}")
        self.event(EventKind.FAULT, reason=f"log drainer ended ({why}); restarted")
        self.start()

    @property
    def running(self) -> bool:
        """Whether the drain task is alive."""
        return self._task is not None and not self._task.done()

    async def stop(self) -> None:
        """End the drain task (a last :meth:`drain` is the caller's)."""
        self._stopping = True
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(BaseException):
                await task
