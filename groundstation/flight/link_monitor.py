"""The flight's view of its links: both WiFi hops and the swing sensor's, live and in the log.

:class:`LinkMonitor` runs on the event loop every 0.1 s. It takes the ground
routers' JSON status (:class:`~groundstation.flight.ground_routers.GroundRouters`),
their deaths and restarts, the vehicle routers' NAMED_VALUE_INT (through each
vehicle link) and the telemetry's arrival, feeds one
:class:`~groundstation.flight.link_health.LinkHealth` per vehicle, and

* logs what changes as mission events (frames rejected and who claimed to send
  them, frames of another system id, gaps, watchdog trips, a router that died);
* records ``/link/health`` once a second: both hops (loss each way, RTT, rejections,
  gaps, signing at each end) and the swing link (the receiver's counters by reason,
  the sensor clock's offset, drift and steps, ``drift_exceeded``);
* gives the live view its links line, the watch whether a vehicle's router
  watchdog holds it, and the mission policy ``policy.link_degraded`` when a hop is
  beyond ``limits.max_link_loss`` or ``limits.max_link_rtt_ms``.

It never raises into the flight: a failing poll is counted and logged once.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol

from groundstation.flight.config import LimitsConfig, PolicyAction, PolicyConfig
from groundstation.flight.ground_routers import GroundRouters
from groundstation.flight.link_health import LinkHealth, LinkNote
from groundstation.flight.phases import EventKind
from groundstation.flight.vehicle_link import StateSample
from groundstation.flight.vehicle_messages import VehicleMessages
from groundstation.flightlog import schema as logschema

__all__ = ["LinkMonitor", "MonitoredVehicle", "MonitoredSwing"]

#: A STATUSTEXT of the vehicle's router about its watchdog this recent means it holds the vehicle.
TRIP_TEXT_S = 5.0
_KIND = {"fault": EventKind.FAULT, "warning": EventKind.WARNING, "info": EventKind.INFO}


class MonitoredVehicle(Protocol):
    @property
    def index(self) -> int: ...

    @property
    def system_id(self) -> int: ...

    @property
    def state(self) -> StateSample | None: ...

    @property
    def messages(self) -> VehicleMessages: ...


class MonitoredSwing(Protocol):
    def health(self) -> dict[str, Any]: ...

    def describe(self) -> str: ...

    @property
    def secure(self) -> bool: ...


class LinkMonitor:
    """See the module docstring.

    Parameters
    ----------
    vehicles, swing
        The flight's links.
    routers
        The ground routers (None: MAVSDK connects to the vehicles itself).
    limits, policy
        ``[limits]`` (``max_link_loss``, ``max_link_rtt_ms``) and ``[policy]``.
    event, record
        The flight's log: ``event(kind, **fields)``, ``record(topic, message)``.
    signing
        How the hops are signed, in words (``on``, ``OFF (--insecure)``, ``none (no routers)``).
    """

    def __init__(
        self,
        vehicles: Sequence[MonitoredVehicle],
        swing: MonitoredSwing,
        routers: GroundRouters | None,
        limits: LimitsConfig,
        policy: PolicyConfig,
        *,
        event: Callable[..., None],
        record: Callable[[str, Mapping[str, Any]], None],
        signing: str,
        period_s: float = 0.1,
        health_period_s: float = 1.0,
    ) -> None:
        self.vehicles = list(vehicles)
        self.swing = swing
        self.routers = routers
        self.limits = limits
        self.policy = policy
        self._event = event
        self._record = record
        self.signing = signing
        self.period_s = period_s
        self.health_period_s = health_period_s
        self.health = [LinkHealth(v.index, v.system_id) for v in self.vehicles]
        self._router_t = [0.0 for _ in self.vehicles]
        self._restarts = [0 for _ in self.vehicles]
        self._next_health = 0.0
        self._degraded: str | None = None
        self.errors = 0
        self._task: asyncio.Task[None] | None = None

    # -- one poll ----------------------------------------------------------------------------

    def poll(self, now: float | None = None) -> None:
        """Take what the links said since the last poll (see the module docstring)."""
        now = time.monotonic() if now is None else now
        if self.routers is not None:
            while self.routers.events:
                ev = self.routers.events.popleft()
                if ev.kind == "fault":
                    self._event(EventKind.FAULT, reason=f"vehicle {ev.index + 1}: {ev.message}")
                else:
                    self._event(EventKind.INFO, message=f"vehicle {ev.index + 1}: {ev.message}")
            for r, h in zip(self.routers.routers, self.health, strict=True):
                if r.restarts != self._restarts[r.index]:
                    self._restarts[r.index] = r.restarts
                    h.ground_router_restarted(now)
                if r.status is not None and r.status_t > self._router_t[r.index]:
                    self._router_t[r.index] = r.status_t
                    self._notes(h.router_status(now, r.status))
        for v, h in zip(self.vehicles, self.health, strict=True):
            named = v.messages.named
            while named:
                nv = named.popleft()
                self._notes(h.named_value(nv.t_mono, nv.compid, nv.name, nv.value))
            s = v.state
            self._notes(h.telemetry(now, None if s is None else s.t_mono))
        self._judge(now)
        if now >= self._next_health:
            self._next_health = now + self.health_period_s
            self._record(logschema.LINK_HEALTH_TOPIC, self.snapshot(now))

    def _notes(self, notes: list[LinkNote]) -> None:
        for n in notes:
            if n.kind == "fault":
                self._event(EventKind.FAULT, reason=n.message, details=dict(n.details))
            else:
                self._event(_KIND[n.kind], message=n.message, details=dict(n.details))

    def _judge(self, now: float) -> None:
        why = next(
            (
                r
                for r in (
                    h.degraded(self.limits.max_link_loss, self.limits.max_link_rtt_ms)
                    for h in self.health
                )
                if r
            ),
            None,
        )
        if why and not self._degraded:
            self._event(
                EventKind.WARNING,
                message=f"link degraded: {why} (policy.link_degraded = "
                f"{self.policy.link_degraded.value})",
            )
        elif self._degraded and not why:
            self._event(EventKind.INFO, message=f"link within limits again ({self._degraded})")
        self._degraded = why

    # -- what others read --------------------------------------------------------------------

    def decision(self, _now: float) -> tuple[PolicyAction, str] | None:
        """``policy.link_degraded`` while a hop is beyond the limits, None otherwise."""
        if self._degraded is None:
            return None
        return self.policy.link_degraded, f"link degraded: {self._degraded}"

    def tripped(self, index: int, now: float) -> bool:
        """Whether vehicle ``index`` is held because its link was lost.

        Its router reports its watchdog holding it, or its ground router died lately:
        then no setpoint reached it, and the hold may show in its heartbeat before
        the router's report of the trip arrives over the new ground router.
        """
        if self.routers is not None:
            died = self.routers.routers[index].died_t
            if died is not None and now - died <= TRIP_TEXT_S:
                return True
        h = self.health[index]
        if h.watchdog_state in (2, 3):  # tripped, locked
            return True
        t = self.vehicles[index].messages.last_trip_text_t
        return t is not None and now - t <= TRIP_TEXT_S

    def snapshot(self, now: float) -> dict[str, Any]:
        """The ``/link/health`` message."""
        swing: dict[str, Any]
        try:
            swing = self.swing.health()
        except Exception as e:  # noqa: BLE001 - a fake or a broken link must not stop the log
            swing = {"error": repr(e)}
        return {
            "signing": self.signing,
            "vehicles": [h.snapshot(now) for h in self.health],
            "ground_routers": None
            if self.routers is None
            else [
                {"name": r.name, "pid": r.pid, "alive": r.alive, "restarts": r.restarts}
                for r in self.routers.routers
            ],
            "degraded": self._degraded,
            "swing": swing,
        }

    def summary(self) -> str:
        """The live view's links line."""
        hops = " | ".join(h.summary() for h in self.health)
        restarts = sum(r.restarts for r in self.routers.routers) if self.routers is not None else 0
        extra = f" | router restarts {restarts}" if restarts else ""
        try:
            mqtt = "mqtt ok" if self.swing.secure else "mqtt INSECURE"
        except Exception:  # noqa: BLE001
            mqtt = "mqtt ?"
        return f"signing {self.signing} | {hops}{extra} | {mqtt}"

    # -- the task ----------------------------------------------------------------------------

    async def run(self) -> None:
        """Poll every ``period_s`` until cancelled; a failing poll is counted, logged once."""
        while True:
            try:
                self.poll()
            except Exception as e:  # noqa: BLE001 - the monitor must not end the flight
                self.errors += 1
                if self.errors == 1:
                    self._event(EventKind.WARNING, message=f"link monitor: {e!r}")
            await asyncio.sleep(self.period_s)

    def start(self) -> None:
        self._task = asyncio.create_task(self.run(), name="link-monitor")

    async def stop(self) -> None:
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(BaseException):
                await task
        with contextlib.suppress(Exception):
            self.poll()
