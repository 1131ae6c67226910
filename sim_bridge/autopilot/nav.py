"""What one autopilot knows of its vehicle: the VIO estimate and the latest attitude.

Position and velocity come from the VIO estimate (truth until its first sample
is visible); attitude and body rates from the vehicle's state, as PX4's own
attitude estimate would give them.
"""

from __future__ import annotations

import math

import numpy as np

from groundstation.core.frames import quat_to_rotation
from sim_bridge.physics.state import Vec, VehicleState
from sim_bridge.sensors.vio import VioSensor

__all__ = ["Navigation", "heading"]


def heading(q: Vec) -> float:
    """ENU yaw (rad) of the body x axis of attitude ``q`` (ENU/FLU)."""
    R = quat_to_rotation(q)
    return math.atan2(R[1, 0], R[0, 0])


class Navigation:
    """The autopilot's navigation state.

    Parameters
    ----------
    vio
        The position/velocity estimate.
    state
        The vehicle's state now.
    """

    def __init__(self, vio: VioSensor, state: VehicleState) -> None:
        self.vio = vio
        self.state = state

    def update(self, t: float, state: VehicleState) -> bool:
        """Take the vehicle's state at sim time ``t``; True if a new estimate became visible."""
        self.state = state
        return self.vio.update(t, state.position, state.velocity)

    def estimate(self) -> tuple[Vec, Vec]:
        """Position and velocity (ENU) to fly and report."""
        est = self.vio.latest
        if est is None:
            v = self.state
            return np.asarray(v.position, dtype=float), np.asarray(v.velocity, dtype=float)
        return est.position, est.velocity

    def valid(self, t: float) -> bool:
        """The estimate is fresh enough to fly on at sim time ``t`` (arming, health bits)."""
        return self.vio.valid(t)

    @property
    def attitude(self) -> Vec:
        """Attitude quaternion (ENU/FLU)."""
        return np.asarray(self.state.attitude, dtype=float)

    @property
    def heading(self) -> float:
        """ENU yaw (rad)."""
        return heading(self.state.attitude)
