"""The physics world: hover, cables (taut, slack, snapping), ground, energy, drag, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_bridge.physics import (
    World,
    WorldConfig,
    WorldStateError,
    command_from_thrust,
)

PAPER_START = [(-1.0, -0.3, 2.54), (-0.6, 1.0, 2.54)]  # the paper's indoor start, 1 m higher


def ideal(**extra) -> WorldConfig:
    """No drag, no wind (the default): only what the test is about."""
    return WorldConfig.from_dict({"drag": {"enabled": False}, **extra})


def tilt(q: np.ndarray) -> float:
    """Angle (rad) between body z and world z."""
    w, x, y, z = q
    return math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y))))


def test_hover_holds_with_cargo_hanging():
    world = World(ideal())
    world.reset(PAPER_START)
    start = [v.position.copy() for v in world.vehicles]
    cargo0 = world.cargo.position.copy()
    # The cargo hangs below, both cables taut, and the vehicles lean against the pull.
    assert all(t > 1.0 for t in world.cable_tensions)
    assert world.cargo.position[2] < min(p[2] for p in start) - 1.0
    assert all(tilt(v.attitude) > math.radians(1.0) for v in world.vehicles)
    worst = 0.0
    for _ in range(50):
        world.advance(0.1)
        worst = max(
            worst,
            *(np.abs(v.position - p).max() for v, p in zip(world.vehicles, start, strict=True)),
        )
    assert worst < 3e-3
    assert np.abs(world.cargo.position - cargo0).max() < 3e-3
    assert world.t == pytest.approx(5.0)
    # Static balance of the cargo: tensions carry its weight.
    n = [
        (v.position - world.cargo.position) / np.linalg.norm(v.position - world.cargo.position)
        for v in world.vehicles
    ]
    lift = sum(t * ni for t, ni in zip(world.cable_tensions, n, strict=True))
    assert lift == pytest.approx([0.0, 0.0, 0.43 * 9.8], abs=1e-6)


def test_hover_level_when_the_cable_pulls_straight_down():
    # Vehicles 5 cm apart: only the shorter cable is taut and hangs vertically.
    world = World(ideal())
    world.reset([(0.0, 0.0, 3.0), (0.05, 0.0, 3.0)])
    assert all(tilt(v.attitude) < 1e-9 for v in world.vehicles)
    v0, v1 = world.vehicles
    assert v0.thrust == pytest.approx((1.675 + 0.43) * 9.8)
    assert v1.thrust == pytest.approx(1.675 * 9.8)
    world.advance(5.0)
    for v, p in zip(world.vehicles, [(0.0, 0.0, 3.0), (0.05, 0.0, 3.0)], strict=True):
        assert np.abs(v.position - p).max() < 3e-3


def test_hover_start_too_low_for_the_cargo_leaves_it_resting_on_the_ground():
    # The paper's indoor start (z = 1.54 m) over a floor at z = 0: the cargo cannot hang.
    world = World(ideal())
    start = [(-1.0, -0.3, 1.54), (-0.6, 1.0, 1.54)]
    world.reset(start)
    assert world.cargo.on_ground and world.cargo.position[2] == pytest.approx(0.05)
    assert world.cable_tensions == (0.0, 0.0)
    assert all(tilt(v.attitude) < 1e-9 for v in world.vehicles)
    assert world.vehicles[0].thrust == pytest.approx(1.675 * 9.8)
    world.advance(2.0)
    assert world.cable_tensions == (0.0, 0.0) and world.cargo.on_ground
    for v, p in zip(world.vehicles, start, strict=True):
        assert np.abs(v.position - p).max() < 1e-6


def test_slack_cable_carries_exactly_zero_tension():
    world = World(ideal())
    world.reset([(0.0, 0.0, 3.0), (0.05, 0.0, 3.0)])
    for _ in range(1000):
        world.step()
        t0, t1 = world.cable_tensions
        assert t1 == 0.0
        assert t0 == pytest.approx(0.43 * 9.8, rel=1e-6)
    assert world.cable_slack == (False, True)
    d1 = np.linalg.norm(world.vehicles[1].position - world.cargo.position)
    assert d1 < 1.71 - 0.01


def test_cargo_thrown_up_flies_ballistically_then_snaps_taut():
    cfg = ideal(ground={"enabled": False})
    world = World(cfg)
    world.reset(PAPER_START)
    hold = [v.thrust for v in world.vehicles]
    p_c = world.cargo.position.copy()
    # Hold the vehicles with forces that exactly cancel their weights (cables slack).
    for i in range(2):
        world.set_external_force(i, (0.0, 0.0, 1.675 * 9.8))
    vel = np.array([0.2, -0.1, 2.0])
    world.set_state([v.position for v in world.vehicles], [(0, 0, 0), (0, 0, 0)], p_c, vel)
    flight = 0.0
    while world.cable_tensions == (0.0, 0.0) or world.t == 0.0:
        world.step()
        if world.cable_tensions != (0.0, 0.0):
            break
        flight = world.t
        expected = p_c + vel * flight + np.array([0.0, 0.0, -0.5 * 9.8 * flight**2])
        assert world.cargo.position == pytest.approx(expected, abs=1e-9)
        assert world.cargo.acceleration == pytest.approx([0.0, 0.0, -9.8], abs=1e-6)
    assert flight > 0.3  # it really flew
    # The snap is a plastic impact: cables never stretch, the tension spikes, then settles.
    peak = max(world.cable_tensions)
    assert peak > 10.0
    for _ in range(500):
        world.step()
        for i, v in enumerate(world.vehicles):
            assert np.linalg.norm(v.position - world.cargo.position) <= cfg.cables[i].length + 1e-9
    assert hold[0] > 0.0


def test_cargo_rests_on_the_ground_and_vehicles_sit_with_zero_thrust():
    world = World(ideal())
    world.reset([(-0.6, 0.2, 1.0), (0.6, 0.2, 1.0)], on_ground=True, yaw=(0.3, -0.5))
    start = [v.position.copy() for v in world.vehicles]
    cargo0 = world.cargo.position.copy()
    assert cargo0 == pytest.approx([0.0, 0.2, 0.05])
    assert start[0][2] == pytest.approx(0.10)
    for _ in range(2000):
        world.step()
    for v, p in zip(world.vehicles, start, strict=True):
        assert v.thrust == 0.0
        assert v.on_ground
        assert np.array_equal(v.position, p)
        assert np.array_equal(v.velocity, np.zeros(3))
    assert world.cargo.on_ground
    assert np.array_equal(world.cargo.position, cargo0)
    assert np.array_equal(world.cargo.velocity, np.zeros(3))
    assert world.cable_tensions == (0.0, 0.0)
    assert world.ground_forces == pytest.approx((1.675 * 9.8, 1.675 * 9.8, 0.43 * 9.8))
    # Yaw is kept on the ground.
    q = world.vehicles[0].attitude
    assert math.atan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2)) == (
        pytest.approx(0.3)
    )


def test_dropped_cargo_lands_without_bounce():
    world = World(ideal())
    world.reset([(-0.6, 0.0, 0.0), (0.6, 0.0, 0.0)], on_ground=True)
    vehicles = [v.position for v in world.vehicles]
    # Cargo 0.3 m above its resting height, cables slack.
    world.set_state(vehicles, [(0, 0, 0), (0, 0, 0)], (0.0, 0.0, 0.35))
    assert not world.cargo.on_ground
    world.advance(math.sqrt(2 * 0.3 / 9.8) + 0.002)
    for _ in range(300):
        world.step()
        c = world.cargo
        assert c.on_ground and c.position[2] == pytest.approx(0.05, abs=1e-9)
        assert c.velocity[2] == pytest.approx(0.0, abs=1e-12)


def test_friction_stops_a_sliding_cargo():
    cfg = ideal()
    world = World(cfg)
    world.reset([(-0.6, 0.0, 0.0), (0.6, 0.0, 0.0)], on_ground=True)
    vehicles = [v.position for v in world.vehicles]
    world.set_state(vehicles, [(0, 0, 0), (0, 0, 0)], (0.0, 0.0, 0.05), (1.0, 0.0, 0.0))
    mu = cfg.ground.friction
    t_stop = 1.0 / (mu * 9.8)
    world.advance(0.5 * t_stop)
    # Coulomb deceleration mu g while sliding.
    assert world.cargo.velocity[0] == pytest.approx(0.5, abs=0.01)
    world.advance(0.5 * t_stop + 0.01)
    c = world.cargo
    assert np.array_equal(c.velocity, np.zeros(3))
    # Sliding distance v^2 / (2 mu g), to within a step's worth.
    assert c.position[0] == pytest.approx(1.0 / (2 * mu * 9.8), abs=2e-3)
    world.advance(0.5)
    assert np.array_equal(world.cargo.velocity, np.zeros(3))


def test_take_off_lifts_the_cargo_off_the_ground():
    world = World(WorldConfig())
    world.reset([(-0.6, 0.0, 0.0), (0.6, 0.0, 0.0)], on_ground=True)
    v = world.config.vehicles[0]
    s = command_from_thrust((1.675 + 0.3) * 9.8, v.max_thrust, v.thrust_curve)
    for i in range(2):
        world.set_command(i, world.vehicles[i].attitude, s)
    world.advance(0.5)
    assert not world.vehicles[0].on_ground and world.vehicles[0].position[2] > 0.11
    assert world.cargo.on_ground and world.cable_tensions == (0.0, 0.0)
    lifted = None
    for _ in range(400):
        world.advance(0.01)
        if not world.cargo.on_ground and world.cargo.position[2] > 0.1:
            lifted = world.t
            break
    assert lifted is not None
    assert max(world.cable_tensions) > 0.0


def test_energy_is_conserved_without_drag():
    # Constant forces are conservative: E = T + m g z - F.x stays put while everything swings.
    cfg = ideal(ground={"enabled": False})
    world = World(cfg)
    world.reset(PAPER_START)
    rest = [v.thrust * _body_z(v.attitude) for v in world.vehicles]
    for i in range(2):
        world.set_external_force(i, rest[i])
    # Push the cargo across the vehicles' plane: a 16 deg swing, cables stay taut.
    vs = [v.position for v in world.vehicles]
    axis = (vs[1] - vs[0]) / np.linalg.norm(vs[1] - vs[0])
    down = np.array([0.0, 0.0, -1.0]) + axis[2] * axis
    across = np.cross(axis, down / np.linalg.norm(down))
    drift = np.array([0.1, 0.0, 0.0])
    world.set_state(vs, [drift, drift], world.cargo.position, 1.2 * across + drift)
    masses = [1.675, 1.675, 0.43]

    def energy() -> float:
        bodies = [*world.vehicles, world.cargo]
        e = sum(
            0.5 * m * b.velocity @ b.velocity + m * 9.8 * b.position[2]
            for m, b in zip(masses, bodies, strict=True)
        )
        return e - sum(f @ v.position for f, v in zip(rest, world.vehicles, strict=True))

    e0 = energy()
    kinetic0 = 0.5 * 0.43 * 1.2**2
    swings = []
    for _ in range(300):
        world.advance(0.01)
        swings.append(world.swing_angle()[0])
        assert min(world.cable_tensions) > 0.5
        assert abs(energy() - e0) < 1e-4 * kinetic0
    assert np.ptp(swings) > math.radians(25.0)


def _body_z(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


def test_drag_pushes_everything_downwind():
    cfg = WorldConfig.from_dict({"wind": {"mean": [4.0, 0.0, 0.0]}})
    world = World(cfg)
    world.reset(PAPER_START)
    world.advance(1.0)
    assert all(v.velocity[0] > 0.05 for v in world.vehicles)
    assert world.cargo.velocity[0] > 0.05
    # Without drag the same wind does nothing.
    calm = World(
        WorldConfig.from_dict({"wind": {"mean": [4.0, 0.0, 0.0]}, "drag": {"enabled": False}})
    )
    calm.reset(PAPER_START)
    calm.advance(1.0)
    assert all(np.abs(v.velocity).max() < 1e-6 for v in calm.vehicles)


def test_drag_opposes_motion_in_still_air():
    world = World(WorldConfig.from_dict({"ground": {"enabled": False}}))
    world.reset(PAPER_START)
    for i in range(2):
        world.set_external_force(i, (0.0, 0.0, 0.0))
    vs = [v.position for v in world.vehicles]
    vel = np.array([3.0, -2.0, 0.0])
    world.set_state(vs, [vel, vel], world.cargo.position, vel)
    world.step()
    # Everything falls freely except for drag, which slows the horizontal motion.
    for body in [*world.vehicles, world.cargo]:
        a_h = body.acceleration[:2]
        assert a_h @ vel[:2] < 0.0


def test_bad_input_is_rejected_with_clear_errors():
    world = World()
    with pytest.raises(WorldStateError, match="index"):
        world.set_command(2, (1, 0, 0, 0), 0.5)
    with pytest.raises(WorldStateError, match="thrust must be finite"):
        world.set_command(0, (1, 0, 0, 0), float("nan"))
    with pytest.raises(WorldStateError, match="zero norm"):
        world.set_command(1, (0, 0, 0, 0), 0.5)
    with pytest.raises(WorldStateError, match="attitude"):
        world.set_command(1, (1, 0, 0), 0.5)
    with pytest.raises(WorldStateError, match="cannot reach"):
        world.reset([(0, 0, 5), (4, 0, 5)])
    with pytest.raises(WorldStateError, match="more than its cable"):
        world.reset([(0, 0, 0), (4, 0, 0)], on_ground=True)
    with pytest.raises(WorldStateError, match="vehicle 1 at z = 0.050 m is below"):
        world.reset([(0, 0, 1.0), (1, 0, 0.05)])
    with pytest.raises(WorldStateError, match="positions\\[1\\]"):
        world.reset([(0, 0, 3), (1, float("inf"), 3)])
    with pytest.raises(WorldStateError, match="max_thrust"):
        World(WorldConfig.from_dict({"vehicles": [{"max_thrust": 15.0}, {}]})).reset(PAPER_START)
    with pytest.raises(WorldStateError, match="cable 0"):
        world.set_state([(0, 0, 3), (1, 0, 3)], [(0, 0, 0)] * 2, (0, 0, 0))
    # Out-of-range thrust is clamped like PX4 does, not an error.
    world.set_command(0, (1, 0, 0, 0), 1.7)
    world.step()


def test_advance_takes_whole_steps_and_time_does_not_drift():
    world = World()
    assert world.advance(0.01) == 10
    assert world.advance(0.0015) == 1
    assert world.advance(0.0) == 0
    for _ in range(1000):
        world.advance(0.01)
    assert world.t == pytest.approx(10.011, abs=1e-12)
    with pytest.raises(WorldStateError, match="duration"):
        world.advance(-1.0)


def _roll_after(world: World, seconds: float) -> float:
    """Roll (rad) of vehicle 0 ``seconds`` after a 10-degree roll step from level hover."""
    world.reset(PAPER_START)
    s = world.vehicles[0].thrust / world.config.vehicles[0].max_thrust
    half = math.radians(10.0) / 2.0
    world.set_command(
        0,
        (math.cos(half), math.sin(half), 0.0, 0.0),
        command_from_thrust(
            s * world.config.vehicles[0].max_thrust,
            world.config.vehicles[0].max_thrust,
            world.config.vehicles[0].thrust_curve,
        ),
    )
    world.advance(seconds)
    w, x, y, z = world.vehicles[0].attitude
    return math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))


def test_inner_loop_gain_set_in_flight_changes_the_response():
    stiff, soft = World(ideal()), World(ideal())
    assert soft.inner_loop_gain(0, "attitude_p", 0) == soft.config.inner_loop.attitude_p[0]
    soft.set_inner_loop_gain(0, "attitude_p", 0, 2.0)
    soft.set_inner_loop_gain(0, "rate_d", 2, 0.5)
    assert soft.inner_loop_gain(0, "attitude_p", 0) == 2.0
    assert soft.inner_loop_gain(0, "rate_d", 2) == 0.5
    # Only that vehicle and axis; reset keeps the new gain.
    assert soft.inner_loop_gain(1, "attitude_p", 0) == stiff.inner_loop_gain(1, "attitude_p", 0)
    assert soft.inner_loop_gain(0, "attitude_p", 1) == stiff.inner_loop_gain(0, "attitude_p", 1)
    roll_stiff, roll_soft = _roll_after(stiff, 0.15), _roll_after(soft, 0.15)
    assert soft.inner_loop_gain(0, "attitude_p", 0) == 2.0
    # A 4.5x softer attitude loop tracks the step much more slowly.
    assert roll_stiff > math.radians(7.0), math.degrees(roll_stiff)
    assert roll_soft < 0.6 * roll_stiff, (math.degrees(roll_soft), math.degrees(roll_stiff))


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((2, "rate_p", 0, 1.0), "index"),
        ((0, "rate_q", 0, 1.0), "gain must be one of"),
        ((0, "rate_p", 3, 1.0), "axis"),
        ((0, "rate_p", 0, float("nan")), "finite"),
        ((0, "rate_p", 0, "fast"), "number"),
        ((0, "attitude_p", 1, 0.0), "> 0"),
        ((1, "rate_i", 2, -0.1), ">= 0"),
    ],
)
def test_inner_loop_gain_bad_input_is_named(args, match):
    world = World()
    before = world.inner_loop_gain(0, "rate_p", 0)
    with pytest.raises(WorldStateError, match=match):
        world.set_inner_loop_gain(*args)
    assert world.inner_loop_gain(0, "rate_p", 0) == before
    # Zero is a valid integral or derivative gain.
    world.set_inner_loop_gain(1, "rate_i", 2, 0.0)
    assert world.inner_loop_gain(1, "rate_i", 2) == 0.0


def test_linear_cargo_drag_is_an_option_proportional_to_the_cargo_velocity():
    only_linear = {
        "rotor_drag": [0.0, 0.0, 0.0],
        "vehicle_cd_area": [0.0, 0.0, 0.0],
        "cargo_cd_area": 0.0,
        "cargo_linear_drag": 0.5,
    }
    for drag, expected in (
        (only_linear, -0.5 / 0.43),
        ({**only_linear, "cargo_linear_drag": 0.0}, 0.0),
    ):
        world = World(WorldConfig.from_dict({"ground": {"enabled": False}, "drag": drag}))
        world.reset(PAPER_START)
        for i in range(2):
            world.set_external_force(i, (0.0, 0.0, 0.0))
        vel = np.array([2.0, -1.0, 0.0])
        world.set_state([v.position for v in world.vehicles], [vel, vel], world.cargo.position, vel)
        world.step()
        # Only the cargo feels the air (the taut cables share it with the vehicles): the
        # momentum of the three bodies changes at -c v_cargo.
        masses = (1.675, 1.675, 0.43)
        bodies = (*world.vehicles, world.cargo)
        dp = sum(m * b.acceleration[:2] for m, b in zip(masses, bodies, strict=True))
        assert dp == pytest.approx(0.43 * expected * vel[:2], rel=1e-6, abs=1e-9)


def test_rotor_drag_holds_its_coefficient_at_the_hover_thrust_with_the_cargo():
    from sim_bridge.physics.quadrotor import Quadrotor
    from sim_bridge.physics.vehicle import command_from_thrust

    cfg = WorldConfig.from_dict(
        {"drag": {"rotor_drag": [0.3, 0.3, 0.0], "vehicle_cd_area": [0, 0, 0]}}
    )
    v = cfg.vehicles[0]
    hover = (v.mass + 0.5 * cfg.cargo.mass) * cfg.g  # 18.5 N for the paper's vehicles

    def drag_x(hover_thrust: float | None, thrust: float) -> float:
        quad = Quadrotor(v, cfg.inner_loop, cfg.motors, cfg.drag, cfg.g, cfg.dt, hover_thrust)
        quad.reset((1.0, 0.0, 0.0, 0.0), command_from_thrust(thrust, v.max_thrust, v.thrust_curve))
        fx, _, _ = quad.forces(1.0, 0.0, 0.0, 0.0, 0.0, 0.0, False, cfg.dt)
        return fx

    # At the hover thrust the configured coefficient, elsewhere scaled by sqrt(T / T_hover).
    assert drag_x(hover, hover) == pytest.approx(-0.3, rel=1e-6)
    assert drag_x(hover, 0.5 * hover) == pytest.approx(-0.3 * math.sqrt(0.5), rel=1e-6)
    # The world passes each vehicle's hover thrust in the formation, not its own weight.
    world = World(cfg)
    world.reset(PAPER_START)
    assert [q._hover_thrust for q in world._quads] == pytest.approx([hover, hover])
