"""The MAVLink router of the companion computer: the forwarding core and its parts.

One flight-controller link, one or more ground-station links. Every datagram
or serial read is split into frames by :class:`onboard.framing.MavFramer`;
valid frames are forwarded as their original bytes (GCS -> FC: to the flight
controller; FC -> GCS: to every ground station), malformed pieces are dropped
and counted (:mod:`onboard.stats`).

The router is put together from parts with one job each:

* :class:`Router` (here): opens and closes the links, forwards and counts;
* :class:`onboard.gate.OffboardGate`: the watchdog on the wire; it sees the
  autopilot's HEARTBEAT and the ground stations' setpoints, may withhold them
  and command a failsafe;
* :class:`onboard.reporter.Reporter`: events and counters to the log, the
  ground stations and the status outputs.

Forwarding happens in the socket callback itself (no queue, no task
switch): that is what keeps the added latency small.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
from collections.abc import Callable
from typing import Any, Protocol

from onboard.config import RouterConfig
from onboard.endpoints import DataCallback, EndpointSpec, Link, StateCallback, make_link
from onboard.errors import ConfigError
from onboard.framing import MavFramer
from onboard.gate import OffboardGate, Vehicle
from onboard.messages import INSPECTED, OwnFrames
from onboard.reporter import Reporter
from onboard.stats import DirectionCounters

__all__ = ["LinkFactory", "Router"]

log = logging.getLogger(__name__)


class LinkFactory(Protocol):
    """Makes the adapter of an endpoint (:func:`onboard.endpoints.make_link`)."""

    def __call__(
        self,
        spec: EndpointSpec,
        on_data: DataCallback,
        on_state: StateCallback,
        *,
        reopen_s: float = ...,
    ) -> Link: ...


class Router:
    """The router daemon's core, as an async context manager.

    Parameters
    ----------
    config
        Endpoints, identities, watchdog and status settings. ``fc`` and at
        least one ``gcs`` endpoint are required.
    clock
        Monotonic clock in seconds (injectable for tests).
    link_factory
        Makes the link of each endpoint (tests pass links that record what is sent).

    Attributes
    ----------
    up, down : DirectionCounters
        Traffic FC -> GCS and GCS -> FC.
    vehicle : Vehicle
        What the router learned about the vehicle.
    gate : OffboardGate
        The watchdog on the wire.
    reporter : Reporter
        The way out for events (and the place to add status listeners).

    Examples
    --------
    >>> async def main(cfg):                                  # doctest: +SKIP
    ...     async with Router(cfg) as router:
    ...         print(router.fc_address, router.gcs_addresses)
    ...         await router.wait_closed()
    """

    def __init__(
        self,
        config: RouterConfig,
        *,
        clock: Callable[[], float] = time.monotonic,
        link_factory: LinkFactory = make_link,
    ) -> None:
        if config.fc is None:
            raise ConfigError("--fc", "a flight-controller endpoint is required")
        if not config.gcs:
            raise ConfigError("--gcs", "at least one ground-station endpoint is required")
        self.config = config
        self.clock = clock
        self.up = DirectionCounters("fc->gcs")
        self.down = DirectionCounters("gcs->fc")
        self.fc_link_up = True
        own = OwnFrames(config.sysid or 1, config.compid)
        self.vehicle = Vehicle(config.sysid)
        self.reporter = Reporter(own, self._send_gcs, clock)
        self._fc = link_factory(
            config.fc, self._from_fc, self._link_state, reopen_s=config.serial_reopen_s
        )
        self._gcs = [link_factory(g, self._from_gcs, self._link_state) for g in config.gcs]
        self.gate = OffboardGate(
            config.watchdog,
            self.vehicle,
            own,
            send_fc=self._fc.send,
            report=self.reporter.report,
            clock=clock,
        )
        self._fc_framer = MavFramer(
            datagram=config.fc.kind != "serial", malformed=self.up.malformed, decode=INSPECTED
        )
        self._gcs_framers = {
            g: MavFramer(datagram=True, malformed=self.down.malformed, decode=INSPECTED)
            for g in self._gcs
        }
        self._status_task: asyncio.Task[None] | None = None
        self._closed = asyncio.Event()

    # -- lifecycle -------------------------------------------------------------

    async def __aenter__(self) -> Router:
        self._closed.clear()
        opened: list[Link] = []
        try:
            for link in (self._fc, *self._gcs):
                await link.open()
                opened.append(link)
        except BaseException:
            for link in opened:
                link.close()
            raise
        self.reporter.start()
        self.gate.start()
        self._status_task = asyncio.get_running_loop().create_task(
            self._status_loop(), name="onboard-status"
        )
        log.info(
            "router %s: fc %s <-> gcs %s",
            self.config.name,
            self.fc_address,
            ", ".join(self.gcs_addresses),
        )
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def close(self) -> None:
        """Stop the timers and tasks and close every link."""
        await self.gate.stop()
        task, self._status_task = self._status_task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        self._fc.close()
        for g in self._gcs:
            g.close()
        self._closed.set()

    async def wait_closed(self) -> None:
        """Wait until :meth:`close` has run."""
        await self._closed.wait()

    @property
    def fc_address(self) -> str:
        """The flight-controller endpoint as opened."""
        return self._fc.address

    @property
    def gcs_addresses(self) -> list[str]:
        """The ground-station endpoints as opened."""
        return [g.address for g in self._gcs]

    # -- forwarding (runs in the socket / serial callbacks) -------------------

    def _from_fc(self, link: Link, data: bytes) -> None:
        now = self.clock()
        out: list[bytes] = []
        counters = self.up
        gate = self.gate
        for frame in self._fc_framer.feed(data):
            raw = frame.raw
            counters.count_frame(frame.sysid, frame.compid, frame.seq, len(raw))
            # Only decoded frames (heartbeats, commands, acks) concern the gate.
            if frame.msg is not None and not gate.from_fc(now, frame):
                continue
            out.append(raw)
        if out:
            payload = out[0] if len(out) == 1 else b"".join(out)
            for g in self._gcs:
                if g.send(payload):
                    counters.forwarded += len(out)
                else:
                    counters.send_errors += 1
        gate.flush()

    def _from_gcs(self, link: Link, data: bytes) -> None:
        now = self.clock()
        out: list[bytes] = []
        counters = self.down
        gate = self.gate
        for frame in self._gcs_framers[link].feed(data):
            counters.count_frame(frame.sysid, frame.compid, frame.seq, len(frame.raw))
            if not gate.from_gcs(now, frame, out):
                counters.blocked += 1
        if out:
            payload = out[0] if len(out) == 1 else b"".join(out)
            if self._fc.send(payload):
                counters.forwarded += len(out)
            else:
                counters.send_errors += 1
        gate.flush()

    def _send_gcs(self, frame: bytes) -> None:
        for g in self._gcs:
            g.send(frame)

    def _link_state(self, link: Link, up: bool, detail: str) -> None:
        if link is self._fc:
            self.fc_link_up = up
            # A reopened serial port starts a fresh stream.
            self._fc_framer.reset()
        self.reporter.report(6 if up else 3, f"link {'up' if up else 'down'}: {detail}")

    # -- status --------------------------------------------------------------------

    async def _status_loop(self) -> None:
        while True:
            await asyncio.sleep(self.config.status_interval_s)
            log.info("%s | %s | %s", self.up.summary(), self.down.summary(), self.gate.summary())
            self.reporter.send_named_values(self.named_values())

    def named_values(self) -> list[tuple[str, int]]:
        """The counters sent to the ground stations as NAMED_VALUE_INT."""
        wd = self.gate.watchdog
        return [
            ("obr_up", self.up.frames),
            ("obr_down", self.down.frames),
            ("obr_bad", self.up.malformed_total + self.down.malformed_total),
            ("obr_gaps", self.up.seq_gaps + self.down.seq_gaps),
            ("obr_wdg", self.gate.state_index()),
            ("obr_trips", wd.trips),
        ]

    def status(self) -> dict[str, Any]:
        """JSON-ready snapshot of counters, watchdog and recent events."""
        up = self.up.to_dict()
        down = self.down.to_dict()
        up["send_errors"] += sum(g.send_errors for g in self._gcs)
        down["send_errors"] += self._fc.send_errors
        up["dropped_bytes"] = self._fc_framer.dropped_bytes
        down["dropped_bytes"] = sum(f.dropped_bytes for f in self._gcs_framers.values())
        return {
            "name": self.config.name,
            "uptime_s": round(self.reporter.uptime_s(), 3),
            "vehicle_sysid": self.vehicle.sysid,
            "fc": {"endpoint": self.fc_address, "link_up": self.fc_link_up},
            "gcs": self.gcs_addresses,
            "internal_errors": sum(link.internal_errors for link in (self._fc, *self._gcs)),
            "fc_to_gcs": up,
            "gcs_to_fc": down,
            "watchdog": self.gate.status(),
            "events": self.reporter.events(),
        }

    def status_json(self) -> str:
        """:meth:`status` as compact JSON."""
        return json.dumps(self.status(), separators=(",", ":"))
