"""Where a world starts: hovering in equilibrium with the cargo at rest, or landed.

Pure functions of a :class:`~sim_bridge.physics.config.WorldConfig`; the world
copies a :class:`Start` into its state (:meth:`World.reset
<sim_bridge.physics.World.reset>`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sim_bridge.physics.attitude import thrust_attitude, yaw_quat
from sim_bridge.physics.config import WorldConfig
from sim_bridge.physics.errors import WorldStateError
from sim_bridge.physics.solver import POS_TOL
from sim_bridge.physics.state import Quat, Vec3
from sim_bridge.physics.vehicle import command_from_thrust

__all__ = ["Start", "hovering", "landed", "rest_cargo_position", "rest_heights", "static_tensions"]


@dataclass(frozen=True)
class Start:
    """A world's initial state (world ENU, SI units)."""

    positions: list[float]  #: vehicle 0, vehicle 1, cargo: nine floats, m
    attitudes: tuple[Quat, Quat]  #: held as the attitude setpoints too
    thrust_commands: tuple[float, float]  #: normalised, the motors settled at them
    cable_tensions: tuple[float, float]  #: N
    ground_forces: tuple[float, float, float]  #: N, normal forces on vehicle 0, 1, cargo
    on_ground: tuple[bool, bool, bool]


def rest_heights(config: WorldConfig) -> Vec3:
    """Heights (m) of vehicle 0, vehicle 1 and the cargo resting on the ground."""
    gz = config.ground.z
    vs = config.vehicles
    return gz + vs[0].gear_height, gz + vs[1].gear_height, gz + config.cargo.contact_height


def rest_cargo_position(xi1: Vec3, xi2: Vec3, l1: float, l2: float) -> Vec3:
    """Lowest point cables of ``l1``, ``l2`` allow below vehicles at ``xi1``, ``xi2``.

    Raises
    ------
    WorldStateError
        If the vehicles are farther apart than the two cables reach.
    """
    a = np.asarray(xi1)
    b = np.asarray(xi2)
    e3 = np.array([0.0, 0.0, 1.0])
    cands = []
    if np.linalg.norm(a - l1 * e3 - b) <= l2:
        cands.append(a - l1 * e3)
    if np.linalg.norm(b - l2 * e3 - a) <= l1:
        cands.append(b - l2 * e3)
    if cands:
        best = min(cands, key=lambda c: c[2])
        return float(best[0]), float(best[1]), float(best[2])
    d = float(np.linalg.norm(b - a))
    if d >= l1 + l2:
        raise WorldStateError(
            f"vehicles {d:.3f} m apart: the cables ({l1} m + {l2} m) cannot reach a cargo"
        )
    u = (b - a) / d
    along = (d * d + l1 * l1 - l2 * l2) / (2.0 * d)
    rho = math.sqrt(max(l1 * l1 - along * along, 0.0))
    n = -e3 + u[2] * u
    n /= np.linalg.norm(n)
    c = a + along * u + rho * n
    return float(c[0]), float(c[1]), float(c[2])


def static_tensions(
    p: Sequence[float], lengths: tuple[float, float], cargo_weight: float
) -> tuple[float, float]:
    """Cable tensions (N) holding a cargo of ``cargo_weight`` (N) at rest at ``p[6:9]``.

    ``T1 n1 + T2 n2 = m_o g e3``, least squares over the taut cables.
    """
    ns = []
    for i in range(2):
        r = [p[3 * i + k] - p[6 + k] for k in range(3)]
        dist = math.sqrt(sum(x * x for x in r))
        ns.append((np.asarray(r) / dist, dist >= lengths[i] - POS_TOL))
    w = np.array([0.0, 0.0, cargo_weight])
    taut = [i for i in range(2) if ns[i][1]]
    out = [0.0, 0.0]
    if taut:
        N = np.column_stack([ns[i][0] for i in taut])
        sol, *_ = np.linalg.lstsq(N, w, rcond=None)
        for i, v in zip(taut, sol, strict=True):
            out[i] = max(float(v), 0.0)
    return out[0], out[1]


def landed(config: WorldConfig, p: Sequence[Vec3], yaws: Sequence[float]) -> Start:
    """Vehicles on their gear at ``p``'s x, y, level, motors off; the cargo half-way between.

    Raises
    ------
    WorldStateError
        The ground is disabled, or a vehicle is farther from the cargo than its cable.
    """
    if not config.ground.enabled:
        raise WorldStateError("reset(on_ground=True): the ground is disabled in this world")
    zr = rest_heights(config)
    lengths = (config.cables[0].length, config.cables[1].length)
    xo, yo = 0.5 * (p[0][0] + p[1][0]), 0.5 * (p[0][1] + p[1][1])
    pos = [p[0][0], p[0][1], zr[0], p[1][0], p[1][1], zr[1], xo, yo, zr[2]]
    for i in range(2):
        r = math.dist(pos[3 * i : 3 * i + 3], pos[6:9])
        if r > lengths[i]:
            raise WorldStateError(
                f"reset: vehicle {i} on the ground is {r:.3f} m from the cargo half-way"
                f" between them, more than its cable ({lengths[i]} m)"
            )
    vs, g = config.vehicles, config.g
    return Start(
        positions=pos,
        attitudes=(yaw_quat(yaws[0]), yaw_quat(yaws[1])),
        thrust_commands=(0.0, 0.0),
        cable_tensions=(0.0, 0.0),
        ground_forces=(vs[0].mass * g, vs[1].mass * g, config.cargo.mass * g),
        on_ground=(True, True, True),
    )


def hovering(config: WorldConfig, p: Sequence[Vec3], yaws: Sequence[float]) -> Start:
    """Vehicles hovering at ``p`` in equilibrium with the cargo hanging at rest below them.

    Each vehicle is tilted just enough that its thrust balances its weight and
    its cable's pull. If the cargo's rest point is below the ground, it rests on
    the ground under it with slack cables and the vehicles hover level.

    Raises
    ------
    WorldStateError
        A vehicle below its resting height, vehicles too far apart for the
        cables, or a hover that needs more than ``max_thrust``.
    """
    zr = rest_heights(config)
    ground = config.ground.enabled
    if ground:
        for i in range(2):
            if p[i][2] < zr[i] - POS_TOL:
                raise WorldStateError(
                    f"reset: vehicle {i} at z = {p[i][2]:.3f} m is below its resting height"
                    f" on the ground ({zr[i]:.3f} m)"
                )
    lengths = (config.cables[0].length, config.cables[1].length)
    xo = rest_cargo_position(p[0], p[1], *lengths)
    cargo_down = ground and xo[2] < zr[2]
    if cargo_down:
        # It would hang below the ground: it rests there instead, the cables slack.
        xo = (xo[0], xo[1], zr[2])
    pos = [*p[0], *p[1], *xo]
    cargo_weight = config.cargo.mass * config.g
    tensions = static_tensions(pos, lengths, cargo_weight)
    attitudes = []
    commands = []
    for i in range(2):
        vc = config.vehicles[i]
        r = [pos[3 * i + k] - pos[6 + k] for k in range(3)]
        dist = math.sqrt(sum(x * x for x in r))
        f = [tensions[i] * r[k] / dist for k in range(3)]
        f[2] += vc.mass * config.g
        fn = math.sqrt(sum(x * x for x in f))
        if fn > vc.max_thrust:
            raise WorldStateError(
                f"reset: vehicle {i} needs {fn:.2f} N to hover, more than max_thrust"
                f" ({vc.max_thrust} N)"
            )
        attitudes.append(thrust_attitude(f, yaws[i]))
        commands.append(command_from_thrust(fn, vc.max_thrust, vc.thrust_curve))
    return Start(
        positions=pos,
        attitudes=(attitudes[0], attitudes[1]),
        thrust_commands=(commands[0], commands[1]),
        cable_tensions=tensions,
        ground_forces=(0.0, 0.0, cargo_weight if cargo_down else 0.0),
        on_ground=(False, False, cargo_down),
    )
