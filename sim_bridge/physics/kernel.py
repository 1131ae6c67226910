"""The world's step, compiled: :meth:`World.step <sim_bridge.physics.World.step>` in one function.

The same arithmetic as the Python objects of :mod:`.world`, :mod:`.quadrotor`,
:mod:`.vehicle`, :mod:`.attitude`, :mod:`.solver`, :mod:`.constraints` and :mod:`.lcp`,
operation for operation (the same sums in the same order), on flat arrays, so that
numba compiles it; :func:`advance` takes many steps in one call. The Python objects stay
the reference and the world's state between calls: :class:`~sim_bridge.physics.World`
packs its state into an array (:data:`STATE`), calls :func:`advance` and unpacks it.
``tests/test_physics_compiled.py`` checks that both give the same trajectories.

Nothing here runs without numba: :func:`compiled_advance` returns ``None`` when numba
is not installed, and the world steps in Python.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["available", "compiled_advance"]

F = NDArray[np.float64]
I = NDArray[np.int64]

# -- state array layout ----------------------------------------------------------------------
P, V, ACC = 0, 9, 18
TEN, NORM, ONG = 27, 29, 32  # tensions (2), ground normal forces (3), on-ground flags (3)
GUST, WIND, WK = 35, 38, 41  # gust (3), wind value (3), index into the normals block
STEPS = 42
QUAD0, QUAD_N = 43, 24  # per vehicle, QUAD_N entries from QUAD0 + i * QUAD_N:
Q_ATT, Q_RATE, Q_THR, Q_TAU, Q_INT, Q_LAST, Q_HAS, Q_CMD, Q_FORCE = 0, 4, 7, 8, 11, 14, 17, 18, 22
DIVERGED = QUAD0 + 2 * QUAD_N  # set to 1 when the state stops being finite
WARMED = DIVERGED + 1  # set to 1 when the LCP's warm start was written
STATE = WARMED + 1

# -- parameter array layout --------------------------------------------------------------------
(P_DT, P_G, P_MASS, P_IM, P_LEN, P_ZREST, P_GROUND, P_MU, P_DRAG, P_CARGO_DRAG) = (
    0, 1, 2, 5, 8, 10, 13, 14, 15, 16,
)  # fmt: skip
P_WA, P_WB, P_WACT, P_WMEAN = 17, 20, 23, 24
PQUAD0, PQUAD_N = 27, 36  # per vehicle:
(K_MAXT, K_CURVE, K_INERTIA, K_MAXTAU, K_HOVER, K_ALPHA, K_ROTOR, K_CDA) = (
    0, 1, 2, 5, 8, 9, 10, 13,
)  # fmt: skip
K_KPATT, K_KPRATE, K_KI, K_KD, K_MAXRATE, K_INTLIM = 16, 19, 22, 25, 28, 31
# (36 = 34 used + 2 spare)
P_CARGO_LIN = PQUAD0 + 2 * PQUAD_N  # linear cargo drag (N s/m)
PARAMS = P_CARGO_LIN + 1

POS_TOL = 1e-6
PROJ_TOL = 1e-9
VEL_PROJ_TOL = 1e-9


def _orders() -> I:
    """Active sets of k constraints, larger first (as :func:`.lcp._order`), row k."""
    out = np.full((6, 32), -1, dtype=np.int64)
    for k in range(1, 6):
        masks = sorted(range(1 << k), key=lambda m: (-bin(m).count("1"), m))
        out[k, : len(masks)] = masks
    return out


ORDERS = _orders()


def _axis_torque(
    x: F, pr: F, qb: int, pb: int, j: int, e_att: float, rate: float, last: float,
    landed: bool, dt: float,
) -> float:  # fmt: skip
    """One axis of :meth:`.vehicle.InnerLoop.torque` (the rate setpoint from the attitude error)."""
    kp_att = pr[pb + K_KPATT + j]
    mr = pr[pb + K_MAXRATE + j]
    rs = 2.0 * kp_att * e_att
    rs = mr if rs > mr else (-mr if rs < -mr else rs)
    e = rs - rate
    if not landed:
        lim = pr[pb + K_INTLIM + j]
        acc = x[qb + Q_INT + j] + pr[pb + K_KI + j] * e * dt
        x[qb + Q_INT + j] = lim if acc > lim else (-lim if acc < -lim else acc)
    inertia = pr[pb + K_INERTIA + j]
    mt: float = pr[pb + K_MAXTAU + j]
    tau: float = inertia * (
        pr[pb + K_KPRATE + j] * e + x[qb + Q_INT + j] - pr[pb + K_KD + j] * (rate - last) / dt
    )
    return mt if tau > mt else (-mt if tau < -mt else tau)


def _quad_forces(
    x: F, pr: F, qb: int, pb: int, vx: float, vy: float, vz: float,
    wx: float, wy: float, wz: float, landed: bool, dt: float,
) -> tuple[float, float, float]:  # fmt: skip
    """:meth:`.quadrotor.Quadrotor.forces` (no external force)."""
    qw, qx, qy, qz = x[qb + Q_ATT], x[qb + Q_ATT + 1], x[qb + Q_ATT + 2], x[qb + Q_ATT + 3]
    r0, r1, r2 = x[qb + Q_RATE], x[qb + Q_RATE + 1], x[qb + Q_RATE + 2]
    # -- InnerLoop.torque: rate setpoint from the attitude error
    sw, sx, sy, sz = x[qb + Q_CMD], x[qb + Q_CMD + 1], x[qb + Q_CMD + 2], x[qb + Q_CMD + 3]
    ew = qw * sw + qx * sx + qy * sy + qz * sz
    ex = qw * sx - qx * sw - qy * sz + qz * sy
    ey = qw * sy + qx * sz - qy * sw - qz * sx
    ez = qw * sz - qx * sy + qy * sx - qz * sw
    if ew < 0.0:
        ex, ey, ez = -ex, -ey, -ez
    if x[qb + Q_HAS] != 0.0:
        last = (x[qb + Q_LAST], x[qb + Q_LAST + 1], x[qb + Q_LAST + 2])
    else:
        last = (r0, r1, r2)
    x[qb + Q_LAST] = r0
    x[qb + Q_LAST + 1] = r1
    x[qb + Q_LAST + 2] = r2
    x[qb + Q_HAS] = 1.0
    t0c = _axis_torque(x, pr, qb, pb, 0, ex, r0, last[0], landed, dt)
    t1c = _axis_torque(x, pr, qb, pb, 1, ey, r1, last[1], landed, dt)
    t2c = _axis_torque(x, pr, qb, pb, 2, ez, r2, last[2], landed, dt)
    tau_cmd = (t0c, t1c, t2c)
    # -- motors
    a = pr[pb + K_ALPHA]
    thrust = x[qb + Q_THR] + a * (x[qb + Q_FORCE] - x[qb + Q_THR])
    x[qb + Q_THR] = thrust
    for j in range(3):
        x[qb + Q_TAU + j] += a * (tau_cmd[j] - x[qb + Q_TAU + j])
    zx0 = 2.0 * (qx * qz + qw * qy)
    zy0 = 2.0 * (qy * qz - qw * qx)
    zz0 = 1.0 - 2.0 * (qx * qx + qy * qy)
    if landed:
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        qw, qx, qy, qz = math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)
        x[qb + Q_RATE] = x[qb + Q_RATE + 1] = x[qb + Q_RATE + 2] = 0.0
        x[qb + Q_INT] = x[qb + Q_INT + 1] = x[qb + Q_INT + 2] = 0.0
        x[qb + Q_HAS] = 0.0
    else:
        ix, iy, iz = pr[pb + K_INERTIA], pr[pb + K_INERTIA + 1], pr[pb + K_INERTIA + 2]
        wbx, wby, wbz = r0, r1, r2
        tmax = pr[pb + K_MAXT]
        authority = 2.0 * min(thrust, tmax - thrust) / tmax
        lim = pr[pb + K_MAXTAU] * authority
        t0 = x[qb + Q_TAU]
        tx = 0.0 if lim <= 0.0 else (lim if t0 > lim else (-lim if t0 < -lim else t0))
        lim = pr[pb + K_MAXTAU + 1] * authority
        t0 = x[qb + Q_TAU + 1]
        ty = 0.0 if lim <= 0.0 else (lim if t0 > lim else (-lim if t0 < -lim else t0))
        lim = pr[pb + K_MAXTAU + 2] * authority
        t0 = x[qb + Q_TAU + 2]
        tz = 0.0 if lim <= 0.0 else (lim if t0 > lim else (-lim if t0 < -lim else t0))
        wbx += dt * (tx - (iz - iy) * wby * wbz) / ix
        wby += dt * (ty - (ix - iz) * wbz * wbx) / iy
        wbz += dt * (tz - (iy - ix) * wbx * wby) / iz
        x[qb + Q_RATE], x[qb + Q_RATE + 1], x[qb + Q_RATE + 2] = wbx, wby, wbz
        # attitude.rotate
        hx, hy, hz = 0.5 * dt * wbx, 0.5 * dt * wby, 0.5 * dt * wbz
        an = math.sqrt(hx * hx + hy * hy + hz * hz)
        if an < 1e-9:
            cw, s = 1.0, 1.0
        else:
            cw, s = math.cos(an), math.sin(an) / an
        dx, dy, dz = s * hx, s * hy, s * hz
        rw = qw * cw - qx * dx - qy * dy - qz * dz
        rx = qw * dx + qx * cw + qy * dz - qz * dy
        ry = qw * dy - qx * dz + qy * cw + qz * dx
        rz = qw * dz + qx * dy - qy * dx + qz * cw
        n = 1.0 / math.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
        qw, qx, qy, qz = rw * n, rx * n, ry * n, rz * n
    x[qb + Q_ATT], x[qb + Q_ATT + 1], x[qb + Q_ATT + 2], x[qb + Q_ATT + 3] = qw, qx, qy, qz
    zx = 2.0 * (qx * qz + qw * qy)
    zy = 2.0 * (qy * qz - qw * qx)
    zz = 1.0 - 2.0 * (qx * qx + qy * qy)
    fx = 0.5 * thrust * (zx + zx0)
    fy = 0.5 * thrust * (zy + zy0)
    fz = 0.5 * thrust * (zz + zz0)
    if pr[P_DRAG] != 0.0:
        ax, ay, az = vx - wx, vy - wy, vz - wz
        if thrust > 0.0:
            q0, q1, q2, q3 = qw, qx, qy, qz
            xx = 1.0 - 2.0 * (q2 * q2 + q3 * q3)
            xy = 2.0 * (q1 * q2 + q0 * q3)
            xz = 2.0 * (q1 * q3 - q0 * q2)
            yx = 2.0 * (q1 * q2 - q0 * q3)
            yy = 1.0 - 2.0 * (q1 * q1 + q3 * q3)
            yz = 2.0 * (q2 * q3 + q0 * q1)
            bx = xx * ax + xy * ay + xz * az
            by = yx * ax + yy * ay + yz * az
            bz = zx * ax + zy * ay + zz * az
            s = math.sqrt(thrust / pr[pb + K_HOVER])
            bx *= -pr[pb + K_ROTOR] * s
            by *= -pr[pb + K_ROTOR + 1] * s
            bz *= -pr[pb + K_ROTOR + 2] * s
            fx += xx * bx + yx * by + zx * bz
            fy += xy * bx + yy * by + zy * bz
            fz += xz * bx + yz * by + zz * bz
        sp = math.sqrt(ax * ax + ay * ay + az * az)
        fx -= pr[pb + K_CDA] * sp * ax
        fy -= pr[pb + K_CDA + 1] * sp * ay
        fz -= pr[pb + K_CDA + 2] * sp * az
    return fx, fy, fz


# -- constraints: rows are (kind, body, nx, ny, nz, dist) in parallel arrays -------------------
def _rows(p: F, ids: I, k: int, kind: I, body: I, nrm: F, dist: F) -> None:  # constraints.rows_of
    for j in range(k):
        cid = ids[j]
        if cid < 2:
            b = 3 * cid
            rx, ry, rz = p[b] - p[6], p[b + 1] - p[7], p[b + 2] - p[8]
            d = math.sqrt(rx * rx + ry * ry + rz * rz)
            kind[j], body[j] = 0, cid
            nrm[j, 0], nrm[j, 1], nrm[j, 2], dist[j] = rx / d, ry / d, rz / d, d
        else:
            kind[j], body[j] = 1, cid - 2
            nrm[j, 0], nrm[j, 1], nrm[j, 2], dist[j] = 0.0, 0.0, 1.0, 0.0


def _inv_mass(k: int, kind: I, body: I, nrm: F, im: F, A: F) -> None:
    for a in range(k):
        for b in range(a, k):
            if kind[a] == 0 and kind[b] == 0:
                if body[a] == body[b]:
                    val = im[body[a]] + im[2]
                else:
                    val = im[2] * (
                        nrm[a, 0] * nrm[b, 0] + nrm[a, 1] * nrm[b, 1] + nrm[a, 2] * nrm[b, 2]
                    )
            elif kind[a] == 1 and kind[b] == 1:
                val = im[body[a]] if body[a] == body[b] else 0.0
            else:
                cab, gnd = (a, b) if kind[a] == 0 else (b, a)
                if body[gnd] == body[cab]:
                    val = -nrm[cab, 2] * im[body[cab]]
                elif body[gnd] == 2:
                    val = nrm[cab, 2] * im[2]
                else:
                    val = 0.0
            A[a, b] = val
            A[b, a] = val


def _rates(k: int, kind: I, body: I, nrm: F, xx: F, out: F) -> None:  # constraint_rates
    for j in range(k):
        b = body[j]
        if kind[j] == 0:
            c = 3 * b
            out[j] = -(
                nrm[j, 0] * (xx[c] - xx[6])
                + nrm[j, 1] * (xx[c + 1] - xx[7])
                + nrm[j, 2] * (xx[c + 2] - xx[8])
            )
        else:
            out[j] = xx[3 * b + 2]


def _apply(k: int, kind: I, body: I, nrm: F, lam: F, xx: F, im: F) -> None:  # apply_impulses
    for j in range(k):
        la = lam[j]
        if la == 0.0:
            continue
        b = body[j]
        if kind[j] == 0:
            c = 3 * b
            s = 1.0 * la * im[b]
            xx[c] -= s * nrm[j, 0]
            xx[c + 1] -= s * nrm[j, 1]
            xx[c + 2] -= s * nrm[j, 2]
            s = 1.0 * la * im[2]
            xx[6] += s * nrm[j, 0]
            xx[7] += s * nrm[j, 1]
            xx[8] += s * nrm[j, 2]
        else:
            xx[3 * b + 2] += 1.0 * la * im[b]


# -- the LCP (lcp.solve_lcp) -------------------------------------------------------------------
def _solve_subset(A: F, c: F, idx: I, n: int, x: F) -> bool:
    if n == 1:
        a = A[idx[0], idx[0]]
        if a <= 1e-15:
            return False
        x[0] = -c[idx[0]] / a
        return True
    if n == 2:
        i, j = idx[0], idx[1]
        a, b, d = A[i, i], A[i, j], A[j, j]
        det = a * d - b * b
        if det <= 1e-15 * (a * d + 1e-300):
            return False
        x[0] = (-c[i] * d + b * c[j]) / det
        x[1] = (-a * c[j] + b * c[i]) / det
        return True
    m = np.empty((n, n + 1))
    for r in range(n):
        for s in range(n):
            m[r, s] = A[idx[r], idx[s]]
        m[r, n] = -c[idx[r]]
    for col in range(n):
        piv = col
        best = abs(m[col, col])
        for r in range(col + 1, n):
            if abs(m[r, col]) > best:
                best = abs(m[r, col])
                piv = r
        if abs(m[piv, col]) < 1e-12:
            return False
        if piv != col:
            for s in range(n + 1):
                m[col, s], m[piv, s] = m[piv, s], m[col, s]
        pv = m[col, col]
        for r in range(col + 1, n):
            f = m[r, col] / pv
            if f != 0.0:
                for s in range(col, n + 1):
                    m[r, s] -= f * m[col, s]
    for r in range(n - 1, -1, -1):
        acc = m[r, n]
        for s in range(r + 1, n):
            acc -= m[r, s] * x[s]
        x[r] = acc / m[r, r]
    return True


def _check(A: F, c: F, k: int, mask: int, tol: float, free: int, lam: F) -> bool:
    idx = np.empty(k, dtype=np.int64)
    n = 0
    for i in range(k):
        lam[i] = 0.0
        if mask >> i & 1:
            idx[n] = i
            n += 1
    if n:
        xs = np.empty(n)
        if not _solve_subset(A, c, idx, n, xs):
            return False
        for j in range(n):
            i = idx[j]
            v = xs[j]
            if free >> i & 1:
                lam[i] = v
                continue
            if v < -tol:
                return False
            lam[i] = v if v > 0.0 else 0.0
    for i in range(k):
        if not mask >> i & 1:
            w = c[i]
            for jj in range(n):
                j = idx[jj]
                w += A[i, j] * lam[j]
            if w < -tol:
                return False
    return True


def _lcp(A: F, c: F, k: int, first: int, free: int, lam: F) -> int:
    """``lam`` in place; the active set (:func:`.lcp.solve_lcp`, ``first = -1``: none)."""
    scale = 1.0
    for i in range(k):
        if abs(c[i]) > scale:
            scale = abs(c[i])
    tol = 1e-9 * scale
    while True:
        fits = 0 <= first < (1 << k) and first & free == free
        if fits and _check(A, c, k, first, tol, free, lam):
            return first
        for j in range(1 << k):
            mask = ORDERS[k, j]
            if mask == first or mask & free != free:
                continue
            if _check(A, c, k, mask, tol, free, lam):
                return int(mask)
        if free == 0:
            break
        free = 0  # rank-deficient bilateral rows: as unilateral ones
    # projected Gauss-Seidel
    for i in range(k):
        lam[i] = 0.0
    for _ in range(500):
        for i in range(k):
            a = A[i, i]
            if a <= 1e-15:
                continue
            w = c[i]
            for j in range(k):
                w += A[i, j] * lam[j]
            v = lam[i] - w / a
            lam[i] = v if v > 0.0 else 0.0
    out = 0
    for i in range(k):
        if lam[i] > 0.0:
            out |= 1 << i
    return out


def _accelerations(
    p: F, v: F, forces: F, ids: I, k: int, pr: F, warm: I, bias: F, acc: F, lam: F
) -> None:
    """constraints.accelerations: ``acc`` and ``lam`` (length ``k``) in place."""
    im = pr[P_IM : P_IM + 3]
    if k == 2 and ids[0] == 0 and ids[1] == 1:
        _two_cables(p, v, forces, im, bias[0], bias[1], acc, lam)
        return
    for b in range(3):
        for j in range(3):
            acc[3 * b + j] = forces[3 * b + j] * im[b]
    if k == 0:
        return
    kind = np.empty(k, dtype=np.int64)
    body = np.empty(k, dtype=np.int64)
    nrm = np.empty((k, 3))
    dist = np.empty(k)
    _rows(p, ids, k, kind, body, nrm, dist)
    c = np.empty(k)
    _rates(k, kind, body, nrm, acc, c)
    for j in range(k):
        if kind[j] == 0:
            b = 3 * body[j]
            ux, uy, uz = v[b] - v[6], v[b + 1] - v[7], v[b + 2] - v[8]
            along = nrm[j, 0] * ux + nrm[j, 1] * uy + nrm[j, 2] * uz
            c[j] -= (ux * ux + uy * uy + uz * uz - along * along) / dist[j]
    for j in range(k):
        c[j] += bias[j]
    A = np.empty((k, k))
    _inv_mass(k, kind, body, nrm, im, A)
    key = 0
    for j in range(k):
        key |= 1 << ids[j]
    warm[key] = _lcp(A, c, k, warm[key], 0, lam)
    warm[32] = 1
    _apply(k, kind, body, nrm, lam, acc, im)


def _two_cables(p: F, v: F, forces: F, im: F, bias0: float, bias1: float, acc: F, lam: F) -> None:
    i0, i1, io = im[0], im[1], im[2]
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
        if c0 <= 0.0 and c1 - A01 * c0 / A00 >= 0.0:
            l0, l1 = -c0 / A00, 0.0
        elif c1 <= 0.0 and c0 - A01 * c1 / A11 >= 0.0:
            l0, l1 = 0.0, -c1 / A11
        else:
            l0 = l1 = 0.0
    s0, s1 = l0 * i0, l1 * i1
    acc[0], acc[1], acc[2] = a0x - s0 * n0x, a0y - s0 * n0y, a0z - s0 * n0z
    acc[3], acc[4], acc[5] = a1x - s1 * n1x, a1y - s1 * n1y, a1z - s1 * n1z
    acc[6] = aox + io * (l0 * n0x + l1 * n1x)
    acc[7] = aoy + io * (l0 * n0y + l1 * n1y)
    acc[8] = aoz + io * (l0 * n0z + l1 * n1z)
    lam[0], lam[1] = l0, l1


def _violations(p: F, pr: F, ids: I, gaps: F) -> int:
    k = 0
    for i in range(2):
        b = 3 * i
        rx, ry, rz = p[b] - p[6], p[b + 1] - p[7], p[b + 2] - p[8]
        gap = pr[P_LEN + i] - math.sqrt(rx * rx + ry * ry + rz * rz)
        if gap < POS_TOL:
            ids[k], gaps[k] = i, gap
            k += 1
    if pr[P_GROUND] != 0.0:
        for b in range(3):
            gap = p[3 * b + 2] - pr[P_ZREST + b]
            if gap < POS_TOL:
                ids[k], gaps[k] = 2 + b, gap
                k += 1
    return k


def _project(
    p: F, v: F, active: int, pr: F, imp: F,
    ids: I, gaps: F, kind: I, body: I, nrm: F, dist: F, lam: F, A: F, c: F,
) -> bool:  # fmt: skip
    """solver.project: in place; ``imp[cid]`` the velocity impulses; True if any is > 0.

    ``ids`` ... ``c``: scratch arrays of 5 (``nrm`` 5 x 3, ``A`` 5 x 5), the caller's.
    """
    im = pr[P_IM : P_IM + 3]
    k = _violations(p, pr, ids, gaps)
    if k == 0:
        return False
    _rows(p, ids, k, kind, body, nrm, dist)
    for _ in range(4):
        worst = -min_of(gaps, k)
        free = 0
        if active:
            for j in range(k):
                if active >> ids[j] & 1:
                    free |= 1 << j
                    if gaps[j] > worst:
                        worst = gaps[j]
        if worst < PROJ_TOL:
            break
        _inv_mass(k, kind, body, nrm, im, A)
        _lcp(A, gaps, k, -1, free, lam)
        _apply(k, kind, body, nrm, lam, p, im)
        k = _violations(p, pr, ids, gaps)
        if k == 0:
            return False
        _rows(p, ids, k, kind, body, nrm, dist)
    _rates(k, kind, body, nrm, v, c)
    if min_of(c, k) >= -VEL_PROJ_TOL:
        return False
    _inv_mass(k, kind, body, nrm, im, A)
    _lcp(A, c, k, -1, 0, lam)
    _apply(k, kind, body, nrm, lam, v, im)
    anyimp = False
    for j in range(k):
        if lam[j] > 0.0:
            imp[ids[j]] = lam[j]
            anyimp = True
    return anyimp


def min_of(a: F, k: int) -> float:
    """``min(a[:k])`` as Python's ``min`` picks it (the first of equal values)."""
    m = a[0]
    for j in range(1, k):
        if a[j] < m:
            m = a[j]
    return float(m)


def advance(x: F, pr: F, warm: I, normals: F, n: int) -> int:
    """Take up to ``n`` steps of :meth:`World.step <sim_bridge.physics.World.step>` on ``x``.

    Stops early, returning the steps taken, when the block of wind ``normals`` runs out
    (the caller draws the next one) or the state stops being finite (the caller raises).
    """
    dt = pr[P_DT]
    g = pr[P_G]
    inv_dt = 1.0 / dt
    h = 0.5 * dt
    forces = np.empty(9)
    a1 = np.empty(9)
    a2 = np.empty(9)
    pm = np.empty(9)
    vm = np.empty(9)
    p1 = np.empty(9)
    v1 = np.empty(9)
    lam = np.empty(5)
    lam2 = np.empty(5)
    bias = np.empty(5)
    ids = np.empty(5, dtype=np.int64)
    imp = np.empty(5)
    # the projection's scratch
    s_ids = np.empty(5, dtype=np.int64)
    s_gaps = np.empty(5)
    s_kind = np.empty(5, dtype=np.int64)
    s_body = np.empty(5, dtype=np.int64)
    s_nrm = np.empty((5, 3))
    s_dist = np.empty(5)
    s_lam = np.empty(5)
    s_A = np.empty((5, 5))
    s_c = np.empty(5)
    force = np.empty(5)
    for step in range(n):
        # -- wind (WindModel.step)
        if pr[P_WACT] != 0.0:
            k = int(x[WK])
            if k + 3 > normals.size:
                return step
            for j in range(3):
                x[GUST + j] = pr[P_WA + j] * x[GUST + j] + pr[P_WB + j] * normals[k + j]
                x[WIND + j] = pr[P_WMEAN + j] + x[GUST + j]
            x[WK] = k + 3
        wx, wy, wz = x[WIND], x[WIND + 1], x[WIND + 2]
        p = x[P : P + 9]
        v = x[V : V + 9]
        f0x, f0y, f0z = _quad_forces(
            x, pr, QUAD0, PQUAD0, v[0], v[1], v[2], wx, wy, wz, x[ONG] != 0.0, dt
        )
        f1x, f1y, f1z = _quad_forces(
            x, pr, QUAD0 + QUAD_N, PQUAD0 + PQUAD_N, v[3], v[4], v[5], wx, wy, wz,
            x[ONG + 1] != 0.0, dt,
        )  # fmt: skip
        fox = foy = 0.0
        foz = -pr[P_MASS + 2] * g
        if pr[P_DRAG] != 0.0:
            ax, ay, az = v[6] - wx, v[7] - wy, v[8] - wz
            c = -pr[P_CARGO_DRAG] * math.sqrt(ax * ax + ay * ay + az * az)
            c -= pr[P_CARGO_LIN]
            fox = c * ax
            foy = c * ay
            foz += c * az
        forces[0], forces[1], forces[2] = f0x, f0y, f0z - pr[P_MASS] * g
        forces[3], forces[4], forces[5] = f1x, f1y, f1z - pr[P_MASS + 1] * g
        forces[6], forces[7], forces[8] = fox, foy, foz
        # -- candidates (solver.candidates)
        k = 0
        for i in range(2):
            b = 3 * i
            rx, ry, rz = p[b] - p[6], p[b + 1] - p[7], p[b + 2] - p[8]
            dist = math.sqrt(rx * rx + ry * ry + rz * rz)
            if dist >= pr[P_LEN + i] - POS_TOL:
                rate = (rx * (v[b] - v[6]) + ry * (v[b + 1] - v[7]) + rz * (v[b + 2] - v[8])) / dist
                ids[k] = i
                bias[k] = -rate * inv_dt
                k += 1
        if pr[P_GROUND] != 0.0:
            for b in range(3):
                if p[3 * b + 2] <= pr[P_ZREST + b] + POS_TOL:
                    ids[k] = 2 + b
                    bias[k] = v[3 * b + 2] * inv_dt
                    k += 1
        # -- midpoint rule, two constrained stages
        _accelerations(p, v, forces, ids, k, pr, warm, bias, a1, lam)
        for j in range(9):
            pm[j] = p[j] + h * v[j]
            vm[j] = v[j] + h * a1[j]
        _accelerations(pm, vm, forces, ids, k, pr, warm, bias, a2, lam2)
        for j in range(9):
            p1[j] = p[j] + dt * vm[j]
            v1[j] = v[j] + dt * a2[j]
        flying = k == 2 and ids[0] == 0 and ids[1] == 1
        active = 0
        for j in range(k):
            if lam2[j] > 0.0:
                active |= 1 << ids[j]
        for j in range(5):
            imp[j] = 0.0
        impulses = _project(
            p1, v1, active, pr, imp, s_ids, s_gaps, s_kind, s_body, s_nrm, s_dist, s_lam, s_A, s_c
        )
        if flying and not impulses:
            x[TEN], x[TEN + 1] = lam2[0], lam2[1]
            x[NORM] = x[NORM + 1] = x[NORM + 2] = 0.0
        else:
            force[:] = 0.0
            for j in range(k):
                force[ids[j]] = lam2[j]
            for cid in range(5):
                if imp[cid] > 0.0:
                    force[cid] = force[cid] + imp[cid] / dt
            x[TEN], x[TEN + 1] = force[0], force[1]
            x[NORM], x[NORM + 1], x[NORM + 2] = force[2], force[3], force[4]
            # friction (solver.friction)
            if pr[P_GROUND] != 0.0:
                for b in range(3):
                    nb = x[NORM + b]
                    if nb <= 0.0:
                        continue
                    c3 = 3 * b
                    sx, sy = v1[c3], v1[c3 + 1]
                    speed = math.hypot(sx, sy)
                    if speed == 0.0:
                        continue
                    dv = pr[P_MU] * nb * dt * pr[P_IM + b]
                    if dv >= speed:
                        v1[c3] = v1[c3 + 1] = 0.0
                    else:
                        f = 1.0 - dv / speed
                        v1[c3] = sx * f
                        v1[c3 + 1] = sy * f
        for b in range(3):
            x[ONG + b] = 1.0 if x[NORM + b] > 0.0 else 0.0
        total = 0.0
        for j in range(9):
            x[ACC + j] = (v1[j] - v[j]) * inv_dt
            total += p1[j] + v1[j]
        for j in range(9):
            x[P + j] = p1[j]
            x[V + j] = v1[j]
        x[STEPS] += 1.0
        if not math.isfinite(total):
            x[DIVERGED] = 1.0
            return step + 1
    return n


_COMPILED: list[Callable[..., int] | None] = []


def available() -> bool:
    """Whether numba is installed (the world then steps compiled)."""
    from importlib.util import find_spec

    return find_spec("numba") is not None


def compiled_advance() -> Callable[[F, F, I, F, int], int] | None:
    """:func:`advance` compiled with numba (cached on disk), or ``None`` without numba."""
    if not _COMPILED:
        if not available():
            _COMPILED.append(None)
        else:
            import numba

            jit: Any = numba.njit(cache=True, nogil=True)
            g = globals()
            for name in (
                "_axis_torque", "_quad_forces", "_rows", "_inv_mass", "_rates", "_apply",
                "_solve_subset", "_check", "_lcp", "_accelerations", "_two_cables", "_violations",
                "_project", "min_of",
            ):  # fmt: skip
                g[name] = jit(g[name])
            _COMPILED.append(jit(advance))
    return _COMPILED[0]
