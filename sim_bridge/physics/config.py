"""Configuration of the physics world: frozen dataclasses with physical defaults.

Every number the world uses lives here, with realistic defaults for the
paper's vehicles (Section V: 1.675 kg quadrotors, a 0.43 kg cargo, cables of
1.68 m and 1.71 m, g = 9.8 m/s^2). The controllers never see the drag and
wind numbers: that is the point of having a separate plant.

Where the defaults come from
----------------------------
Vehicles
    A 450 mm class quadrotor (F450-like frame, Jetson Xavier NX, T265) of
    1.675 kg. Inertia ``(0.021, 0.021, 0.037) kg m^2``: four 70 g motor+prop
    sets at 0.225 m give 0.014 kg m^2 about z, the frame, battery and
    computer add the rest; published F450 identifications are 0.01-0.03.
    Torque limits at half collective thrust (the mixer's best case; zero at
    zero and full thrust): roll/pitch 2 x 10.5 N on a 0.159 m moment arm
    (0.225 m arms in X) = 3.3 N m; yaw 2 x 10.5 N x 0.016 m (rotor torque per
    thrust of a 10 inch propeller) = 0.34 N m.
Thrust model
    PX4's ``THR_MDL_FAC`` curve, ``T = T_max ((1 - k) s + k s^2)`` with
    ``k = 0.3`` (the value PX4's docs suggest for typical ESC/motor sets).
    ``max_thrust = 42 N`` (4 x 10.5 N, a 2216-880KV motor with a 10x4.5
    propeller on 4S): 2.3x the weight a vehicle carries with half the cargo,
    (1.675 + 0.215) kg x 9.8 = 18.5 N, which puts hover at s = 0.52.
Motors
    First-order lag, ``time_constant = 0.035 s``: measured spin-up time
    constants of 9-10 inch propellers on 800-900 KV motors are 25-50 ms.
Inner loop
    PX4 multicopter structure (attitude P -> rate limits -> rate PID). The
    gains are in 1/s (torque = inertia x gain x rate error) and tuned for
    this plant (rate loop damping ~0.55 with the motor lag) so a 10 deg
    attitude step rises to 90 % in 0.17 s and settles within 5 % in 0.18 s; rate limits are
    PX4's defaults (220 deg/s roll/pitch, 200 deg/s yaw).
Drag
    Two physical mechanisms, neither of the linear, axis-aligned form the
    controller assumes:

    * rotor drag (blade flapping and induced drag), linear in the body-frame
      air-relative velocity in the rotor plane, ``F = -R K R^T v_air`` with
      K scaling with rotor speed (sqrt of thrust). Momentum/blade-element
      estimate: ``K ~ c T / (omega R_tip)`` with T = 18.5 N, tip speed
      about 90 m/s and c of order 1.5, i.e. about 0.3 N s/m; Faessler et al.
      (IEEE RA-L 2018, "Differential flatness of quadrotor dynamics subject
      to rotor drag") identified mass-normalised values of 0.3-0.55 1/s on a
      smaller vehicle, the same order (0.2 1/s here).
    * parasitic (form) drag ``0.5 rho Cd A |v_air| v_air``, rho = 1.225
      kg/m^3 (ISA sea level). Vehicle ``Cd A``: frame, battery and props seen
      from the side about 0.04 m^2 (Cd ~ 1), from above (with the rotor
      disks' blockage) about 0.10 m^2. Cargo: a 0.15 m box, Cd = 1.05 (cube),
      ``Cd A = 0.024 m^2``. Cable drag (2 mm x 1.7 m, Cd 1.2: 0.004 m^2
      each) is neglected.
    * optionally, linear cargo drag ``-c v_air`` (``cargo_linear_drag``, N s/m; 0 by
      default): the viscous form of an independent model, or a bluff cargo at low
      speed, for robustness runs.

    The rotor-drag coefficients hold at hover rotor speed, i.e. at the hover thrust of
    each vehicle in the formation: its own weight and half the cargo's (18.5 N for the
    paper's vehicles); elsewhere they scale with ``sqrt(thrust / hover thrust)``.
Wind
    Zero by default. Gusts are first-order Gauss-Markov per world axis (the
    Dryden spectrum's low-order shape). Time constants ``L / V``: MIL-F-8785C
    low-altitude scales at h = 2 m give L_w = 2 m and L_u = L_v = 16 m; with a
    5 m/s mean wind that is about 3 s horizontally and 0.4 s vertically.
    The two vehicles and the cargo are 1-2 m apart, much less than L_u, so
    they share one wind vector.
Ground
    Plane at ``z`` (0.0: the world frame's origin may sit above the floor, as
    the paper's VIO frame does). Coulomb friction 0.8 (rubber feet or a
    cardboard box on a floor: 0.5-1.0). Heights of the centres of mass above
    the ground when resting: 0.10 m for the vehicles (landing gear), 0.05 m
    for the cargo's attachment point.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any, TypeVar

from sim_bridge.physics.errors import WorldConfigError
from twinlift.tables import Table

__all__ = [
    "CableConfig",
    "CargoConfig",
    "DragConfig",
    "GroundConfig",
    "InnerLoopConfig",
    "MotorConfig",
    "VehicleConfig",
    "WindConfig",
    "WorldConfig",
    "WorldConfigError",
]

Vec3 = tuple[float, float, float]
C = TypeVar("C")


def _vec3(
    t: Table, name: str, default: Vec3, *, positive: bool = False, lo: float | None = None
) -> Vec3:
    x = t.vector(name, 3, default, positive=positive, lo=lo)
    return x[0], x[1], x[2]


# Each config reads itself from a Table: the one place its types and ranges are written.
# WorldConfig.validate reads a config built in Python through the same readers.


@dataclass(frozen=True)
class VehicleConfig:
    """One quadrotor: rigid body, thrust along body z, torque limits, landing gear."""

    mass: float = 1.675  #: kg
    inertia: Vec3 = (0.021, 0.021, 0.037)  #: kg m^2, principal, body FLU
    max_thrust: float = 42.0  #: N, collective at s = 1
    thrust_curve: float = 0.3  #: k of T = T_max ((1 - k) s + k s^2)
    max_torque: Vec3 = (3.3, 3.3, 0.34)  #: N m, body FLU, at half collective thrust
    gear_height: float = 0.10  #: m, centre of mass above the ground when landed

    @classmethod
    def read(cls, t: Table, default: VehicleConfig) -> VehicleConfig:
        """The vehicle of table ``t``; what it leaves out comes from ``default``."""
        out = cls(
            mass=t.positive("mass", default.mass, hint=" kg"),
            inertia=_vec3(t, "inertia", default.inertia, positive=True),
            max_thrust=t.positive("max_thrust", default.max_thrust, hint=" N"),
            thrust_curve=t.number("thrust_curve", default.thrust_curve, lo=0.0, hi=1.0),
            max_torque=_vec3(t, "max_torque", default.max_torque, positive=True),
            gear_height=t.number("gear_height", default.gear_height, lo=0.0, hint=" m"),
        )
        t.done()
        return out


@dataclass(frozen=True)
class CargoConfig:
    """The cargo: a point mass at the cables' common attachment point."""

    mass: float = 0.43  #: kg
    contact_height: float = 0.05  #: m, attachment point above the ground when resting

    @classmethod
    def read(cls, t: Table, default: CargoConfig) -> CargoConfig:
        """The cargo of table ``t``; what it leaves out comes from ``default``."""
        out = cls(
            mass=t.positive("mass", default.mass, hint=" kg"),
            contact_height=t.number("contact_height", default.contact_height, lo=0.0, hint=" m"),
        )
        t.done()
        return out


@dataclass(frozen=True)
class CableConfig:
    """One inextensible, tension-only cable from a vehicle's centre of mass to the cargo."""

    length: float = 1.68  #: m

    @classmethod
    def read(cls, t: Table, default: CableConfig) -> CableConfig:
        """The cable of table ``t``; what it leaves out comes from ``default``."""
        out = cls(length=t.positive("length", default.length, hint=" m"))
        t.done()
        return out


@dataclass(frozen=True)
class DragConfig:
    """Aerodynamic drag the controllers do not know (sources in the module docstring)."""

    enabled: bool = True
    air_density: float = 1.225  #: kg/m^3
    rotor_drag: Vec3 = (0.30, 0.30, 0.0)  #: N s/m, body FLU, at hover rotor speed
    vehicle_cd_area: Vec3 = (0.04, 0.04, 0.10)  #: m^2, Cd * A per world axis
    cargo_cd_area: float = 0.024  #: m^2
    cargo_linear_drag: float = 0.0  #: N s/m, linear in the cargo's air-relative velocity

    @classmethod
    def read(cls, t: Table, default: DragConfig) -> DragConfig:
        """The drag of table ``t``; what it leaves out comes from ``default``."""
        out = cls(
            enabled=t.boolean("enabled", default.enabled),
            air_density=t.positive("air_density", default.air_density, hint=" kg/m^3"),
            rotor_drag=_vec3(t, "rotor_drag", default.rotor_drag, lo=0.0),
            vehicle_cd_area=_vec3(t, "vehicle_cd_area", default.vehicle_cd_area, lo=0.0),
            cargo_cd_area=t.number("cargo_cd_area", default.cargo_cd_area, lo=0.0, hint=" m^2"),
            cargo_linear_drag=t.number(
                "cargo_linear_drag", default.cargo_linear_drag, lo=0.0, hint=" N s/m"
            ),
        )
        t.done()
        return out


@dataclass(frozen=True)
class WindConfig:
    """Mean wind plus first-order Gauss-Markov gusts per world axis (ENU, m/s)."""

    mean: Vec3 = (0.0, 0.0, 0.0)  #: m/s
    gust_std: Vec3 = (0.0, 0.0, 0.0)  #: m/s, stationary standard deviation
    gust_time_constant: Vec3 = (3.0, 3.0, 0.4)  #: s

    @classmethod
    def read(cls, t: Table, default: WindConfig) -> WindConfig:
        """The wind of table ``t``; what it leaves out comes from ``default``."""
        out = cls(
            mean=_vec3(t, "mean", default.mean),
            gust_std=_vec3(t, "gust_std", default.gust_std, lo=0.0),
            gust_time_constant=_vec3(
                t, "gust_time_constant", default.gust_time_constant, positive=True
            ),
        )
        t.done()
        return out


@dataclass(frozen=True)
class GroundConfig:
    """A flat ground with Coulomb friction."""

    enabled: bool = True
    z: float = 0.0  #: m, height of the ground in the world frame
    friction: float = 0.8  #: Coulomb coefficient

    @classmethod
    def read(cls, t: Table, default: GroundConfig) -> GroundConfig:
        """The ground of table ``t``; what it leaves out comes from ``default``."""
        out = cls(
            enabled=t.boolean("enabled", default.enabled),
            z=t.number("z", default.z, hint=" m"),
            friction=t.number("friction", default.friction, lo=0.0),
        )
        t.done()
        return out


@dataclass(frozen=True)
class InnerLoopConfig:
    """PX4-like attitude and rate controller (gains in 1/s, torques scaled by inertia)."""

    attitude_p: Vec3 = (9.0, 9.0, 4.0)  #: 1/s, rate setpoint per rad of error
    rate_p: Vec3 = (24.0, 24.0, 12.0)  #: 1/s
    rate_i: Vec3 = (5.0, 5.0, 2.0)  #: 1/s^2
    rate_d: Vec3 = (0.0, 0.0, 0.0)  #: dimensionless; on the measured rate
    max_rate: Vec3 = (3.84, 3.84, 3.49)  #: rad/s (220, 220, 200 deg/s)
    rate_integrator_limit: Vec3 = (0.3, 0.3, 0.3)  #: integral term bound, fraction of max_torque

    @classmethod
    def read(cls, t: Table, default: InnerLoopConfig) -> InnerLoopConfig:
        """The inner loop of table ``t``; what it leaves out comes from ``default``."""
        d = default
        out = cls(
            attitude_p=_vec3(t, "attitude_p", d.attitude_p, positive=True),
            rate_p=_vec3(t, "rate_p", d.rate_p, positive=True),
            rate_i=_vec3(t, "rate_i", d.rate_i, lo=0.0),
            rate_d=_vec3(t, "rate_d", d.rate_d, lo=0.0),
            max_rate=_vec3(t, "max_rate", d.max_rate, positive=True),
            rate_integrator_limit=_vec3(
                t, "rate_integrator_limit", d.rate_integrator_limit, lo=0.0
            ),
        )
        t.done()
        return out


@dataclass(frozen=True)
class MotorConfig:
    """Motor and propeller response, a first-order lag on thrust and torques."""

    time_constant: float = 0.035  #: s

    @classmethod
    def read(cls, t: Table, default: MotorConfig) -> MotorConfig:
        """The motors of table ``t``; what it leaves out comes from ``default``."""
        out = cls(time_constant=t.positive("time_constant", default.time_constant, hint=" s"))
        t.done()
        return out


def _default_vehicles() -> tuple[VehicleConfig, VehicleConfig]:
    return (VehicleConfig(), VehicleConfig())


def _default_cables() -> tuple[CableConfig, CableConfig]:
    return (CableConfig(length=1.68), CableConfig(length=1.71))


def _pair(t: Table, name: str, default: tuple[C, C], read: Callable[[Table, C], C]) -> tuple[C, C]:
    # Each entry starts from the default of its own slot (cable 2 is 1.71 m, not 1.68 m).
    entries = t.tables(name, [{}, {}])
    if len(entries) != 2:
        raise t.error(name, f"must be a list of 2 tables, got {len(entries)}")
    return read(entries[0], default[0]), read(entries[1], default[1])


def _read_world(t: Table) -> dict[str, Any]:
    """The fields of a :class:`WorldConfig` read from ``t`` (defaults for what it leaves out)."""
    fields_ = {
        "dt": t.positive(
            "dt", WorldConfig.dt, lo=0.0, hi=0.01, hint=" s (the inner loop needs <= 10 ms)"
        ),
        "g": t.positive("g", WorldConfig.g, hint=" m/s^2"),
        "vehicles": _pair(t, "vehicles", _default_vehicles(), VehicleConfig.read),
        "cargo": CargoConfig.read(t.table("cargo"), CargoConfig()),
        "cables": _pair(t, "cables", _default_cables(), CableConfig.read),
        "drag": DragConfig.read(t.table("drag"), DragConfig()),
        "wind": WindConfig.read(t.table("wind"), WindConfig()),
        "ground": GroundConfig.read(t.table("ground"), GroundConfig()),
        "inner_loop": InnerLoopConfig.read(t.table("inner_loop"), InnerLoopConfig()),
        "motors": MotorConfig.read(t.table("motors"), MotorConfig()),
    }
    t.done()
    return fields_


@dataclass(frozen=True)
class WorldConfig:
    """Everything the world needs. Build from a TOML-like dict with :meth:`from_dict`.

    The dict layout mirrors the fields; vehicles and cables are lists of two
    (partial) tables::

        {"dt": 0.001, "g": 9.8,
         "vehicles": [{"mass": 1.675}, {"mass": 1.675}],
         "cargo": {"mass": 0.43},
         "cables": [{"length": 1.68}, {"length": 1.71}],
         "drag": {...}, "wind": {"mean": [2, 0, 0]}, "ground": {"z": 0.0},
         "inner_loop": {...}, "motors": {"time_constant": 0.035}}
    """

    dt: float = 0.001  #: s, physics step
    g: float = 9.8  #: m/s^2 (the paper's value)
    vehicles: tuple[VehicleConfig, VehicleConfig] = field(default_factory=_default_vehicles)
    cargo: CargoConfig = field(default_factory=CargoConfig)
    cables: tuple[CableConfig, CableConfig] = field(default_factory=_default_cables)
    drag: DragConfig = field(default_factory=DragConfig)
    wind: WindConfig = field(default_factory=WindConfig)
    ground: GroundConfig = field(default_factory=GroundConfig)
    inner_loop: InnerLoopConfig = field(default_factory=InnerLoopConfig)
    motors: MotorConfig = field(default_factory=MotorConfig)

    def __post_init__(self) -> None:
        self.validate("world")

    def validate(self, key: str = "world") -> None:
        """Check types and ranges; raise :class:`WorldConfigError` naming the dotted key."""
        _read_world(Table(self.to_dict(), key, error=WorldConfigError))

    @classmethod
    def from_dict(
        cls,
        d: Mapping[str, Any] | None = None,
        *,
        key: str = "world",
        source: str | None = None,
    ) -> WorldConfig:
        """Build a config from a partial, TOML-shaped mapping; defaults fill the rest.

        Parameters
        ----------
        d
            Nested tables as in TOML (see the class docstring). Missing keys
            take their defaults; ``vehicles`` and ``cables`` are lists of two
            partial tables.
        key
            Prefix of the dotted keys in error messages.
        source
            Where ``d`` came from (a file), for error messages.

        Raises
        ------
        WorldConfigError
            For an unknown key, a value of the wrong type or out of range; the
            message names the dotted key, e.g. ``world.cargo.mass``.
        """
        return cls(**_read_world(Table(d, key, source, error=WorldConfigError)))

    def to_dict(self) -> dict[str, Any]:
        """The config as plain TOML-compatible data (lists for tuples)."""
        plain = _to_plain(self)
        assert isinstance(plain, dict)
        return plain


def _to_plain(value: object) -> object:
    if is_dataclass(value) and not isinstance(value, type):
        return {f.name: _to_plain(getattr(value, f.name)) for f in fields(value)}
    if isinstance(value, tuple):
        return [_to_plain(v) for v in value]
    return value
