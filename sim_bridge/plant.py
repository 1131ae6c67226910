"""A mission's plant: the ``[world]`` and ``[sensors]`` tables, owned by the emulator.

The controllers know a mission's ``[system]`` (what they believe); the physics
world is what the vehicles, cables and cargo *are*. ``[world]`` maps onto
:class:`~sim_bridge.physics.config.WorldConfig` (``vehicles`` and ``cables`` are lists
of two tables), and whatever it leaves out defaults to the mission's ``[system]``
(masses, cable lengths, g), so a plant equals its model unless a mission says
otherwise. ``[sensors]`` is what the offline simulator's measurements add to the truth::

    [sensors]
    position_noise_m = 0.005          # 1 sigma, per axis, every tick
    velocity_noise_mps = 0.01
    swing_angle_noise_deg = 0.1
    swing_rate_noise_dps = 0.5
    position_bias_m = [0, 0, 0, 0, 0, 0]   # constant, vehicle 1 then vehicle 2 (ENU, m)
    swing_angle_bias_deg = 0.0        # constant (IMU mounting or calibration error)
    latency_s = 0.0                   # every measurement this old when the controller gets it
    seed = 1

:func:`make_world` puts the world at the mission's start: landed or hovering, and, for a
hovering start with ``start.theta_s_deg``, the cargo swung to that angle at rest
(:func:`start_swing`), so the offline simulator and ``sim-bridge`` start alike.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from groundstation.missions import Mission
from sim_bridge.errors import EmulatorConfigError
from sim_bridge.physics.config import WorldConfig
from sim_bridge.physics.world import World
from twinlift.tables import Table

__all__ = [
    "SensorNoise",
    "make_world",
    "sensor_noise",
    "start_swing",
    "world_config",
    "world_table",
]


def world_table(mission: Mission) -> dict[str, Any]:
    """The ``[world]`` table with the mission's ``[system]`` filled in where it is silent."""
    w = copy.deepcopy(mission.table("world"))
    p = mission.system
    w.setdefault("g", p.g)
    vehicles = w.setdefault("vehicles", [{}, {}])
    cables = w.setdefault("cables", [{}, {}])
    if (
        isinstance(vehicles, list)
        and len(vehicles) == 2
        and all(isinstance(v, dict) for v in vehicles)
    ):
        vehicles[0].setdefault("mass", p.m1)
        vehicles[1].setdefault("mass", p.m2)
    if isinstance(cables, list) and len(cables) == 2 and all(isinstance(c, dict) for c in cables):
        cables[0].setdefault("length", p.l1)
        cables[1].setdefault("length", p.l2)
    cargo = w.setdefault("cargo", {})
    if isinstance(cargo, dict):
        cargo.setdefault("mass", p.mo)
    return w


def world_config(mission: Mission) -> WorldConfig:
    """The physics world of ``mission``; a wrong ``[world]`` names the file and the key."""
    return WorldConfig.from_dict(world_table(mission), source=mission.source)


def make_world(mission: Mission, *, seed: int, on_ground: bool | None = None) -> World:
    """The world of ``mission`` at its start (``on_ground``: the mission's unless given).

    Parameters
    ----------
    mission
        Its ``[world]`` and ``[start]`` (positions, yaw, on the ground or hovering, the
        initial swing ``theta_s_deg``).
    seed
        Seed of the wind gusts.
    on_ground
        Start landed (True) or hovering (False); ``None``: as the mission says. A landed
        start has no initial swing (the cargo rests on the ground).
    """
    world = World(world_config(mission), seed)
    start = mission.start
    landed = start.on_ground if on_ground is None else on_ground
    yaw = [math.radians(y) for y in start.yaw_deg]
    world.reset([start.xi1, start.xi2], on_ground=landed, yaw=yaw)
    if not landed and start.theta_s_deg:
        start_swing(world, math.radians(start.theta_s_deg))
    return world


def start_swing(world: World, theta_s: float) -> None:
    """Swing the hovering world's cargo to ``theta_s`` (rad), at rest, cables taut.

    The cargo's rest position turns about the axis from vehicle 1 to vehicle 2 (a
    right-handed rotation: the sign of theta_s), which keeps both cable lengths; the
    world's own geometry, not the controller's model, so a plant with other cables swings
    right too. Nothing has pulled yet: the world reports no cable tension until it steps.
    """
    v = world.vehicles
    p1 = np.asarray(v[0].position, dtype=float)
    p2 = np.asarray(v[1].position, dtype=float)
    c = np.asarray(world.cargo.position, dtype=float)
    k = (p2 - p1) / np.linalg.norm(p2 - p1)
    r = c - p1
    cos, sin = math.cos(theta_s), math.sin(theta_s)
    rotated = r * cos + np.cross(k, r) * sin + k * (k @ r) * (1.0 - cos)
    world.set_state(
        [p1, p2],
        [np.zeros(3), np.zeros(3)],
        p1 + rotated,
        np.zeros(3),
        attitudes=[v[0].attitude, v[1].attitude],
    )


@dataclass(frozen=True)
class SensorNoise:
    """Measurement errors of the offline simulator: noise (1-sigma, seeded), bias, latency."""

    position_m: float = 0.0
    velocity_mps: float = 0.0
    swing_angle_deg: float = 0.0
    swing_rate_dps: float = 0.0
    seed: int = 0
    #: constant position error, vehicle 1 (x, y, z) then vehicle 2 (m, ENU)
    position_bias_m: tuple[float, ...] = (0.0,) * 6
    swing_angle_bias_deg: float = 0.0
    #: age of every measurement when the controller receives it (s)
    latency_s: float = 0.0


def sensor_noise(mission: Mission) -> SensorNoise:
    """The ``[sensors]`` table of ``mission``."""
    se = Table(mission.table("sensors"), "sensors", mission.source, error=EmulatorConfigError)
    noise = SensorNoise(
        position_m=se.number("position_noise_m", 0.0, lo=0.0, hi=1.0, hint=" m"),
        velocity_mps=se.number("velocity_noise_mps", 0.0, lo=0.0, hi=1.0, hint=" m/s"),
        swing_angle_deg=se.number("swing_angle_noise_deg", 0.0, lo=0.0, hi=10.0, hint=" deg"),
        swing_rate_dps=se.number("swing_rate_noise_dps", 0.0, lo=0.0, hi=100.0, hint=" deg/s"),
        seed=se.integer("seed", 0, lo=0, hi=2**31),
        position_bias_m=se.vector("position_bias_m", 6, [0.0] * 6, lo=-1.0, hi=1.0, hint=" m"),
        swing_angle_bias_deg=se.number("swing_angle_bias_deg", 0.0, lo=-10.0, hi=10.0, hint=" deg"),
        latency_s=se.number("latency_s", 0.0, lo=0.0, hi=0.5, hint=" s"),
    )
    se.done()
    return noise
