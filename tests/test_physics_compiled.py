"""The compiled world's steps (sim_bridge/physics/kernel.py) against the Python objects.

Both engines must give the same trajectories to the last bit: flying with taut cables,
in gusts across the wind's blocks of random numbers, slack cables and snaps, landed and
taking off (ground contacts, friction, the general LCP), an inner-loop gain changed in
flight, the Python and the compiled steps interleaved.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sim_bridge.physics import World, WorldConfig, WorldStateError
from sim_bridge.physics.compiled import KNOWN_FIELDS, supported
from sim_bridge.physics.kernel import available

pytestmark = pytest.mark.skipif(not available(), reason="numba is not installed")

GUSTY = {"wind": {"mean": [3.0, 0.0, 0.0], "gust_std": [1.0, 1.0, 0.3]}}
START = [(-1.0, -0.3, 2.54), (-0.6, 1.0, 2.54)]


def snapshot(w: World) -> np.ndarray:
    """Everything the world shows, as one row; the tensions first, the contacts last."""
    v0, v1 = w.vehicles
    parts = [
        w.cable_tensions,
        v0.position, v0.velocity, v0.acceleration, v0.attitude, v0.body_rates, [v0.thrust],
        v1.position, v1.velocity, v1.attitude, v1.body_rates, [v1.thrust],
        w.cargo.position, w.cargo.velocity, w.ground_forces, w.wind,
        w.inner_loop_integral(0), w.inner_loop_integral(1), [w.t],
        [v0.on_ground, v1.on_ground, w.cargo.on_ground],
    ]  # fmt: skip
    return np.concatenate([np.asarray(p, dtype=float).ravel() for p in parts])


def fly(engine: str, cfg: WorldConfig, script, ticks: int, *, on_ground: bool = False):
    w = World(cfg, seed=3, engine=engine)
    w.reset(START, on_ground=on_ground)
    out = []
    for k in range(ticks):
        script(w, k)
        w.advance(0.01)
        out.append(snapshot(w))
    return w, np.array(out)


def sway(w: World, k: int) -> None:
    """Tilts and thrusts that swing the cargo and keep the cables mostly taut."""
    a = 0.06 * math.sin(k / 15.0)
    w.set_command(0, (math.cos(a), math.sin(a), 0.02, 0.0), 0.53 + 0.04 * math.sin(k / 7.0))
    w.set_command(1, (math.cos(a), -math.sin(a), 0.03, 0.01), 0.52)


def assert_same(cfg: WorldConfig, script, ticks: int, **kw) -> tuple[World, np.ndarray]:
    wp, a = fly("python", cfg, script, ticks, **kw)
    wc, b = fly("compiled", cfg, script, ticks, **kw)
    assert wp.engine == "python" and wc.engine == "compiled"
    np.testing.assert_array_equal(a, b)
    return wc, b


def test_flying_with_taut_cables_is_bit_identical():
    assert_same(WorldConfig(), sway, 300)


def test_gusts_across_blocks_of_random_numbers_are_bit_identical():
    # 4096 steps per block of normals: 5 s of 1 kHz steps cross one
    assert_same(WorldConfig.from_dict(GUSTY), sway, 500)


def test_slack_cables_and_snaps_are_bit_identical():
    def toss(w: World, k: int) -> None:
        # the cargo thrown up at 2.5 m/s: slack cables until it falls back and snaps them taut
        sway(w, k)
        if k == 10:
            v = w.vehicles
            w.set_state(
                [v[0].position, v[1].position],
                [v[0].velocity, v[1].velocity],
                w.cargo.position,
                (0.0, 0.0, 2.5),
                attitudes=[v[0].attitude, v[1].attitude],
            )

    _, traj = assert_same(WorldConfig(), toss, 120)
    tensions = traj[:, :2]  # the two cable tensions of snapshot()
    assert (tensions.min(axis=1) == 0.0).any(), "no cable went slack: the test proves nothing"


def test_landed_take_off_and_ground_contacts_are_bit_identical():
    def take_off(w: World, k: int) -> None:
        s = 0.0 if k < 20 else 0.62
        w.set_command(0, (1.0, 0.0, 0.0, 0.0), s)
        w.set_command(1, (0.999, 0.0, 0.04, 0.0), s)

    _, traj = assert_same(WorldConfig(), take_off, 250, on_ground=True)
    on_ground = traj[:, -3:]
    assert on_ground[0].all() and not on_ground[-1][:2].any(), "no take-off: nothing tested"


def test_a_gain_changed_in_flight_and_python_steps_between_are_bit_identical():
    def script(w: World, k: int) -> None:
        sway(w, k)
        if k == 50:
            w.set_inner_loop_gain(0, "rate_p", 0, 30.0)
        if k % 20 == 0:
            w.step()  # a Python step between compiled ones

    assert_same(WorldConfig.from_dict(GUSTY), script, 150)


def test_no_drag_and_an_external_force_are_bit_identical():
    def push(w: World, k: int) -> None:
        sway(w, k)
        w.set_external_force(1, (0.0, 0.0, 19.0) if 30 <= k < 60 else None)

    assert_same(WorldConfig.from_dict({"drag": {"enabled": False}}), push, 100)


def test_linear_cargo_drag_in_gusts_is_bit_identical():
    cfg = WorldConfig.from_dict({**GUSTY, "drag": {"cargo_linear_drag": 0.4}})
    wc, traj = assert_same(cfg, sway, 200)
    # the term acts: the same flight without it ends elsewhere
    _, plain = fly("compiled", WorldConfig.from_dict(GUSTY), sway, 200)
    assert not np.array_equal(traj[-1], plain[-1])


def test_the_kernel_knows_every_setting_of_the_configuration():
    # A setting added to a config class without teaching the kernel would send every
    # world to the slow path silently: add it to KNOWN_FIELDS once the kernel has it.
    cfg = WorldConfig()
    assert supported(cfg) is None
    parts = (cfg.vehicles[0], cfg.cargo, cfg.cables[0], cfg.drag, cfg.wind, cfg.ground)
    for obj in (cfg, *parts, cfg.inner_loop, cfg.motors):
        names = {f.name for f in dataclasses.fields(obj)}
        assert names <= KNOWN_FIELDS[type(obj).__name__]


def test_a_setting_the_kernel_does_not_know_keeps_python_steps_unless_at_its_default():
    drag = dataclasses.make_dataclass(
        "DragConfig",
        [(f.name, f.type, dataclasses.field(default=getattr(WorldConfig().drag, f.name)))
         for f in dataclasses.fields(WorldConfig().drag)]
        + [("cargo_linear", float, dataclasses.field(default=0.0))],
        frozen=True,
    )  # fmt: skip
    world = dataclasses.make_dataclass("WorldConfig", [("drag", object)], frozen=True)
    assert supported(world(drag())) is None
    why = supported(world(drag(cargo_linear=0.3)))
    assert why is not None and "world.drag.cargo_linear" in why


def test_engine_is_checked():
    with pytest.raises(WorldStateError, match="engine must be one of"):
        World(engine="fast")
