"""The bridge between the world's Python objects and its compiled step (:mod:`.kernel`).

:class:`CompiledSteps` packs a :class:`~sim_bridge.physics.World`'s state (bodies,
both vehicles' attitude, motors and inner loops, tensions, contacts, wind, the LCP's
warm start) into one array, runs :func:`.kernel.advance` and unpacks the result into
the same objects, so that everything else the world does stays as it is.
:func:`supported` says whether the kernel knows every setting of a configuration.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from sim_bridge.physics import kernel as K  # noqa: N812 - the layout's constants, K.P_DT
from sim_bridge.physics.config import WorldConfig
from sim_bridge.physics.errors import WorldDivergedError, WorldStateError
from sim_bridge.physics.wind import _BLOCK

if TYPE_CHECKING:
    from sim_bridge.physics.world import World

__all__ = ["CompiledSteps", "compiled_steps", "supported"]

#: The settings the kernel implements, per configuration class. A setting added later
#: (a new drag model, say) keeps the compiled path while it has its default value and
#: sends the world to Python steps when it has another, until the kernel learns it.
KNOWN_FIELDS: dict[str, frozenset[str]] = {
    "WorldConfig": frozenset(
        ["dt", "g", "vehicles", "cargo", "cables", "drag", "wind", "ground", "inner_loop", "motors"]
    ),
    "VehicleConfig": frozenset(
        ["mass", "inertia", "max_thrust", "thrust_curve", "max_torque", "gear_height"]
    ),
    "CargoConfig": frozenset(["mass", "contact_height"]),
    "CableConfig": frozenset(["length"]),
    "DragConfig": frozenset(
        [
            "enabled",
            "air_density",
            "rotor_drag",
            "vehicle_cd_area",
            "cargo_cd_area",
            "cargo_linear_drag",
        ]
    ),
    "WindConfig": frozenset(["mean", "gust_std", "gust_time_constant"]),
    "GroundConfig": frozenset(["enabled", "z", "friction"]),
    "InnerLoopConfig": frozenset(
        ["attitude_p", "rate_p", "rate_i", "rate_d", "max_rate", "rate_integrator_limit"]
    ),
    "MotorConfig": frozenset(["time_constant"]),
}


def supported(config: WorldConfig) -> str | None:
    """``None`` if the kernel knows every setting of ``config``, else what it does not."""

    def walk(obj: Any, where: str) -> str | None:
        if isinstance(obj, tuple):
            for i, item in enumerate(obj):
                why = walk(item, f"{where}[{i}]")
                if why:
                    return why
            return None
        if not dataclasses.is_dataclass(obj) or isinstance(obj, type):
            return None
        name = type(obj).__name__
        known = KNOWN_FIELDS.get(name)
        if known is None:
            return f"{where}: the compiled step does not know {name}"
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if f.name not in known:
                if f.default is not dataclasses.MISSING:
                    default: Any = f.default
                elif f.default_factory is not dataclasses.MISSING:
                    default = f.default_factory()
                else:
                    default = None
                if value != default:
                    return f"{where}.{f.name}: the compiled step does not know this setting"
                continue
            why = walk(value, f"{where}.{f.name}")
            if why:
                return why
        return None

    return walk(config, "world")


def compiled_steps(config: WorldConfig, engine: str) -> CompiledSteps | None:
    """The compiled steps for a world of ``config`` under ``engine`` (``None``: Python steps).

    ``compiled`` insists: :class:`WorldStateError` saying why it cannot.
    """
    if engine == "python":
        return None
    why = supported(config)
    fn = K.compiled_advance() if why is None else None
    if fn is not None:
        return CompiledSteps(fn)
    if engine == "compiled":
        raise WorldStateError("engine 'compiled': " + (why or "numba is not installed"))
    return None


class CompiledSteps:
    """Steps of one world in the compiled kernel (module docstring)."""

    def __init__(self, fn: Callable[..., int]) -> None:
        self.fn = fn
        self.params: NDArray[np.float64] | None = None
        self.block: NDArray[np.float64] = np.zeros(0)
        self.block_of: object = None  # the wind's list the block was made from
        # by candidate mask, -1: none; [32] set by the kernel when it writes one
        self.warm = np.full(33, -1, dtype=np.int64)
        self.warm_clean = True

    def _params(self, world: World) -> NDArray[np.float64]:
        s = world._solver
        w = world._wind
        pr = np.zeros(K.PARAMS)
        pr[K.P_DT] = world._dt
        pr[K.P_G] = world._g
        pr[K.P_MASS : K.P_MASS + 3] = world._mass
        pr[K.P_IM : K.P_IM + 3] = s._im
        pr[K.P_LEN : K.P_LEN + 2] = s._len
        pr[K.P_ZREST : K.P_ZREST + 3] = s._zrest
        pr[K.P_GROUND] = 1.0 if s._ground_on else 0.0
        pr[K.P_MU] = s._mu
        pr[K.P_DRAG] = 1.0 if world._drag_on else 0.0
        pr[K.P_CARGO_DRAG] = world._half_rho_cda_cargo
        pr[K.P_CARGO_LIN] = world._cargo_linear_drag
        pr[K.P_WA : K.P_WA + 3] = w._a
        pr[K.P_WB : K.P_WB + 3] = w._b
        pr[K.P_WACT] = 1.0 if w._active else 0.0
        pr[K.P_WMEAN : K.P_WMEAN + 3] = w._mean
        for i, q in enumerate(world._quads):
            b = K.PQUAD0 + i * K.PQUAD_N
            loop = q.inner_loop
            pr[b + K.K_MAXT] = q._max_thrust
            pr[b + K.K_CURVE] = q._curve
            pr[b + K.K_INERTIA : b + K.K_INERTIA + 3] = q._inertia
            pr[b + K.K_MAXTAU : b + K.K_MAXTAU + 3] = q._max_torque
            pr[b + K.K_HOVER] = q._hover_thrust  # rotor drag's reference thrust
            pr[b + K.K_ALPHA] = q._motor_alpha
            pr[b + K.K_ROTOR : b + K.K_ROTOR + 3] = q._rotor_drag
            pr[b + K.K_CDA : b + K.K_CDA + 3] = q._half_rho_cda
            pr[b + K.K_KPATT : b + K.K_KPATT + 3] = loop._kp_att
            pr[b + K.K_KPRATE : b + K.K_KPRATE + 3] = loop._kp_rate
            pr[b + K.K_KI : b + K.K_KI + 3] = loop._ki_rate
            pr[b + K.K_KD : b + K.K_KD + 3] = loop._kd_rate
            pr[b + K.K_MAXRATE : b + K.K_MAXRATE + 3] = loop._max_rate
            pr[b + K.K_INTLIM : b + K.K_INTLIM + 3] = loop._int_lim
        return pr

    def advance(self, world: World, n: int) -> None:
        """Take ``n`` steps of ``world`` (its Python state before and after)."""
        if self.params is None:
            self.params = self._params(world)
        wind = world._wind
        x = self._pack(world)
        warm = self._warm(world._solver._warm)
        done = 0
        try:
            while done < n:
                if wind._active:
                    if wind._normals is not self.block_of:
                        self.block = np.asarray(wind._normals, dtype=float)
                        self.block_of = wind._normals
                    if int(x[K.WK]) + 3 > self.block.size:  # WindModel.step's next block
                        self.block = wind._rng.standard_normal(3 * _BLOCK)
                        wind._normals = self.block.tolist()
                        self.block_of = wind._normals
                        x[K.WK] = 0.0
                done += self.fn(x, self.params, warm, self.block, n - done)
                if x[K.DIVERGED]:
                    break
        finally:
            self._unpack(world, x)
            self._unwarm(world._solver, warm)
        if x[K.DIVERGED]:
            raise WorldDivergedError(f"world state is not finite at t = {world.t:.3f} s")

    def _warm(self, table: dict[tuple[int, ...], int]) -> NDArray[np.int64]:
        """The LCP's warm start as an array by candidate mask (``-1``: none)."""
        if not table and self.warm_clean:
            return self.warm  # (flying: the kernel's two-cable case has none)
        warm = self.warm
        warm[:32] = -1
        warm[32] = 0
        for ids, mask in table.items():
            warm[sum(1 << i for i in ids)] = mask
        self.warm_clean = not table
        return warm

    def _unwarm(self, solver: Any, warm: NDArray[np.int64]) -> None:
        if warm[32] <= 0 and self.warm_clean:
            return
        self.warm_clean = False
        for m in np.flatnonzero(warm[:32] >= 0).tolist():
            solver._warm[tuple(i for i in range(5) if m >> i & 1)] = int(warm[m])

    @staticmethod
    def _pack(world: World) -> NDArray[np.float64]:
        w = world._wind
        q0, q1 = world._quads
        l0, l1 = q0.inner_loop, q1.inner_loop
        a, b = l0._last_rate, l1._last_rate
        return np.array(
            [
                *world._p, *world._v, *world._acc, *world._tension, *world._normal,
                *world._on_ground, *w._gust, *w.value, w._k, world._steps,
                *q0.attitude, *q0.body_rates, q0.thrust, *q0._torque, *l0._integral,
                *(_NO_RATE if a is None else a), a is not None,
                *q0.command_attitude, q0._command_force, 0.0,
                *q1.attitude, *q1.body_rates, q1.thrust, *q1._torque, *l1._integral,
                *(_NO_RATE if b is None else b), b is not None,
                *q1.command_attitude, q1._command_force, 0.0,
                0.0, 0.0,
            ],
            dtype=float,
        )  # fmt: skip

    @staticmethod
    def _unpack(world: World, x: NDArray[np.float64]) -> None:
        v = x.tolist()
        world._p = v[0:9]
        world._v = v[9:18]
        world._acc = v[18:27]
        world._tension = v[27:29]
        world._normal = v[29:32]
        world._on_ground = [v[32] != 0.0, v[33] != 0.0, v[34] != 0.0]
        w = world._wind
        w._gust = v[35:38]
        w.value = (v[38], v[39], v[40])
        w._k = int(v[41])
        world._steps = steps = int(v[42])
        world.t = steps * world._dt
        for b, q in ((K.QUAD0, world._quads[0]), (K.QUAD0 + K.QUAD_N, world._quads[1])):
            q.attitude = (v[b], v[b + 1], v[b + 2], v[b + 3])
            q.body_rates = v[b + 4 : b + 7]
            q.thrust = v[b + 7]
            q._torque = v[b + 8 : b + 11]
            loop = q.inner_loop
            loop._integral = v[b + 11 : b + 14]
            loop._last_rate = (v[b + 14], v[b + 15], v[b + 16]) if v[b + 17] != 0.0 else None


_NO_RATE = (0.0, 0.0, 0.0)
# The layout _pack and _unpack write out by hand.
assert (K.P, K.V, K.ACC, K.TEN, K.NORM, K.ONG, K.GUST, K.WIND, K.WK, K.STEPS) == (
    0, 9, 18, 27, 29, 32, 35, 38, 41, 42,
)  # fmt: skip
assert (K.Q_ATT, K.Q_RATE, K.Q_THR, K.Q_TAU, K.Q_INT, K.Q_LAST, K.Q_HAS, K.Q_CMD) == (
    0, 4, 7, 8, 11, 14, 17, 18,
)  # fmt: skip
assert K.Q_FORCE == 22 and K.QUAD_N == 24 and K.STATE == K.QUAD0 + 2 * K.QUAD_N + 2
