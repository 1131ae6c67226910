"""Preflight: the checks before anything is armed, as a checklist with measured values.

:class:`Preflight` runs the checks of :data:`CHECKLIST` in order and fills a
:class:`PreflightReport`: each check passed, warned, failed or was not run, with
what it measured. The first failure ends preflight with a :class:`PreflightError`
carrying the report (the rest stay ``not run``: they depend on what failed). The
checks:

* both vehicles connected PX4 autopilots with gyro, accel and local position
  healthy; position and attitude telemetry from both; both landed states known,
  equal and as ``start.on_ground`` says (the phases differ on the ground and in
  the air, so a guess is not safe);
* the swing sensor live and (with ``flight.require_calibrated``) calibrated;
* ``|xi2 - xi1|`` within ``(|l1 - l2|, l1 + l2)``: positions the cables allow;
* the aligned positions (each vehicle's local frame mapped by ``[frames]``) as far apart
  as the start formation's (:data:`FORMATION_TOLERANCE_M`) and each heading within
  :data:`HEADING_TOLERANCE_DEG` of ``start.yaw_deg``: a wrong transform is refused here;
* MPC_THR_HOVER, THR_MDL_FAC, COM_OF_LOSS_T read; COM_OF_LOSS_T at most
  :data:`MAX_OFFBOARD_LOSS_S`, so a stalled ground station ends in the failsafe;
* each vehicle's thrust model reconciled with the autopilot's
  (:mod:`~groundstation.flight.thrust_models`);
* the transport's reference planned from the mission's start formation and within the
  limits (:mod:`~groundstation.flight.transport`; it is planned again from the measured
  formation when the transport starts).

Every wait is bounded by ``flight.preflight_timeout_s`` and ends at once on a stop
request (Ctrl-C). What the checks log (unreadable parameters, thrust models,
"preflight passed") goes to the flight's event log.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Awaitable, Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import Any, Protocol, TypeVar

import numpy as np
from numpy.typing import NDArray

from groundstation.core.setpoint import ThrustModel
from groundstation.errors import MissionError, TwinLiftError
from groundstation.flight.config import FlightSettings
from groundstation.flight.errors import PreflightError
from groundstation.flight.phases import EventKind
from groundstation.flight.thrust_models import ThrustModelChoice, reconcile_thrust_model
from groundstation.flight.transport import TransportPlan
from groundstation.flight.vehicle_link import (
    AttitudeSample,
    LandedState,
    StateSample,
    VehicleStatus,
)
from groundstation.missions import Mission

__all__ = [
    "MAX_OFFBOARD_LOSS_S",
    "PARAMETERS",
    "CHECKLIST",
    "CheckStatus",
    "PreflightCheck",
    "PreflightReport",
    "Preflight",
    "PreflightVehicle",
    "PreflightSwing",
    "EventLog",
    "format_checklist",
]

T = TypeVar("T")

#: Longest offboard-loss timeout (PX4 COM_OF_LOSS_T) accepted: a stalled ground station must
#: end in the vehicles' failsafe within about a second.
MAX_OFFBOARD_LOSS_S = 1.0
#: How far the measured distance between the vehicles may be from the start formation's,
#: and each measured heading from ``start.yaw_deg``: beyond, ``[frames]`` (or the vehicles'
#: placement) is wrong and the controller would fly the cables into a wrong geometry.
FORMATION_TOLERANCE_M = 0.3
HEADING_TOLERANCE_DEG = 15.0
#: Autopilot parameters read (and logged) in preflight.
PARAMETERS = ("MPC_THR_HOVER", "THR_MDL_FAC", "COM_OF_LOSS_T")

#: The checks in the order they run: key -> what it checks.
CHECKLIST: dict[str, str] = {
    "vehicle1.health": "vehicle 1: gyro, accel and local position healthy",
    "vehicle2.health": "vehicle 2: gyro, accel and local position healthy",
    "telemetry": "position and attitude telemetry from both vehicles",
    "landed_state": "landed state of both vehicles known",
    "start": "both landed states equal and as start.on_ground says",
    "swing.live": "swing sensor live",
    "swing.calibrated": "swing sensor calibrated",
    "cables": "distance between the vehicles possible with the cables",
    "frames": "aligned positions and headings agree with the start formation ([frames])",
    "vehicle1.params": "vehicle 1: " + ", ".join(PARAMETERS) + " read",
    "vehicle1.offboard_loss": f"vehicle 1: offboard-loss failsafe within {MAX_OFFBOARD_LOSS_S:g} s",
    "vehicle2.params": "vehicle 2: " + ", ".join(PARAMETERS) + " read",
    "vehicle2.offboard_loss": f"vehicle 2: offboard-loss failsafe within {MAX_OFFBOARD_LOSS_S:g} s",
    "vehicle1.thrust_model": "vehicle 1: thrust model matches the autopilot's",
    "vehicle2.thrust_model": "vehicle 2: thrust model matches the autopilot's",
    "reference": "the transport's reference within the limits from the start formation",
}


class CheckStatus(StrEnum):
    """How one check went."""

    PASSED = "passed"
    WARNING = "warning"  #: passed with a caveat (``message`` says which)
    FAILED = "failed"
    NOT_RUN = "not run"  #: an earlier check failed


@dataclass(frozen=True)
class PreflightCheck:
    """One line of the checklist.

    Attributes
    ----------
    key
        Stable name (``vehicle1.health``), a key of :data:`CHECKLIST`.
    title
        What it checks.
    status
        How it went.
    measured
        What it measured (JSON-able values: ``{"distance_m": 1.52, ...}``).
    message
        Why it failed or warned; empty when it passed.
    """

    key: str
    title: str
    status: CheckStatus = CheckStatus.NOT_RUN
    measured: Mapping[str, Any] = field(default_factory=dict)
    message: str = ""


@dataclass
class PreflightReport:
    """The checklist, and what the flight needs from it once it passed."""

    checks: list[PreflightCheck] = field(
        default_factory=lambda: [PreflightCheck(k, t) for k, t in CHECKLIST.items()]
    )
    #: Ground start (True) or hover start (False), decided from both landed states.
    on_ground: bool | None = None
    #: |xi2 - xi1| at preflight, m.
    distance_m: float | None = None
    #: Parameters read per vehicle (``vehicle1`` -> name -> value).
    params: dict[str, dict[str, float]] = field(default_factory=dict)
    #: The thrust model each vehicle flies, and why.
    thrust_models: list[ThrustModelChoice] = field(default_factory=list)

    def check(self, key: str) -> PreflightCheck:
        """The check ``key``."""
        return next(c for c in self.checks if c.key == key)

    def set(
        self,
        key: str,
        status: CheckStatus,
        message: str = "",
        measured: Mapping[str, Any] | None = None,
    ) -> None:
        """Record the outcome of check ``key``."""
        i = next(i for i, c in enumerate(self.checks) if c.key == key)
        self.checks[i] = replace(
            self.checks[i], status=status, measured=dict(measured or {}), message=message
        )

    @property
    def passed(self) -> bool:
        """Every check passed (or warned)."""
        return all(c.status in (CheckStatus.PASSED, CheckStatus.WARNING) for c in self.checks)

    @property
    def failure(self) -> PreflightCheck | None:
        """The check that failed, if one did."""
        return next((c for c in self.checks if c.status is CheckStatus.FAILED), None)

    def flown_models(self) -> tuple[ThrustModel, ThrustModel] | None:
        """The thrust models to fly (None before the thrust checks ran)."""
        if len(self.thrust_models) != 2:
            return None
        return self.thrust_models[0].flown, self.thrust_models[1].flown

    def to_json(self) -> dict[str, Any]:
        """The checklist as JSON: ``{"passed": ..., "checks": [{key, title, status, ...}]}``."""
        return {
            "passed": self.passed,
            "checks": [
                {
                    "key": c.key,
                    "title": c.title,
                    "status": c.status.value,
                    "measured": dict(c.measured),
                    "message": c.message,
                }
                for c in self.checks
            ],
        }


_MARK = {
    CheckStatus.PASSED: "PASS",
    CheckStatus.WARNING: "WARN",
    CheckStatus.FAILED: "FAIL",
    CheckStatus.NOT_RUN: "----",
}


def _value(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.3f}"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{k}={_value(x)}" for k, x in v.items()) + "}"
    return str(v)


def format_checklist(report: PreflightReport) -> str:
    """The checklist as text: one line per check, its status, what it measured, why."""
    lines = []
    for c in report.checks:
        line = f"[{_MARK[c.status]}] {c.key:24s} {c.title}"
        if c.measured:
            line += "\n         " + ", ".join(f"{k}={_value(v)}" for k, v in c.measured.items())
        if c.message:
            line += f"\n         {c.message}"
        lines.append(line)
    verdict = "passed" if report.passed else "FAILED"
    lines.append(f"preflight {verdict}")
    return "\n".join(lines)


class EventLog(Protocol):
    """Where a part of the flight logs its mission events (the flight's log pump)."""

    def event(self, kind: str, **fields: Any) -> None: ...


class PreflightVehicle(Protocol):
    """What preflight reads of a vehicle link."""

    @property
    def index(self) -> int: ...

    @property
    def status(self) -> VehicleStatus: ...

    @property
    def state(self) -> StateSample | None: ...

    @property
    def attitude(self) -> AttitudeSample | None: ...

    async def get_param(self, name: str) -> float: ...


class PreflightSwing(Protocol):
    """What preflight reads of the swing link."""

    @property
    def calibrated(self) -> bool: ...

    async def wait_live(self, timeout_s: float) -> None: ...


class Preflight:
    """The preflight checks of one flight (see the module docstring).

    Parameters
    ----------
    mission
        The mission (its start, cables, masses and thrust models).
    settings
        The mission's ``[flight]`` table (timeouts, ``require_calibrated``).
    vehicles, swing
        The links.
    log
        The flight's event log.
    should_stop
        Returns why to stop now (an operator stop), None to go on.
    transport
        Plans the transport's reference (default: the mission's, no geofence).
    """

    def __init__(
        self,
        mission: Mission,
        settings: FlightSettings,
        vehicles: Sequence[PreflightVehicle],
        swing: PreflightSwing,
        log: EventLog,
        should_stop: Callable[[], str | None] = lambda: None,
        *,
        transport: TransportPlan | None = None,
    ) -> None:
        self.mission = mission
        self.transport = transport or TransportPlan(mission)
        self.settings = settings
        self.vehicles = list(vehicles)
        self.swing = swing
        self.log = log
        self.should_stop = should_stop
        self.report = PreflightReport()
        self._deadline = 0.0
        self._current = ""

    def _fail(self, message: str, measured: Mapping[str, Any] | None = None) -> PreflightError:
        """Mark the current check failed; the error to raise."""
        self.report.set(self._current, CheckStatus.FAILED, message, measured)
        return PreflightError(message, self.report)

    def _pass(
        self,
        measured: Mapping[str, Any] | None = None,
        *,
        status: CheckStatus = CheckStatus.PASSED,
        message: str = "",
    ) -> None:
        """Mark the current check passed (or warned) with what it measured."""
        self.report.set(self._current, status, message, measured)

    async def _wait(self, key: str, predicate: Callable[[], bool], what: str) -> None:
        """Start check ``key``: wait for ``predicate`` until the deadline; a stop ends it."""
        self._current = key
        while True:
            stop = self.should_stop()
            if stop:
                raise self._fail(f"preflight stopped: {stop}")
            if predicate():
                return
            if time.monotonic() > self._deadline:
                raise self._fail(f"{what}: not within {self.settings.preflight_timeout_s:g} s")
            await asyncio.sleep(0.02)

    async def _stop_aware(self, awaitable: Awaitable[T]) -> T:
        """Await ``awaitable``, cancelling it when a stop is requested (PreflightError then)."""
        task = asyncio.ensure_future(awaitable)
        try:
            while not task.done():
                stop = self.should_stop()
                if stop:
                    task.cancel()
                    raise self._fail(f"preflight stopped: {stop}")
                await asyncio.wait({task}, timeout=0.05)
            return task.result()
        finally:
            if not task.done():
                task.cancel()

    async def run(self) -> PreflightReport:
        """Run every check: the report, or at the first failure a :class:`PreflightError`."""
        self._deadline = time.monotonic() + self.settings.preflight_timeout_s
        await self._check_vehicles()
        await self._check_swing()
        self._check_cables()
        self._check_frames()
        for v in self.vehicles:
            await self._check_params(v)
        self._check_thrust_models()
        await self._check_reference()
        self.log.event(
            EventKind.INFO,
            message="preflight passed",
            details={"distance_m": self.report.distance_m, "params": self.report.params},
        )
        return self.report

    async def _check_vehicles(self) -> None:
        for v in self.vehicles:
            await self._wait(
                f"vehicle{v.index + 1}.health",
                _healthy(v),
                f"vehicle {v.index + 1}: health (gyro, accel, local position)",
            )
            self._pass(v.status.health)
        await self._wait(
            "telemetry",
            lambda: all(v.state is not None and v.attitude is not None for v in self.vehicles),
            "position/attitude telemetry from both vehicles",
        )
        self._pass({f"xi{v.index + 1}": _position(v).tolist() for v in self.vehicles})
        await self._wait(
            "landed_state",
            lambda: all(v.status.landed_state is not LandedState.UNKNOWN for v in self.vehicles),
            "landed state of both vehicles",
        )
        states = [v.status.landed_state.value for v in self.vehicles]
        self._pass({"landed_states": states})
        self._current = "start"
        self.report.on_ground = self._landed_decision(states)
        self._pass({"landed_states": states, "on_ground": self.report.on_ground})

    def _landed_decision(self, states: Sequence[str]) -> bool:
        """On the ground (True) or in the air (False), from both landed states and the mission."""
        on_ground = self.mission.start.on_ground
        want = LandedState.ON_GROUND if on_ground else LandedState.IN_AIR
        where = "start.on_ground = " + ("true" if on_ground else "false")
        if states[0] != states[1]:
            raise self._fail(
                f"landed states differ: vehicle 1 {states[0]}, vehicle 2 {states[1]} "
                f"(the mission says {where}: both must be {want})",
                {"landed_states": list(states)},
            )
        if states[0] != want:
            raise self._fail(
                f"both vehicles report {states[0]} but the mission says {where} (needs {want})",
                {"landed_states": list(states)},
            )
        return want is LandedState.ON_GROUND

    async def _check_swing(self) -> None:
        self._current = "swing.live"
        try:
            await self._stop_aware(
                self.swing.wait_live(max(0.1, self._deadline - time.monotonic()))
            )
        except PreflightError:
            raise
        except TwinLiftError as e:
            raise self._fail(str(e)) from e
        self._pass()
        self._current = "swing.calibrated"
        calibrated = self.swing.calibrated
        if not calibrated and self.settings.require_calibrated:
            raise self._fail(
                "swing sensor not calibrated (status/quality says uncalibrated): "
                "calibrate it with the cargo at rest, or set flight.require_calibrated = false",
                {"calibrated": False},
            )
        if calibrated:
            self._pass({"calibrated": True})
        else:
            self._pass(
                {"calibrated": False},
                status=CheckStatus.WARNING,
                message="not calibrated (flight.require_calibrated = false)",
            )

    def _check_cables(self) -> None:
        self._current = "cables"
        p1, p2 = (_position(v) for v in self.vehicles)
        sysp = self.mission.system
        d = float(np.linalg.norm(p2 - p1))
        lo, hi = abs(sysp.l1 - sysp.l2), sysp.l1 + sysp.l2
        measured = {"distance_m": d, "min_m": lo, "max_m": hi}
        if not lo < d < hi:
            raise self._fail(
                f"positions inconsistent with the cables: |xi2 - xi1| = {d:.3f} m, "
                f"must be within ({lo:.3f}, {hi:.3f}) for l1={sysp.l1}, l2={sysp.l2}",
                measured,
            )
        self.report.distance_m = d
        self._pass(measured)

    def _check_frames(self) -> None:
        self._current = "frames"
        p1, p2 = (_position(v) for v in self.vehicles)
        start = self.mission.start
        d = float(np.linalg.norm(p2 - p1))
        d_start = float(np.linalg.norm(start.xi2 - start.xi1))
        headings = [_heading_deg(v) for v in self.vehicles]
        measured: dict[str, Any] = {
            "distance_m": d,
            "start_distance_m": d_start,
            "headings_deg": headings,
            "start_yaw_deg": list(start.yaw_deg),
        }
        hint = " (check [frames], or run `groundstation align`)"
        if abs(d - d_start) > FORMATION_TOLERANCE_M:
            raise self._fail(
                f"aligned positions contradict the cable geometry: the vehicles are {d:.3f} m "
                f"apart, the start formation {d_start:.3f} m (tolerance "
                f"{FORMATION_TOLERANCE_M:g} m){hint}",
                measured,
            )
        for i, (h, want) in enumerate(zip(headings, start.yaw_deg, strict=True)):
            if h is None:
                continue
            off = abs(math.remainder(h - want, 360.0))
            if off > HEADING_TOLERANCE_DEG:
                raise self._fail(
                    f"vehicle {i + 1}: aligned heading {h:.1f} deg, start.yaw_deg {want:g} "
                    f"(off by {off:.1f} > {HEADING_TOLERANCE_DEG:g} deg){hint}",
                    measured,
                )
        self._pass(measured)

    async def _check_params(self, v: PreflightVehicle) -> None:
        name = f"vehicle{v.index + 1}"
        self._current = f"{name}.params"
        got: dict[str, float] = {}
        unreadable: list[str] = []
        for param in PARAMETERS:
            try:
                got[param] = await self._stop_aware(v.get_param(param))
            except PreflightError:
                raise
            except TwinLiftError as e:
                unreadable.append(str(e))
                self.log.event(EventKind.WARNING, message=str(e))
        self.report.params[name] = got
        if unreadable:
            self._pass(got, status=CheckStatus.WARNING, message="; ".join(unreadable))
        else:
            self._pass(got)
        self._current = f"{name}.offboard_loss"
        loss = got.get("COM_OF_LOSS_T")
        if loss is None or not loss <= MAX_OFFBOARD_LOSS_S:
            raise self._fail(
                f"vehicle {v.index + 1}: COM_OF_LOSS_T "
                + ("unreadable" if loss is None else f"{loss:g} s")
                + f": the offboard-loss failsafe must act within {MAX_OFFBOARD_LOSS_S:g} s "
                "(a stalled ground station would leave the vehicle on its last setpoint)",
                {"COM_OF_LOSS_T": loss},
            )
        self._pass({"COM_OF_LOSS_T": loss})

    def _check_thrust_models(self) -> None:
        sysp = self.mission.system
        for i, mission_model in enumerate(self.mission.setpoint.thrust_models):
            self._current = f"vehicle{i + 1}.thrust_model"
            params = self.report.params.get(f"vehicle{i + 1}", {})
            hover, curve = params.get("MPC_THR_HOVER"), params.get("THR_MDL_FAC")
            mass = sysp.m1 if i == 0 else sysp.m2
            try:
                choice = reconcile_thrust_model(i + 1, mission_model, hover, curve, mass * sysp.g)
            except ValueError as e:
                raise self._fail(
                    f"vehicle {i + 1}: MPC_THR_HOVER {hover} / THR_MDL_FAC {curve}: {e}"
                ) from e
            self.report.thrust_models.append(choice)
            details = choice.details
            if details is None:
                self.log.event(EventKind.WARNING, message=choice.message)
            else:
                kind = EventKind.WARNING if choice.warning else EventKind.INFO
                self.log.event(kind, message=choice.message, details=details)
            self._pass(
                {"source": choice.source.value, "relative_difference": choice.relative_difference},
                status=CheckStatus.WARNING if choice.warning else CheckStatus.PASSED,
                message=choice.message if choice.warning else "",
            )

    async def _check_reference(self) -> None:
        """Plan the transport's reference from the mission's start (off the event loop)."""
        self._current = "reference"
        try:
            planned = await self._stop_aware(asyncio.to_thread(self.transport.plan))
        except MissionError as e:
            raise self._fail(str(e), {"kind": self.transport.kind_name}) from e
        report = planned.report
        measured: dict[str, Any] = {
            "kind": planned.kind,
            "description": planned.description,
            "duration_s": planned.end_time,
        }
        if report is not None:
            measured.update(
                peak_tilt_deg=report.peak_tilt_deg,
                peak_thrust_n=report.peak_thrust_n,
                min_tension_n=report.min_tension_n,
                peak_swing_deg=report.peak_swing_deg,
            )
        self._pass(measured)


def _healthy(v: PreflightVehicle) -> Callable[[], bool]:
    return lambda: v.status.health_ok


def _heading_deg(v: PreflightVehicle) -> float | None:
    """ENU heading of ``v`` in the world (deg), None without attitude telemetry."""
    a = v.attitude
    if a is None:
        return None
    w, x, y, z = (float(c) for c in a.q_enu_flu)
    return math.degrees(math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def _position(v: PreflightVehicle) -> NDArray[np.float64]:
    """Position of ``v`` (ENU, m); its telemetry is there once the telemetry check passed."""
    s = v.state
    if s is None:
        raise PreflightError(f"vehicle {v.index + 1}: no position telemetry")
    return s.position
