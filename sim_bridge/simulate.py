"""``groundstation simulate``: fly a mission offline, controller against the physics world.

One process, no I/O on the loop: the controller runs at the mission's control
rate with a zero-order hold on its setpoints, the world at its physics rate
(1 kHz by default) with both vehicles' inner loops. Measurements carry the
mission's ``[sensors]`` errors (seeded noise, bias, latency). Prints the paper's Table I
and the transport metrics beyond it (arrival, tracking along the reference, tensions, tilt, effort).

The controller follows the mission's ``[reference]`` (``--reference NAME`` picks another
kind), planned and checked against the limits before the flight (``[limits]``'s
geofence included). A run ends early, with its outcome (time and cause), when the
controller or the world fails, a vehicle hits the ground, a limit of ``[limits]`` is
breached (swing, geofence) or the state diverges; the other controllers still fly.
A cargo resting on the ground and a cable going slack in flight are warnings.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from groundstation.core.controllers import (
    CONTROLLERS,
    GROUPS,
    SystemState,
    make_controller,
)
from groundstation.core.controllers import controller_names as parse_controller_names
from groundstation.core.metrics import (
    PAPER_TABLE_ONE,
    FlightMetrics,
    TableOne,
    flight_metrics,
    format_metrics,
    format_table,
    table_one,
)
from groundstation.core.references import KINDS, PlannedReference, Reference
from groundstation.core.setpoint import formation_setpoints
from groundstation.errors import ControllerError
from groundstation.flight.config import FlightConfig, LimitsConfig
from groundstation.missions import Mission, load_mission, mission_reference
from sim_bridge.physics import VehicleState, World
from sim_bridge.plant import SensorNoise, make_world, sensor_noise, start_swing
from twinlift.cli_checks import duration_arg
from twinlift.errors import TwinLiftError

__all__ = ["Outcome", "SimulationResult", "simulate", "start_swing"]


@dataclass(frozen=True)
class Outcome:
    """How a run ended: ``completed``, or ``failed`` at ``t_s`` for ``cause``; and warnings."""

    status: str = "completed"
    t_s: float | None = None
    cause: str | None = None
    warnings: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        return self.status == "completed"

    def to_json(self) -> dict[str, Any]:
        return {
            "status": self.status,
            "t_s": self.t_s,
            "cause": self.cause,
            "warnings": list(self.warnings),
        }

    def describe(self) -> str:
        text = "completed" if self.ok else f"FAILED at t = {self.t_s:.2f} s: {self.cause}"
        return "; ".join([text, *self.warnings])


@dataclass
class SimulationResult:
    """Time series of one offline flight (control-rate samples) and its Table I."""

    mission: str
    controller: str
    t: np.ndarray
    xi1: np.ndarray
    xi2: np.ndarray
    swing_angle: np.ndarray  #: true theta_s (rad)
    swing_angle_measured: np.ndarray
    thrust_vectors: np.ndarray  #: (N, 6)
    thrust: np.ndarray  #: normalised (N, 2)
    cable_tensions: np.ndarray  #: (N, 2)
    saturated: np.ndarray  #: (N, 2) tilt or thrust saturation
    omega_hat: np.ndarray | None
    table: TableOne
    wall_time_s: float
    reference: str = "step"  #: the reference's kind
    xi_d: np.ndarray | None = None  #: (N, 6) the reference at each tick
    tilt_deg: np.ndarray | None = None  #: (N, 2) commanded tilt
    metrics: FlightMetrics | None = None
    outcome: Outcome = field(default_factory=Outcome)
    modes: np.ndarray | None = None  #: (N,) the law a controller reports ("lqr", "safe"), if any

    def to_json(self) -> dict[str, Any]:
        """Table I's keys, plus ``arrival_s``, ``min_tension_n`` and ``outcome``."""
        out = self.table.to_json()
        m = self.metrics
        out["arrival_s"] = None if m is None else m.arrival_s
        out["min_tension_n"] = None if m is None else _finite_or_none(m.min_tension_n)
        out["outcome"] = self.outcome.to_json()
        return out


def _finite_or_none(x: float) -> float | None:
    return x if math.isfinite(x) else None


#: A run whose vehicles end this far from the target has diverged (m).
DIVERGED_M = 50.0


def simulate(
    mission: Mission,
    controller_name: str,
    duration_s: float | None = None,
    seed: int | None = None,
    *,
    reference: Reference | str | None = None,
    wall_limit_s: float | None = None,
    predict: bool = False,
) -> SimulationResult:
    """Fly ``mission`` with the named controller against the physics world.

    Parameters
    ----------
    wall_limit_s
        End the run, failed with the cause ``timeout: ...``, once it has taken this many
        seconds of wall-clock time (``None``: no limit).
    reference
        What the controller follows: a reference, the name of a kind of the mission's
        ``[reference]`` (``step``, ``smooth``, ``shaped``, ``waypoints``), or ``None`` for
        the mission's own. A named one is planned and checked against the limits first
        (a :class:`~groundstation.errors.MissionError` if it breaks one).
    predict
        Carry the delayed measurements forward by ``[sensors] latency_s`` before the
        controller sees them (positions from velocities, theta from its rate), as the flight
        app's ``[control] predict`` does with each input's age (``bench/bench_prediction.py``).
    """
    duration = mission.duration_s if duration_s is None else float(duration_s)
    # [limits] belongs to the flight app: read it with its own reader.
    limits_cfg = FlightConfig.from_raw(mission.raw, mission.source).limits
    if reference is None or isinstance(reference, str):
        planned: Reference = mission_reference(
            mission,
            reference,
            geofence=(limits_cfg.geofence_min, limits_cfg.geofence_max),
        )
    else:
        planned = reference
    kind = planned.kind if isinstance(planned, PlannedReference) else type(planned).__name__
    noise = sensor_noise(mission)
    # (make_world swings the cargo to start.theta_s_deg: sim-bridge starts so too)
    world = make_world(mission, seed=noise.seed if seed is None else seed)
    swung = bool(mission.start.theta_s_deg) and not mission.start.on_ground
    yaw = [math.radians(y) for y in mission.start.yaw_deg]
    controller = make_controller(controller_name, mission)
    controller.set_reference(planned)
    limits = mission.setpoint.limits
    models = mission.setpoint.thrust_models
    # A stream of its own: the world's wind draws from the same seed.
    rng = np.random.default_rng([noise.seed if seed is None else seed, 1])

    period = 1.0 / mission.control.rate_hz
    sensors = _Sensors(noise, rng, period, predict=predict)
    n_ticks = int(round(duration / period)) + 1
    t_log = np.empty(n_ticks)
    xi_log = np.empty((n_ticks, 2, 3))
    xi_d_log = np.empty((n_ticks, 6))
    th_true = np.empty(n_ticks)
    th_meas = np.empty(n_ticks)
    u_log = np.empty((n_ticks, 6))
    thr_log = np.empty((n_ticks, 2))
    tilt_log = np.empty((n_ticks, 2))
    ten_log = np.empty((n_ticks, 2))
    sat_log = np.zeros((n_ticks, 2), dtype=bool)
    omega_log = np.empty((n_ticks, 6, 2)) if controller_name == "adaptive" else None
    modes: list[str] = []
    watch = _Watch(mission, limits_cfg)

    wall0 = time.perf_counter()
    t0 = world.t
    k_end = n_ticks
    for k in range(n_ticks):
        t = world.t - t0
        try:
            v = world.vehicles
            theta, theta_rate = world.swing_angle()
            state = sensors.measure(v[0], v[1], theta, theta_rate)
            failure = watch.check(t, world, theta, v)
            late = wall_limit_s is not None and time.perf_counter() - wall0 > wall_limit_s
            if failure is None and late:
                watch.fail(t, f"timeout: wall-clock limit of {wall_limit_s:g} s reached")
                failure = watch.failure
            if failure is not None:
                k_end = k
                break
            out = controller.step(t, state)
            setpoints = formation_setpoints(
                out.thrust_vectors, (v[0].attitude, v[1].attitude), yaw, models, (limits, limits)
            )
            for i, sp in enumerate(setpoints):
                world.set_command(i, sp.q_enu_flu, sp.thrust)
                thr_log[k, i] = sp.thrust
                tilt_log[k, i] = sp.tilt_deg
                sat_log[k, i] = sp.tilt_saturated or sp.thrust_saturated
            t_log[k] = t
            xi_log[k, 0] = v[0].position
            xi_log[k, 1] = v[1].position
            xi_d_log[k] = planned.sample(t).xi_d
            th_true[k] = theta
            th_meas[k] = state.swing_angle
            u_log[k] = out.thrust_vectors
            # (a world just set swinging has not pulled yet: no tension to report at t = 0)
            ten_log[k] = world.cable_tensions if k or not swung else (math.nan, math.nan)
            if omega_log is not None:
                omega_log[k] = out.internals["omega_hat"]
            mode = out.internals.get("mode")
            if isinstance(mode, str):
                modes.append(mode)
            if k + 1 < n_ticks:
                world.advance(period)
        except Exception as exc:  # noqa: BLE001 - one run's failure is its outcome, not a crash
            watch.fail(t, f"{type(exc).__name__}: {exc}")
            k_end = k
            break
    wall = time.perf_counter() - wall0

    n = max(k_end, 1) if k_end > 0 else 0
    sl = slice(0, n)
    if n == 0:  # failed before the first tick: an empty record
        t_log, xi_log, th_true = np.zeros(1), xi_log[:1] * np.nan, np.full(1, np.nan)
        sl = slice(0, 1)
    table = table_one(
        t_log[sl], th_true[sl], xi_log[sl, 0], xi_log[sl, 1], mission.target.xi1, mission.target.xi2
    )
    metrics = flight_metrics(
        t_log[sl],
        th_true[sl],
        xi_log[sl, 0],
        xi_log[sl, 1],
        mission.target.xi1,
        mission.target.xi2,
        xi_d_log[sl],
        cable_tensions=ten_log[sl],
        tilt_deg=tilt_log[sl],
        thrust=thr_log[sl],
        thrust_vectors=u_log[sl],
    )
    return SimulationResult(
        mission=mission.name,
        controller=controller_name,
        t=t_log[sl],
        xi1=xi_log[sl, 0],
        xi2=xi_log[sl, 1],
        swing_angle=th_true[sl],
        swing_angle_measured=th_meas[sl],
        thrust_vectors=u_log[sl],
        thrust=thr_log[sl],
        cable_tensions=ten_log[sl],
        saturated=sat_log[sl],
        omega_hat=None if omega_log is None else omega_log[sl],
        table=table,
        wall_time_s=wall,
        reference=kind,
        xi_d=xi_d_log[sl],
        tilt_deg=tilt_log[sl],
        metrics=metrics,
        outcome=watch.outcome(),
        modes=np.array(modes) if modes else None,
    )


_BLOCK = 256  # control ticks of sensor noise drawn at once
_ZEROS = np.zeros(6)


class _Sensors:
    """What the controller is told at each tick: the truth, delayed, biased and noisy.

    ``[sensors]`` (:class:`~sim_bridge.plant.SensorNoise`): every measurement is
    ``latency_s`` old (interpolated between control ticks; the first tick's truth until
    the record is that long), plus a constant bias, plus fresh noise each tick.
    """

    def __init__(
        self, noise: SensorNoise, rng: np.random.Generator, period: float, predict: bool = False
    ) -> None:
        self.noise = noise
        self.predict = predict
        self.rng = rng
        lag = noise.latency_s / period
        self.lag_ticks = int(math.floor(lag))
        self.lag_frac = lag - self.lag_ticks
        self.delayed = noise.latency_s > 0.0
        self.history: list[np.ndarray] = []
        self.bias = np.asarray(noise.position_bias_m, dtype=float)
        self.swing_bias = math.radians(noise.swing_angle_bias_deg)
        # Each tick draws: 6 position noises (if any), 6 velocity noises (if any), the
        # swing angle's and the swing rate's.
        self.n_pos = 6 if noise.position_m else 0
        self.n_vel = 6 if noise.velocity_mps else 0
        self.scale = np.array(
            [noise.position_m] * self.n_pos
            + [noise.velocity_mps] * self.n_vel
            + [math.radians(noise.swing_angle_deg), math.radians(noise.swing_rate_dps)]
        )
        self.block = np.zeros((0, self.scale.size))
        self.drawn = 0

    def measure(
        self, v1: VehicleState, v2: VehicleState, theta: float, theta_rate: float
    ) -> SystemState:
        p1, p2, u1, u2 = v1.position, v2.position, v1.velocity, v2.velocity
        if self.delayed:
            now = np.concatenate([p1, p2, u1, u2, [theta, theta_rate]])
            self.history.append(now)
            k = len(self.history) - 1
            a = self.history[max(k - self.lag_ticks, 0)]
            b = self.history[max(k - self.lag_ticks - 1, 0)]
            old = a + self.lag_frac * (b - a)
            p1, p2, u1, u2 = old[0:3], old[3:6], old[6:9], old[9:12]
            theta, theta_rate = float(old[12]), float(old[13])
            if self.predict:
                lat = self.noise.latency_s
                p1, p2 = p1 + u1 * lat, p2 + u2 * lat
                theta += theta_rate * lat
        k = self.drawn
        if k == len(self.block):
            # Noise for _BLOCK ticks at once: the same numbers, in the same order, as
            # drawing each tick's (rng.normal(0, s, n) is s times n standard normals).
            self.block = self.rng.standard_normal((_BLOCK, self.scale.size)) * self.scale
            k = 0
        z = self.block[k]
        self.drawn = k + 1
        m = self.n_pos
        pos_noise = z[:6] if m else _ZEROS
        vel_noise = z[m : m + 6] if self.n_vel else _ZEROS
        bias = self.bias
        return SystemState(
            p1 + bias[:3] + pos_noise[:3],
            p2 + bias[3:] + pos_noise[3:6],
            u1 + vel_noise[:3],
            u2 + vel_noise[3:6],
            float(theta + self.swing_bias + z[-2]),
            float(theta_rate + z[-1]),
        )


class _Watch:
    """What ends a run, and what only deserves a warning (module docstring)."""

    def __init__(self, mission: Mission, limits: LimitsConfig) -> None:
        self.limits = limits
        self.target = np.concatenate([mission.target.xi1, mission.target.xi2])
        self.target_list: list[float] = self.target.tolist()
        self.fence = (
            [float(x) for x in limits.geofence_min],
            [float(x) for x in limits.geofence_max],
        )
        self.airborne = not mission.start.on_ground
        self.failure: tuple[float, str] | None = None
        # warnings: first time and how long, per condition
        self.first: dict[str, float] = {}
        self.count: dict[str, int] = {}
        self.period = 1.0 / mission.control.rate_hz

    def fail(self, t: float, cause: str) -> None:
        if self.failure is None:
            self.failure = (t, cause)

    def _warn(self, key: str, t: float) -> None:
        self.first.setdefault(key, t)
        self.count[key] = self.count.get(key, 0) + 1

    def check(
        self,
        t: float,
        world: World,
        theta: float,
        vehicles: tuple[VehicleState, VehicleState] | None = None,
    ) -> tuple[float, str] | None:
        """The failure at this tick, if any (warnings are only counted).

        ``vehicles``: the world's snapshot of this tick, if the caller has it already.
        Scalar math: this runs at every control tick.
        """
        v = world.vehicles if vehicles is None else vehicles
        pos = v[0].position.tolist() + v[1].position.tolist()
        if not all(math.isfinite(x) for x in pos) or not math.isfinite(theta):
            self.fail(t, "diverged: the state is not finite")
        elif max(abs(a - b) for a, b in zip(pos, self.target_list, strict=True)) > DIVERGED_M:
            self.fail(t, f"diverged: a vehicle is more than {DIVERGED_M:g} m from its target")
        else:
            on = [v[0].on_ground, v[1].on_ground]
            if not any(on):
                self.airborne = True
            elif self.airborne:
                i = on.index(True)
                self.fail(t, f"crash: vehicle {i + 1} hit the ground")
            lim = self.limits
            if self.failure is None and abs(math.degrees(theta)) > lim.max_swing_deg:
                self.fail(
                    t,
                    f"limit: swing {math.degrees(theta):.1f} deg beyond limits.max_swing_deg "
                    f"{lim.max_swing_deg:g}",
                )
            lo, hi = self.fence
            for i in (0, 1):
                p = pos[3 * i : 3 * i + 3]
                outside = any(p[j] < lo[j] or p[j] > hi[j] for j in range(3))
                if self.failure is None and outside:
                    self.fail(
                        t, f"limit: vehicle {i + 1} left the geofence at {np.round(p, 2).tolist()}"
                    )
            if world.ground_forces[2] > 0.0:  # the cargo on the ground
                self._warn("the cargo rests on the ground", t)
            # (at t = 0 nothing has pulled yet: the world reports no tension)
            if self.airborne and not any(on) and t > 0.0:
                for i, slack in enumerate(world.cable_slack):
                    if slack:
                        self._warn(f"cable {i + 1} slack in flight", t)
        return self.failure

    def outcome(self) -> Outcome:
        warnings = tuple(
            f"{key} from t = {self.first[key]:.2f} s ({self.count[key] * self.period:.2f} s in all)"
            for key in self.first
        )
        if self.failure is None:
            return Outcome(warnings=warnings)
        t, cause = self.failure
        return Outcome("failed", t, cause, warnings)


# -- CLI ---------------------------------------------------------------------------------------
def controller_names(value: str) -> list[str]:
    """``--controller``: ``adaptive``, ``pid,antiswing``, ``both`` (adaptive, pid), ``all``."""
    try:
        return parse_controller_names(value)
    except ControllerError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mission", help="built-in mission name (indoor, outdoor) or TOML path")
    parser.add_argument(
        "--controller",
        type=controller_names,
        default=list(GROUPS["both"]),
        metavar="NAME[,NAME...]",
        help=f"controllers to fly, side by side: {', '.join(CONTROLLERS)}, both (adaptive,pid; "
        "the default) or all",
    )
    parser.add_argument(
        "--reference",
        choices=KINDS,
        default=None,
        help="reference to follow, instead of the mission's [reference] (default: step)",
    )
    parser.add_argument(
        "--duration",
        type=duration_arg(),
        default=None,
        help="seconds, in (0, 3600] (default: the mission's)",
    )
    parser.add_argument(
        "--seed", type=int, default=None, help="noise and wind seed (default: [sensors] seed)"
    )
    parser.add_argument("--json", action="store_true", help="print the results as JSON")


def run(args: argparse.Namespace) -> int:
    names = (
        args.controller if isinstance(args.controller, list) else controller_names(args.controller)
    )
    try:
        mission = load_mission(args.mission)
        results = {
            n: simulate(mission, n, args.duration, args.seed, reference=args.reference)
            for n in names
        }
    except TwinLiftError as exc:
        print(f"groundstation simulate: {exc}", file=sys.stderr)
        return 2
    for n, r in results.items():
        for w in r.outcome.warnings:
            print(f"groundstation simulate: warning: {n}: {w}", file=sys.stderr)
        if not r.outcome.ok:
            print(f"groundstation simulate: {n}: {r.outcome.describe()}", file=sys.stderr)
    if args.json:
        if len(results) == 1:
            print(json.dumps(next(iter(results.values())).to_json()))
        else:
            print(json.dumps({n: r.to_json() for n, r in results.items()}))
        return 0
    rows: dict[str, TableOne] = {}
    for n, r in results.items():
        rows[f"{mission.name} {n} (sim)"] = r.table
        paper = PAPER_TABLE_ONE.get((mission.name, n))
        if paper is not None and r.reference == "step":
            rows[f"{mission.name} {n} (paper)"] = paper
    dur = args.duration or mission.duration_s
    ref = next(iter(results.values())).reference
    print(
        f"Table I, offline simulation of mission {mission.name!r} ({dur:g} s, seed "
        f"{args.seed if args.seed is not None else sensor_noise(mission).seed}, reference "
        f"{ref}); swing from truth"
    )
    print(format_table(rows))
    print()
    print(
        format_metrics({f"{mission.name} {n}": r.metrics for n, r in results.items() if r.metrics})
    )
    for n, r in results.items():
        sat = 100.0 * r.saturated.any(axis=1).mean() if r.saturated.size else 0.0
        print(
            f"{n}: {r.outcome.describe()}; {r.wall_time_s:.2f} s wall, setpoint saturated in "
            f"{sat:.1f} % of ticks, cable tensions min {np.nanmin(r.cable_tensions):.2f} N max "
            f"{np.nanmax(r.cable_tensions):.2f} N"
        )
    return 0
