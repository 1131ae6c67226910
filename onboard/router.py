"""The MAVLink router: the forwarding core and its parts, in either of its two roles.

One *local* link (trusted) and one or more *network* links (the signed WiFi hop):

* vehicle role (the companion computer): local = the flight controller (serial),
  network = the ground station(s);
* ground role (the ground-station laptop, one router per vehicle): local = MAVSDK
  on loopback (it cannot sign), network = the vehicle's router.

Every datagram or serial read is split into frames by
:class:`onboard.framing.MavFramer`; malformed pieces are dropped and counted
(:mod:`onboard.stats`). Frames from the network side are verified first
(:class:`onboard.hop.SignedHop`): the unsigned, the badly signed and the replayed
go no further. Valid frames are forwarded -- from the local side to every
network link, signed; from any network link to the local side, as their
original bytes.

The router is put together from parts with one job each:

* :class:`Router` (here): opens and closes the links, forwards and counts;
* :class:`onboard.hop.SignedHop`: signs what goes out to the network, admits
  what comes in from it;
* :class:`onboard.gate.OffboardGate`: the watchdog on the wire (vehicle role);
  it sees the autopilot's HEARTBEAT and the ground stations' setpoints, may
  withhold them and command a failsafe;
* :class:`onboard.linkprobe.LinkProbe`: the hop's round-trip time (TIMESYNC);
* :class:`onboard.reporter.Reporter`: events and counters to the log, the
  ground stations (or MAVSDK) and the status outputs.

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

from onboard.config import DEFAULT_COMPID, GROUND_COMPID, Role, RouterConfig, with_role
from onboard.endpoints import DataCallback, EndpointSpec, Link, StateCallback, make_link
from onboard.framing import Frame, MavFramer
from onboard.gate import OffboardGate, Vehicle
from onboard.hop import INSECURE_TEXT, SignedHop
from onboard.keys import load_key
from onboard.linkprobe import PROBE_INTERVAL_S, TIMESYNC, LinkProbe
from onboard.messages import INSPECTED, OwnFrames
from onboard.reporter import Reporter
from onboard.stats import DirectionCounters
from onboard.watchdog import SEVERITY_CRITICAL, SEVERITY_WARNING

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
        Role, endpoints, identities, signing, watchdog and status settings
        (:meth:`RouterConfig.check` must pass).
    clock
        Monotonic clock in seconds (injectable for tests).
    wall_clock
        Unix time in seconds: the start of the signing clock.
    link_factory
        Makes the link of each endpoint (tests pass links that record what is sent).
    key
        The signing key itself (tests); ``None`` loads ``config.signing.key``.

    Attributes
    ----------
    from_local, from_network : DirectionCounters
        Traffic that arrived on each side (vehicle role: FC -> GCS and GCS -> FC).
    hop : SignedHop
        Signing and verification on the network side.
    vehicle : Vehicle
        What the router learned about the vehicle.
    gate : OffboardGate
        The watchdog on the wire (disabled in the ground role).
    probe : LinkProbe
        The hop's round-trip time.
    reporter : Reporter
        The way out for events (and the place to add status listeners).

    Examples
    --------
    >>> async def main(cfg):                                  # doctest: +SKIP
    ...     async with Router(cfg) as router:
    ...         print(router.local_address, router.network_addresses)
    ...         await router.wait_closed()
    """

    def __init__(
        self,
        config: RouterConfig,
        *,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        link_factory: LinkFactory = make_link,
        key: bytes | None = None,
    ) -> None:
        config.check(have_key=key is not None)
        config = with_role(config)
        self.config = config
        self.role = config.role
        self.clock = clock
        vehicle_role = self._vehicle_role = config.role is Role.VEHICLE
        if key is None and config.signing.key is not None:
            key = load_key(config.signing.key, key="--key")
        signing = config.signing
        self.hop = SignedHop(
            None if signing.insecure else key,
            config.link_id,
            clock=clock,
            wall_clock=wall_clock,
            sign_local_link_id=(config.link_id + 1) & 0xFF if signing.sign_local else None,
        )
        names = ("fc->gcs", "gcs->fc") if vehicle_role else ("mavsdk->vehicle", "vehicle->mavsdk")
        # MAVSDK numbers its frames across all its connections: no gaps on its side.
        self.from_local = DirectionCounters(names[0], track_sequence=vehicle_role)
        self.from_network = DirectionCounters(names[1])
        self.local_link_up = True
        own = self._own = OwnFrames(config.sysid or 1, config.own_compid)
        self.vehicle = Vehicle(config.sysid)
        if vehicle_role:
            self.reporter = Reporter(own.to_network, self._send_network, clock)
        else:
            self.reporter = Reporter(own.to_local, self._send_local, clock)
        self.probe = LinkProbe(config.own_compid, GROUND_COMPID if vehicle_role else DEFAULT_COMPID)
        assert config.local is not None  # check() made sure
        self._local = link_factory(
            config.local, self._from_local, self._link_state, reopen_s=config.serial_reopen_s
        )
        self._network = [
            link_factory(n, self._from_network, self._link_state) for n in config.network
        ]
        for link in self._network:
            # A signed side learns a udpin peer only from a verified frame.
            link.peer_needs_proof = self.hop.enabled
        self.gate = OffboardGate(
            config.watchdog,
            self.vehicle,
            own,
            send_fc=self._send_local,
            report=self.reporter.report,
            clock=clock,
        )
        self._local_framer = MavFramer(
            datagram=config.local.kind != "serial",
            malformed=self.from_local.malformed,
            decode=INSPECTED,
        )
        self._network_framers = {
            n: MavFramer(datagram=True, malformed=self.from_network.malformed, decode=INSPECTED)
            for n in self._network
        }
        self._tasks: list[asyncio.Task[None]] = []
        self._closed = asyncio.Event()

    # -- lifecycle -------------------------------------------------------------

    async def __aenter__(self) -> Router:
        self._closed.clear()
        opened: list[Link] = []
        try:
            for link in (self._local, *self._network):
                await link.open()
                opened.append(link)
        except BaseException:
            for link in opened:
                link.close()
            raise
        own: set[tuple[str, int]] = set()
        for link in opened:
            bound = getattr(link, "local_socket", None)
            if bound is not None:
                own.add((str(bound[0]), int(bound[1])))
            link.own_addresses = own  # one set, shared: a datagram from any of them loops
        self.reporter.start()
        self.gate.start()
        loop = asyncio.get_running_loop()
        self._tasks = [
            loop.create_task(self._status_loop(), name="onboard-status"),
            loop.create_task(self._probe_loop(), name="onboard-probe"),
        ]
        log.info(
            "router %s (%s role): local %s <-> network %s; %s",
            self.config.name,
            self.role.value,
            self.local_address,
            ", ".join(self.network_addresses),
            self.hop.summary(),
        )
        if not self.hop.enabled:
            self.reporter.report(SEVERITY_CRITICAL, INSECURE_TEXT)
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def close(self) -> None:
        """Stop the timers and tasks and close every link."""
        await self.gate.stop()
        tasks, self._tasks = self._tasks, []
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        self._local.close()
        for n in self._network:
            n.close()
        self._closed.set()

    async def wait_closed(self) -> None:
        """Wait until :meth:`close` has run."""
        await self._closed.wait()

    @property
    def local_address(self) -> str:
        """The local endpoint as opened."""
        return self._local.address

    @property
    def local_socket(self) -> tuple[str, int] | None:
        """Where the local UDP endpoint's socket is bound (an ``udpout``'s port too), or None.

        Another local program may send frames there: the ground role signs them as MAVSDK's
        (the station's own setpoint sender, :mod:`groundstation.flight.setpoint_wire`).
        """
        bound = getattr(self._local, "local_socket", None)
        return (str(bound[0]), int(bound[1])) if bound else None

    @property
    def network_addresses(self) -> list[str]:
        """The network endpoints as opened."""
        return [n.address for n in self._network]

    # -- forwarding (runs in the socket / serial callbacks) -------------------

    def _from_local(self, link: Link, data: bytes) -> None:
        now = self.clock()
        out: list[bytes] = []
        counters = self.from_local
        gate = self.gate
        vehicle_role = self._vehicle_role
        for frame in self._local_framer.feed(data):
            raw = frame.raw
            counters.count_frame(frame.sysid, frame.compid, frame.seq, len(raw))
            # Only decoded frames (heartbeats, commands, acks) concern the gate.
            if vehicle_role and frame.msg is not None and not gate.from_fc(now, frame):
                continue
            out.append(raw)
        if out:
            payload = self.hop.to_network(out)
            for n in self._network:
                if n.send(payload):
                    counters.forwarded += len(out)
                else:
                    counters.send_errors += 1
        gate.flush()

    def _from_network(self, link: Link, data: bytes) -> None:
        now = self.clock()
        out: list[bytes] = []
        counters = self.from_network
        gate = self.gate
        hop = self.hop
        authenticated = hop.enabled
        genuine = False
        for frame in self._network_framers[link].feed(data):
            # Before anything else looks at it: a forged frame moves no counter.
            if not hop.admit(frame):
                continue
            genuine = True
            if not self._vehicle_role and self._foreign(frame):
                continue
            counters.count_frame(frame.sysid, frame.compid, frame.seq, len(frame.raw))
            if frame.msgid == TIMESYNC and self._probe_handles(frame):
                continue
            if self._vehicle_role:
                if not gate.from_gcs(now, frame, out, authenticated=authenticated):
                    counters.blocked += 1
            elif frame.msg is None or gate.from_fc(now, frame):
                out.append(frame.raw)  # the vehicle's own frames, seen by the gate for its mode
        if genuine:
            link.accept_sender()
        if out:
            if self._local.send(hop.to_local(out)):
                counters.forwarded += len(out)
            else:
                counters.send_errors += 1
        gate.flush()

    def _foreign(self, frame: Frame) -> bool:
        # Ground role: everything on this hop comes from one vehicle. Another system
        # id is another vehicle's traffic replayed here (one key for the fleet) or a
        # miswiring: it must not reach MAVSDK's connection for this vehicle.
        sysid = self.vehicle.sysid
        if sysid == 0 or frame.sysid == sysid:
            return False
        self.from_network.foreign += 1
        return True

    def _probe_handles(self, frame: Frame) -> bool:
        answer = self.probe.handle(frame, int(self.clock() * 1e9), self._own.sysid)
        if answer is None:
            return False
        if answer:
            self._send_network(self._own.raw_to_network(TIMESYNC, answer))
        return True

    def _send_network(self, frame: bytes) -> None:
        payload = self.hop.to_network([frame])
        for n in self._network:
            n.send(payload)

    def _send_local(self, frame: bytes) -> bool:
        return self._local.send(self.hop.to_local([frame]))

    def _link_state(self, link: Link, up: bool, detail: str) -> None:
        if link is self._local:
            self.local_link_up = up
            # A reopened serial port starts a fresh stream.
            self._local_framer.reset()
        self.reporter.report(6 if up else 3, f"link {'up' if up else 'down'}: {detail}")

    # -- periodic: status and the link probe ----------------------------------------

    async def _status_loop(self) -> None:
        while True:
            await asyncio.sleep(self.config.status_interval_s)
            log.info("%s", self.summary())
            if not self.hop.enabled:
                self.reporter.announce(SEVERITY_WARNING, INSECURE_TEXT)
            self.reporter.send_named_values(self.named_values())

    async def _probe_loop(self) -> None:
        while True:
            await asyncio.sleep(PROBE_INTERVAL_S)
            self.probe_now()

    def probe_now(self) -> bool:
        """Send a TIMESYNC request over the hop now (``False``: the vehicle is not known yet)."""
        sysid = self.vehicle.sysid
        if not sysid:
            return False
        request = self.probe.request(int(self.clock() * 1e9), sysid)
        self._send_network(self._own.raw_to_network(TIMESYNC, request))
        return True

    def summary(self) -> str:
        """The status log line."""
        gate = self.gate
        state = gate.summary() if self._vehicle_role else f"vehicle {gate.mode_name()}"
        rtt = self.probe.status()["rtt_ms_last"]
        return (
            f"{self.from_local.summary()} | {self.from_network.summary()} | "
            f"{self.hop.summary()} | rtt {'?' if rtt is None else f'{rtt:.1f} ms'} | {state}"
        )

    def named_values(self) -> list[tuple[str, int]]:
        """The counters sent to the ground stations (or MAVSDK) as NAMED_VALUE_INT."""
        wd = self.gate.watchdog
        return [
            ("obr_up", self.from_local.frames),
            ("obr_down", self.from_network.frames),
            ("obr_bad", self.from_local.malformed_total + self.from_network.malformed_total),
            ("obr_gaps", self.from_local.seq_gaps + self.from_network.seq_gaps),
            # What the hop lost on its way here: with obr_down, the far end's loss figure.
            ("obr_nlost", self.from_network.lost),
            ("obr_wdg", self.gate.state_index()),
            ("obr_trips", wd.trips),
            ("obr_sign", int(self.hop.enabled)),
            ("obr_rej", self.hop.rejected_total),
            ("obr_rtt", self.probe.last_rtt_us()),
        ]

    def status(self) -> dict[str, Any]:
        """JSON-ready snapshot of counters, signing, link, watchdog and recent events."""
        local = self.from_local.to_dict()
        network = self.from_network.to_dict()
        local["send_errors"] += sum(n.send_errors for n in self._network)
        network["send_errors"] += self._local.send_errors
        local["dropped_bytes"] = self._local_framer.dropped_bytes
        network["dropped_bytes"] = sum(f.dropped_bytes for f in self._network_framers.values())
        return {
            "name": self.config.name,
            "role": self.role.value,
            "uptime_s": round(self.reporter.uptime_s(), 3),
            "vehicle_sysid": self.vehicle.sysid,
            "local": {
                "endpoint": self.local_address,
                "link_up": self.local_link_up,
                "peer": _address(getattr(self._local, "peer", None)),
            },
            "network": self.network_addresses,
            # Where each network link is bound and whom it talks to: a ``udpin`` follows
            # the last verified sender, so a change of peer is a second genuine source.
            "network_links": [_link_status(n) for n in self._network],
            "internal_errors": sum(link.internal_errors for link in (self._local, *self._network)),
            # Datagrams from this router's own sockets (a port collision), on any link.
            "own_datagrams": sum(link.own_datagrams for link in (self._local, *self._network)),
            "from_local": local,
            "from_network": network,
            "signing": self.hop.status(),
            "link": self.probe.status(),
            "watchdog": self.gate.status(),
            "events": self.reporter.events(),
        }

    def status_json(self) -> str:
        """:meth:`status` as compact JSON."""
        return json.dumps(self.status(), separators=(",", ":"))


def _address(addr: tuple[str, int] | None) -> str | None:
    return None if addr is None else f"{addr[0]}:{addr[1]}"


def _link_status(link: Link) -> dict[str, Any]:
    return {
        "endpoint": link.address,
        "local": _address(getattr(link, "local_socket", None)),
        "peer": _address(getattr(link, "peer", None)),
        "own_datagrams": link.own_datagrams,
    }
