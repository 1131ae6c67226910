"""The emulated autopilot's parameters: PX4 names, defaults describing the physics world.

:func:`vehicle_param_specs` builds the table each :class:`~sim_bridge.autopilot.Autopilot`
serves over the PARAM protocol for one vehicle of a world; :data:`POSITION_PARAMS`
and :data:`INNER_LOOP_PARAMS` map the ``MPC_*`` and ``MC_*`` parameters onto the
position controller's gains and the world's inner-loop configuration.
"""

from __future__ import annotations

from sim_bridge.autopilot.params import ParamSpec
from sim_bridge.autopilot.position_control import PositionGains
from sim_bridge.config import OFFBOARD_LOSS_ACTIONS, FailsafeConfig
from sim_bridge.physics.config import InnerLoopConfig, VehicleConfig
from sim_bridge.physics.vehicle import command_from_thrust

__all__ = [
    "INNER_LOOP_PARAMS",
    "POSITION_PARAMS",
    "default_param_specs",
    "hover_thrust",
    "vehicle_param_specs",
]

_AXES = ("ROLL", "PITCH", "YAW")

#: ``MPC_*`` / ``THR_MDL_FAC`` parameter -> :class:`PositionGains` field, and its spec's
#: range and description (the default is the gains' own).
POSITION_PARAMS: dict[str, tuple[str, float, float, str]] = {
    "MPC_THR_HOVER": (
        "hover_thrust",
        0.05,
        0.95,
        "hover thrust of the vehicle alone (normalised command)",
    ),
    "THR_MDL_FAC": ("thrust_curve", 0.0, 1.0, "thrust curve k: T = T_max ((1-k) s + k s^2)"),
    "MPC_THR_MIN": ("thrust_min", 0.0, 0.5, "minimum thrust in air"),
    "MPC_THR_MAX": ("thrust_max", 0.5, 1.0, "maximum thrust"),
    "MPC_XY_P": ("xy_p", 0.0, 5.0, "position P, horizontal"),
    "MPC_Z_P": ("z_p", 0.0, 5.0, "position P, vertical"),
    "MPC_XY_VEL_P_ACC": ("xy_vel_p", 0.0, 20.0, "velocity P, horizontal"),
    "MPC_XY_VEL_I_ACC": ("xy_vel_i", 0.0, 20.0, "velocity I, horizontal"),
    "MPC_Z_VEL_P_ACC": ("z_vel_p", 0.0, 20.0, "velocity P, vertical"),
    "MPC_Z_VEL_I_ACC": ("z_vel_i", 0.0, 20.0, "velocity I, vertical"),
    "MPC_XY_VEL_MAX": ("xy_vel_max", 0.1, 20.0, "max horizontal speed"),
    "MPC_Z_VEL_MAX_UP": ("z_vel_max_up", 0.1, 10.0, "max climb rate"),
    "MPC_Z_VEL_MAX_DN": ("z_vel_max_down", 0.1, 10.0, "max sink rate"),
    "MPC_TILTMAX_AIR": ("tilt_max_deg", 5.0, 89.0, "max tilt (deg)"),
}

#: ``MC_*`` parameter -> (:class:`InnerLoopConfig` gain, axis 0 roll / 1 pitch / 2 yaw).
INNER_LOOP_PARAMS: dict[str, tuple[str, int]] = {
    f"MC_{axis}{kind}": (field, j)
    for j, axis in enumerate(_AXES)
    for kind, field in (
        ("_P", "attitude_p"),
        ("RATE_P", "rate_p"),
        ("RATE_I", "rate_i"),
        ("RATE_D", "rate_d"),
    )
}


def hover_thrust(mass: float, g: float, max_thrust: float, curve: float) -> float:
    """Normalised command at which a vehicle of ``mass`` alone hovers (``MPC_THR_HOVER``)."""
    return command_from_thrust(mass * g, max_thrust, curve)


def _position_spec(name: str, gains: PositionGains) -> ParamSpec:
    field, lo, hi, text = POSITION_PARAMS[name]
    return ParamSpec(name, getattr(gains, field), lo, hi, description=text)


def default_param_specs(
    *,
    sysid: int,
    hover_thrust: float,
    thrust_curve: float,
    inner_loop: InnerLoopConfig,
    failsafe: FailsafeConfig,
) -> list[ParamSpec]:
    """The autopilot's parameters (PX4 names), defaults describing the world.

    Parameters
    ----------
    sysid
        The vehicle's system id (``MAV_SYS_ID``, read-only).
    hover_thrust
        Command at which the vehicle alone hovers (``MPC_THR_HOVER``).
    thrust_curve
        The world's thrust-curve factor (``THR_MDL_FAC``).
    inner_loop
        The world's inner-loop gains (``attitude_p``, ``rate_p``, ``rate_i``,
        ``rate_d``: three values each for roll, pitch, yaw).
    failsafe
        Defaults of ``COM_OF_LOSS_T`` and ``COM_OBL_RC_ACT``.
    """
    gains = PositionGains(hover_thrust=hover_thrust, thrust_curve=thrust_curve)
    thrust = ("MPC_THR_HOVER", "THR_MDL_FAC", "MPC_THR_MIN", "MPC_THR_MAX")
    actions = sorted(OFFBOARD_LOSS_ACTIONS.items(), key=lambda item: item[1])
    specs = [
        ParamSpec(
            "MAV_SYS_ID",
            sysid,
            1,
            254,
            integer=True,
            read_only=True,
            description="system id (fixed by the process)",
        ),
        *(_position_spec(name, gains) for name in thrust),
        ParamSpec(
            "COM_OF_LOSS_T",
            failsafe.offboard_loss_timeout_s,
            0.01,
            60.0,
            description="offboard setpoint loss timeout (s)",
        ),
        ParamSpec(
            "COM_OBL_RC_ACT",
            failsafe.action_code,
            0,
            7,
            integer=True,
            allowed=tuple(int(code) for _, code in actions),
            description="offboard loss action: "
            + ", ".join(f"{int(code)} {name}" for name, code in actions),
        ),
        ParamSpec(
            "COM_DISARM_LAND",
            2.0,
            -1.0,
            20.0,
            description="auto-disarm delay after landing (s, <0 off)",
        ),
        ParamSpec(
            "COM_DISARM_PRFLT",
            10.0,
            -1.0,
            60.0,
            description="auto-disarm if no takeoff after arming (s, <0 off)",
        ),
        ParamSpec("MIS_TAKEOFF_ALT", 2.5, 0.3, 20.0, description="takeoff altitude above home (m)"),
        ParamSpec("MPC_TKO_SPEED", 1.0, 0.1, 5.0, description="takeoff climb speed (m/s)"),
        ParamSpec("MPC_LAND_SPEED", 0.5, 0.1, 3.0, description="landing descent speed (m/s)"),
        *(_position_spec(name, gains) for name in POSITION_PARAMS if name not in thrust),
    ]
    for j, axis in enumerate(_AXES):
        specs.append(
            ParamSpec(
                f"MC_{axis}_P",
                float(inner_loop.attitude_p[j]),
                0.0,
                100.0,
                description=f"inner loop: attitude P, {axis.lower()} (1/s)",
            )
        )
    for name, field in (("P", "rate_p"), ("I", "rate_i"), ("D", "rate_d")):
        for j, axis in enumerate(_AXES):
            specs.append(
                ParamSpec(
                    f"MC_{axis}RATE_{name}",
                    float(getattr(inner_loop, field)[j]),
                    0.0,
                    1000.0,
                    description=f"inner loop: rate {name}, {axis.lower()}",
                )
            )
    return specs


def vehicle_param_specs(
    vehicle: VehicleConfig,
    *,
    g: float,
    inner_loop: InnerLoopConfig,
    sysid: int,
    failsafe: FailsafeConfig,
) -> list[ParamSpec]:
    """:func:`default_param_specs` of one vehicle of a world (hover thrust from its mass)."""
    return default_param_specs(
        sysid=sysid,
        hover_thrust=hover_thrust(vehicle.mass, g, vehicle.max_thrust, vehicle.thrust_curve),
        thrust_curve=vehicle.thrust_curve,
        inner_loop=inner_loop,
        failsafe=failsafe,
    )
