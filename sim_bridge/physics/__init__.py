"""The emulator's physics world: two quadrotors, two cables and a point-mass cargo.

This package is the plant. It is deliberately independent of the ground
station's model (``groundstation.core.model``): Cartesian rigid bodies, cables as
tension-only constraints, so that comparing the two is a real test.

Contract used by the rest of TwinLift (world frame ENU, z up; bodies FLU;
quaternions ``(w, x, y, z)`` body-to-world; SI units):

``World(config: WorldConfig, seed: int = 0)``
    ``config.dt`` is the physics step (default 1 ms).
``world.reset(positions, *, on_ground=False, yaw=(0, 0))``
    ``positions``: two 3-vectors; ``yaw``: two ENU yaw angles (rad).
    Put both vehicles at ``positions`` (hovering, motors at hover thrust,
    cargo hanging at rest below them) or, with ``on_ground``, resting on the
    ground with the cargo resting on the ground between them.
``world.set_command(i, attitude: ArrayLike, thrust: float)``
    Vehicle ``i`` (0 or 1): attitude setpoint (ENU/FLU quaternion) and
    normalised collective thrust 0..1, held until changed (zero-order hold).
``world.set_external_force(i, force: ArrayLike | None)``
    Test hook: apply ``force`` (world frame, N) at vehicle ``i``'s centre of
    mass instead of the inner loop and motors (``None`` restores them).
``world.step()`` / ``world.advance(duration)``
    One physics step / as many steps as fit in ``duration`` (``advance`` in the
    compiled kernel where numba is installed: ``World(..., engine=...)``,
    :func:`engine_name`; the same results).
``world.t``; ``world.vehicles[i]`` -> ``VehicleState`` (position, velocity,
attitude, body_rates, thrust, on_ground); ``world.cargo`` -> ``CargoState``
(position, velocity, on_ground); ``world.cable_tensions`` -> ``(T1, T2)``;
``world.swing_angle()`` -> ``(theta_s, theta_s_rate)`` from the Cartesian state.

Extensions (beyond the contract above)
--------------------------------------
``VehicleState.acceleration`` / ``CargoState.acceleration`` (world, over the
last step: an IMU emulator subtracts gravity and rotates into the body);
``world.set_inner_loop_gain(i, name, axis, value)`` / ``world.inner_loop_gain(i, name,
axis)`` (one ``InnerLoopConfig`` gain, e.g. ``"rate_p"``, of axis 0..2, validated);
``world.command(i)`` -> ``(attitude, thrust)`` held; ``world.inner_loop_integral(i)``;
``world.cable_slack`` -> ``(bool, bool)``; ``world.ground_forces``;
``world.wind`` (current wind vector); ``world.rest_cargo_position(xi1, xi2)``;
``world.set_state(positions, velocities, cargo_position, cargo_velocity, *,
attitudes=None, body_rates=None)``; ``thrust_from_command`` /
``command_from_thrust`` (the thrust curve); ``swing_angle_and_rate`` (pure).

Configuration: ``WorldConfig.from_dict(d)`` takes the mission's ``[world]``
table (partial; ``vehicles`` and ``cables`` are lists of two tables), read with
:class:`twinlift.tables.Table`, and raises ``WorldConfigError`` (a ``ValueError``)
naming the dotted key.

Parts: :mod:`.world` (the state and the integrator), :mod:`.quadrotor` (one
vehicle's inner loop, motors, rotation and drag), :mod:`.solver` (cables and
ground as unilateral constraints), :mod:`.equilibrium` (initial states),
:mod:`.wind`, :mod:`.swing`, :mod:`.config`.
Errors: ``PhysicsError`` > ``WorldConfigError``, ``WorldStateError`` (bad
input to the world), ``WorldDivergedError``, ``SwingAngleUndefinedError``.
"""

from sim_bridge.physics.config import (
    CableConfig,
    CargoConfig,
    DragConfig,
    GroundConfig,
    InnerLoopConfig,
    MotorConfig,
    VehicleConfig,
    WindConfig,
    WorldConfig,
)
from sim_bridge.physics.errors import (
    PhysicsError,
    SwingAngleUndefinedError,
    WorldConfigError,
    WorldDivergedError,
    WorldStateError,
)
from sim_bridge.physics.swing import swing_angle, swing_angle_and_rate
from sim_bridge.physics.vehicle import InnerLoop, command_from_thrust, thrust_from_command
from sim_bridge.physics.wind import WindModel
from sim_bridge.physics.world import ENGINES, CargoState, VehicleState, World, engine_name

__all__ = [
    "ENGINES",
    "CableConfig",
    "CargoConfig",
    "CargoState",
    "DragConfig",
    "GroundConfig",
    "InnerLoop",
    "InnerLoopConfig",
    "MotorConfig",
    "PhysicsError",
    "SwingAngleUndefinedError",
    "VehicleConfig",
    "VehicleState",
    "WindConfig",
    "WindModel",
    "World",
    "WorldConfig",
    "WorldConfigError",
    "WorldDivergedError",
    "WorldStateError",
    "command_from_thrust",
    "engine_name",
    "swing_angle",
    "swing_angle_and_rate",
    "thrust_from_command",
]
