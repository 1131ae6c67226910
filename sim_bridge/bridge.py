"""The real-time loop: the physics world, two autopilots, the IMU and the truth channel.

Single process, single thread. Physics runs in 1 ms steps of sim time (the
world's ``dt``), locked to ``time.monotonic()``: step k is due at
``t0 + k dt / realtime_factor`` (deadline schedule, no accumulating sleeps).

The loop does not wake per step. It sleeps in ``select`` on the vehicles'
sockets until the next event is due (a telemetry message, VIO sample, IMU
or truth sample, the offboard-loss deadline; at most ``_MAX_LAG_STEPS``
steps), then catches the physics up to the clock in one burst: every due
step runs with the setpoints that were in force, and each telemetry sample
is taken at its own sim time, on its own step, as before. All periodic
streams share one phase, so at 100 Hz telemetry that is one wake per 10 ms
instead of ten. A datagram wakes the loop at once: the physics catches up,
the messages are handled, and the step after a new setpoint runs right away
(up to ``_LEAD_STEPS`` ahead of the clock), so the setpoint is flown within
a wake-up plus a short burst of its arrival.

The physics runs in the world's compiled kernel (:meth:`World.advance
<sim_bridge.physics.World.advance>`, ~15x cheaper per step than the Python step when
numba is there): the steps of a burst that carry no event (no autopilot work before
them, no IMU or truth sample after them, no setpoint waiting) go to the kernel in one
call; every step with an event is taken alone, as before.

A step starting more than one period after the later of its deadline and
the wake planned for it is an overrun (a late wake or a slow burst); more
than 50 ms behind, the schedule is reset (counted as a resync) rather than
running the physics fast to catch up. Lag (how far a step started after its
deadline) is bounded by the sleep limit when the machine keeps up.
"""

from __future__ import annotations

import gc
import math
import select
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sim_bridge.autopilot import Autopilot
from sim_bridge.config import EmulatorConfig
from sim_bridge.errors import EmulatorConfigError, ParamError
from sim_bridge.link import MavlinkUdpLink
from sim_bridge.physics import CargoState, VehicleState, World
from sim_bridge.sensors.imu import CargoImu, PtySerialPort
from sim_bridge.truth import TruthPublisher

__all__ = ["Bridge", "BridgeStats"]

_RESYNC_AFTER_S = 0.05
_MAX_LAG_STEPS = 5  # sleep at most this many steps: bounds the lag and a burst's length
_LEAD_STEPS = 2  # a setpoint may run physics this many steps ahead of the clock
_MAX_FREE_STEPS = 50  # event-free steps in one kernel call, at most
_LATENCY_SAMPLES = 200_000
_WORK_BINS_PER_S = 20_000  # 50 us bins
_WORK_BINS = 401  # up to 20 ms; the last bin holds everything longer


@dataclass
class BridgeStats:
    """Pacing and latency figures of a run."""

    steps: int = 0
    overruns: int = 0
    resyncs: int = 0
    max_lateness_s: float = 0.0
    max_lag_s: float = 0.0
    max_lead_s: float = 0.0  # how far a step ran ahead of its deadline (after a setpoint)
    wakes: int = 0
    socket_wakes: int = 0
    wall_s: float = 0.0
    sim_s: float = 0.0
    setpoint_latency_ns: list[int] = field(default_factory=list)
    setpoint_wake_ns: list[int] = field(default_factory=list)  # arrival -> select() returned
    work_histogram: list[int] = field(default_factory=lambda: [0] * _WORK_BINS)

    def work_percentile(self, q: float) -> float:
        """Percentile ``q`` (0..100) of the time one step's own work took (ms, 50 us bins)."""
        total = sum(self.work_histogram)
        if total == 0:
            return math.nan
        need = q / 100.0 * total
        seen = 0
        for i, n in enumerate(self.work_histogram):
            seen += n
            if seen >= need:
                return (i + 1) * 1e3 / _WORK_BINS_PER_S
        return len(self.work_histogram) * 1e3 / _WORK_BINS_PER_S

    def summary(self) -> dict[str, Any]:
        """The figures as a JSON-ready dict (latency percentiles in ms)."""
        lat = np.asarray(self.setpoint_latency_ns, dtype=float) / 1e6
        out: dict[str, Any] = {
            "steps": self.steps,
            "overruns": self.overruns,
            "resyncs": self.resyncs,
            "max_lateness_ms": round(self.max_lateness_s * 1e3, 3),
            "max_lag_ms": round(self.max_lag_s * 1e3, 3),
            "max_lead_ms": round(self.max_lead_s * 1e3, 3),
            "wakes": self.wakes,
            "socket_wakes": self.socket_wakes,
            "wall_s": round(self.wall_s, 3),
            "sim_s": round(self.sim_s, 3),
            "setpoints_timed": int(lat.size),
            "step_work_ms": {
                "p50": round(self.work_percentile(50), 3),
                "p99": round(self.work_percentile(99), 3),
                "p99.9": round(self.work_percentile(99.9), 3),
            },
        }
        if lat.size:
            out["setpoint_to_step_ms"] = {
                "p50": round(float(np.percentile(lat, 50)), 3),
                "p99": round(float(np.percentile(lat, 99)), 3),
                "max": round(float(lat.max()), 3),
            }
            wake = np.asarray(self.setpoint_wake_ns, dtype=float) / 1e6
            if wake.size:
                # The operating system's share of it: arrival until the loop was running.
                out["setpoint_to_wake_ms"] = {
                    "p50": round(float(np.percentile(wake, 50)), 3),
                    "p99": round(float(np.percentile(wake, 99)), 3),
                    "max": round(float(wake.max()), 3),
                }
        return out


def _free_steps(bridge: Bridge, t_end: float) -> int:
    """How many steps from now carry no event (see the module docstring)."""
    world = bridge.world
    dt, t = world.dt, world.t
    # Step j (0-based) starts at t + j dt: free while before the autopilots' next work,
    # and while the state after it (t + (j + 1) dt) is not an IMU or truth sample.
    ap = bridge._ap_wake - 1e-9 - t
    sensor = min(bridge._next_imu, bridge._next_truth, t_end) - 1e-9 - t
    if ap <= 0.0 or sensor <= 0.0:
        return 0
    cap = _MAX_FREE_STEPS * dt
    before_ap = math.ceil(ap / dt) if ap < cap else _MAX_FREE_STEPS
    before_sensor = math.ceil(sensor / dt) - 1 if sensor < cap else _MAX_FREE_STEPS
    return max(0, min(before_ap, before_sensor, _MAX_FREE_STEPS))


def _warm_kernel(world: World) -> None:
    """Load (or compile) the physics kernel before any clock starts: one step of a copy."""
    try:
        twin = World(world.config)
        twin.reset([v.position for v in world.vehicles])
        twin.advance(twin.dt)
    except Exception:  # noqa: BLE001 - only a warm-up: the real first step pays instead
        return


class Bridge:
    """The emulator: owns the world's pacing, the links, the autopilots and the sensors.

    Use as a context manager (opens sockets and the pty; closes them on exit)::

        with Bridge(world, config, on_ground=False) as bridge:
            bridge.run(duration=10.0)

    Parameters
    ----------
    world
        A reset physics world (``sim_bridge.physics.World``).
    config
        The ``[emulator]`` settings (command-line overrides applied).
    on_ground
        The vehicles start on the ground disarmed (else hovering, armed, in HOLD).
    seed
        Seed of the sensors' noise.
    realtime_factor
        Sim seconds per wall second.
    """

    def __init__(
        self,
        world: World,
        config: EmulatorConfig,
        *,
        on_ground: bool,
        seed: int = 0,
        realtime_factor: float = 1.0,
    ) -> None:
        if not (math.isfinite(realtime_factor) and 0.01 <= realtime_factor <= 100.0):
            raise ValueError(f"realtime factor must be within 0.01..100, got {realtime_factor!r}")
        self.world = world
        self.config = config
        self.on_ground = on_ground
        self.seed = seed
        self.realtime_factor = realtime_factor
        self.stats = BridgeStats()
        self.links: list[MavlinkUdpLink] = []
        self.autopilots: list[Autopilot] = []
        self.imu_port: PtySerialPort | None = None
        self.imu: CargoImu | None = None
        self.truth: TruthPublisher | None = None
        self._stop = False
        self._t0 = 0.0
        self._k = 0
        self._planned = 0.0
        self._ap_wake = -math.inf
        self._next_imu = 0.0
        self._next_truth = 0.0
        self._imu_period = 0.01
        self._snapshot: tuple[VehicleState, VehicleState] | None = None
        self._snapshot_t = math.nan
        self._woke_ns = 0
        self._truth_period = 0.01
        self._pending_latency: list[int] = []
        #: (vehicle index, state time s) of setpoints flown since the last step, stamped by the
        #: ground station with the time of the state they were computed from (time_boot_ms).
        self._pending_stamps: list[tuple[int, float]] = []
        #: (vehicle index, loop delay s) since the last truth record (see ``_step``).
        self._loop_delays: list[tuple[int, float]] = []
        self._woken = False
        self.handler_errors = 0
        self._warn: Callable[[str], None] | None = None

    # ------------------------------------------------------------------ set-up

    def __enter__(self) -> Bridge:
        try:
            self.open()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        """Open the links, the IMU pty and the truth socket; create the autopilots."""
        cfg, world = self.config, self.world
        wcfg = world.config
        rng = np.random.default_rng(self.seed)
        seeds = rng.integers(0, 2**63 - 1, size=3)
        origin = (cfg.origin_lat_deg, cfg.origin_lon_deg, cfg.origin_alt_m)
        for i, vcfg in enumerate(cfg.vehicles):
            link = MavlinkUdpLink(
                vcfg.sysid, (vcfg.bind_host, vcfg.bind_port), (vcfg.gcs_host, vcfg.gcs_port)
            )
            self.links.append(link)
            try:
                ap = Autopilot.for_vehicle(
                    i,
                    link.mav,
                    world,
                    params=cfg.params,
                    telemetry=cfg.telemetry,
                    vio=cfg.vio,
                    failsafe=cfg.failsafe,
                    origin=origin,
                    armed=not self.on_ground,
                    rng=np.random.default_rng(int(seeds[i])),
                    link_counters=link.counters,
                    frame=vcfg.frame,
                )
            except ParamError as e:
                raise EmulatorConfigError("emulator.params", str(e)) from e
            # Both vehicles' streams on one phase with the IMU and truth: one wake per period.
            ap.stagger(world.t, spacing=0.0)
            self.autopilots.append(ap)
        if cfg.imu.enabled:
            self.imu_port = PtySerialPort(cfg.imu.link)
            self.imu_port.open()
            self.imu = CargoImu(cfg.imu, np.random.default_rng(int(seeds[2])), g=wcfg.g)
        if cfg.truth.enabled:
            self.truth = TruthPublisher(cfg.truth.host, cfg.truth.port)
        _warm_kernel(world)

    def close(self) -> None:
        """Close everything that was opened (safe to call twice)."""
        for link in self.links:
            link.close()
        if self.imu_port is not None:
            self.imu_port.close()
        if self.truth is not None:
            self.truth.close()

    # ------------------------------------------------------------------ running

    def request_stop(self) -> None:
        """Stop :meth:`run` after the current step (signal-handler safe)."""
        self._stop = True

    def _service(self, ready: Sequence[MavlinkUdpLink]) -> None:
        t = self.world.t
        for link in ready:
            ap = self.autopilots[self.links.index(link)]
            for datagram in link.receive():
                if datagram.messages:
                    # PX4 answers whoever spoke last.
                    link.remote = datagram.sender
                for msg in datagram.messages:
                    try:
                        if ap.handle(msg, t):
                            self._pending_latency.append(datagram.arrival_ns)
                            stamp = getattr(msg, "time_boot_ms", 0)
                            if stamp:
                                self._pending_stamps.append((self.links.index(link), stamp * 1e-3))
                            wake = self.stats.setpoint_wake_ns
                            if len(wake) < _LATENCY_SAMPLES:
                                wake.append(self._woke_ns - datagram.arrival_ns)
                    except Exception as e:  # noqa: BLE001 - one odd message must not stop the others
                        self.handler_errors += 1
                        if self._warn is not None and self.handler_errors <= 10:
                            self._warn(
                                f"vehicle sysid {ap.sysid}: {msg.get_type()} from "
                                f"{datagram.sender[0]}:{datagram.sender[1]} not handled: {e!r}"
                            )
                self._woken = True
            link.flush()  # answers (acks, parameters) go out now, not after the step

    def run(
        self,
        duration: float | None = None,
        *,
        report: Callable[[str], None] | None = None,
        report_every_s: float = 10.0,
    ) -> BridgeStats:
        """Run until :meth:`request_stop` (or ``duration`` sim seconds); return the stats.

        ``report`` (e.g. a stderr printer) is told every ``report_every_s`` wall seconds
        how many steps overran in that time, when any did.
        """
        world, stats = self.world, self.stats
        dt = world.dt
        dt_wall = dt / self.realtime_factor
        lead_wall = _LEAD_STEPS * dt_wall
        self._imu_period = 1.0 / self.config.imu.rate_hz
        self._truth_period = 1.0 / self.config.truth.rate_hz
        # Every periodic event on one phase (see the module docstring): one wake per period.
        self._next_imu = world.t if self.imu is not None else math.inf
        self._next_truth = world.t if self.truth is not None else math.inf
        t_end = math.inf if duration is None else world.t + duration
        socks = list(self.links)
        aps = self.autopilots
        self._warn = report
        self._ap_wake = -math.inf
        gc.collect()
        gc.freeze()  # fewer, shorter collector pauses in the loop
        wall0 = time.monotonic()
        self._t0 = wall0
        self._k = 0  # next step; it starts at sim time world.t and is due at t0 + k dt_wall
        self._planned = wall0
        next_report = wall0 + report_every_s
        reported_overruns = 0
        while not self._stop and world.t < t_end - 1e-9:
            now = time.monotonic()
            # Catch up: every step due by now, with the setpoints that were in force.
            self._catch_up(t_end)
            if report is not None and stats.overruns > reported_overruns and now >= next_report:
                report(
                    f"{stats.overruns - reported_overruns} physics steps started more than "
                    f"{dt_wall * 1e3:g} ms late (beyond the designed "
                    f"{_MAX_LAG_STEPS * dt_wall * 1e3:g} ms lag) since the last report "
                    f"({stats.resyncs} resyncs so far)"
                )
                reported_overruns = stats.overruns
                next_report = now + report_every_s
            if self._stop or world.t >= t_end - 1e-9:
                break
            # Sleep until the next event is due (or a datagram arrives).
            urgent = min(ap.urgent_t for ap in aps)
            event = min(urgent, self._next_imu, self._next_truth, t_end)
            ahead = min(max(event - world.t, 0.0), _MAX_LAG_STEPS * dt)
            k_event = self._k + math.ceil(ahead / dt - 1e-6)
            if self._pending_latency:
                k_event = self._k  # a setpoint waits for its step: run it on time
            self._planned = self._t0 + k_event * dt_wall
            timeout = self._planned - time.monotonic()
            ready, _, _ = select.select(socks, (), (), max(timeout, 0.0))
            stats.wakes += 1
            if not ready:
                continue
            self._woke_ns = time.time_ns()
            stats.socket_wakes += 1
            self._catch_up(t_end)
            self._service(ready)
            if self._woken:
                # A message may have changed what is due (a setpoint moves the loss deadline).
                self._ap_wake = min(ap.wake_t for ap in aps)
                self._woken = False
            if (
                self._pending_latency
                and world.t < t_end - 1e-9
                and self._t0 + self._k * dt_wall <= time.monotonic() + lead_wall
            ):
                # The step after an arrival runs now, up to _LEAD_STEPS ahead of the clock.
                self._step(time.monotonic())
        stats.wall_s = time.monotonic() - wall0
        stats.sim_s = stats.steps * dt
        gc.unfreeze()
        return stats

    def _catch_up(self, t_end: float) -> None:
        """Run every step whose deadline has passed (a burst after a sleep)."""
        world = self.world
        dt_wall = world.dt / self.realtime_factor
        while not self._stop and world.t < t_end - 1e-9:
            now = time.monotonic()
            behind = now - (self._t0 + self._k * dt_wall)
            if behind < 0.0:
                return
            if behind > _RESYNC_AFTER_S:
                # Far behind (a stalled or too slow machine): drop the backlog, let sim
                # time fall behind wall time, and go back to the sockets.
                self.stats.resyncs += 1
                self.stats.overruns += 1
                self._t0 += behind
                return
            due = int(behind / dt_wall) + 1
            pending = bool(self._pending_latency or self._pending_stamps)
            free = 0 if pending else min(due, _free_steps(self, t_end))
            if free > 1:
                self._free_burst(free, now)
            else:
                self._step(now)

    def _free_burst(self, n: int, started: float) -> None:
        """``n`` event-free steps in one call of the world's kernel."""
        world, stats = self.world, self.stats
        dt_wall = world.dt / self.realtime_factor
        lag = started - (self._t0 + self._k * dt_wall)
        stats.max_lag_s = max(stats.max_lag_s, lag)
        late = lag - _MAX_LAG_STEPS * dt_wall
        stats.max_lateness_s = max(stats.max_lateness_s, late)
        if late > dt_wall:
            stats.overruns += 1
        world.advance(n * world.dt)
        self._k += n
        stats.steps += n
        work = stats.work_histogram
        per_step = (time.monotonic() - started) / n
        work[min(int(per_step * _WORK_BINS_PER_S), len(work) - 1)] += n

    def _step(self, started: float) -> None:
        """One physics step with the autopilots' and sensors' work due at its sim time."""
        world, stats, aps = self.world, self.stats, self.autopilots
        dt_wall = world.dt / self.realtime_factor
        deadline = self._t0 + self._k * dt_wall
        # Lag: how far behind its deadline a step starts; a sleep of up to
        # _MAX_LAG_STEPS periods is by design, anything beyond it plus a period
        # (a late wake-up, a slow burst) is an overrun.
        lag = started - deadline
        if lag > stats.max_lag_s:
            stats.max_lag_s = lag
        elif -lag > stats.max_lead_s:
            stats.max_lead_s = -lag
        late = lag - _MAX_LAG_STEPS * dt_wall
        if late > stats.max_lateness_s:
            stats.max_lateness_s = late
        if late > dt_wall:
            stats.overruns += 1
        t = world.t
        if t + 1e-9 >= self._ap_wake:
            # Some vehicle has work (telemetry, VIO sample, offboard deadline).
            # The sensors after the previous step may have read the state already.
            states = self._snapshot if self._snapshot_t == t else None
            for i, ap in enumerate(aps):
                if ap.needs_state(t):
                    if states is None:
                        states = world.vehicles
                    ap.update(t, states[i])
                else:
                    ap.tick(t)
            self._ap_wake = min(ap.wake_t for ap in aps)
            for link in self.links:
                link.flush()
        if self._pending_latency:
            now_ns = time.time_ns()
            latencies = stats.setpoint_latency_ns
            if len(latencies) < _LATENCY_SAMPLES:
                latencies.extend(now_ns - a for a in self._pending_latency)
            self._pending_latency.clear()
        if self._pending_stamps:
            # End-to-end loop delay: from the physics time of the state a setpoint was
            # computed from to this step, the first that flies it (sent on the truth channel).
            if len(self._loop_delays) < 1000:
                self._loop_delays.extend((i, t - ts) for i, ts in self._pending_stamps)
            self._pending_stamps.clear()
        world.advance(world.dt)  # the compiled kernel when there is one
        self._k += 1
        stats.steps += 1
        t = world.t
        imu_due = t + 1e-9 >= self._next_imu
        truth_due = t + 1e-9 >= self._next_truth
        if imu_due or truth_due:
            # One read of the state for the IMU, the truth and the autopilots' next step.
            states = world.vehicles
            cargo = world.cargo
            swing = world.swing_angle()
            self._snapshot, self._snapshot_t = states, t
            if imu_due and self.imu is not None:
                self._next_imu = max(self._next_imu + self._imu_period, t)
                self._send_imu(t, states, cargo, swing)
            if truth_due and self.truth is not None:
                self._next_truth = max(self._next_truth + self._truth_period, t)
                self.truth.publish(
                    world,
                    vehicles=states,
                    cargo=cargo,
                    swing=swing,
                    loop_delays=self._loop_delays,
                )
                self._loop_delays = []
        # Our own work per step (not the wait): tells slow code from a busy machine.
        work = stats.work_histogram
        work[min(int((time.monotonic() - started) * _WORK_BINS_PER_S), len(work) - 1)] += 1

    def _send_imu(
        self,
        t: float,
        states: Sequence[VehicleState],
        cargo: CargoState,
        swing: tuple[float, float],
    ) -> None:
        assert self.imu is not None and self.imu_port is not None
        v1, v2 = states
        sample = self.imu.sample(t, v1.position, v2.position, cargo.velocity, swing[0], swing[1])
        self.imu_port.write(sample.frames())

    def counters(self) -> dict[str, Any]:
        """Every counter of the run, per vehicle, for the exit summary."""
        out: dict[str, Any] = {"bridge": self.stats.summary(), "vehicles": []}
        out["bridge"]["handler_errors"] = self.handler_errors
        for link, ap in zip(self.links, self.autopilots, strict=True):
            out["vehicles"].append(
                {
                    "sysid": ap.sysid,
                    "mode": ap.mode.name,
                    "armed": ap.armed,
                    "link": link.counters.as_dict(),
                    "autopilot": ap.counters.as_dict(),
                }
            )
        if self.imu_port is not None:
            out["imu"] = {
                "bytes_written": self.imu_port.bytes_written,
                "frames_dropped": self.imu_port.frames_dropped,
            }
        if self.truth is not None:
            out["truth"] = {"sent": self.truth.sent, "dropped": self.truth.dropped}
        return out
