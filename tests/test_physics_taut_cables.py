"""Taut cables under changing forces: continuous tensions, no chattering contact.

Regression for a defect seen in the closed loop: with both cables taut and the
vehicles under the inner loop, the world dropped one cable from the LCP each
step (a gap rate or a drifted gap of a micrometre looked like "separating"),
the post-step projection then stopped the stretch as a plastic impulse, whose
reaction threw the other cable "separating" for the next step: the reported
tensions jumped between a few values (e.g. 3.59 N / 0 N) while the lengths
stayed exact. Here the lengths must stay exact, the tensions continuous, and
the tensions must be what the cargo's acceleration requires.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from groundstation.core.frames import quat_multiply
from sim_bridge.physics import World, WorldConfig

PAPER_START = [(-1.0, -0.3, 2.54), (-0.6, 1.0, 2.54)]  # the paper's indoor start, 1 m higher
TICK_STEPS = 10  # commands change every 10 ms (the ground station's rate), physics at 1 ms

# Tolerances (N unless stated), from the physics, not fitted to a run:
LENGTH_TOL = 1e-7  # m: an active cable is projected back when its gap exceeds 1e-9 m
# m_o (a_o + g e3) = T1 u1 + T2 u2 holds per step with the step's midpoint directions;
# using (before + after) / 2 positions differs from the world's midpoint by dt^2 a / 2
# (~5e-6 m), a direction error ~3e-6 rad times ~5 N of tension: 1e-4 N is 30x that.
IDENTITY_TOL = 1e-4
# Between two 1 ms steps the forces change through the 35 ms motor lag: a 1 % thrust
# command step moves the thrust by <= 0.03 * 0.35 N per step, and the tension by a
# fraction of that. 0.05 N is >= 10x that bound and ~50x below the chatter's jumps.
JUMP_TOL = 0.05
# Tension from the cargo's acceleration averaged over 5 steps (weights 1 2 2 2 1, which
# cancel any period-2 alternation exactly and change a smooth signal by ~dt^2 a''):
DEMAND_TOL = 0.02


def _ideal() -> WorldConfig:
    return WorldConfig.from_dict({"drag": {"enabled": False}, "ground": {"enabled": False}})


def _swung_world(theta_deg: float) -> World:
    """Hovering at the paper's start with the cargo swung by ``theta_deg`` about Q1->Q2, at rest."""
    world = World(_ideal())
    world.reset(PAPER_START)
    p1, p2 = (v.position for v in world.vehicles)
    axis = (p2 - p1) / np.linalg.norm(p2 - p1)
    r = world.cargo.position - p1
    along = (r @ axis) * axis
    perp = r - along
    th = math.radians(theta_deg)
    cargo = p1 + along + perp * math.cos(th) + np.cross(axis, perp) * math.sin(th)
    world.set_state([p1, p2], [(0.0, 0.0, 0.0)] * 2, cargo)
    return world


def _fly(world: World, command: Callable[[int], None], seconds: float) -> dict[str, np.ndarray]:
    """Run ``seconds``, calling ``command(tick)`` every 10 ms; record every physics step."""
    rec: dict[str, list] = {k: [] for k in ("x1", "x2", "xo", "ao", "T", "slack")}

    def sample() -> None:
        v1, v2 = world.vehicles
        c = world.cargo
        rec["x1"].append(v1.position)
        rec["x2"].append(v2.position)
        rec["xo"].append(c.position)
        rec["ao"].append(c.acceleration)
        rec["T"].append(world.cable_tensions)
        rec["slack"].append(world.cable_slack)

    sample()
    for tick in range(int(round(seconds * 100))):
        command(tick)
        for _ in range(TICK_STEPS):
            world.step()
            sample()
    return {k: np.asarray(v, dtype=float) for k, v in rec.items()}


def _unit(a: np.ndarray) -> np.ndarray:
    return a / np.linalg.norm(a, axis=1, keepdims=True)


def _check_taut_and_consistent(world: World, rec: dict[str, np.ndarray], skip: np.ndarray) -> None:
    """The assertions shared by the scenarios; ``skip[j]``: step j is next to a force step."""
    cfg = world.config
    mo, g = cfg.cargo.mass, cfg.g
    lengths = np.stack(
        [
            np.linalg.norm(rec["x1"] - rec["xo"], axis=1) - cfg.cables[0].length,
            np.linalg.norm(rec["x2"] - rec["xo"], axis=1) - cfg.cables[1].length,
        ],
        axis=1,
    )
    # Precondition: both cables taut all along (to 0.1 mm; the exact claim comes last).
    assert np.abs(lengths).max() < 1e-4

    T = rec["T"][1:]  # T[j]: over step j (positions j -> j + 1)
    slack = rec["slack"][1:]
    assert not slack.any(), f"a taut cable reported slack at steps {np.nonzero(slack)[0][:10]}"
    assert T.min() > 1.0  # each cable carries a good share of the cargo's weight

    # Per step: the reported tensions are the cable forces that accelerate the cargo.
    mid = {k: 0.5 * (rec[k][1:] + rec[k][:-1]) for k in ("x1", "x2", "xo")}
    u1 = _unit(mid["x1"] - mid["xo"])
    u2 = _unit(mid["x2"] - mid["xo"])
    need = mo * (rec["ao"][1:] + np.array([0.0, 0.0, g]))
    residual = np.linalg.norm(need - T[:, :1] * u1 - T[:, 1:] * u2, axis=1)
    assert residual.max() < IDENTITY_TOL

    # Continuous: no jumps between steps (except where the applied force itself steps).
    jumps = np.abs(np.diff(T, axis=0)).max(axis=1)
    ok = ~(skip[:-1] | skip[1:])
    assert jumps[ok].max() < JUMP_TOL, f"tension jumps {jumps[ok].max():.3f} N between steps"

    # Close to what the cargo's (smoothed) acceleration requires, solved per step.
    w = np.array([1.0, 2.0, 2.0, 2.0, 1.0]) / 8.0
    a_s = sum(w[k] * rec["ao"][1 + k : len(rec["ao"]) - 4 + k] for k in range(5))
    need_s = mo * (a_s + np.array([0.0, 0.0, g]))
    worst = 0.0
    for j in range(2, len(T) - 2):
        if skip[j - 2 : j + 3].any():
            continue
        N = np.column_stack([u1[j], u2[j]])
        demand, *_ = np.linalg.lstsq(N, need_s[j - 2], rcond=None)
        worst = max(worst, float(np.abs(demand - T[j]).max()))
    assert worst < DEMAND_TOL, f"tension {worst:.3f} N away from what the cargo's motion needs"

    # And no drift of the lengths: a tensioned cable is exactly at its length.
    assert np.abs(lengths).max() < LENGTH_TOL


def test_inner_loop_with_changing_commands_keeps_tensions_continuous():
    # Closed-loop-like: a swinging cargo (20 deg), attitude and thrust commands changing
    # every 10 ms around the hover command, motors lagging, both cables taut throughout.
    world = _swung_world(20.0)
    q0 = [v.attitude.copy() for v in world.vehicles]
    s0 = [world.command(0)[1], world.command(1)[1]]  # the hover command reset() chose
    rng = np.random.default_rng(11)

    def command(tick: int) -> None:
        for i in range(2):
            angle = math.radians(1.0) * rng.uniform(-1.0, 1.0)
            axis = rng.normal(size=2)
            axis /= np.linalg.norm(axis)
            s, c = math.sin(0.5 * angle), math.cos(0.5 * angle)
            dq = np.array([c, s * axis[0], s * axis[1], 0.0])
            world.set_command(
                i, quat_multiply(dq, q0[i]), s0[i] * (1.0 + 0.01 * rng.uniform(-1.0, 1.0))
            )

    rec = _fly(world, command, 4.0)
    _check_taut_and_consistent(world, rec, np.zeros(len(rec["T"]) - 1, dtype=bool))


def test_external_force_steps_keep_both_cables_taut_and_consistent():
    # The same swing with world-frame forces that step by ~0.2 N every 10 ms.
    world = _swung_world(20.0)
    hover = []
    for v in world.vehicles:
        w, x, y, z = v.attitude
        zb = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
        hover.append(v.thrust * zb)
    rng = np.random.default_rng(5)

    def command(tick: int) -> None:
        for i in range(2):
            world.set_external_force(i, hover[i] + 0.2 * rng.normal(size=3))

    rec = _fly(world, command, 4.0)
    n = len(rec["T"]) - 1
    # The tension legitimately steps with the force: the first step of every tick.
    skip = np.zeros(n, dtype=bool)
    skip[::TICK_STEPS] = True
    _check_taut_and_consistent(world, rec, skip)


@pytest.mark.parametrize("speed", [1e-5, 1e-3])
def test_slowly_opening_gap_is_closed_within_the_step_not_bounced(speed):
    # Hovering in equilibrium, the cargo drifts toward vehicle 2 so that only cable 2's gap
    # opens, at 10 um/s or 1 mm/s: the forces close that within one 1 ms step (their pull
    # would open ~6 mm/s of stretch rate per step), so the cable stays taut and the
    # tensions settle on the static ones, with no one-step slack and impact.
    world = World(_ideal())
    world.reset(PAPER_START)
    static = np.array(world.cable_tensions)
    p1, p2 = (v.position for v in world.vehicles)
    xo = world.cargo.position
    n1, n2 = _unit(np.array([p1 - xo, p2 - xo]))
    drift = n2 - (n2 @ n1) * n1  # along cable 2, not along cable 1
    world.set_state([p1, p2], [(0.0, 0.0, 0.0)] * 2, xo, speed * drift / np.linalg.norm(drift))
    T = []
    for _ in range(200):
        world.step()
        assert world.cable_slack == (False, False)
        T.append(world.cable_tensions)
    T = np.asarray(T)
    # Closing the gap rate within the first step costs at most m_eff * speed / dt.
    assert np.abs(T[0] - static).max() < 0.5 * speed / world.dt + 1e-6
    assert np.abs(T[1:] - static).max() < 1e-3
