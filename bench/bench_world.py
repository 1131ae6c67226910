"""Real-time factor of the physics world: both inner loops at 1 kHz, cables taut.

Run: ``.venv/bin/python bench/bench_world.py [--seconds 20] [--repeat 3]``

The load mimics the offline simulator: at 100 Hz it reads the state
(vehicles, cargo, tensions, swing angle) and sends each vehicle a new
attitude/thrust command from a simple position hold that sways both vehicles
0.3 m at 0.2 Hz (the cables stay taut; the table counts ticks with a slack
one). Prints microseconds per physics step and the real-time factor
(simulated seconds per second, of wall-clock and of process CPU time) for the
default world (drag on, calm air), a gusty one and one without drag, for both
engines of :meth:`World.advance` (``compiled``, the default with numba, after a
warm-up that loads its cache; ``python``); the goal (issue 10) is >= 100x with the
compiled engine. Single-threaded: it uses one core. On a shared machine the wall
figure suffers from other processes; the CPU figure is what one core does.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np  # noqa: E402

from sim_bridge.physics import VehicleState, World, WorldConfig, command_from_thrust  # noqa: E402

GOAL_RTF = 100.0


def _hold_command(
    world: World, v: VehicleState, cargo: np.ndarray, i: int, target: tuple[float, float, float]
) -> tuple[tuple[float, float, float, float], float]:
    """A simple position hold (PD + measured cable pull), what the simulator's controller does."""
    cfg = world.config.vehicles[i]
    n = v.position - cargo
    n = n / math.sqrt(n @ n)
    pull = world.cable_tensions[i]
    f = [
        cfg.mass * (-2.0 * (v.position[k] - target[k]) - 2.5 * v.velocity[k]) + pull * n[k]
        for k in range(3)
    ]
    f[2] += cfg.mass * world.config.g
    norm = math.sqrt(f[0] ** 2 + f[1] ** 2 + f[2] ** 2)
    bx, by, bz = f[0] / norm, f[1] / norm, f[2] / norm
    # Shortest rotation taking body z to the force direction (yaw ~ 0 for small tilts).
    qw, qx, qy = 1.0 + bz, -by, bx
    qn = math.sqrt(qw * qw + qx * qx + qy * qy)
    s = command_from_thrust(norm, cfg.max_thrust, cfg.thrust_curve)
    return (qw / qn, qx / qn, qy / qn, 0.0), s


def run(cfg: WorldConfig, seconds: float, engine: str) -> tuple[float, float, float, int]:
    """Return (us per step, real-time factor, CPU real-time factor, ticks with a slack cable)."""
    world = World(cfg, seed=1, engine=engine)
    start = [(-1.0, -0.3, 2.54), (-0.6, 1.0, 2.54)]
    world.reset(start)
    steps_per_tick = int(round(0.01 / world.dt))
    ticks = int(round(seconds / 0.01))
    slack = 0
    t_wall, t_cpu = time.perf_counter(), time.process_time()
    for k in range(ticks):
        t = k * 0.01
        # Both vehicles sway 0.3 m east-west together at 0.2 Hz: the cables stay taut.
        dx = 0.3 * math.sin(2 * math.pi * 0.2 * t)
        # One state read per tick, as the simulator does.
        vehicles, cargo = world.vehicles, world.cargo.position
        world.swing_angle()
        for i in range(2):
            target = (start[i][0] + dx, start[i][1], start[i][2])
            q, s = _hold_command(world, vehicles[i], cargo, i, target)
            world.set_command(i, q, s)
        world.advance(steps_per_tick * world.dt)
        if min(world.cable_tensions) == 0.0:
            slack += 1
    wall = time.perf_counter() - t_wall
    cpu = time.process_time() - t_cpu
    n = ticks * steps_per_tick
    return wall / n * 1e6, seconds / wall, seconds / cpu, slack


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per run")
    parser.add_argument("--repeat", type=int, default=3, help="runs per case (best is reported)")
    args = parser.parse_args(argv)
    cases = {
        "default (drag, calm air)": WorldConfig(),
        "gusty (3 m/s mean, 1 m/s gusts)": WorldConfig.from_dict(
            {"wind": {"mean": [3.0, 0.0, 0.0], "gust_std": [1.0, 1.0, 0.3]}}
        ),
        "ideal (no drag)": WorldConfig.from_dict({"drag": {"enabled": False}}),
    }
    print(f"physics world, dt = 1 ms, both inner loops active, {args.seconds:g} s simulated")
    run(WorldConfig(), 0.1, "compiled")  # warm-up: numba and the kernel's cache
    print(
        f"{'case':34s} {'engine':9s} {'us/step':>8s} {'RTF wall':>9s} {'RTF cpu':>8s} "
        f"{'slack ticks':>11s}"
    )
    ok = True
    for name, cfg in cases.items():
        for engine in ("compiled", "python"):
            results = [run(cfg, args.seconds, engine) for _ in range(args.repeat)]
            us, rtf, rtf_cpu, slack = min(results, key=lambda r: r[0])
            if engine == "compiled":
                ok &= rtf_cpu >= GOAL_RTF
            print(f"{name:34s} {engine:9s} {us:8.1f} {rtf:8.1f}x {rtf_cpu:7.1f}x {slack:11d}")
    print(f"goal: compiled >= {GOAL_RTF:g}x real time (CPU) -> {'met' if ok else 'MISSED'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
