"""The mission runner: one flight, wired together from its parts.

:class:`MissionRunner` opens the flight log (a
:class:`~groundstation.flightlog.recorder.FlightRecorder` in a process of its own,
:class:`~groundstation.flightlog.recorder_process.RecorderProcess`, behind the
:class:`~groundstation.flightlog.sink.LogSink` seam; a dead writer is ``policy.log_lost``),
the truth
channel (:mod:`~groundstation.flight.truth`) and the links to both vehicles and
the swing sensor, then hands them to the parts that fly:

==================  ===========================================================
part                job
==================  ===========================================================
``LogPump``         every message into the log, never raising; drains the links
``Preflight``       the checks before arming, as a checklist with measured values
``PhaseSequencer``  the phases from ``arm`` to ``disarm``, and ending safely
``ControlLoop``     one tick per deadline, one setpoint per vehicle and tick
``view.snapshot``   what the live view shows
==================  ===========================================================

Aborts (Ctrl-C / SIGTERM, a fault, a breached limit, the mission policy) send
both vehicles to ``policy.abort_action`` (land or hold) while the loop still
streams, so no vehicle is ever left in offboard without setpoints; the policy's
``hover`` sends both to the autopilot's hold. The flight log is closed on every
exit, and :meth:`MissionRunner.run` never raises for a flight problem: the
:class:`FlightResult` says how it ended.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import math
import time
from collections.abc import AsyncIterator, Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from groundstation.core.controllers import make_controller
from groundstation.core.local_frame import IDENTITY, LocalFrame
from groundstation.errors import TwinLiftError
from groundstation.flight.config import FlightConfig, LimitsConfig, LinksConfig, PolicyAction
from groundstation.flight.errors import FlightError, PreflightError
from groundstation.flight.ground_routers import GroundRouters
from groundstation.flight.link_monitor import LinkMonitor, MonitoredSwing, MonitoredVehicle
from groundstation.flight.logpump import LogPump, RecordedSwing, RecordedVehicle
from groundstation.flight.loop import ControlLoop, LoopStats, SwingLike, VehicleLike
from groundstation.flight.phases import EventKind, FlightState, Outcome, Phase
from groundstation.flight.preflight import (
    Preflight,
    PreflightReport,
    PreflightSwing,
    PreflightVehicle,
)
from groundstation.flight.realtime import realtime_priority
from groundstation.flight.sequencer import FlightVehicle, PhaseSequencer, StopFlight
from groundstation.flight.transport import ReferencePlanner, TransportPlan
from groundstation.flight.truth import listen_for_truth, truth_message
from groundstation.flight.vehicle_watch import VehicleWatch
from groundstation.flight.view import LiveView, ViewSnapshot, snapshot
from groundstation.flightlog import schema as logschema
from groundstation.flightlog.recorder import FlightRecorder
from groundstation.flightlog.recorder_process import RecorderProcess
from groundstation.flightlog.sink import LiveTap, LogSink, NullSink
from groundstation.missions import Mission

__all__ = [
    "FlightError",
    "PreflightError",
    "FlightResult",
    "MissionRunner",
    "FlightLinks",
    "LinksOpener",
    "open_links",
]


class RunnerVehicle(
    VehicleLike, FlightVehicle, PreflightVehicle, RecordedVehicle, MonitoredVehicle, Protocol
):
    """Everything the flight's parts need of one vehicle link."""


class RunnerSwing(SwingLike, PreflightSwing, RecordedSwing, MonitoredSwing, Protocol):
    """Everything the flight's parts need of the swing link, and its health for the log."""

    @property
    def disconnects(self) -> int: ...

    @property
    def reconnects(self) -> int: ...

    @property
    def quality_counts(self) -> dict[str, int]: ...

    @property
    def bad_payloads(self) -> int: ...


#: Both vehicle links and the swing link of one flight.
FlightLinks = tuple[Sequence[RunnerVehicle], RunnerSwing]
#: Opens the links (an async context manager); the default is :func:`open_links`.
LinksOpener = Callable[[], contextlib.AbstractAsyncContextManager[FlightLinks]]


@contextlib.asynccontextmanager
async def open_links(
    links: LinksConfig,
    telemetry_rate_hz: float,
    should_stop: Callable[[], str | None],
    *,
    limits: LimitsConfig | None = None,
    on_routers: Callable[[GroundRouters], None] | None = None,
    frames: Sequence[LocalFrame] = (IDENTITY, IDENTITY),
) -> AsyncIterator[FlightLinks]:
    """The ground routers (``links.ground_routers``), MAVSDK to both vehicles, MQTT to the sensor.

    ``on_routers(routers)`` is called once the ground routers are up (the runner
    monitors them). Signing is on unless ``links.insecure``: without key files the
    routers are refused before anything starts (a :class:`FlightConfigError`).
    """
    from groundstation.flight.swing_link import SwingLink
    from groundstation.flight.vehicle_link import VehicleLinks

    limits = limits or LimitsConfig()
    async with contextlib.AsyncExitStack() as stack:
        urls = list(links.vehicles)
        setpoints = None
        if links.ground_routers:
            routers = await stack.enter_async_context(GroundRouters(links))
            if on_routers is not None:
                on_routers(routers)
            urls = routers.mavsdk_urls
            setpoints = [r.setpoint_address for r in routers.routers]
        vehicles = await stack.enter_async_context(
            VehicleLinks(
                urls,
                links.system_ids,
                timeout_s=links.connect_timeout_s,
                telemetry_rate_hz=telemetry_rate_hz,
                should_stop=should_stop,
                max_speed_mps=limits.max_speed_mps,
                max_accel_mps2=limits.max_accel_mps2,
                frames=frames,
                setpoint_addresses=setpoints,
            )
        )
        swing = await stack.enter_async_context(
            SwingLink(
                links.broker_address(),
                client_id=f"groundstation-{time.monotonic_ns()}",
                max_age_s=limits.swing_max_age_s,
            )
        )
        yield vehicles, swing


@dataclass
class FlightResult:
    """How a flight ended.

    ``outcome`` is ``completed``, ``hover`` (policy degraded to the autopilot's
    hold), ``aborted`` (operator, fault, limit or policy) or ``preflight_failed``;
    ``preflight`` is the checklist as far as it went.
    """

    outcome: Outcome
    reason: str
    log_path: Path | None
    controller: str
    stats: LoopStats = field(default_factory=LoopStats)
    phases: list[Phase] = field(default_factory=list)
    preflight: PreflightReport | None = None
    #: The reference kind the transport flies (or would have).
    reference: str = "step"

    @property
    def ok(self) -> bool:
        """Whether the flight completed as planned (or a ``--preflight-only`` run passed)."""
        return self.outcome in (Outcome.COMPLETED, Outcome.PREFLIGHT_PASSED)


class MissionRunner:
    """Flies one mission with one controller; see the module docstring.

    Parameters
    ----------
    mission
        The mission to fly.
    controller_name
        ``adaptive``, ``pid`` or ``antiswing``.
    reference
        The transport's reference kind (``step``, ``smooth``, ``shaped``, ``waypoints``);
        ``None``: the mission's ``reference.kind``.
    config
        The flight tables; read from the mission if omitted.
    log_dir
        Where the MCAP log goes (None: no log, for tests of the runner only).
    view
        Show the live terminal view (stderr).
    links
        Opens the links (default: :func:`open_links` at the mission's addresses);
        tests pass fakes.
    preflight_only
        Run every preflight check and stop there: nothing is armed (outcome
        ``preflight_passed`` or ``preflight_failed``, the checklist in ``preflight``).
    """

    def __init__(
        self,
        mission: Mission,
        controller_name: str = "adaptive",
        *,
        reference: str | None = None,
        config: FlightConfig | None = None,
        log_dir: str | Path | None = "logs",
        view: bool = True,
        links: LinksOpener | None = None,
        preflight_only: bool = False,
    ) -> None:
        self.preflight_only = preflight_only
        self.mission = mission
        self.controller_name = controller_name
        self.config = config or FlightConfig.from_raw(mission.raw, mission.source)
        #: Plans the transport's reference (preflight, then at the transport's start).
        self.transport = TransportPlan.for_flight(mission, self.config, reference, controller_name)
        self.log_dir = log_dir
        self.show_view = view
        self.state = FlightState()
        self._open_links: LinksOpener = links or (
            lambda: open_links(
                self.config.links,
                mission.control.rate_hz,
                lambda: self.state.stop_requested,
                limits=self.config.limits,
                on_routers=self._routers_up,
                frames=self.config.frames,
            )
        )
        #: The ground routers (once up; None without them or with fake links).
        self.routers: GroundRouters | None = None
        #: Both hops and the swing link, live and in the log (once the links are up).
        self.monitor: LinkMonitor | None = None
        #: The flight's log pump (from :meth:`run` on).
        self.log: LogPump | None = None
        #: The control loop (once offboard starts).
        self.loop: ControlLoop | None = None
        self.sequencer: PhaseSequencer | None = None
        self.preflight: Preflight | None = None
        #: Where the log writer also sends the flight live (a Foxglove server), if anywhere.
        self.live: LiveTap | None = None
        self._vehicles: Sequence[RunnerVehicle] = ()

    @property
    def phase(self) -> Phase:
        """The phase the flight is in."""
        return self.state.phase

    @property
    def phases(self) -> list[Phase]:
        """The phases entered so far."""
        return self.state.phases

    def _routers_up(self, routers: GroundRouters) -> None:
        self.routers = routers

    def signing(self) -> str:
        """How the WiFi hops are signed, in words (the view and the log say it)."""
        links = self.config.links
        if not links.ground_routers:
            return "unknown (no ground routers: MAVSDK connects to the vehicles itself)"
        return "OFF (--insecure)" if links.insecure else "on"

    def request_stop(self, reason: str = "operator stop (Ctrl-C)") -> None:
        """Ask the flight to end safely (signal handlers call this)."""
        self.state.request_stop(reason)

    def note_fault(self, reason: str) -> None:
        """Log a fault noticed outside the flight (a supervisor's child died)."""
        if self.log is not None:
            self.log.event(EventKind.FAULT, reason=reason)

    def snapshot(self) -> ViewSnapshot:
        """What the live view shows now."""
        loop, seq = self.loop, self.sequencer
        return snapshot(
            mission=self.mission.name,
            controller=self.controller_name,
            phase=self.state.phase,
            stats=loop.stats if loop is not None else None,
            last=loop.last if loop is not None else None,
            target=loop.target if loop is not None else None,
            transport_t0=seq.transport_t0 if seq is not None else None,
            modes=[v.status.flight_mode.name for v in self._vehicles] or ("?", "?"),
            links=self.monitor.summary() if self.monitor is not None else "",
            texts=[
                f"v{v.index + 1} {t.source}: {t.text}"
                for v in self._vehicles
                for t in list(v.messages.last_texts)[-1:]
            ],
            duration_s=self.mission.duration_s,
        )

    # -- wiring -------------------------------------------------------------------------------

    @contextlib.contextmanager
    def _flight_log(self) -> Iterator[LogSink]:
        if self.log_dir is None:
            yield NullSink()
            return
        links = dataclasses.asdict(self.config.links)
        meta = {"links": json.dumps(links), "reference": self.transport.kind_name}
        if self.live is not None:
            # The live Foxglove server is fed by the writer: it stays in this process, its
            # writer thread here (the loop pays for it; measured in bench_gs_loop).
            with FlightRecorder.for_mission(
                self.mission,
                self.controller_name,
                log_dir=self.log_dir,
                extra_metadata=meta,
                live=self.live,
            ) as rec:
                yield rec
            return
        with RecorderProcess.for_mission(
            self.mission, self.controller_name, log_dir=self.log_dir, extra_metadata=meta
        ) as proc:
            yield proc

    def _make_loop(
        self, vehicles: Sequence[RunnerVehicle], swing: RunnerSwing, log: LogPump
    ) -> Callable[[PreflightReport], ControlLoop]:
        def make(report: PreflightReport) -> ControlLoop:
            m = self.mission
            self.loop = ControlLoop(
                vehicles,
                swing,
                make_controller(self.controller_name, m),
                thrust_models=report.flown_models() or m.setpoint.thrust_models,
                setpoint_limits=(m.setpoint.limits, m.setpoint.limits),
                yaw_enu=tuple(math.radians(y) for y in m.start.yaw_deg),
                limits=self.config.limits,
                policy=self.config.policy,
                rate_hz=m.control.rate_hz,
                record=log.record,
                controller_name=self.controller_name,
                lock=m.control.lock,
                predict=m.control.predict,
            )
            return self.loop

        return make

    # -- the whole flight ---------------------------------------------------------------------

    async def run(self) -> FlightResult:
        """Fly the mission; never raises for a flight problem (see :class:`FlightResult`)."""
        outcome, reason = Outcome.COMPLETED, ""
        truth_url = self.config.links.truth
        with (
            self._flight_log() as sink,
            realtime_priority(self.config.flight.realtime_priority) as rt_note,
        ):
            log_path: Path | None = getattr(sink, "path", None)
            self.log = log = LogPump(sink, phase=lambda: self.state.phase)
            if rt_note:
                kind = EventKind.INFO if "SCHED_FIFO" in rt_note else EventKind.WARNING
                log.event(kind, message=rt_note)
            transport = None
            try:
                if truth_url:
                    transport = await listen_for_truth(
                        truth_url, lambda m: log.record(logschema.TRUTH_TOPIC, truth_message(m))
                    )
                async with self._open_links() as (vehicles, swing):
                    outcome, reason = await self._fly(log, vehicles, swing)
            except TwinLiftError as e:
                # Links that never came up: nothing was armed.
                outcome, reason = Outcome.PREFLIGHT_FAILED, str(e)
                log.event(EventKind.FAULT, reason=str(e))
            finally:
                if transport is not None:
                    transport.close()
        stats = self.loop.stats if self.loop is not None else LoopStats()
        report = self.preflight.report if self.preflight is not None else None
        return FlightResult(
            outcome,
            reason,
            log_path,
            self.controller_name,
            stats,
            self.state.phases,
            report,
            self.transport.kind_name,
        )

    async def _fly(
        self, log: LogPump, vehicles: Sequence[RunnerVehicle], swing: RunnerSwing
    ) -> tuple[Outcome, str]:
        """Preflight, the phases and the safe end, with the links up."""
        self._vehicles = vehicles
        log.attach(vehicles, swing)
        log.start()
        m, config = self.mission, self.config
        monitor = self.monitor = self._start_monitor(log, vehicles, swing)
        view = asyncio.create_task(LiveView(self.snapshot).run()) if self.show_view else None
        # The transport is planned again at its start: in a process of its own, warmed now.
        planner = ReferencePlanner(processes=True)
        planner.start()
        seq = self.sequencer = PhaseSequencer(
            m,
            config,
            vehicles,
            log,
            self.state,
            self._make_loop(vehicles, swing, log),
            transport=self.transport,
            watch=VehicleWatch(
                config.policy, tripped=monitor.tripped, link=self._link_or_log(monitor, log)
            ),
            planner=planner,
        )
        pre = self.preflight = Preflight(
            m,
            config.flight,
            vehicles,
            swing,
            log,
            lambda: self.state.stop_requested,
            transport=self.transport,
        )
        abort_action = config.policy.abort_action
        outcome, reason = Outcome.COMPLETED, ""
        try:
            # The controller's first construction imports and builds its model (60 ms, more
            # on a loaded machine): on the ground, off the loop, not when offboard starts.
            await asyncio.to_thread(make_controller, self.controller_name, m)
            seq.enter(Phase.PREFLIGHT)
            report = await pre.run()
            if self.preflight_only:
                outcome = Outcome.PREFLIGHT_PASSED
                log.event(EventKind.INFO, message="preflight only: passed, nothing armed")
            else:
                await seq.fly(report)
        except PreflightError as e:
            outcome, reason = Outcome.PREFLIGHT_FAILED, str(e)
            log.event(EventKind.FAULT, reason=f"preflight: {e}")
        except StopFlight as stop:
            aborted = stop.kind is PolicyAction.ABORT
            outcome, reason = (Outcome.ABORTED if aborted else Outcome.HOVER), stop.reason
            await seq.end_safely(stop)
        except (TwinLiftError, OSError) as e:
            outcome, reason = Outcome.ABORTED, f"fault: {e}"
            await seq.end_safely(StopFlight(PolicyAction.ABORT, abort_action, reason))
        except asyncio.CancelledError:
            outcome, reason = Outcome.ABORTED, "cancelled"
            await seq.end_safely(StopFlight(PolicyAction.ABORT, abort_action, reason))
            raise
        finally:
            planner.close()
            if planner.fallback:
                log.event(EventKind.WARNING, message=f"transport: {planner.fallback}")
            if view is not None:
                view.cancel()
                with contextlib.suppress(BaseException):
                    await view
            await monitor.stop()
            await log.stop()
            log.event(
                EventKind.END,
                message=f"{outcome}: {reason}" if reason else outcome,
                details={**self._health(log, swing), "links": monitor.snapshot(time.monotonic())},
            )
            log.drain()
        return outcome, reason

    def _start_monitor(
        self, log: LogPump, vehicles: Sequence[RunnerVehicle], swing: RunnerSwing
    ) -> LinkMonitor:
        """Say how the links are secured (a warning when they are not); watch them."""
        signing = self.signing()
        routers = self.routers
        insecure = signing != "on" or not swing.secure
        log.event(
            EventKind.WARNING if insecure else EventKind.INFO,
            message=f"links: MAVLink signing {signing}"
            + (f"; {routers.describe()}" if routers is not None else "")
            + f"; swing sensor broker {swing.describe()}",
            details={"signing": signing, "mqtt_secure": swing.secure},
        )
        monitor = LinkMonitor(
            vehicles,
            swing,
            routers,
            self.config.limits,
            self.config.policy,
            event=log.event,
            record=log.record,
            signing=signing,
        )
        monitor.start()
        return monitor

    def _link_or_log(
        self, monitor: LinkMonitor, log: LogPump
    ) -> Callable[[float], tuple[PolicyAction, str] | None]:
        """The link monitor's verdict, else ``policy.log_lost`` once the log's writer stopped."""
        policy = self.config.policy.log_lost

        def verdict(now: float) -> tuple[PolicyAction, str] | None:
            link = monitor.decision(now)
            if link is not None and link[0] is not PolicyAction.CONTINUE:
                return link
            error = log.sink.error
            if error is not None and policy is not PolicyAction.CONTINUE:
                return policy, f"flight log lost ({error})"
            return link

        return verdict

    @staticmethod
    def _health(log: LogPump, swing: RunnerSwing) -> dict[str, Any]:
        """Link and log health for the end event: swing disconnects, qualities, log errors."""
        return {
            "swing_disconnects": swing.disconnects,
            "swing_reconnects": swing.reconnects,
            "swing_quality_counts": dict(swing.quality_counts),
            "swing_bad_payloads": swing.bad_payloads,
            "swing": swing.health(),
            **log.health(),
        }
