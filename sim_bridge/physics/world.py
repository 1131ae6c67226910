"""The physics world: two quadrotors, two tension-only cables, a point-mass cargo, ground, air.

Model
-----
* Quadrotors are rigid bodies (mass, diagonal inertia) with thrust along body
  +z and body torques from a PX4-like inner loop (:mod:`.vehicle`) through a
  first-order motor lag. The cargo is a point mass.
* Cables are inextensible and tension-only: unilateral distance constraints
  ``|xi_i - xi_o| <= l_i``. Each integrator stage solves for the tensions
  (an LCP with the ground contacts, :mod:`.constraints`, :mod:`.lcp`), so a
  cable goes slack exactly when its tension would turn negative. Every
  constraint at its limit is a candidate, and the LCP asks for zero gap rate
  at the end of the step (``g'' + g'(t0) / dt >= 0``): a gap opening more
  slowly than the forces would close it within the step is closed by the
  tension, not left for a one-step slack and an impact (which chattered: the
  impact's reaction opened the other cable's gap, and so on, each step).
  After each step positions and velocities are projected back onto the
  constraints (mass-weighted): stretched ones, and tensioned ones from either
  side (no drift of a taut cable's length); a cable snapping taut from slack
  is a plastic impact.
* The ground is a unilateral contact for every body with Coulomb friction
  applied as a bounded impulse; a landed vehicle sits level on its gear.
* Drag (:mod:`.config` cites the numbers): rotor drag linear in body-frame
  air-relative velocity and parasitic drag quadratic in it for the vehicles,
  quadratic for the cargo; the air moves with :class:`.wind.WindModel`.

Integration: translational motion with the explicit midpoint rule (second
order) with thrust, drag and wind held over the step; rotation semi-implicit
Euler with an exact quaternion exponential; motors with the exact
discretisation of the lag. Per step: inner loop, motors, rotation, two
constrained stages, projections, friction.

Everything is scalar floats and :mod:`math` (numpy only at the API edges):
at ``dt = 1 ms`` one step costs tens of microseconds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from groundstation.core.frames import rotation_to_quat
from sim_bridge.physics.config import WorldConfig
from sim_bridge.physics.constraints import (
    CABLE,
    GROUND,
    Row,
    accelerations,
    apply_impulses,
    constraint_rates,
    inverse_mass_matrix,
)
from sim_bridge.physics.errors import WorldDivergedError, WorldStateError
from sim_bridge.physics.lcp import solve_lcp
from sim_bridge.physics.swing import swing_angle_and_rate
from sim_bridge.physics.vehicle import InnerLoop, command_from_thrust, thrust_from_command
from sim_bridge.physics.wind import WindModel

__all__ = ["CargoState", "VehicleState", "World"]

Vec = NDArray[np.float64]

# Constraint ids: 0, 1 the cables of vehicles 0, 1; 2, 3 the ground under them; 4 under the cargo.
_POS_TOL = 1e-6  # m: a constraint this close to its limit is "in contact" (an LCP candidate)
_PROJ_TOL = 1e-9  # m: violations below this are left to the next step (RK2 drift ~1e-10)
_VEL_PROJ_TOL = 1e-9  # m/s: velocity projection threshold


@dataclass(frozen=True)
class VehicleState:
    """Snapshot of one quadrotor (world ENU, body FLU, SI units)."""

    position: Vec  #: m
    velocity: Vec  #: m/s
    acceleration: Vec  #: m/s^2, over the last step
    attitude: Vec  #: quaternion (w, x, y, z) body to world
    body_rates: Vec  #: rad/s, body FLU
    thrust: float  #: N, collective thrust the motors produce now
    on_ground: bool  #: resting on its landing gear


@dataclass(frozen=True)
class CargoState:
    """Snapshot of the cargo (world ENU, SI units)."""

    position: Vec  #: m
    velocity: Vec  #: m/s
    acceleration: Vec  #: m/s^2, over the last step
    on_ground: bool  #: resting on the ground


def _vec3(value: ArrayLike, what: str) -> tuple[float, float, float]:
    try:
        a = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise WorldStateError(f"{what}: not a numeric 3-vector ({exc})") from None
    if a.shape != (3,):
        raise WorldStateError(f"{what}: expected 3 numbers, got shape {np.shape(value)}")
    if not np.all(np.isfinite(a)):
        raise WorldStateError(f"{what}: must be finite, got {a.tolist()}")
    return float(a[0]), float(a[1]), float(a[2])


def _quat(value: ArrayLike, what: str) -> tuple[float, float, float, float]:
    try:
        a = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise WorldStateError(f"{what}: not a numeric quaternion ({exc})") from None
    if a.shape != (4,) or not np.all(np.isfinite(a)):
        raise WorldStateError(f"{what}: expected 4 finite numbers (w, x, y, z), got {value!r}")
    n = float(np.linalg.norm(a))
    if n < 1e-6:
        raise WorldStateError(f"{what}: quaternion has zero norm")
    return float(a[0] / n), float(a[1] / n), float(a[2] / n), float(a[3] / n)


def _yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    return math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)


def _level(q: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    w, x, y, z = q
    return _yaw_quat(math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


class World:
    """Two quadrotors carrying a cargo on two cables (see the package docstring).

    Parameters
    ----------
    config
        Every physical parameter; ``WorldConfig()`` gives the paper's vehicles.
    seed
        Seed of the wind gusts.
    """

    def __init__(self, config: WorldConfig | None = None, seed: int = 0) -> None:
        cfg = WorldConfig() if config is None else config
        self.config = cfg
        self.seed = seed
        self._dt = cfg.dt
        self._g = cfg.g
        vs = cfg.vehicles
        self._mass = (vs[0].mass, vs[1].mass, cfg.cargo.mass)
        self._im = (1.0 / vs[0].mass, 1.0 / vs[1].mass, 1.0 / cfg.cargo.mass)
        self._len = (cfg.cables[0].length, cfg.cables[1].length)
        self._inertia = (vs[0].inertia, vs[1].inertia)
        self._motor_alpha = 1.0 - math.exp(-cfg.dt / cfg.motors.time_constant)
        gz = cfg.ground.z
        self._ground_on = cfg.ground.enabled
        self._zrest = (
            gz + vs[0].gear_height,
            gz + vs[1].gear_height,
            gz + cfg.cargo.contact_height,
        )
        self._mu = cfg.ground.friction
        d = cfg.drag
        self._drag_on = d.enabled
        self._rotor_drag = d.rotor_drag
        self._half_rho_cda = tuple(0.5 * d.air_density * c for c in d.vehicle_cd_area)
        self._half_rho_cda_cargo = 0.5 * d.air_density * d.cargo_cd_area
        self._weight = (vs[0].mass * cfg.g, vs[1].mass * cfg.g)
        self._loops = (InnerLoop(cfg.inner_loop, vs[0]), InnerLoop(cfg.inner_loop, vs[1]))
        self._wind = WindModel(cfg.wind, cfg.dt, seed)
        self.t = 0.0
        self._warm: dict[tuple[int, ...], int] = {}
        self.reset(((-0.68, 0.0, 2.0), (0.68, 0.0, 2.0)))

    # ------------------------------------------------------------------ set-up

    def reset(
        self,
        positions: Sequence[ArrayLike],
        *,
        on_ground: bool = False,
        yaw: Sequence[float] = (0.0, 0.0),
    ) -> None:
        """Put the vehicles at ``positions``: hovering in equilibrium, or landed.

        Hovering: zero velocity, the cargo hanging at rest at the lowest point
        the cables allow, each vehicle tilted just enough that its thrust
        balances its weight and its cable's pull, motors and command at that
        thrust, so the world stays put until commanded otherwise. If that
        point is below the ground, the cargo rests on the ground under it with
        slack cables and the vehicles hover level carrying only themselves. With
        ``on_ground`` the vehicles rest on their gear at ``positions``' x, y
        (z is ignored), level, motors off, and the cargo rests on the ground
        half-way between them with slack cables.

        Raises
        ------
        WorldStateError
            Malformed positions, vehicles too far apart for the cables, or a
            hover that needs more than ``max_thrust``.
        """
        if len(positions) != 2 or len(yaw) != 2:
            raise WorldStateError("reset: need two positions and two yaw angles")
        p = [_vec3(positions[i], f"reset: positions[{i}]") for i in range(2)]
        yaws = [float(y) for y in yaw]
        if not all(math.isfinite(y) for y in yaws):
            raise WorldStateError(f"reset: yaw must be finite, got {list(yaw)}")
        self.t = 0.0
        self._steps = 0
        self._warm = {}
        for loop in self._loops:
            loop.reset()
        self._ext: list[tuple[float, float, float] | None] = [None, None]
        self._rates = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
        self._torque = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
        self._acc = [0.0] * 9
        self._tension = [0.0, 0.0]
        self._normal = [0.0, 0.0, 0.0]
        if on_ground:
            self._reset_on_ground(p, yaws)
        else:
            self._reset_hovering(p, yaws)

    def _reset_on_ground(self, p: list[tuple[float, float, float]], yaws: list[float]) -> None:
        if not self._ground_on:
            raise WorldStateError("reset(on_ground=True): the ground is disabled in this world")
        zr = self._zrest
        xo, yo = 0.5 * (p[0][0] + p[1][0]), 0.5 * (p[0][1] + p[1][1])
        self._p = [p[0][0], p[0][1], zr[0], p[1][0], p[1][1], zr[1], xo, yo, zr[2]]
        for i in range(2):
            r = math.dist(self._p[3 * i : 3 * i + 3], self._p[6:9])
            if r > self._len[i]:
                raise WorldStateError(
                    f"reset: vehicle {i} on the ground is {r:.3f} m from the cargo half-way"
                    f" between them, more than its cable ({self._len[i]} m)"
                )
        self._v = [0.0] * 9
        self._q = [_yaw_quat(yaws[0]), _yaw_quat(yaws[1])]
        self._cmd_q = list(self._q)
        self._cmd_s = [0.0, 0.0]
        self._thrust = [0.0, 0.0]
        self._on_ground = [True, True, True]
        self._normal = [self._weight[0], self._weight[1], self._mass[2] * self._g]

    def _reset_hovering(self, p: list[tuple[float, float, float]], yaws: list[float]) -> None:
        if self._ground_on:
            for i in range(2):
                if p[i][2] < self._zrest[i] - _POS_TOL:
                    raise WorldStateError(
                        f"reset: vehicle {i} at z = {p[i][2]:.3f} m is below its resting height"
                        f" on the ground ({self._zrest[i]:.3f} m)"
                    )
        xo = self.rest_cargo_position(p[0], p[1])
        cargo_down = self._ground_on and xo[2] < self._zrest[2]
        if cargo_down:
            # It would hang below the ground: it rests there instead, the cables slack.
            xo = (xo[0], xo[1], self._zrest[2])
        self._p = [*p[0], *p[1], *xo]
        self._v = [0.0] * 9
        tensions = self._static_tensions()
        self._tension = list(tensions)
        self._q = []
        self._cmd_q = []
        self._cmd_s = []
        self._thrust = []
        for i in range(2):
            vc = self.config.vehicles[i]
            r = [self._p[3 * i + k] - self._p[6 + k] for k in range(3)]
            dist = math.sqrt(sum(x * x for x in r))
            f = [tensions[i] * r[k] / dist for k in range(3)]
            f[2] += self._weight[i]
            fn = math.sqrt(sum(x * x for x in f))
            if fn > vc.max_thrust:
                raise WorldStateError(
                    f"reset: vehicle {i} needs {fn:.2f} N to hover, more than max_thrust"
                    f" ({vc.max_thrust} N)"
                )
            q = self._attitude_for(f, yaws[i])
            s = command_from_thrust(fn, vc.max_thrust, vc.thrust_curve)
            self._q.append(q)
            self._cmd_q.append(q)
            self._cmd_s.append(s)
            self._thrust.append(thrust_from_command(s, vc.max_thrust, vc.thrust_curve))
        self._on_ground = [False, False, cargo_down]
        if cargo_down:
            self._normal = [0.0, 0.0, self._mass[2] * self._g]

    @staticmethod
    def _attitude_for(f: Sequence[float], yaw: float) -> tuple[float, float, float, float]:
        b3 = np.asarray(f, dtype=float) / np.linalg.norm(f)
        xc = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        b2 = np.cross(b3, xc)
        b2 /= np.linalg.norm(b2)
        b1 = np.cross(b2, b3)
        q = rotation_to_quat(np.column_stack([b1, b2, b3]))
        return float(q[0]), float(q[1]), float(q[2]), float(q[3])

    def rest_cargo_position(self, xi1: ArrayLike, xi2: ArrayLike) -> tuple[float, float, float]:
        """Lowest point the cables allow below vehicles at ``xi1``, ``xi2``: the cargo's rest.

        Raises
        ------
        WorldStateError
            If the vehicles are farther apart than the two cables reach.
        """
        a = np.asarray(_vec3(xi1, "xi1"))
        b = np.asarray(_vec3(xi2, "xi2"))
        l1, l2 = self._len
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

    def _static_tensions(self) -> tuple[float, float]:
        # Cargo at rest: T1 n1 + T2 n2 = mo g e3 (least squares over the taut cables).
        p = self._p
        ns = []
        for i in range(2):
            r = [p[3 * i + k] - p[6 + k] for k in range(3)]
            dist = math.sqrt(sum(x * x for x in r))
            ns.append((np.asarray(r) / dist, dist >= self._len[i] - _POS_TOL))
        w = np.array([0.0, 0.0, self._mass[2] * self._g])
        taut = [i for i in range(2) if ns[i][1]]
        out = [0.0, 0.0]
        if taut:
            N = np.column_stack([ns[i][0] for i in taut])
            sol, *_ = np.linalg.lstsq(N, w, rcond=None)
            for i, v in zip(taut, sol, strict=True):
                out[i] = max(float(v), 0.0)
        return out[0], out[1]

    def set_state(
        self,
        positions: Sequence[ArrayLike],
        velocities: Sequence[ArrayLike],
        cargo_position: ArrayLike,
        cargo_velocity: ArrayLike = (0.0, 0.0, 0.0),
        *,
        attitudes: Sequence[ArrayLike] | None = None,
        body_rates: Sequence[ArrayLike] | None = None,
    ) -> None:
        """Set the full kinematic state (tests and scenario set-up); commands are kept.

        Raises
        ------
        WorldStateError
            Malformed vectors, or a cable stretched beyond its length (by > 1 mm).
        """
        if len(positions) != 2 or len(velocities) != 2:
            raise WorldStateError("set_state: need two positions and two velocities")
        p = [c for i in range(2) for c in _vec3(positions[i], f"set_state: positions[{i}]")]
        v = [c for i in range(2) for c in _vec3(velocities[i], f"set_state: velocities[{i}]")]
        p += list(_vec3(cargo_position, "set_state: cargo_position"))
        v += list(_vec3(cargo_velocity, "set_state: cargo_velocity"))
        for i in range(2):
            r = math.dist(p[3 * i : 3 * i + 3], p[6:9])
            if r > self._len[i] + 1e-3:
                raise WorldStateError(
                    f"set_state: cable {i} would be {r:.4f} m long, its length is {self._len[i]} m"
                )
        self._p, self._v = p, v
        if attitudes is not None:
            self._q = [_quat(attitudes[i], f"set_state: attitudes[{i}]") for i in range(2)]
        if body_rates is not None:
            self._rates = [
                list(_vec3(body_rates[i], f"set_state: body_rates[{i}]")) for i in range(2)
            ]
        self._warm = {}
        self._on_ground = [False, False, False]
        # Nothing has acted yet: forces and accelerations refer to the next step.
        self._tension = [0.0, 0.0]
        self._normal = [0.0, 0.0, 0.0]
        self._acc = [0.0] * 9
        self._project()

    # ------------------------------------------------------------------ inputs

    def set_command(self, i: int, attitude: ArrayLike, thrust: float) -> None:
        """Attitude setpoint (ENU/FLU quaternion) and normalised thrust 0..1 for vehicle ``i``.

        Held until changed. Thrust outside 0..1 is clamped, as PX4 does.

        Raises
        ------
        WorldStateError
            Bad index, a malformed quaternion or a non-finite thrust.
        """
        self._check_index(i)
        q = _quat(attitude, f"set_command({i}): attitude")
        try:
            s = float(thrust)
        except (TypeError, ValueError):
            raise WorldStateError(
                f"set_command({i}): thrust must be a number, got {thrust!r}"
            ) from None
        if not math.isfinite(s):
            raise WorldStateError(f"set_command({i}): thrust must be finite, got {thrust!r}")
        self._cmd_q[i] = q
        self._cmd_s[i] = 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)

    def set_external_force(self, i: int, force: ArrayLike | None) -> None:
        """Apply ``force`` (world, N) at vehicle ``i`` instead of its motors; ``None`` undoes it.

        Gravity, drag and cables still act; the attitude is frozen meanwhile.
        """
        self._check_index(i)
        if force is None:
            self._ext[i] = None
            self._loops[i].reset()
        else:
            self._ext[i] = _vec3(force, f"set_external_force({i})")

    def set_inner_loop_gain(self, i: int, name: str, axis: int, value: float) -> None:
        """Change one gain of vehicle ``i``'s inner loop from the next step on.

        ``name`` is an :class:`InnerLoopConfig` gain (``attitude_p``, ``rate_p``,
        ``rate_i``, ``rate_d``), ``axis`` 0 roll, 1 pitch, 2 yaw (body FLU). The
        integral is kept (PX4 changes gains in flight the same way); ``reset``
        keeps the new gains; ``config`` still holds the initial ones.

        Raises
        ------
        WorldStateError
            Bad index, name or axis; a value that is not finite, or not > 0 for
            ``attitude_p`` / ``rate_p``, or < 0 for ``rate_i`` / ``rate_d``.
        """
        self._check_index(i)
        where = f"set_inner_loop_gain({i}, {name!r}, {axis!r})"
        if name not in InnerLoop.GAINS:
            raise WorldStateError(f"{where}: gain must be one of {sorted(InnerLoop.GAINS)}")
        if axis not in (0, 1, 2) or isinstance(axis, bool):
            raise WorldStateError(f"{where}: axis must be 0, 1 or 2")
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise WorldStateError(f"{where}: value must be a number, got {value!r}") from None
        if not math.isfinite(v):
            raise WorldStateError(f"{where}: value must be finite, got {value!r}")
        if name in ("attitude_p", "rate_p") and not v > 0.0:
            raise WorldStateError(f"{where}: value must be > 0, got {v!r}")
        if v < 0.0:
            raise WorldStateError(f"{where}: value must be >= 0, got {v!r}")
        self._loops[i].set_gain(name, axis, v)

    def inner_loop_gain(self, i: int, name: str, axis: int) -> float:
        """The gain :meth:`set_inner_loop_gain` sets (same arguments, same errors)."""
        self._check_index(i)
        if name not in InnerLoop.GAINS or axis not in (0, 1, 2):
            raise WorldStateError(f"inner_loop_gain({i}, {name!r}, {axis!r}): no such gain")
        return self._loops[i].gain(name, axis)

    @staticmethod
    def _check_index(i: int) -> None:
        if i not in (0, 1):
            raise WorldStateError(f"vehicle index must be 0 or 1, got {i!r}")

    # ------------------------------------------------------------------ outputs

    @property
    def dt(self) -> float:
        """Physics step (s)."""
        return self._dt

    @property
    def vehicles(self) -> tuple[VehicleState, VehicleState]:
        """Snapshots of both vehicles."""
        out = []
        for i in range(2):
            ext = self._ext[i]
            thrust = math.sqrt(sum(x * x for x in ext)) if ext is not None else self._thrust[i]
            out.append(
                VehicleState(
                    position=np.array(self._p[3 * i : 3 * i + 3]),
                    velocity=np.array(self._v[3 * i : 3 * i + 3]),
                    acceleration=np.array(self._acc[3 * i : 3 * i + 3]),
                    attitude=np.array(self._q[i]),
                    body_rates=np.array(self._rates[i]),
                    thrust=thrust,
                    on_ground=self._on_ground[i],
                )
            )
        return out[0], out[1]

    @property
    def cargo(self) -> CargoState:
        """Snapshot of the cargo."""
        return CargoState(
            position=np.array(self._p[6:9]),
            velocity=np.array(self._v[6:9]),
            acceleration=np.array(self._acc[6:9]),
            on_ground=self._on_ground[2],
        )

    @property
    def cable_tensions(self) -> tuple[float, float]:
        """Cable tensions (N, >= 0) over the last step, including any impact impulse / dt."""
        return self._tension[0], self._tension[1]

    @property
    def cable_slack(self) -> tuple[bool, bool]:
        """True for a cable carrying no tension."""
        return self._tension[0] <= 0.0, self._tension[1] <= 0.0

    @property
    def ground_forces(self) -> tuple[float, float, float]:
        """Normal forces (N) of the ground on vehicle 0, vehicle 1 and the cargo."""
        return self._normal[0], self._normal[1], self._normal[2]

    @property
    def wind(self) -> Vec:
        """Current wind vector (ENU, m/s)."""
        return np.array(self._wind.value)

    def swing_angle(self) -> tuple[float, float]:
        """``(theta_s, theta_s_rate)`` (rad, rad/s) from the Cartesian state.

        Raises
        ------
        SwingAngleUndefinedError
            With one vehicle straight above the other (the rest plane is undefined).
        """
        p, v = self._p, self._v
        return swing_angle_and_rate(p[0:3], p[3:6], p[6:9], v[0:3], v[3:6], v[6:9])

    # ------------------------------------------------------------------ dynamics

    def advance(self, duration: float) -> int:
        """Take as many steps as fit in ``duration`` seconds; returns the step count."""
        if not (duration >= 0.0 and math.isfinite(duration)):
            raise WorldStateError(f"advance: duration must be finite and >= 0, got {duration!r}")
        # The small slack keeps 0.01 / 0.001 = 9.999... from losing a step.
        n = int(math.floor(duration / self._dt + 1e-6))
        for _ in range(n):
            self.step()
        return n

    def step(self) -> None:
        """Advance the world by one ``dt``."""
        dt = self._dt
        g = self._g
        p, v = self._p, self._v
        wx, wy, wz = self._wind.step()
        forces = [0.0] * 9
        for i in range(2):
            k = 3 * i
            fx, fy, fz = self._vehicle_forces(i, dt, wx, wy, wz)
            forces[k] = fx
            forces[k + 1] = fy
            forces[k + 2] = fz - self._mass[i] * g
        # Cargo: gravity and quadratic drag.
        fz_o = -self._mass[2] * g
        if self._drag_on:
            ax, ay, az = v[6] - wx, v[7] - wy, v[8] - wz
            c = -self._half_rho_cda_cargo * math.sqrt(ax * ax + ay * ay + az * az)
            forces[6] = c * ax
            forces[7] = c * ay
            fz_o += c * az
        forces[8] = fz_o

        # Both stages aim at zero gap rate at the end of the step for the active
        # constraints (bias = gap rate at the start / dt): the midpoint rule then
        # gives g'(t0 + dt) = g'(t0) + dt g''(t0 + dt/2) = O(dt^3).
        ids, bias = self._contacts(p, v)
        h = 0.5 * dt
        a1, _ = accelerations(p, v, forces, ids, self._im, self._warm, bias)
        pm = [a + h * b for a, b in zip(p, v, strict=True)]
        vm = [a + h * b for a, b in zip(v, a1, strict=True)]
        a2, lam = accelerations(pm, vm, forces, ids, self._im, self._warm, bias)
        self._p = [a + dt * b for a, b in zip(p, vm, strict=True)]
        self._v = [a + dt * b for a, b in zip(v, a2, strict=True)]

        if ids == (0, 1):
            active = (lam[0] > 0.0) | (lam[1] > 0.0) << 1
        else:
            active = 0
            for cid, la in zip(ids, lam, strict=True):
                if la > 0.0:
                    active |= 1 << cid
        impulses = self._project(active)
        if ids == (0, 1) and not impulses:  # the flying case
            self._tension = lam
            if self._normal != [0.0, 0.0, 0.0]:
                self._normal = [0.0, 0.0, 0.0]
        else:
            force_of = dict(zip(ids, lam, strict=True))
            for cid, imp in impulses.items():
                force_of[cid] = force_of.get(cid, 0.0) + imp / dt
            self._tension = [force_of.get(0, 0.0), force_of.get(1, 0.0)]
            self._normal = [force_of.get(2, 0.0), force_of.get(3, 0.0), force_of.get(4, 0.0)]
            if self._ground_on:
                self._apply_friction(dt)
        normal = self._normal
        self._on_ground = [normal[0] > 0.0, normal[1] > 0.0, normal[2] > 0.0]
        nv = self._v
        inv_dt = 1.0 / dt
        self._acc = [(a - b) * inv_dt for a, b in zip(nv, v, strict=True)]
        self._steps += 1
        self.t = self._steps * dt  # no drift from summing dt
        if not math.isfinite(sum(self._p) + sum(nv)):
            raise WorldDivergedError(f"world state is not finite at t = {self.t:.3f} s")

    def _vehicle_forces(
        self, i: int, dt: float, wx: float, wy: float, wz: float
    ) -> tuple[float, float, float]:
        """Advance vehicle ``i``'s inner loop, motors and attitude; return thrust + drag (N)."""
        v = self._v
        k = 3 * i
        ext = self._ext[i]
        q = self._q[i]
        if ext is not None:
            fx, fy, fz = ext
            thrust = 0.0
            zx = 2.0 * (q[1] * q[3] + q[0] * q[2])
            zy = 2.0 * (q[2] * q[3] - q[0] * q[1])
            zz = 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2])
        else:
            vc = self.config.vehicles[i]
            landed = self._on_ground[i]
            rates = self._rates[i]
            tau_cmd = self._loops[i].torque(
                q, (rates[0], rates[1], rates[2]), self._cmd_q[i], dt, integrate=not landed
            )
            a = self._motor_alpha
            t_cmd = thrust_from_command(self._cmd_s[i], vc.max_thrust, vc.thrust_curve)
            thrust = self._thrust[i] + a * (t_cmd - self._thrust[i])
            self._thrust[i] = thrust
            tau = self._torque[i]
            tau[0] += a * (tau_cmd[0] - tau[0])
            tau[1] += a * (tau_cmd[1] - tau[1])
            tau[2] += a * (tau_cmd[2] - tau[2])
            zx0 = 2.0 * (q[1] * q[3] + q[0] * q[2])
            zy0 = 2.0 * (q[2] * q[3] - q[0] * q[1])
            zz0 = 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2])
            if landed:
                # The gear holds it level and still; PX4 freezes the integrators.
                q = _level(q)
                rates[0] = rates[1] = rates[2] = 0.0
                self._loops[i].reset()
            else:
                ix, iy, iz = self._inertia[i]
                wbx, wby, wbz = rates
                # Mixer limits: with rotor thrusts in [0, T_max / 4] the torque available
                # falls to zero at zero and at full collective thrust (no air mode).
                tmax = vc.max_thrust
                authority = 2.0 * min(thrust, tmax - thrust) / tmax
                mt = vc.max_torque
                tx = _clamp(tau[0], mt[0] * authority)
                ty = _clamp(tau[1], mt[1] * authority)
                tz = _clamp(tau[2], mt[2] * authority)
                # Euler's equations, semi-implicit: new rates then rotate with them.
                wbx += dt * (tx - (iz - iy) * wby * wbz) / ix
                wby += dt * (ty - (ix - iz) * wbz * wbx) / iy
                wbz += dt * (tz - (iy - ix) * wbx * wby) / iz
                rates[0], rates[1], rates[2] = wbx, wby, wbz
                q = _rotate(q, wbx, wby, wbz, dt)
            self._q[i] = q
            zx = 2.0 * (q[1] * q[3] + q[0] * q[2])
            zy = 2.0 * (q[2] * q[3] - q[0] * q[1])
            zz = 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2])
            # Thrust direction averaged over the step (second order in the attitude motion).
            fx = 0.5 * thrust * (zx + zx0)
            fy = 0.5 * thrust * (zy + zy0)
            fz = 0.5 * thrust * (zz + zz0)
        if self._drag_on:
            ax, ay, az = v[k] - wx, v[k + 1] - wy, v[k + 2] - wz
            # Rotor drag acts in the rotor plane, grows with rotor speed ~ sqrt(thrust).
            if thrust > 0.0:
                q0, q1, q2, q3 = q
                xx = 1.0 - 2.0 * (q2 * q2 + q3 * q3)
                xy = 2.0 * (q1 * q2 + q0 * q3)
                xz = 2.0 * (q1 * q3 - q0 * q2)
                yx = 2.0 * (q1 * q2 - q0 * q3)
                yy = 1.0 - 2.0 * (q1 * q1 + q3 * q3)
                yz = 2.0 * (q2 * q3 + q0 * q1)
                bx = xx * ax + xy * ay + xz * az
                by = yx * ax + yy * ay + yz * az
                bz = zx * ax + zy * ay + zz * az
                s = math.sqrt(thrust / self._weight[i])
                kr = self._rotor_drag
                bx *= -kr[0] * s
                by *= -kr[1] * s
                bz *= -kr[2] * s
                fx += xx * bx + yx * by + zx * bz
                fy += xy * bx + yy * by + zy * bz
                fz += xz * bx + yz * by + zz * bz
            sp = math.sqrt(ax * ax + ay * ay + az * az)
            c = self._half_rho_cda
            fx -= c[0] * sp * ax
            fy -= c[1] * sp * ay
            fz -= c[2] * sp * az
        return fx, fy, fz

    # -------------------------------------------------------------- constraints

    def _contacts(self, p: list[float], v: list[float]) -> tuple[tuple[int, ...], list[float]]:
        """Constraints at their limit (candidates for the LCP) and their gap rates / dt.

        Every constraint at its limit is a candidate whatever its velocity: the
        LCP, biased by the gap rate over the step, decides whether it separates
        (see :meth:`step`). A velocity threshold here would let a cable whose
        gap opens at a few um/s drop out for one step and snap back taut.
        """
        ids = []
        bias = []
        inv_dt = 1.0 / self._dt
        for i in range(2):
            k = 3 * i
            rx, ry, rz = p[k] - p[6], p[k + 1] - p[7], p[k + 2] - p[8]
            dist = math.sqrt(rx * rx + ry * ry + rz * rz)
            if dist >= self._len[i] - _POS_TOL:
                # Gap rate: the cable shortening (r . v_rel < 0) opens the gap.
                rate = (rx * (v[k] - v[6]) + ry * (v[k + 1] - v[7]) + rz * (v[k + 2] - v[8])) / dist
                ids.append(i)
                bias.append(-rate * inv_dt)
        if self._ground_on:
            for b in range(3):
                if p[3 * b + 2] <= self._zrest[b] + _POS_TOL:
                    ids.append(2 + b)
                    bias.append(v[3 * b + 2] * inv_dt)
        return tuple(ids), bias

    def _violations(self) -> tuple[list[int], list[float], list[Row]]:
        """Constraints at or beyond their limits: ids, gaps (m) and Jacobian rows."""
        p = self._p
        ids: list[int] = []
        gaps: list[float] = []
        rows: list[Row] = []
        for i in range(2):
            k = 3 * i
            rx, ry, rz = p[k] - p[6], p[k + 1] - p[7], p[k + 2] - p[8]
            dist = math.sqrt(rx * rx + ry * ry + rz * rz)
            gap = self._len[i] - dist
            if gap < _POS_TOL:
                ids.append(i)
                gaps.append(gap)
                rows.append((CABLE, i, rx / dist, ry / dist, rz / dist, dist))
        if self._ground_on:
            for b in range(3):
                gap = p[3 * b + 2] - self._zrest[b]
                if gap < _POS_TOL:
                    ids.append(2 + b)
                    gaps.append(gap)
                    rows.append((GROUND, b, 0.0, 0.0, 1.0, 0.0))
        return ids, gaps, rows

    def _project(self, active: int = 0) -> dict[int, float]:
        """Project positions, then velocities, onto the constraints at their limits.

        Positions move mass-weighted back onto violated constraints (no drift,
        no penetration) and onto the ``active`` ones (bit mask of constraint
        ids that carried force over the step) from either side: a cable under
        tension is exactly at its length, so a gap there is integration drift.
        Corrected only on the stretched side, that drift would ratchet a taut
        cable's gap up to ``_POS_TOL`` and drop it out of the candidates.
        Velocities that would violate a constraint are removed by impulses
        (plastic impacts). Returns the impulses (N s) by id.
        """
        ids, gaps, rows = self._violations()
        if not ids:
            return {}
        for _ in range(4):
            worst = -min(gaps)
            free = 0
            if active:
                for j, cid in enumerate(ids):
                    if active >> cid & 1:
                        free |= 1 << j
                        if gaps[j] > worst:
                            worst = gaps[j]
            if worst < _PROJ_TOL:
                break
            lam, _ = solve_lcp(inverse_mass_matrix(rows, self._im), gaps, free=free)
            apply_impulses(rows, lam, self._p, self._im)
            ids, gaps, rows = self._violations()
            if not ids:
                return {}
        c = constraint_rates(rows, self._v)
        # Integration leaves ~1e-12 m/s of constraint velocity: not worth an impulse.
        if min(c) >= -_VEL_PROJ_TOL:
            return {}
        lam, _ = solve_lcp(inverse_mass_matrix(rows, self._im), c)
        apply_impulses(rows, lam, self._v, self._im)
        return {cid: la for cid, la in zip(ids, lam, strict=True) if la > 0.0}

    def _apply_friction(self, dt: float) -> None:
        # Coulomb friction as a bounded impulse: stops sliding exactly when it can.
        v = self._v
        for b in range(3):
            n = self._normal[b]
            if n <= 0.0:
                continue
            k = 3 * b
            sx, sy = v[k], v[k + 1]
            speed = math.hypot(sx, sy)
            if speed == 0.0:
                continue
            dv = self._mu * n * dt * self._im[b]
            if dv >= speed:
                v[k] = v[k + 1] = 0.0
            else:
                f = 1.0 - dv / speed
                v[k] = sx * f
                v[k + 1] = sy * f


def _clamp(x: float, limit: float) -> float:
    if limit <= 0.0:
        return 0.0
    return limit if x > limit else (-limit if x < -limit else x)


def _rotate(
    q: tuple[float, float, float, float], wx: float, wy: float, wz: float, dt: float
) -> tuple[float, float, float, float]:
    """``q * exp(w dt / 2)`` for body rates ``w``, normalised."""
    qw, qx, qy, qz = q
    hx, hy, hz = 0.5 * dt * wx, 0.5 * dt * wy, 0.5 * dt * wz
    a = math.sqrt(hx * hx + hy * hy + hz * hz)
    if a < 1e-9:
        cw, s = 1.0, 1.0
    else:
        cw, s = math.cos(a), math.sin(a) / a
    dx, dy, dz = s * hx, s * hy, s * hz
    rw = qw * cw - qx * dx - qy * dy - qz * dz
    rx = qw * dx + qx * cw + qy * dz - qz * dy
    ry = qw * dy - qx * dz + qy * cw + qz * dx
    rz = qw * dz + qx * dy - qy * dx + qz * cw
    n = 1.0 / math.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
    return rw * n, rx * n, ry * n, rz * n
