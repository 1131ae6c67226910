"""``groundstation simulate``: fly a mission offline, controller against the physics world.

One process, no I/O on the loop: the controller runs at the mission's control
rate with a zero-order hold on its setpoints, the world at its physics rate
(1 kHz by default) with both vehicles' inner loops. Measurements carry the
mission's ``[sensors]`` noise (seeded). Prints the paper's Table I.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass

import numpy as np

from groundstation.core.controllers import CONTROLLERS, SystemState, make_controller
from groundstation.core.metrics import PAPER_TABLE_ONE, TableOne, format_table, table_one
from groundstation.core.setpoint import formation_setpoints
from groundstation.errors import TwinLiftError
from groundstation.missions import Mission, load_mission
from sim_bridge.physics import World
from sim_bridge.plant import sensor_noise, world_config

__all__ = ["SimulationResult", "simulate"]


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


def simulate(
    mission: Mission, controller_name: str, duration_s: float | None = None, seed: int | None = None
) -> SimulationResult:
    """Fly ``mission`` with the named controller against the physics world."""
    duration = mission.duration_s if duration_s is None else float(duration_s)
    config = world_config(mission)
    noise = sensor_noise(mission)
    world = World(config, seed=noise.seed if seed is None else seed)
    yaw = [math.radians(y) for y in mission.start.yaw_deg]
    world.reset([mission.start.xi1, mission.start.xi2], on_ground=mission.start.on_ground, yaw=yaw)
    controller = make_controller(controller_name, mission)
    limits = mission.setpoint.limits
    models = mission.setpoint.thrust_models
    # A stream of its own: the world's wind draws from the same seed.
    rng = np.random.default_rng([noise.seed if seed is None else seed, 1])

    period = 1.0 / mission.control.rate_hz
    n_ticks = int(round(duration / period)) + 1
    t_log = np.empty(n_ticks)
    xi_log = np.empty((n_ticks, 2, 3))
    th_true = np.empty(n_ticks)
    th_meas = np.empty(n_ticks)
    u_log = np.empty((n_ticks, 6))
    thr_log = np.empty((n_ticks, 2))
    ten_log = np.empty((n_ticks, 2))
    sat_log = np.zeros((n_ticks, 2), dtype=bool)
    omega_log = np.empty((n_ticks, 6, 2)) if controller_name == "adaptive" else None

    wall0 = time.perf_counter()
    t0 = world.t
    for k in range(n_ticks):
        t = world.t - t0
        v = world.vehicles
        theta, theta_rate = world.swing_angle()
        pos_noise = rng.normal(0.0, noise.position_m, 6) if noise.position_m else np.zeros(6)
        vel_noise = rng.normal(0.0, noise.velocity_mps, 6) if noise.velocity_mps else np.zeros(6)
        th_noise = math.radians(noise.swing_angle_deg) * rng.standard_normal()
        rate_noise = math.radians(noise.swing_rate_dps) * rng.standard_normal()
        state = SystemState.from_arrays(
            np.asarray(v[0].position) + pos_noise[:3],
            np.asarray(v[1].position) + pos_noise[3:],
            np.asarray(v[0].velocity) + vel_noise[:3],
            np.asarray(v[1].velocity) + vel_noise[3:],
            theta + th_noise,
            theta_rate + rate_noise,
        )
        out = controller.step(t, state)
        setpoints = formation_setpoints(
            out.thrust_vectors, (v[0].attitude, v[1].attitude), yaw, models, (limits, limits)
        )
        for i, sp in enumerate(setpoints):
            world.set_command(i, sp.q_enu_flu, sp.thrust)
            thr_log[k, i] = sp.thrust
            sat_log[k, i] = sp.tilt_saturated or sp.thrust_saturated
        t_log[k] = t
        xi_log[k, 0] = v[0].position
        xi_log[k, 1] = v[1].position
        th_true[k] = theta
        th_meas[k] = state.swing_angle
        u_log[k] = out.thrust_vectors
        ten_log[k] = world.cable_tensions
        if omega_log is not None:
            omega_log[k] = out.internals["omega_hat"]
        if k + 1 < n_ticks:
            world.advance(period)
    wall = time.perf_counter() - wall0

    table = table_one(
        t_log, th_true, xi_log[:, 0], xi_log[:, 1], mission.target.xi1, mission.target.xi2
    )
    return SimulationResult(
        mission=mission.name,
        controller=controller_name,
        t=t_log,
        xi1=xi_log[:, 0],
        xi2=xi_log[:, 1],
        swing_angle=th_true,
        swing_angle_measured=th_meas,
        thrust_vectors=u_log,
        thrust=thr_log,
        cable_tensions=ten_log,
        saturated=sat_log,
        omega_hat=omega_log,
        table=table,
        wall_time_s=wall,
    )


# -- CLI ---------------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mission", help="built-in mission name (indoor, outdoor) or TOML path")
    parser.add_argument(
        "--controller",
        choices=[*CONTROLLERS, "both"],
        default="both",
        help="controller to fly (default: both, side by side)",
    )
    parser.add_argument("--duration", type=float, default=None, help="seconds (default: mission's)")
    parser.add_argument("--seed", type=int, default=None, help="noise and wind seed")
    parser.add_argument("--json", action="store_true", help="print Table I as JSON")


def run(args: argparse.Namespace) -> int:
    try:
        mission = load_mission(args.mission)
        names = list(CONTROLLERS) if args.controller == "both" else [args.controller]
        results = {n: simulate(mission, n, args.duration, args.seed) for n in names}
    except TwinLiftError as exc:
        print(f"groundstation simulate: {exc}", file=sys.stderr)
        return 2
    if args.json:
        if len(results) == 1:
            print(json.dumps(next(iter(results.values())).table.to_json()))
        else:
            print(json.dumps({n: r.table.to_json() for n, r in results.items()}))
        return 0
    rows: dict[str, TableOne] = {}
    for n, r in results.items():
        rows[f"{mission.name} {n} (sim)"] = r.table
        paper = PAPER_TABLE_ONE.get((mission.name, n))
        if paper is not None:
            rows[f"{mission.name} {n} (paper)"] = paper
    dur = args.duration or mission.duration_s
    print(
        f"Table I, offline simulation of mission {mission.name!r} ({dur:g} s, seed "
        f"{args.seed if args.seed is not None else sensor_noise(mission).seed}); swing from truth"
    )
    print(format_table(rows))
    for n, r in results.items():
        sat = 100.0 * r.saturated.any(axis=1).mean()
        print(
            f"{n}: {r.wall_time_s:.2f} s wall, setpoint saturated in {sat:.1f} % of ticks, "
            f"cable tensions min {r.cable_tensions.min():.2f} N max {r.cable_tensions.max():.2f} N"
        )
    return 0
