"""The autopilot's own flying: HOLD, POSCTL, TAKEOFF and LAND on the position controller.

:class:`OwnFlight` holds the setpoint of those modes (where to hold, the
heading, the takeoff altitude), runs :class:`~.position_control.PositionController`
on each fresh VIO estimate and hands its attitude and thrust to the world's inner
loop. Entering one of these modes starts the controller from the thrust being
flown (bumpless: a failsafe hold keeps carrying the cargo).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np

from sim_bridge.autopilot.nav import heading
from sim_bridge.autopilot.params import ParamTable
from sim_bridge.autopilot.position_control import PositionController, PositionGains
from sim_bridge.physics.state import Vec
from twinlift.px4 import FlightMode

__all__ = ["HOLD_MODES", "OWN_MODES", "CommandSink", "OwnFlight"]

#: Modes flown by the autopilot's position controller.
OWN_MODES = frozenset({FlightMode.HOLD, FlightMode.POSCTL, FlightMode.TAKEOFF, FlightMode.LAND})
#: Position hold (POSCTL without an RC is a hold, as PX4 with centred sticks).
HOLD_MODES = frozenset({FlightMode.HOLD, FlightMode.POSCTL})
_TAKEOFF_REACHED_M = 0.1  # a takeoff this close below its altitude is done
_MAX_CONTROL_DT_S = 0.05  # after a gap in the estimate, integrate at most this much


class CommandSink(Protocol):
    """Where attitude and thrust commands go: the physics world's inner loop."""

    def set_command(self, i: int, attitude: Vec, thrust: float) -> None: ...


class OwnFlight:
    """One vehicle's position-controlled flight and the command it sends to the world.

    Parameters
    ----------
    index
        The vehicle in the world.
    world
        Takes the commands.
    params
        ``MPC_LAND_SPEED`` and ``MPC_TKO_SPEED`` are read here.
    gains
        The position controller's gains (kept in step with the parameters elsewhere).
    position, attitude
        The vehicle's pose now: the first hold point and heading.
    """

    def __init__(
        self,
        index: int,
        world: CommandSink,
        params: ParamTable,
        gains: PositionGains,
        position: Vec,
        attitude: Vec,
    ) -> None:
        self.index = index
        self._world = world
        self._params = params
        self.controller = PositionController(gains)
        self.hold_position = np.asarray(position, dtype=float).copy()
        self.yaw_sp = heading(attitude)
        self.takeoff_z = 0.0
        self._last_t: float | None = None
        #: The last command sent to the world (``None`` before the first).
        self.command: tuple[Vec, float] | None = None

    def set_command(self, q: Vec, thrust: float) -> None:
        """Send attitude ``q`` (ENU/FLU) and normalised ``thrust`` to the world."""
        self.command = (q, thrust)
        self._world.set_command(self.index, q, thrust)

    def motors_off(self, attitude: Vec) -> None:
        """Zero thrust, attitude kept (disarmed, or landed)."""
        self.set_command(np.asarray(attitude, dtype=float), 0.0)

    def hold_here(self, position: Vec, attitude: Vec, landed: bool) -> None:
        """Hold ``position`` and the heading of ``attitude``; restart the controller.

        In the air it starts from the command being flown (the cargo's weight
        included), on the ground from hover.
        """
        self.hold_position = position.copy()
        self.yaw_sp = heading(attitude)
        if self.command is not None and not landed:
            self.controller.reset(self.command[0], self.command[1])
        else:
            self.controller.reset()
        self._last_t = None

    def step(
        self,
        t: float,
        mode: FlightMode,
        landed: bool,
        position: Vec,
        velocity: Vec,
        attitude: Vec,
        on_takeoff_done: Callable[[float], None],
    ) -> None:
        """One control step at sim time ``t`` on a fresh estimate (``position``, ``velocity``).

        ``on_takeoff_done(t)`` is called when a takeoff reaches its altitude (the
        autopilot switches to HOLD there); the hold point is then the takeoff target.
        """
        dt = 0.01 if self._last_t is None else min(t - self._last_t, _MAX_CONTROL_DT_S)
        self._last_t = t
        if mode in HOLD_MODES and landed:
            # On the ground in hold: motors at idle, nothing to integrate.
            self.controller.reset()
            self.motors_off(attitude)
            return
        if mode == FlightMode.LAND:
            if landed:
                self.motors_off(attitude)
                return
            q, thrust = self.controller.step(
                dt,
                position,
                velocity,
                self.hold_position,
                self.yaw_sp,
                velocity_z_sp=-self._params["MPC_LAND_SPEED"],
            )
        elif mode == FlightMode.TAKEOFF:
            target = self.hold_position.copy()
            target[2] = self.takeoff_z
            q, thrust = self.controller.step(
                dt,
                position,
                velocity,
                target,
                self.yaw_sp,
                z_vel_max_up=self._params["MPC_TKO_SPEED"],
            )
            if position[2] >= self.takeoff_z - _TAKEOFF_REACHED_M:
                on_takeoff_done(t)
                self.hold_position = target
        else:
            q, thrust = self.controller.step(
                dt, position, velocity, self.hold_position, self.yaw_sp
            )
        self.set_command(q, thrust)
