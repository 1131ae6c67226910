"""The physics world: two quadrotors, two tension-only cables, a point-mass cargo, ground, air.

Model
-----
* Quadrotors are rigid bodies (mass, diagonal inertia) with thrust along body
  +z and body torques from a PX4-like inner loop through a first-order motor
  lag (:mod:`.quadrotor`, :mod:`.vehicle`). The cargo is a point mass.
* Cables are inextensible and tension-only: unilateral distance constraints
  ``|xi_i - xi_o| <= l_i``. Each integrator stage solves for the tensions
  (an LCP with the ground contacts, :mod:`.solver`), so a cable goes slack
  exactly when its tension would turn negative. Every constraint at its limit
  is a candidate, and the LCP asks for zero gap rate at the end of the step
  (``g'' + g'(t0) / dt >= 0``): a gap opening more slowly than the forces
  would close it within the step is closed by the tension, not left for a
  one-step slack and an impact (which chattered: the impact's reaction opened
  the other cable's gap, and so on, each step). After each step positions and
  velocities are projected back onto the constraints (mass-weighted):
  stretched ones, and tensioned ones from either side (no drift of a taut
  cable's length); a cable snapping taut from slack is a plastic impact.
* The ground is a unilateral contact for every body with Coulomb friction
  applied as a bounded impulse; a landed vehicle sits level on its gear.
* Drag (:mod:`.config` cites the numbers): rotor drag linear in body-frame
  air-relative velocity and parasitic drag quadratic in it for the vehicles,
  quadratic (plus an optional linear term) for the cargo; the air moves with
  :class:`.wind.WindModel`.

Integration: translational motion of the three bodies with the explicit
midpoint rule (second order) with thrust, drag and wind held over the step;
rotation semi-implicit Euler with an exact quaternion exponential; motors with
the exact discretisation of the lag. Per step: inner loops, motors, rotation
(:class:`.quadrotor.Quadrotor`), two constrained stages, projections, friction
(:class:`.solver.ConstraintSolver`). Initial states: :mod:`.equilibrium`.

Everything is scalar floats and :mod:`math` (numpy only at the API edges):
at ``dt = 1 ms`` one step costs tens of microseconds in Python. :meth:`World.advance`
takes its steps in :mod:`.kernel`, the same arithmetic compiled with numba (a
microsecond or two per step), when numba is installed and the world's configuration
is one the kernel knows (:func:`.compiled.supported`); :meth:`World.step` and
every other method are the Python objects, which hold the state between calls.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from sim_bridge.physics import equilibrium, kernel
from sim_bridge.physics.compiled import CompiledSteps, compiled_steps
from sim_bridge.physics.config import WorldConfig
from sim_bridge.physics.errors import WorldDivergedError, WorldStateError
from sim_bridge.physics.quadrotor import Quadrotor
from sim_bridge.physics.solver import ConstraintSolver
from sim_bridge.physics.state import CargoState, Vec, Vec3, VehicleState, unit_quat, vec3
from sim_bridge.physics.swing import swing_angle_and_rate
from sim_bridge.physics.vehicle import InnerLoop, check_gain
from sim_bridge.physics.wind import WindModel

__all__ = ["ENGINES", "CargoState", "VehicleState", "World", "engine_name"]

#: How :meth:`World.advance` steps: ``auto`` (compiled if it can), ``compiled``, ``python``.
ENGINES = ("auto", "compiled", "python")


def engine_name() -> str:
    """The engine :meth:`World.advance` uses by default here: ``compiled`` or ``python``."""
    return "compiled" if kernel.available() else "python"


_DEFAULT_START = ((-0.68, 0.0, 2.0), (0.68, 0.0, 2.0))


def _quadrotors(cfg: WorldConfig) -> tuple[Quadrotor, Quadrotor]:
    # Each vehicle hovers carrying its own weight and half the cargo's: the rotor speed its
    # rotor-drag coefficients are given at (config).
    share = 0.5 * cfg.cargo.mass * cfg.g
    v0, v1 = (
        Quadrotor(v, cfg.inner_loop, cfg.motors, cfg.drag, cfg.g, cfg.dt, v.mass * cfg.g + share)
        for v in cfg.vehicles
    )
    return v0, v1


class World:
    """Two quadrotors carrying a cargo on two cables (see the package docstring).

    Parameters
    ----------
    config
        Every physical parameter; ``WorldConfig()`` gives the paper's vehicles.
    seed
        Seed of the wind gusts.
    engine
        How :meth:`advance` steps (:data:`ENGINES`): ``auto`` compiled where numba is
        installed and the configuration allows it, else Python; ``compiled`` insists
        (:class:`WorldStateError` if it cannot); ``python`` never compiles. The results
        are the same (``tests/test_physics_compiled.py``).
    """

    def __init__(
        self, config: WorldConfig | None = None, seed: int = 0, *, engine: str = "auto"
    ) -> None:
        cfg = WorldConfig() if config is None else config
        if engine not in ENGINES:
            raise WorldStateError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
        self.config = cfg
        self.seed = seed
        self._engine = engine
        self._compiled: CompiledSteps | None | bool = None  # None: not decided yet
        self._dt = cfg.dt
        self._g = cfg.g
        vs = cfg.vehicles
        self._mass = (vs[0].mass, vs[1].mass, cfg.cargo.mass)
        self._len = (cfg.cables[0].length, cfg.cables[1].length)
        d = cfg.drag
        self._drag_on = d.enabled
        self._half_rho_cda_cargo = 0.5 * d.air_density * d.cargo_cd_area
        self._cargo_linear_drag = d.cargo_linear_drag
        self._quads = _quadrotors(cfg)
        self._solver = ConstraintSolver(
            self._len,
            equilibrium.rest_heights(cfg),
            cfg.ground.enabled,
            cfg.ground.friction,
            (1.0 / vs[0].mass, 1.0 / vs[1].mass, 1.0 / cfg.cargo.mass),
            cfg.dt,
        )
        self._wind = WindModel(cfg.wind, cfg.dt, seed)
        self.t = 0.0
        self.reset(_DEFAULT_START)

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
        p = [vec3(positions[i], f"reset: positions[{i}]") for i in range(2)]
        yaws = [float(y) for y in yaw]
        if not all(math.isfinite(y) for y in yaws):
            raise WorldStateError(f"reset: yaw must be finite, got {list(yaw)}")
        start = (equilibrium.landed if on_ground else equilibrium.hovering)(self.config, p, yaws)
        self.t = 0.0
        self._steps = 0
        self._solver.forget()
        self._p = list(start.positions)
        self._v = [0.0] * 9
        self._acc = [0.0] * 9
        for quad, q, s in zip(self._quads, start.attitudes, start.thrust_commands, strict=True):
            quad.reset(q, s)
        self._tension = list(start.cable_tensions)
        self._normal = list(start.ground_forces)
        self._on_ground = list(start.on_ground)

    def rest_cargo_position(self, xi1: ArrayLike, xi2: ArrayLike) -> Vec3:
        """Lowest point the cables allow below vehicles at ``xi1``, ``xi2``: the cargo's rest.

        Raises
        ------
        WorldStateError
            If the vehicles are farther apart than the two cables reach.
        """
        return equilibrium.rest_cargo_position(vec3(xi1, "xi1"), vec3(xi2, "xi2"), *self._len)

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
        p = [c for i in range(2) for c in vec3(positions[i], f"set_state: positions[{i}]")]
        v = [c for i in range(2) for c in vec3(velocities[i], f"set_state: velocities[{i}]")]
        p += list(vec3(cargo_position, "set_state: cargo_position"))
        v += list(vec3(cargo_velocity, "set_state: cargo_velocity"))
        for i in range(2):
            r = math.dist(p[3 * i : 3 * i + 3], p[6:9])
            if r > self._len[i] + 1e-3:
                raise WorldStateError(
                    f"set_state: cable {i} would be {r:.4f} m long, its length is {self._len[i]} m"
                )
        self._p, self._v = p, v
        if attitudes is not None:
            qs = [unit_quat(attitudes[i], f"set_state: attitudes[{i}]") for i in range(2)]
            for quad, q in zip(self._quads, qs, strict=True):
                quad.attitude = q
        if body_rates is not None:
            ws = [list(vec3(body_rates[i], f"set_state: body_rates[{i}]")) for i in range(2)]
            for quad, w in zip(self._quads, ws, strict=True):
                quad.body_rates = w
        self._solver.forget()
        self._on_ground = [False, False, False]
        # Nothing has acted yet: forces and accelerations refer to the next step.
        self._tension = [0.0, 0.0]
        self._normal = [0.0, 0.0, 0.0]
        self._acc = [0.0] * 9
        self._solver.project(self._p, self._v)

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
        q = unit_quat(attitude, f"set_command({i}): attitude")
        try:
            s = float(thrust)
        except (TypeError, ValueError):
            raise WorldStateError(
                f"set_command({i}): thrust must be a number, got {thrust!r}"
            ) from None
        if not math.isfinite(s):
            raise WorldStateError(f"set_command({i}): thrust must be finite, got {thrust!r}")
        self._quads[i].command(q, 0.0 if s < 0.0 else (1.0 if s > 1.0 else s))

    def command(self, i: int) -> tuple[Vec, float]:
        """The command vehicle ``i`` holds: attitude setpoint (ENU/FLU) and normalised thrust."""
        self._check_index(i)
        quad = self._quads[i]
        return np.array(quad.command_attitude), quad.command_thrust

    def set_external_force(self, i: int, force: ArrayLike | None) -> None:
        """Apply ``force`` (world, N) at vehicle ``i`` instead of its motors; ``None`` undoes it.

        Gravity, drag and cables still act; the attitude is frozen meanwhile.
        """
        self._check_index(i)
        quad = self._quads[i]
        if force is None:
            quad.external_force = None
            quad.inner_loop.reset()
        else:
            quad.external_force = vec3(force, f"set_external_force({i})")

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
        v = check_gain(name, axis, value, f"set_inner_loop_gain({i}, {name!r}, {axis!r})")
        self._quads[i].inner_loop.set_gain(name, axis, v)
        if isinstance(self._compiled, CompiledSteps):
            self._compiled.params = None

    def inner_loop_gain(self, i: int, name: str, axis: int) -> float:
        """The gain :meth:`set_inner_loop_gain` sets (same arguments, same errors)."""
        self._check_index(i)
        if name not in InnerLoop.GAINS or axis not in (0, 1, 2):
            raise WorldStateError(f"inner_loop_gain({i}, {name!r}, {axis!r}): no such gain")
        return self._quads[i].inner_loop.gain(name, axis)

    def inner_loop_integral(self, i: int) -> Vec3:
        """Vehicle ``i``'s rate-loop integral (rad/s^2, body FLU); frozen at zero while landed."""
        self._check_index(i)
        return self._quads[i].inner_loop.integral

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
        p, v, a = self._p, self._v, self._acc
        for i, quad in enumerate(self._quads):
            k = 3 * i
            # One array per snapshot, its fields views of it (a numpy call costs more
            # than the copy): run at every control tick.
            x = np.array(
                [*p[k : k + 3], *v[k : k + 3], *a[k : k + 3], *quad.attitude, *quad.body_rates]
            )
            out.append(
                VehicleState(
                    position=x[0:3],
                    velocity=x[3:6],
                    acceleration=x[6:9],
                    attitude=x[9:13],
                    body_rates=x[13:16],
                    thrust=quad.produced_thrust,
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
    def ground_forces(self) -> Vec3:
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
        compiled = self._compiled if self._compiled else self._compiled_steps()
        q0, q1 = self._quads
        if compiled and q0.external_force is None and q1.external_force is None:
            assert isinstance(compiled, CompiledSteps)
            compiled.advance(self, n)
            return n
        for _ in range(n):
            self.step()
        return n

    @property
    def engine(self) -> str:
        """The engine :meth:`advance` uses: ``compiled`` or ``python``."""
        return "python" if self._compiled_steps() is None else "compiled"

    def _compiled_steps(self) -> CompiledSteps | None:
        if self._compiled is None:
            self._compiled = compiled_steps(self.config, self._engine) or False
        return self._compiled if isinstance(self._compiled, CompiledSteps) else None

    def step(self) -> None:
        """Advance the world by one ``dt``."""
        dt = self._dt
        g = self._g
        p, v = self._p, self._v
        mass = self._mass
        on_ground = self._on_ground
        wx, wy, wz = self._wind.step()
        q0, q1 = self._quads
        f0x, f0y, f0z = q0.forces(v[0], v[1], v[2], wx, wy, wz, on_ground[0], dt)
        f1x, f1y, f1z = q1.forces(v[3], v[4], v[5], wx, wy, wz, on_ground[1], dt)
        # Cargo: gravity, quadratic drag and (optionally) linear drag.
        fox = foy = 0.0
        foz = -mass[2] * g
        if self._drag_on:
            ax, ay, az = v[6] - wx, v[7] - wy, v[8] - wz
            c = -self._half_rho_cda_cargo * math.sqrt(ax * ax + ay * ay + az * az)
            c -= self._cargo_linear_drag
            fox = c * ax
            foy = c * ay
            foz += c * az
        forces = [f0x, f0y, f0z - mass[0] * g, f1x, f1y, f1z - mass[1] * g, fox, foy, foz]

        # Both stages aim at zero gap rate at the end of the step for the active
        # constraints (bias = gap rate at the start / dt): the midpoint rule then
        # gives g'(t0 + dt) = g'(t0) + dt g''(t0 + dt/2) = O(dt^3).
        solver = self._solver
        ids, bias = solver.candidates(p, v)
        h = 0.5 * dt
        a1, _ = solver.accelerations(p, v, forces, ids, bias)
        pm = [a + h * b for a, b in zip(p, v, strict=True)]
        vm = [a + h * b for a, b in zip(v, a1, strict=True)]
        a2, lam = solver.accelerations(pm, vm, forces, ids, bias)
        p1 = [a + dt * b for a, b in zip(p, vm, strict=True)]
        v1 = [a + dt * b for a, b in zip(v, a2, strict=True)]
        self._p, self._v = p1, v1

        if ids == (0, 1):
            active = (lam[0] > 0.0) | (lam[1] > 0.0) << 1
        else:
            active = 0
            for cid, la in zip(ids, lam, strict=True):
                if la > 0.0:
                    active |= 1 << cid
        impulses = solver.project(p1, v1, active)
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
            solver.friction(v1, self._normal, dt)
        normal = self._normal
        self._on_ground = [normal[0] > 0.0, normal[1] > 0.0, normal[2] > 0.0]
        inv_dt = 1.0 / dt
        self._acc = [(a - b) * inv_dt for a, b in zip(v1, v, strict=True)]
        self._steps += 1
        self.t = self._steps * dt  # no drift from summing dt
        if not math.isfinite(sum(p1) + sum(v1)):
            raise WorldDivergedError(f"world state is not finite at t = {self.t:.3f} s")
