"""Constraint algebra of the world: two tension-only cables and three ground contacts.

Bodies are indexed 0, 1 (vehicles) and 2 (cargo); positions, velocities and
forces are flat lists of nine floats. Constraint ids: 0, 1 the cables of
vehicles 0, 1 (``g = l_i - |xi_i - xi_o| >= 0``); 2, 3, 4 the ground under
vehicle 0, vehicle 1 and the cargo (``g = z_b - z_rest_b >= 0``). A row is
``(kind, body, nx, ny, nz, dist)``: a cable's unit vector points from the
cargo to its vehicle. Pure computation: no state, no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from sim_bridge.physics.lcp import solve_lcp

__all__ = [
    "CABLE",
    "GROUND",
    "Row",
    "accelerations",
    "apply_impulses",
    "constraint_rates",
    "inverse_mass_matrix",
    "rows_of",
    "two_cable_accelerations",
]

CABLE, GROUND = 0, 1
Row = tuple[int, int, float, float, float, float]
InvMass = tuple[float, float, float]


def rows_of(p: list[float], ids: Sequence[int]) -> list[Row]:
    """Jacobian rows of constraints ``ids`` at positions ``p``."""
    rows = []
    for cid in ids:
        if cid < 2:
            k = 3 * cid
            rx, ry, rz = p[k] - p[6], p[k + 1] - p[7], p[k + 2] - p[8]
            dist = math.sqrt(rx * rx + ry * ry + rz * rz)
            rows.append((CABLE, cid, rx / dist, ry / dist, rz / dist, dist))
        else:
            rows.append((GROUND, cid - 2, 0.0, 0.0, 1.0, 0.0))
    return rows


def inverse_mass_matrix(rows: list[Row], im: InvMass) -> list[list[float]]:
    """``A = J M^-1 J^T`` of the rows (symmetric, positive semi-definite)."""
    n = len(rows)
    A = [[0.0] * n for _ in range(n)]
    for a in range(n):
        ka, ba, ax, ay, az, _ = rows[a]
        for b in range(a, n):
            kb, bb, bx, by, bz, _ = rows[b]
            if ka == CABLE and kb == CABLE:
                val = im[ba] + im[2] if ba == bb else im[2] * (ax * bx + ay * by + az * bz)
            elif ka == GROUND and kb == GROUND:
                val = im[ba] if ba == bb else 0.0
            else:
                cab, gnd = (rows[a], rows[b]) if ka == CABLE else (rows[b], rows[a])
                if gnd[1] == cab[1]:
                    val = -cab[4] * im[cab[1]]
                elif gnd[1] == 2:
                    val = cab[4] * im[2]
                else:
                    val = 0.0
            A[a][b] = A[b][a] = val
    return A


def constraint_rates(rows: list[Row], x: list[float]) -> list[float]:
    """``J x`` for a per-body 3-vector field ``x`` (velocities or accelerations)."""
    out = []
    for kind, b, nx, ny, nz, _ in rows:
        if kind == CABLE:
            k = 3 * b
            out.append(-(nx * (x[k] - x[6]) + ny * (x[k + 1] - x[7]) + nz * (x[k + 2] - x[8])))
        else:
            out.append(x[3 * b + 2])
    return out


def apply_impulses(
    rows: list[Row], lam: list[float], x: list[float], im: InvMass, scale: float = 1.0
) -> None:
    """``x += scale M^-1 J^T lam`` in place (forces, impulses or position corrections)."""
    for (kind, b, nx, ny, nz, _), la in zip(rows, lam, strict=True):
        if la == 0.0:
            continue
        if kind == CABLE:
            k = 3 * b
            s = scale * la * im[b]
            x[k] -= s * nx
            x[k + 1] -= s * ny
            x[k + 2] -= s * nz
            s = scale * la * im[2]
            x[6] += s * nx
            x[7] += s * ny
            x[8] += s * nz
        else:
            x[3 * b + 2] += scale * la * im[b]


def accelerations(
    p: list[float],
    v: list[float],
    forces: list[float],
    ids: tuple[int, ...],
    im: InvMass,
    warm: dict[tuple[int, ...], int],
    bias: Sequence[float] | None = None,
) -> tuple[list[float], list[float]]:
    """Constrained accelerations and multipliers (N) of the candidate constraints ``ids``.

    The complementarity is ``w = g'' + bias >= 0``, ``lam >= 0``, ``lam w = 0``
    with ``g`` the gap of each constraint. The world passes ``bias = g'(t0) / dt``
    (the gap rates at the start of the step over the step): a constraint whose
    gap opens slower than the applied forces would close it within the step
    stays active and ends the step with ``g' = 0`` instead of going slack for
    one step and coming back as an impact (see :class:`~sim_bridge.physics.World`).
    ``warm`` maps a candidate set to the active set that solved it last time
    (updated in place): the LCP's first guess.
    """
    if ids == (0, 1):
        b0, b1 = (0.0, 0.0) if bias is None else (bias[0], bias[1])
        return two_cable_accelerations(p, v, forces, im, b0, b1)
    acc = [
        forces[0] * im[0], forces[1] * im[0], forces[2] * im[0],
        forces[3] * im[1], forces[4] * im[1], forces[5] * im[1],
        forces[6] * im[2], forces[7] * im[2], forces[8] * im[2],
    ]  # fmt: skip
    if not ids:
        return acc, []
    rows = rows_of(p, ids)
    c = constraint_rates(rows, acc)
    for j, (kind, b, nx, ny, nz, dist) in enumerate(rows):
        if kind == CABLE:
            # Centripetal term of d2/dt2 |r|: (|v_rel|^2 - (n.v_rel)^2) / |r|.
            k = 3 * b
            ux, uy, uz = v[k] - v[6], v[k + 1] - v[7], v[k + 2] - v[8]
            along = nx * ux + ny * uy + nz * uz
            c[j] -= (ux * ux + uy * uy + uz * uz - along * along) / dist
    if bias is not None:
        for j, gap_rate in enumerate(bias):
            c[j] += gap_rate
    lam, mask = solve_lcp(inverse_mass_matrix(rows, im), c, warm.get(ids))
    warm[ids] = mask
    apply_impulses(rows, lam, acc, im)
    return acc, lam


def two_cable_accelerations(
    p: list[float],
    v: list[float],
    forces: list[float],
    im: InvMass,
    bias0: float = 0.0,
    bias1: float = 0.0,
) -> tuple[list[float], list[float]]:
    """:func:`accelerations` for the flying case, both cables candidates, written out.

    Same maths as the generic path at a third of its cost; ``bias0``, ``bias1``
    are the two cables' entries of ``bias``.
    """
    i0, i1, io = im
    a0x, a0y, a0z = forces[0] * i0, forces[1] * i0, forces[2] * i0
    a1x, a1y, a1z = forces[3] * i1, forces[4] * i1, forces[5] * i1
    aox, aoy, aoz = forces[6] * io, forces[7] * io, forces[8] * io
    vox, voy, voz = v[6], v[7], v[8]
    r0x, r0y, r0z = p[0] - p[6], p[1] - p[7], p[2] - p[8]
    d0 = math.sqrt(r0x * r0x + r0y * r0y + r0z * r0z)
    n0x, n0y, n0z = r0x / d0, r0y / d0, r0z / d0
    r1x, r1y, r1z = p[3] - p[6], p[4] - p[7], p[5] - p[8]
    d1 = math.sqrt(r1x * r1x + r1y * r1y + r1z * r1z)
    n1x, n1y, n1z = r1x / d1, r1y / d1, r1z / d1
    ux, uy, uz = v[0] - vox, v[1] - voy, v[2] - voz
    al = n0x * ux + n0y * uy + n0z * uz
    c0 = (
        -(n0x * (a0x - aox) + n0y * (a0y - aoy) + n0z * (a0z - aoz))
        - (ux * ux + uy * uy + uz * uz - al * al) / d0
        + bias0
    )
    ux, uy, uz = v[3] - vox, v[4] - voy, v[5] - voz
    al = n1x * ux + n1y * uy + n1z * uz
    c1 = (
        -(n1x * (a1x - aox) + n1y * (a1y - aoy) + n1z * (a1z - aoz))
        - (ux * ux + uy * uy + uz * uz - al * al) / d1
        + bias1
    )
    A00 = i0 + io
    A11 = i1 + io
    A01 = io * (n0x * n1x + n0y * n1y + n0z * n1z)
    det = A00 * A11 - A01 * A01
    l0 = (-c0 * A11 + A01 * c1) / det
    l1 = (-A00 * c1 + A01 * c0) / det
    if l0 < 0.0 or l1 < 0.0:
        # Not both taut: the 2x2 LCP's other active sets (unique: A is positive definite).
        if c0 <= 0.0 and c1 - A01 * c0 / A00 >= 0.0:
            l0, l1 = -c0 / A00, 0.0
        elif c1 <= 0.0 and c0 - A01 * c1 / A11 >= 0.0:
            l0, l1 = 0.0, -c1 / A11
        else:
            l0 = l1 = 0.0
    s0, s1 = l0 * i0, l1 * i1
    acc = [
        a0x - s0 * n0x, a0y - s0 * n0y, a0z - s0 * n0z,
        a1x - s1 * n1x, a1y - s1 * n1y, a1z - s1 * n1z,
        aox + io * (l0 * n0x + l1 * n1x),
        aoy + io * (l0 * n0y + l1 * n1y),
        aoz + io * (l0 * n0z + l1 * n1z),
    ]  # fmt: skip
    return acc, [l0, l1]
