"""The unilateral constraints of the world: two tension-only cables and the ground.

Which constraints are candidates in a step, their forces (an LCP with
:mod:`.constraints` and :mod:`.lcp`), the projection back onto them after the
step (no drift of a taut cable, no penetration, plastic impacts) and Coulomb
friction on the ground. Constraint ids: 0, 1 the cables of vehicles 0, 1;
2, 3 the ground under them; 4 the ground under the cargo. Positions and
velocities are the world's flat lists of nine floats (vehicle 0, vehicle 1,
cargo), corrected in place.
"""

from __future__ import annotations

import math

from sim_bridge.physics.constraints import (
    CABLE,
    GROUND,
    InvMass,
    Row,
    accelerations,
    apply_impulses,
    constraint_rates,
    inverse_mass_matrix,
)
from sim_bridge.physics.lcp import solve_lcp
from sim_bridge.physics.state import Vec3

__all__ = ["POS_TOL", "ConstraintSolver"]

POS_TOL = 1e-6  # m: a constraint this close to its limit is "in contact" (an LCP candidate)
_PROJ_TOL = 1e-9  # m: violations below this are left to the next step (RK2 drift ~1e-10)
_VEL_PROJ_TOL = 1e-9  # m/s: velocity projection threshold


class ConstraintSolver:
    """Cables and ground contacts of the three bodies.

    Parameters
    ----------
    lengths
        The two cables' lengths (m).
    rest_heights
        Heights (m) of vehicle 0, vehicle 1 and the cargo when resting on the ground.
    ground
        Whether the ground exists.
    friction
        Coulomb coefficient of the ground.
    inverse_masses
        ``1 / m`` of vehicle 0, vehicle 1 and the cargo.
    dt
        The world's step (s).
    """

    __slots__ = ("_len", "_zrest", "_ground_on", "_mu", "_im", "_inv_dt", "_warm")

    def __init__(
        self,
        lengths: tuple[float, float],
        rest_heights: Vec3,
        ground: bool,
        friction: float,
        inverse_masses: InvMass,
        dt: float,
    ) -> None:
        self._len = lengths
        self._zrest = rest_heights
        self._ground_on = ground
        self._mu = friction
        self._im = inverse_masses
        self._inv_dt = 1.0 / dt
        # Candidate set -> active set that solved it last time: the LCP's first guess.
        self._warm: dict[tuple[int, ...], int] = {}

    def forget(self) -> None:
        """Drop the warm start (after a jump in the state)."""
        self._warm = {}

    def candidates(self, p: list[float], v: list[float]) -> tuple[tuple[int, ...], list[float]]:
        """Constraints at their limit (candidates for the LCP) and their gap rates / dt.

        Every constraint at its limit is a candidate whatever its velocity: the
        LCP, biased by the gap rate over the step, decides whether it separates
        (see :meth:`World.step <sim_bridge.physics.World.step>`). A velocity threshold
        here would let a cable whose gap opens at a few um/s drop out for one step
        and snap back taut.
        """
        ids = []
        bias = []
        inv_dt = self._inv_dt
        for i in range(2):
            k = 3 * i
            rx, ry, rz = p[k] - p[6], p[k + 1] - p[7], p[k + 2] - p[8]
            dist = math.sqrt(rx * rx + ry * ry + rz * rz)
            if dist >= self._len[i] - POS_TOL:
                # Gap rate: the cable shortening (r . v_rel < 0) opens the gap.
                rate = (rx * (v[k] - v[6]) + ry * (v[k + 1] - v[7]) + rz * (v[k + 2] - v[8])) / dist
                ids.append(i)
                bias.append(-rate * inv_dt)
        if self._ground_on:
            for b in range(3):
                if p[3 * b + 2] <= self._zrest[b] + POS_TOL:
                    ids.append(2 + b)
                    bias.append(v[3 * b + 2] * inv_dt)
        return tuple(ids), bias

    def accelerations(
        self,
        p: list[float],
        v: list[float],
        forces: list[float],
        ids: tuple[int, ...],
        bias: list[float],
    ) -> tuple[list[float], list[float]]:
        """Constrained accelerations and the candidates' multipliers (N); see
        :func:`~sim_bridge.physics.constraints.accelerations`."""
        return accelerations(p, v, forces, ids, self._im, self._warm, bias)

    def _violations(self, p: list[float]) -> tuple[list[int], list[float], list[Row]]:
        """Constraints at or beyond their limits: ids, gaps (m) and Jacobian rows."""
        ids: list[int] = []
        gaps: list[float] = []
        rows: list[Row] = []
        for i in range(2):
            k = 3 * i
            rx, ry, rz = p[k] - p[6], p[k + 1] - p[7], p[k + 2] - p[8]
            dist = math.sqrt(rx * rx + ry * ry + rz * rz)
            gap = self._len[i] - dist
            if gap < POS_TOL:
                ids.append(i)
                gaps.append(gap)
                rows.append((CABLE, i, rx / dist, ry / dist, rz / dist, dist))
        if self._ground_on:
            for b in range(3):
                gap = p[3 * b + 2] - self._zrest[b]
                if gap < POS_TOL:
                    ids.append(2 + b)
                    gaps.append(gap)
                    rows.append((GROUND, b, 0.0, 0.0, 1.0, 0.0))
        return ids, gaps, rows

    def project(self, p: list[float], v: list[float], active: int = 0) -> dict[int, float]:
        """Project positions, then velocities, onto the constraints at their limits (in place).

        Positions move mass-weighted back onto violated constraints (no drift,
        no penetration) and onto the ``active`` ones (bit mask of constraint
        ids that carried force over the step) from either side: a cable under
        tension is exactly at its length, so a gap there is integration drift.
        Corrected only on the stretched side, that drift would ratchet a taut
        cable's gap up to ``POS_TOL`` and drop it out of the candidates.
        Velocities that would violate a constraint are removed by impulses
        (plastic impacts). Returns the impulses (N s) by id.
        """
        ids, gaps, rows = self._violations(p)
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
            apply_impulses(rows, lam, p, self._im)
            ids, gaps, rows = self._violations(p)
            if not ids:
                return {}
        c = constraint_rates(rows, v)
        # Integration leaves ~1e-12 m/s of constraint velocity: not worth an impulse.
        if min(c) >= -_VEL_PROJ_TOL:
            return {}
        lam, _ = solve_lcp(inverse_mass_matrix(rows, self._im), c)
        apply_impulses(rows, lam, v, self._im)
        return {cid: la for cid, la in zip(ids, lam, strict=True) if la > 0.0}

    def friction(self, v: list[float], normal: list[float], dt: float) -> None:
        """Coulomb friction of the ground on each body pressed by ``normal`` (N), in place.

        Applied as a bounded impulse: it stops sliding exactly when it can.
        """
        if not self._ground_on:
            return
        for b in range(3):
            n = normal[b]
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
