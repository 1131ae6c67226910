"""``groundstation fly``: the mission runner that flies both vehicles, phase by phase.

Phases: ``preflight`` (both vehicles connected and healthy, both landed
states known, equal and as ``start.on_ground`` says, swing sensor live and
calibrated, positions consistent with the cable geometry, COM_OF_LOSS_T at
most 1 s, each vehicle's thrust model checked against MPC_THR_HOVER /
THR_MDL_FAC) -> ``arm`` -> ``takeoff`` (only for a ground start: the
autopilot's NAV_TAKEOFF or an offboard climb) -> ``offboard`` (setpoints
streamed for ``flight.offboard_warmup_s`` before OFFBOARD is requested,
confirmed from the heartbeat; the target then ramps from where the vehicles
are to the start formation at ``flight.climb_speed_mps``) -> ``transport``
(waypoints, then the target, for the mission's ``duration_s``; time zero of
Table I) -> ``hover`` -> ``land`` -> ``disarm``.

Aborts (Ctrl-C / SIGTERM, a fault, a breached limit, the mission policy) send
both vehicles to ``policy.abort_action`` (land or hold) while the loop still
streams, so no vehicle is ever left in offboard without setpoints; the policy's
``hover`` sends both to the autopilot's hold. The flight log is closed on
every exit.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import contextlib
import dataclasses
import gc
import json
import math
import os
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.errors import TwinLiftError
from groundstation.flight.config import FlightConfig, FlightConfigError, parse_host_port
from groundstation.flight.loop import ControlLoop, LoopStats, TickResult
from groundstation.flight.view import LiveView, ViewSnapshot
from groundstation.flightlog import schema as logschema

__all__ = [
    "FlightError",
    "PreflightError",
    "FlightResult",
    "MissionRunner",
    "fly",
    "table_from_log",
    "add_arguments",
    "run",
]


#: Thread switch interval during a flight (Python's default is 5 ms).
GIL_SWITCH_INTERVAL_S = 0.0005
#: Most log messages queued between two drains (about 10 s of a 100 Hz flight); beyond, the
#: oldest are dropped and counted rather than growing without bound.
OUTBOX_MAX = 100_000
#: Longest offboard-loss timeout (PX4 COM_OF_LOSS_T) accepted: a stalled ground station must
#: end in the vehicles' failsafe within about a second.
MAX_OFFBOARD_LOSS_S = 1.0
#: Relative thrust difference between the mission's model and the autopilot's hover thrust
#: beyond which the autopilot's model is flown.
THRUST_MODEL_TOLERANCE = 0.05


class FlightError(TwinLiftError):
    """The flight could not be flown as planned (and was ended safely)."""


class PreflightError(FlightError):
    """A preflight check failed; nothing was armed."""


class _Stop(Exception):  # noqa: N818 - control flow, not an error
    """Internal: end the flying phases now (operator stop, fault or policy)."""

    def __init__(self, kind: str, action: str, reason: str) -> None:
        super().__init__(reason)
        self.kind = kind  # "abort" | "hover"
        self.action = action  # "land" | "hold"
        self.reason = reason


@dataclass
class FlightResult:
    """How a flight ended.

    ``outcome`` is ``completed``, ``hover`` (policy degraded to the autopilot's
    hold), ``aborted`` (operator, fault, limit or policy) or ``preflight_failed``.
    """

    outcome: str
    reason: str
    log_path: Path | None
    controller: str
    stats: LoopStats = field(default_factory=LoopStats)
    phases: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.outcome == "completed"


def _vec(x: Any) -> list[float]:
    return [float(v) for v in np.asarray(x, dtype=float).ravel()]


@contextlib.contextmanager
def _short_gil_switch(interval_s: float = GIL_SWITCH_INTERVAL_S):
    """Shorten the interpreter's thread switch interval for the flight (restored after).

    A control tick that wakes while another Python thread (the recorder's writer,
    MAVSDK's callbacks) holds the GIL waits up to the switch interval for it: 5 ms
    by default, half a 100 Hz period.
    """
    old = sys.getswitchinterval()
    sys.setswitchinterval(interval_s)
    try:
        yield
    finally:
        sys.setswitchinterval(old)


@contextlib.contextmanager
def _realtime(priority: int):
    """Run this thread (and the threads it starts, e.g. MAVSDK's) SCHED_FIFO at ``priority``.

    Yields a note for the log ("" when off). Without the privilege it warns and flies
    at normal priority. The previous policy is restored on exit.
    """
    if priority <= 0 or not hasattr(os, "sched_setscheduler"):
        yield ""
        return
    old_policy, old_param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as e:
        yield f"realtime priority {priority} refused ({e}); flying at normal priority"
        return
    # Objects alive now are never garbage: keep the collector from walking them mid-flight.
    gc.freeze()
    try:
        yield f"ground station runs SCHED_FIFO priority {priority}"
    finally:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, old_policy, old_param)
        gc.unfreeze()


def truth_message(record: dict[str, Any]) -> dict[str, Any]:
    """The log's ``/truth`` message of one emulator truth record (``sim_bridge.truth``).

    A record already in the log's shape (``xi1``...) passes through unchanged.
    """
    vehicles = record.get("vehicles")
    if not isinstance(vehicles, list) or len(vehicles) != 2:
        return record
    v1, v2 = vehicles
    cargo = record.get("cargo") or {}
    return {
        "truth": True,
        "seq": record.get("seq"),
        "t_sim_s": record.get("t"),
        "xi1": v1.get("position"),
        "xi2": v2.get("position"),
        "v1": v1.get("velocity"),
        "v2": v2.get("velocity"),
        "attitude1": v1.get("attitude"),
        "attitude2": v2.get("attitude"),
        "thrust": [v1.get("thrust"), v2.get("thrust")],
        "on_ground": [v1.get("on_ground"), v2.get("on_ground"), cargo.get("on_ground")],
        "cargo_position": cargo.get("position"),
        "cargo_velocity": cargo.get("velocity"),
        "swing_angle": record.get("swing_angle"),
        "swing_rate": record.get("swing_rate"),
        "cable_tensions": record.get("cable_tensions"),
    }


class _TruthReceiver(asyncio.DatagramProtocol):
    """The emulator's ground-truth side channel (JSON over UDP), recorded as ``/truth``."""

    def __init__(self, on_message: Callable[[dict[str, Any]], None]) -> None:
        self.on_message = on_message
        self.received = 0
        self.bad = 0

    def datagram_received(self, data: bytes, addr: Any) -> None:
        try:
            msg = json.loads(data)
            if not isinstance(msg, dict):
                raise ValueError("not an object")
        except ValueError:
            self.bad += 1
            return
        self.received += 1
        self.on_message(msg)


class MissionRunner:
    """Flies one mission with one controller; see the module docstring for the phases.

    Parameters
    ----------
    mission
        A :class:`groundstation.missions.Mission`.
    controller_name
        ``adaptive`` or ``pid``.
    config
        The flight tables; parsed from ``mission.raw`` if omitted.
    log_dir
        Where the MCAP log goes (None: no log, for tests of the runner only).
    view
        Show the live terminal view (stderr).
    """

    def __init__(
        self,
        mission: Any,
        controller_name: str = "adaptive",
        *,
        config: FlightConfig | None = None,
        log_dir: str | Path | None = "logs",
        view: bool = True,
    ) -> None:
        self.mission = mission
        self.controller_name = controller_name
        self.config = config or FlightConfig.from_raw(mission.raw)
        self.log_dir = log_dir
        self.show_view = view
        self.stop_requested: str | None = None
        self.phase = "idle"
        self.phases: list[str] = []
        self.rec: Any = None
        self.vehicles: list[Any] = []
        self.swing: Any = None
        self.loop: ControlLoop | None = None
        self._loop_task: asyncio.Task | None = None
        self._stop_loop = False
        self._last: TickResult | None = None
        self._transport_t0: float | None = None
        self.params: dict[str, dict[str, float]] = {}
        self._outbox: collections.deque[tuple[str, int, dict[str, Any]]] = collections.deque(
            maxlen=OUTBOX_MAX
        )
        #: Log messages that could not be written (bad message, recorder error), per topic.
        self.log_errors: dict[str, int] = {}
        self.log_last_error: str | None = None
        self.log_dropped = 0
        self._drain_task: asyncio.Task | None = None
        self._on_ground: bool | None = None
        #: Thrust models flown (the mission's, or the autopilot's when they differ).
        self.thrust_models: tuple[Any, Any] | None = None
        self._offboard_active = False
        self._last_attitude: list[Any] = [None, None]

    # -- recording helpers ------------------------------------------------------------------

    def _record(self, topic: str, msg: dict[str, Any], t_mono: float | None = None) -> None:
        # Only queued here (cheap, from the control tick); _write_outbox encodes and writes.
        if self.rec is None:
            return
        t_ns = self.rec.now_ns() if t_mono is None else self.rec.log_time_ns(t_mono)
        if len(self._outbox) == self._outbox.maxlen:
            self.log_dropped += 1  # the deque drops the oldest
        self._outbox.append((topic, t_ns, msg))

    def _event(self, event: str, **fields: Any) -> None:
        fields.setdefault("phase", self.phase)
        self._record(logschema.MISSION_EVENT_TOPIC, {"event": event, **fields})

    def _write_outbox(self) -> None:
        rec = self.rec
        if rec is None:
            return
        while self._outbox:
            topic, t_ns, msg = self._outbox.popleft()
            try:
                rec.record(topic, t_ns, msg)
            except Exception as e:  # noqa: BLE001 - one bad message must not end the log
                self.log_errors[topic] = self.log_errors.get(topic, 0) + 1
                self.log_last_error = f"{topic}: {type(e).__name__}: {e}"

    def _enter(self, phase: str, **fields: Any) -> None:
        prev, self.phase = self.phase, phase
        self.phases.append(phase)
        if self.loop is not None:
            self.loop.phase = phase
        self._event("phase", previous_phase=prev, **fields)

    def _drain(self) -> None:
        """Move every telemetry and swing sample received since the last call into the log."""
        for i, v in enumerate(self.vehicles):
            topic = logschema.VEHICLE_TELEMETRY_TOPICS[i]
            att = self._last_attitude[i]
            st = v.status
            while v.state_history:
                s = v.state_history.popleft()
                # Pair each position sample with the newest attitude received before it.
                while v.attitude_history and v.attitude_history[0].t_mono <= s.t_mono:
                    att = v.attitude_history.popleft()
                self._record(
                    topic,
                    {
                        "vehicle": i + 1,
                        "position": s.position,
                        "velocity": s.velocity,
                        "attitude": None if att is None else att.q_enu_flu,
                        "armed": st.armed,
                        "flight_mode": st.flight_mode,
                        "landed_state": st.landed_state,
                        "health_ok": st.health_ok,
                        "connected": st.connected,
                    },
                    s.t_mono,
                )
            self._last_attitude[i] = att
            while v.status_events:
                t, name, value = v.status_events.popleft()
                self._event(
                    "info", message=f"vehicle {i + 1} {name}: {value}", details={name: value}
                )
        sw = self.swing
        if sw is not None:
            events = getattr(sw, "events", ())
            while events:
                _t, kind, message = events.popleft()
                if kind == "disconnected":
                    self._event("fault", reason=f"swing sensor link: {message}")
                else:
                    self._event("info", message=f"swing sensor link: {message}")
            wall_minus_mono = time.time() - time.monotonic()
            while sw.history:
                r = sw.history.popleft()
                s = r.sample
                self._record(
                    logschema.SWING_TOPIC,
                    {
                        "swing_angle": s.swing_angle,
                        "swing_rate": s.swing_rate,
                        "seq": s.seq,
                        "sensor_time_s": s.t,
                        "quality": s.quality,
                        "calibrated": s.quality != "uncalibrated",
                        "age_s": (r.t_mono + wall_minus_mono) - s.t,
                    },
                    r.t_mono,
                )
        self._write_outbox()

    async def _drainer(self) -> None:
        """Write the log between ticks (the recorder compresses and flushes in its own thread).

        Never ends on an error: a failing drain is counted and retried next round
        (``_write_outbox`` already survives a bad message).
        """
        while True:
            try:
                self._drain()
            except Exception as e:  # noqa: BLE001 - keep logging whatever else arrives
                self.log_errors["drain"] = self.log_errors.get("drain", 0) + 1
                self.log_last_error = f"drain: {type(e).__name__}: {e}"
            await asyncio.sleep(0.02)

    def _watch_drainer(self) -> None:
        """Restart the drainer if it ended (it should not): the log must keep being written."""
        task = self._drain_task
        if task is None or not task.done() or self.rec is None:
            return
        why = "cancelled" if task.cancelled() else repr(task.exception())
        self.log_errors["drainer"] = self.log_errors.get("drainer", 0) + 1
        self.log_last_error = f"drainer ended: {why}"
        self._event("fault", reason=f"log drainer ended ({why}); restarted")
        self._drain_task = asyncio.create_task(self._drainer(), name="drain")

    def _on_truth(self, msg: dict[str, Any]) -> None:
        self._record(logschema.TRUTH_TOPIC, truth_message(msg))

    def snapshot(self) -> ViewSnapshot:
        """What the live view shows now."""
        s = ViewSnapshot(
            mission=self.mission.name, controller=self.controller_name, phase=self.phase
        )
        loop, last = self.loop, self._last
        if loop is not None:
            s.ticks = loop.stats.ticks
            s.missed_deadlines = loop.stats.missed_deadlines
            s.stale = dict(loop.stats.stale)
            s.saturations = loop.stats.saturations
            s.latency_s = loop.stats.last_latency_s
            s.ages = dict(loop.stats.last_ages)
        if self._transport_t0 is not None:
            s.t = time.monotonic() - self._transport_t0
        if (
            last is not None
            and last.state is not None
            and loop is not None
            and loop.target is not None
        ):
            s.e_xi1 = last.state.xi1 - loop.target[0]
            s.e_xi2 = last.state.xi2 - loop.target[1]
            s.swing_angle = last.state.swing_angle
        s.modes = (
            tuple(v.status.flight_mode for v in self.vehicles) if self.vehicles else ("?", "?")
        )
        return s

    # -- waiting ----------------------------------------------------------------------------

    def _check(self) -> None:
        """Raise :class:`_Stop` if the operator, the loop or the policy wants the flight ended."""
        pol = self.config.policy
        self._watch_drainer()
        if self.stop_requested:
            raise _Stop("abort", pol.abort_action, self.stop_requested)
        task = self._loop_task
        if task is not None and task.done():
            exc = task.exception() if not task.cancelled() else None
            if exc is not None:
                raise _Stop("abort", pol.abort_action, f"control loop failed: {exc!r}")
            res = task.result() if not task.cancelled() else None
            if res is not None and res.decision.action in ("hover", "abort"):
                if res.decision.action == "hover":
                    raise _Stop("hover", "hold", f"policy: {res.decision.reason}")
                raise _Stop("abort", pol.abort_action, f"policy: {res.decision.reason}")
        for v in self.vehicles:
            if not v.status.connected:
                raise _Stop("abort", pol.abort_action, f"vehicle {v.index + 1} disconnected")
            if self._offboard_active and v.status.flight_mode != "OFFBOARD":
                # The autopilot (failsafe) or a pilot took over: do not fight it, hold.
                raise _Stop(
                    "hover",
                    "hold",
                    f"vehicle {v.index + 1} left OFFBOARD (now {v.status.flight_mode})",
                )

    async def _wait(self, predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            self._check()
            if predicate():
                return
            if time.monotonic() > deadline:
                raise _Stop(
                    "abort", self.config.policy.abort_action, f"{what}: not within {timeout_s:g} s"
                )
            await asyncio.sleep(0.02)

    async def _both(self, fn: Callable[[Any], Any]) -> None:
        results = await asyncio.gather(*(fn(v) for v in self.vehicles), return_exceptions=True)
        errors = [r for r in results if isinstance(r, BaseException)]
        if errors:
            raise errors[0]

    # -- phases -----------------------------------------------------------------------------

    async def _preflight_wait(
        self, predicate: Callable[[], bool], deadline: float, what: str
    ) -> None:
        """Wait for ``predicate`` until ``deadline``; a stop request ends preflight at once."""
        while True:
            if self.stop_requested:
                raise PreflightError(f"preflight stopped: {self.stop_requested}")
            if predicate():
                return
            if time.monotonic() > deadline:
                raise PreflightError(
                    f"{what}: not within {self.config.flight.preflight_timeout_s:g} s"
                )
            await asyncio.sleep(0.02)

    async def _stop_aware(self, coro: Any) -> Any:
        """Await ``coro``, cancelling it when a stop is requested (PreflightError then)."""
        task = asyncio.ensure_future(coro)
        try:
            while not task.done():
                if self.stop_requested:
                    task.cancel()
                    raise PreflightError(f"preflight stopped: {self.stop_requested}")
                await asyncio.wait({task}, timeout=0.05)
            return task.result()
        finally:
            if not task.done():
                task.cancel()

    def _landed_decision(self) -> bool:
        """On the ground (True) or in the air (False), from both landed states and the mission.

        Both must be known, equal and what ``mission.start.on_ground`` says: the phases
        differ (arm + takeoff vs. entering offboard in the air), so a guess is not safe.
        """
        states = [v.status.landed_state for v in self.vehicles]
        want = "ON_GROUND" if self.mission.start.on_ground else "IN_AIR"
        where = "start.on_ground = " + ("true" if self.mission.start.on_ground else "false")
        if states[0] != states[1]:
            raise PreflightError(
                f"landed states differ: vehicle 1 {states[0]}, vehicle 2 {states[1]} "
                f"(the mission says {where}: both must be {want})"
            )
        if states[0] != want:
            raise PreflightError(
                f"both vehicles report {states[0]} but the mission says {where} (needs {want})"
            )
        return want == "ON_GROUND"

    def _thrust_models(self) -> tuple[Any, Any]:
        """Each vehicle's thrust model: the autopilot's when it differs from the mission's.

        The autopilot's model is built from MPC_THR_HOVER and THR_MDL_FAC as the
        emulator defines them (``sim_bridge.bridge.hover_thrust``): the command at
        which the vehicle alone (mass m_i, no cargo) hovers. It replaces the
        mission's ``[setpoint.vehicleN]`` model when the two differ by more than
        :data:`THRUST_MODEL_TOLERANCE` anywhere over the command range.
        """
        from groundstation.core.setpoint import ThrustModel

        m = self.mission
        sysp = m.system
        chosen = []
        for i, mission_model in enumerate(m.setpoint.thrust_models):
            params = self.params.get(f"vehicle{i + 1}", {})
            hover, curve = params.get("MPC_THR_HOVER"), params.get("THR_MDL_FAC")
            if hover is None or curve is None:
                self._event(
                    "warning",
                    message=f"vehicle {i + 1}: no MPC_THR_HOVER/THR_MDL_FAC; "
                    "flying the mission's thrust model",
                )
                chosen.append(mission_model)
                continue
            mass = sysp.m1 if i == 0 else sysp.m2
            try:
                ap_model = ThrustModel.from_hover(hover, mass * sysp.g, curve)
            except ValueError as e:
                raise PreflightError(
                    f"vehicle {i + 1}: MPC_THR_HOVER {hover} / THR_MDL_FAC {curve}: {e}"
                ) from e
            grid = (0.2, 0.4, 0.6, 0.8, 1.0)
            diff = max(
                abs(mission_model.thrust(c) - ap_model.thrust(c)) / ap_model.thrust(c) for c in grid
            )
            models = {
                "mission": {
                    "max_thrust_n": mission_model.max_thrust_n,
                    "curve": mission_model.curve,
                },
                "autopilot": {"max_thrust_n": ap_model.max_thrust_n, "curve": ap_model.curve},
                "relative_difference": diff,
            }
            if diff > THRUST_MODEL_TOLERANCE:
                self._event(
                    "warning",
                    message=f"vehicle {i + 1}: mission thrust model differs from the "
                    f"autopilot's by {100 * diff:.1f} %; flying the autopilot's",
                    details=models,
                )
                chosen.append(ap_model)
            else:
                self._event("info", message=f"vehicle {i + 1}: thrust models agree", details=models)
                chosen.append(mission_model)
        return chosen[0], chosen[1]

    async def _preflight(self) -> None:
        self._enter("preflight")
        fl = self.config.flight
        deadline = time.monotonic() + fl.preflight_timeout_s
        for v in self.vehicles:
            await self._preflight_wait(
                lambda v=v: v.status.health_ok,
                deadline,
                f"vehicle {v.index + 1}: health (gyro, accel, local position)",
            )
        await self._preflight_wait(
            lambda: all(v.state is not None and v.attitude is not None for v in self.vehicles),
            deadline,
            "position/attitude telemetry from both vehicles",
        )
        await self._preflight_wait(
            lambda: all(v.status.landed_state != "UNKNOWN" for v in self.vehicles),
            deadline,
            "landed state of both vehicles",
        )
        self._on_ground = self._landed_decision()
        try:
            await self._stop_aware(self.swing.wait_live(max(0.1, deadline - time.monotonic())))
        except TwinLiftError as e:
            if isinstance(e, PreflightError):
                raise
            raise PreflightError(str(e)) from e
        if fl.require_calibrated and not self.swing.calibrated:
            raise PreflightError(
                "swing sensor not calibrated (status/quality says uncalibrated): "
                "calibrate it with the cargo at rest, or set flight.require_calibrated = false"
            )
        p1, p2 = (v.state.position for v in self.vehicles)
        sysp = self.mission.system
        d = float(np.linalg.norm(p2 - p1))
        lo, hi = abs(sysp.l1 - sysp.l2), sysp.l1 + sysp.l2
        if not lo < d < hi:
            raise PreflightError(
                f"positions inconsistent with the cables: |xi2 - xi1| = {d:.3f} m, "
                f"must be within ({lo:.3f}, {hi:.3f}) for l1={sysp.l1}, l2={sysp.l2}"
            )
        for v in self.vehicles:
            got = {}
            for name in ("MPC_THR_HOVER", "THR_MDL_FAC", "COM_OF_LOSS_T"):
                try:
                    got[name] = await self._stop_aware(v.get_param(name))
                except TwinLiftError as e:
                    if isinstance(e, PreflightError):
                        raise
                    self._event("warning", message=str(e))
            self.params[f"vehicle{v.index + 1}"] = got
            loss = got.get("COM_OF_LOSS_T")
            if loss is None or not loss <= MAX_OFFBOARD_LOSS_S:
                raise PreflightError(
                    f"vehicle {v.index + 1}: COM_OF_LOSS_T "
                    + ("unreadable" if loss is None else f"{loss:g} s")
                    + f": the offboard-loss failsafe must act within {MAX_OFFBOARD_LOSS_S:g} s "
                    "(a stalled ground station would leave the vehicle on its last setpoint)"
                )
        self.thrust_models = self._thrust_models()
        self._event(
            "info", message="preflight passed", details={"distance_m": d, "params": self.params}
        )

    def _start_loop(self, xi1_d: Any, xi2_d: Any) -> None:
        from groundstation.core.controllers import make_controller

        m = self.mission
        controller = make_controller(self.controller_name, m)
        self.loop = ControlLoop(
            self.vehicles,
            self.swing,
            controller,
            thrust_models=self.thrust_models or m.setpoint.thrust_models,
            setpoint_limits=(m.setpoint.limits, m.setpoint.limits),
            yaw_enu=tuple(math.radians(y) for y in m.start.yaw_deg),
            limits=self.config.limits,
            policy=self.config.policy,
            rate_hz=m.control.rate_hz,
            record=lambda topic, msg: self._record(topic, msg),
            controller_name=self.controller_name,
        )
        self.loop.phase = self.phase
        self.loop.set_target(xi1_d, xi2_d)

        def on_tick(r: TickResult) -> None:
            self._last = r

        self.loop.on_tick = on_tick
        self._stop_loop = False
        self._loop_task = asyncio.create_task(
            self.loop.run(until=lambda _r: self._stop_loop), name="control-loop"
        )

    async def _stop_loop_task(self) -> None:
        self._stop_loop = True
        if self._loop_task is not None:
            with contextlib.suppress(Exception, asyncio.CancelledError):
                await asyncio.wait_for(asyncio.shield(self._loop_task), 1.0)
            if not self._loop_task.done():
                self._loop_task.cancel()

    def _reached(self, xi1: Any, xi2: Any, tol: float) -> bool:
        p = [v.state.position for v in self.vehicles]
        return bool(np.linalg.norm(p[0] - xi1) <= tol and np.linalg.norm(p[1] - xi2) <= tol)

    async def _fly(self) -> None:
        m, fl = self.mission, self.config.flight
        xi1_0, xi2_0 = np.asarray(m.start.xi1, float), np.asarray(m.start.xi2, float)
        # Decided in preflight from both landed states and the mission (never guessed here).
        on_ground = bool(self._on_ground)
        self._enter("arm")
        if not all(v.status.armed for v in self.vehicles):
            await self._both(lambda v: v.arm())
            await self._wait(lambda: all(v.status.armed for v in self.vehicles), 5.0, "arming")
        if on_ground and fl.takeoff == "autopilot":
            self._enter("takeoff", target_xi1=_vec(xi1_0), target_xi2=_vec(xi2_0))
            alt = (float(xi1_0[2]), float(xi2_0[2]))
            # NAV_TAKEOFF's param7 is AMSL; ENU z = 0 sits at flight.origin_alt_m.
            await asyncio.gather(
                *(v.takeoff(alt[v.index] + fl.origin_alt_m) for v in self.vehicles)
            )
            await self._wait(
                lambda: all(v.state.position[2] > alt[v.index] - 0.15 for v in self.vehicles),
                fl.takeoff_timeout_s,
                "autopilot takeoff",
            )
        # Offboard starts by holding where the vehicles are (on the ground, after the
        # autopilot's takeoff, or in hover), then the target ramps to the start formation at
        # flight.climb_speed_mps: never a step the controller would answer with a jerk.
        hold1, hold2 = (v.state.position.copy() for v in self.vehicles)
        self._enter("offboard", target_xi1=_vec(hold1), target_xi2=_vec(hold2))
        self._start_loop(hold1, hold2)
        if on_ground:
            # On the ground the cargo rests: limits on swing do not apply yet.
            self.loop.enforce_limits = False
        t_warm = time.monotonic() + fl.offboard_warmup_s
        await self._wait(lambda: time.monotonic() >= t_warm, fl.offboard_warmup_s + 1.0, "warm-up")
        await self._both(lambda v: v.set_mode("OFFBOARD"))
        await self._wait(
            lambda: all(v.status.flight_mode == "OFFBOARD" for v in self.vehicles),
            3.0,
            "OFFBOARD mode",
        )
        self._offboard_active = True
        if on_ground and fl.takeoff == "offboard":
            self._enter("takeoff", target_xi1=_vec(xi1_0), target_xi2=_vec(xi2_0))
        await self._ramp((hold1, hold2), (xi1_0, xi2_0), fl.climb_speed_mps, fl.takeoff_timeout_s)
        self.loop.enforce_limits = True
        # A hover start may begin off the start formation: get there before the clock starts.
        await self._wait(
            lambda: self._reached(xi1_0, xi2_0, fl.waypoint_tolerance_m),
            fl.takeoff_timeout_s,
            "initial formation",
        )
        # Transport: time zero of Table I, a fresh controller as in the offline simulation.
        self.loop.controller.reset()
        self.loop.restart_clock()
        self._transport_t0 = self.loop.t_mission0
        tx1, tx2 = np.asarray(m.target.xi1, float), np.asarray(m.target.xi2, float)
        self._enter(logschema.TRANSPORT_PHASE, target_xi1=_vec(tx1), target_xi2=_vec(tx2))
        t_end = self._transport_t0 + m.duration_s
        for k, (w1, w2) in enumerate(m.target.waypoints):
            self.loop.set_target(w1, w2)
            self._event(
                "waypoint", message=f"waypoint {k + 1}", target_xi1=_vec(w1), target_xi2=_vec(w2)
            )
            await self._wait(
                lambda w1=w1, w2=w2: self._reached(w1, w2, fl.waypoint_tolerance_m),
                max(1.0, t_end - time.monotonic()),
                f"waypoint {k + 1}",
            )
        self.loop.set_target(tx1, tx2)
        await self._wait(lambda: time.monotonic() >= t_end, m.duration_s + 1.0, "transport")
        self._enter("hover", target_xi1=_vec(tx1), target_xi2=_vec(tx2))
        t_hover = time.monotonic() + fl.hover_s
        await self._wait(lambda: time.monotonic() >= t_hover, fl.hover_s + 1.0, "hover")
        settled = self._reached(tx1, tx2, fl.settle_tolerance_m)
        self._event(
            "info",
            message=f"target {'reached' if settled else 'NOT reached'} "
            f"within {fl.settle_tolerance_m} m",
        )
        if fl.land:
            self._enter("land")
            await self._leave_offboard("land")
            await self._wait(
                lambda: all(v.status.landed_state == "ON_GROUND" for v in self.vehicles),
                fl.land_timeout_s,
                "landing",
            )
            self._enter("disarm")
            if any(v.status.armed for v in self.vehicles):
                with contextlib.suppress(TwinLiftError):
                    await self._both(lambda v: v.disarm())
                with contextlib.suppress(_Stop):
                    await self._wait(
                        lambda: not any(v.status.armed for v in self.vehicles), 5.0, "disarm"
                    )
        else:
            self._enter("hold")
            await self._leave_offboard("hold")

    async def _ramp(
        self, a: tuple[Any, Any], b: tuple[Any, Any], speed: float, timeout_s: float
    ) -> None:
        """Move the target from formation ``a`` to ``b`` at ``speed`` (m/s), then hold ``b``."""
        a1, a2 = (np.asarray(x, float) for x in a)
        b1, b2 = (np.asarray(x, float) for x in b)
        dist = max(np.linalg.norm(b1 - a1), np.linalg.norm(b2 - a2))
        dur = max(dist / speed, 0.1)
        t0 = time.monotonic()
        while True:
            self._check()
            s = min(1.0, (time.monotonic() - t0) / dur)
            self.loop.set_target(a1 + s * (b1 - a1), a2 + s * (b2 - a2))
            if s >= 1.0:
                return
            if time.monotonic() - t0 > timeout_s:
                raise _Stop("abort", self.config.policy.abort_action, "climb took too long")
            await asyncio.sleep(0.05)

    async def _leave_offboard(self, action: str) -> None:
        """Command ``action`` (land | hold) to both while the loop still streams, then stop it."""
        from groundstation.flight.vehicle_link import VehicleLinkError

        mode = "LAND" if action == "land" else "HOLD"
        self._offboard_active = False
        errors = []
        for attempt in range(2):
            results = await asyncio.gather(
                *((v.land() if action == "land" else v.hold()) for v in self.vehicles),
                return_exceptions=True,
            )
            errors = [r for r in results if isinstance(r, BaseException)]
            if not errors:
                break
            self._event(
                "fault", reason=f"{mode} command failed (attempt {attempt + 1}): {errors[0]}"
            )
        # Modes come with the heartbeat (1 Hz): keep streaming until both have left offboard.
        deadline = time.monotonic() + 2.5
        while time.monotonic() < deadline:
            if all(v.status.flight_mode != "OFFBOARD" for v in self.vehicles):
                break
            await asyncio.sleep(0.02)
        await self._stop_loop_task()
        modes = [v.status.flight_mode for v in self.vehicles]
        self._event("info", message=f"{mode} commanded; modes now {modes}")
        if errors:
            raise VehicleLinkError(f"{mode} not acknowledged by every vehicle: {errors[0]}")

    async def _safe_end(self, stop: _Stop) -> None:
        """End an interrupted flight: both vehicles to ``stop.action``.

        The loop keeps streaming while the command goes out if it still runs (operator
        stop, fault elsewhere). If the policy or a failure stopped it, the command goes
        out at once: until it lands the autopilot holds the last setpoint for at most
        its offboard-loss timeout, then fails safe on its own.
        """
        self._event("abort" if stop.kind == "abort" else "policy", reason=stop.reason)
        in_offboard = any(v.status.flight_mode == "OFFBOARD" for v in self.vehicles)
        airborne = any(v.status.landed_state not in ("ON_GROUND", "UNKNOWN") for v in self.vehicles)
        loop_alive = self._loop_task is not None and not self._loop_task.done()
        if in_offboard or airborne or loop_alive:
            prev = self.phase
            self._enter("abort" if stop.kind == "abort" else "hover_hold", reason=stop.reason)
            try:
                await self._leave_offboard(stop.action)
            except Exception as e:  # noqa: BLE001 - the autopilot's own failsafe remains
                self._event("fault", reason=f"while ending the flight after {prev}: {e}")
        elif any(v.status.armed for v in self.vehicles):
            # Stopped on the ground after arming: disarm rather than leave motors spinning.
            try:
                await self._both(lambda v: v.disarm())
            except Exception as e:  # noqa: BLE001 - PX4 auto-disarms on the ground
                self._event("fault", reason=f"disarm after stop: {e}")
        await self._stop_loop_task()

    # -- the whole flight -------------------------------------------------------------------

    async def run(self) -> FlightResult:
        """Fly the mission; never raises for a flight problem (see ``FlightResult``)."""
        from groundstation.flight.swing_link import SwingLink
        from groundstation.flight.vehicle_link import VehicleLinks

        links = self.config.links
        rec_cm: Any = contextlib.nullcontext()
        if self.log_dir is not None:
            from groundstation.flightlog.recorder import FlightRecorder

            rec_cm = FlightRecorder.for_mission(
                self.mission,
                self.controller_name,
                log_dir=self.log_dir,
                extra_metadata={"links": json.dumps(links.__dict__, default=list)},
            )
        outcome, reason = "completed", ""
        log_path = None
        with (
            rec_cm as rec,
            _realtime(self.config.flight.realtime_priority) as rt_note,
            _short_gil_switch(),
        ):
            self.rec = rec
            log_path = getattr(rec, "path", None)
            if rt_note:
                self._event("info" if "SCHED_FIFO" in rt_note else "warning", message=rt_note)
            tasks: list[asyncio.Task] = []
            transport = None
            try:
                if links.truth:
                    host, port = parse_host_port(links.truth, "links.truth")
                    try:
                        transport, _ = await asyncio.get_running_loop().create_datagram_endpoint(
                            lambda: _TruthReceiver(self._on_truth), local_addr=(host, port)
                        )
                    except OSError as e:
                        raise PreflightError(
                            f"links.truth: cannot listen on {links.truth} ({e}); "
                            'free the port or set links.truth = ""'
                        ) from e
                async with (
                    VehicleLinks(
                        links.vehicles,
                        links.system_ids,
                        timeout_s=links.connect_timeout_s,
                        telemetry_rate_hz=self.mission.control.rate_hz,
                        should_stop=lambda: self.stop_requested,
                    ) as vehicles,
                    SwingLink(
                        links.mqtt, client_id=f"groundstation-{time.monotonic_ns()}"
                    ) as swing,
                ):
                    self.vehicles, self.swing = vehicles, swing
                    self._drain_task = asyncio.create_task(self._drainer(), name="drain")
                    if self.show_view:
                        tasks.append(
                            asyncio.create_task(LiveView(self.snapshot).run(), name="view")
                        )
                    try:
                        await self._preflight()
                        await self._fly()
                    except PreflightError as e:
                        outcome, reason = "preflight_failed", str(e)
                        self._event("fault", reason=f"preflight: {e}")
                    except _Stop as stop:
                        outcome = "aborted" if stop.kind == "abort" else "hover"
                        reason = stop.reason
                        await self._safe_end(stop)
                    except (TwinLiftError, OSError) as e:
                        outcome, reason = "aborted", f"fault: {e}"
                        await self._safe_end(
                            _Stop("abort", self.config.policy.abort_action, reason)
                        )
                    except asyncio.CancelledError:
                        outcome, reason = "aborted", "cancelled"
                        await self._safe_end(
                            _Stop("abort", self.config.policy.abort_action, reason)
                        )
                        raise
                    finally:
                        if self._drain_task is not None:
                            tasks.append(self._drain_task)
                        for t in tasks:
                            t.cancel()
                        for t in tasks:
                            with contextlib.suppress(BaseException):
                                await t
                        self._drain_task = None
                        self._event(
                            "end",
                            message=f"{outcome}: {reason}" if reason else outcome,
                            details=self._health_details(),
                        )
                        self._drain()
            except TwinLiftError as e:
                # Links that never came up: nothing was armed.
                outcome, reason = "preflight_failed", str(e)
                self._event("fault", reason=str(e))
            finally:
                self._write_outbox()
                if transport is not None:
                    transport.close()
        stats = self.loop.stats if self.loop is not None else LoopStats()
        return FlightResult(outcome, reason, log_path, self.controller_name, stats, self.phases)

    def _health_details(self) -> dict[str, Any]:
        """Link and log health for the end event: swing disconnects, qualities, log errors."""
        sw = self.swing
        return {
            "swing_disconnects": getattr(sw, "disconnects", 0),
            "swing_reconnects": getattr(sw, "reconnects", 0),
            "swing_quality_counts": dict(getattr(sw, "quality_counts", {}) or {}),
            "swing_bad_payloads": getattr(sw, "bad_payloads", 0),
            "log_errors": dict(self.log_errors),
            "log_last_error": self.log_last_error,
            "log_dropped": self.log_dropped,
        }

    def request_stop(self, reason: str = "operator stop (Ctrl-C)") -> None:
        """Ask the flight to end safely (signal handlers call this)."""
        if not self.stop_requested:
            self.stop_requested = reason


# ------------------------------------------------------------------------------ Table I


def table_from_log(path: str | Path) -> dict[str, Any]:
    """Table I of a flight log per source (``measured``, ``truth``), as ``replay`` prints it."""
    from groundstation.flightlog.replay import flight_tables

    return dict(flight_tables(path).tables)


# ------------------------------------------------------------------------------ CLI


async def fly(
    mission: Any,
    controller: str,
    *,
    log_dir: str | Path | None = "logs",
    view: bool = True,
    config: FlightConfig | None = None,
    install_signals: bool = True,
) -> FlightResult:
    """Fly ``mission`` with ``controller``; Ctrl-C and SIGTERM end the flight safely."""
    runner = MissionRunner(mission, controller, config=config, log_dir=log_dir, view=view)
    loop = asyncio.get_running_loop()
    installed = []
    if install_signals:
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, runner.request_stop, f"operator stop ({sig.name})")
                installed.append(sig)
            except (NotImplementedError, RuntimeError):
                pass
    try:
        return await runner.run()
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)


def add_realtime_argument(parser: argparse.ArgumentParser) -> None:
    """``--realtime-priority N``: overrides ``flight.realtime_priority``."""
    parser.add_argument(
        "--realtime-priority",
        type=int,
        metavar="N",
        help="run the ground station SCHED_FIFO at priority N (1..99; needs root or CAP_SYS_NICE)",
    )


def with_realtime(config: FlightConfig, priority: int | None) -> FlightConfig:
    """``config`` with ``flight.realtime_priority`` replaced when ``priority`` is given."""
    if priority is None:
        return config
    if not 0 <= priority <= 99:
        raise FlightConfigError("--realtime-priority", f"must be 0..99, got {priority}")
    return dataclasses.replace(
        config, flight=dataclasses.replace(config.flight, realtime_priority=priority)
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``groundstation fly``."""
    parser.add_argument("mission", help="built-in mission name (indoor, outdoor) or a TOML file")
    parser.add_argument("--controller", choices=("adaptive", "pid"), default="adaptive")
    parser.add_argument("--log-dir", default="logs", help="directory of the flight log (MCAP)")
    parser.add_argument("--no-view", action="store_true", help="no live terminal view")
    parser.add_argument("--json", action="store_true", help="print the result and Table I as JSON")
    add_realtime_argument(parser)


def _tables(result: FlightResult) -> dict[str, Any]:
    if result.log_path is None or logschema.TRANSPORT_PHASE not in result.phases:
        return {}
    try:
        return table_from_log(result.log_path)
    except (TwinLiftError, OSError, KeyError, ValueError) as e:
        print(f"groundstation: no Table I from {result.log_path}: {e}", file=sys.stderr)
        return {}


def result_doc(result: FlightResult, tables: dict[str, Any] | None = None) -> dict[str, Any]:
    """JSON form of a flight's result, with Table I from its log."""
    tables = _tables(result) if tables is None else tables
    st = result.stats
    return {
        "outcome": result.outcome,
        "reason": result.reason,
        "controller": result.controller,
        "log": str(result.log_path) if result.log_path else None,
        "phases": result.phases,
        "loop": {
            "ticks": st.ticks,
            "missed_deadlines": st.missed_deadlines,
            "stale": st.stale,
            "saturations": st.saturations,
            "max_lateness_s": st.max_lateness_s,
            "swing_not_ok": st.swing_not_ok,
            "long_dt_ticks": st.long_dt_ticks,
        },
        "table_one": {k: v.to_json() for k, v in tables.items()},
    }


def print_result(result: FlightResult, *, as_json: bool = False, stream: Any = None) -> None:
    """Print how the flight ended and its Table I (from the log)."""
    from groundstation.core.metrics import format_table

    stream = stream or sys.stdout
    tables = _tables(result)
    if as_json:
        print(json.dumps(result_doc(result, tables), indent=2), file=stream)
        return
    st = result.stats
    print(f"flight {result.outcome}" + (f": {result.reason}" if result.reason else ""), file=stream)
    print(f"log: {result.log_path}", file=stream)
    print(
        f"loop: {st.ticks} ticks, {st.missed_deadlines} missed deadlines, "
        f"stale {st.stale}, {st.saturations} saturated ticks",
        file=stream,
    )
    if tables:
        rows = {f"{result.controller} ({k})": v for k, v in tables.items()}
        print(format_table(rows), file=stream)


def run(args: argparse.Namespace) -> int:
    """``groundstation fly``."""
    from groundstation.errors import MissionError
    from groundstation.missions import load_mission

    try:
        mission = load_mission(args.mission)
        config = with_realtime(FlightConfig.from_raw(mission.raw), args.realtime_priority)
    except (MissionError, FlightConfigError) as e:
        print(f"groundstation fly: {e}", file=sys.stderr)
        return 2
    result = asyncio.run(
        fly(mission, args.controller, log_dir=args.log_dir, view=not args.no_view, config=config)
    )
    print_result(result, as_json=args.json)
    return 0 if result.ok else 1
