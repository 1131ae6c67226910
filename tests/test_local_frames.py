"""One world frame from two local frames: the transform, its boundary, the [frames] table."""

from __future__ import annotations

import math

import numpy as np
import pytest

from groundstation.core.frames import enu_to_ned, q_enu_flu_to_ned_frd, quat_to_rotation
from groundstation.core.local_frame import IDENTITY, LocalFrame
from groundstation.flight.config import FlightConfig, FlightConfigError
from groundstation.flight.frames_config import frames_file_text, read_frames
from groundstation.flight.vehicle_link import attitude_to_world, telemetry_to_world, wire_attitude
from sim_bridge.config import DEFAULT_LOCAL_FRAMES, EmulatorConfig

RNG = np.random.default_rng(14)


def _yaw_q(deg: float) -> np.ndarray:
    h = math.radians(deg) / 2
    return np.array([math.cos(h), 0.0, 0.0, math.sin(h)])


def test_a_point_known_by_hand():
    # Local frame 2 m east of the world origin, turned 90 deg left: local x is world y.
    f = LocalFrame((2.0, 0.0, 0.0), 90.0)
    np.testing.assert_allclose(f.position_to_world([1.0, 0.0, 0.0]), [2.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(f.vector_to_world([1.0, 0.0, 0.5]), [0.0, 1.0, 0.5], atol=1e-12)
    # Through the link's boundary: local NED north 1 m = local ENU y 1 m = world -x 1 m.
    p, v = telemetry_to_world(f, (1.0, 0.0, -3.0), (0.0, 1.0, 0.0))
    np.testing.assert_allclose(p, [1.0, 0.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(v, [0.0, 1.0, 0.0], atol=1e-12)


def test_round_trips_and_attitudes():
    for _ in range(20):
        f = LocalFrame(tuple(RNG.uniform(-5, 5, 3)), float(RNG.uniform(-180, 180)))
        p = RNG.uniform(-3, 3, 3)
        np.testing.assert_allclose(f.position_to_local(f.position_to_world(p)), p, atol=1e-12)
        np.testing.assert_allclose(f.vector_to_local(f.vector_to_world(p)), p, atol=1e-12)
        q = RNG.normal(size=4)
        q /= np.linalg.norm(q)
        q = q if q[0] >= 0 else -q
        np.testing.assert_allclose(f.attitude_to_local(f.attitude_to_world(q)), q, atol=1e-12)
        # The body axes seen in the world are the local ones rotated by the frame's yaw.
        rw = quat_to_rotation(f.attitude_to_world(q))
        np.testing.assert_allclose(rw, f._rz() @ quat_to_rotation(q), atol=1e-12)
        # A setpoint out and the same attitude back in: the world attitude again.
        np.testing.assert_allclose(attitude_to_world(f, wire_attitude(q, f)), q, atol=1e-12)


def test_identity_is_the_old_boundary():
    q = _yaw_q(30.0)
    np.testing.assert_allclose(wire_attitude(q), q_enu_flu_to_ned_frd(q))
    assert IDENTITY.is_identity and not LocalFrame((0, 0, 0), 10).is_identity
    p, _ = telemetry_to_world(IDENTITY, enu_to_ned([1.0, 2.0, 3.0]), (0, 0, 0))
    np.testing.assert_allclose(p, [1.0, 2.0, 3.0])


def test_yaw_world_local():
    f = LocalFrame((0, 0, 0), 100.0)
    assert f.yaw_to_world(f.yaw_to_local(0.3)) == pytest.approx(0.3)
    assert f.yaw_to_world(0.0) == pytest.approx(math.radians(100))


def test_from_measurement_recovers_the_frame():
    truth = LocalFrame((0.7, -1.2, 0.0), -37.0)
    wa, wb = np.array([0.0, 0.0, 0.0]), np.array([1.6, 0.4, 0.0])
    la, lb = truth.position_to_local(wa), truth.position_to_local(wb)
    f = LocalFrame.from_measurement(wa, wb, la, lb)
    assert f.yaw_deg == pytest.approx(-37.0)
    np.testing.assert_allclose(f.origin, truth.origin, atol=1e-9)


def test_mission_frames_inline_and_calibration_file(tmp_path):
    frames = (LocalFrame((1.0, 2.0, 0.0), 15.0), LocalFrame((-1.0, 0.5, 0.0), -90.0))
    raw = {"frames": {"vehicles": [f.as_table() for f in frames]}}
    assert FlightConfig.from_raw(raw).frames == frames
    cal = tmp_path / "frames.toml"
    cal.write_text(frames_file_text(frames, {"note": "test"}))
    mission = tmp_path / "m.toml"
    mission.write_text("")
    assert read_frames({"frames": {"calibration": "frames.toml"}}, str(mission)) == frames
    assert read_frames({}) == (IDENTITY, IDENTITY)


@pytest.mark.parametrize(
    "frames, key",
    [
        ({"vehicles": [{"origin": [0, 0, 0]}]}, "frames.vehicles"),
        ({"vehicles": [{"yaw_deg": 900}, {}]}, "frames.vehicles[0].yaw_deg"),
        ({"vehicles": [{}, {"origni": [0, 0, 0]}]}, "frames.vehicles[1].origni"),
        ({"calibration": "missing.toml"}, "frames.calibration"),
    ],
)
def test_bad_frames_name_the_key(frames, key):
    with pytest.raises(FlightConfigError) as e:
        read_frames({"frames": frames}, "m.toml")
    assert e.value.key == key


def test_the_emulator_gives_each_vehicle_its_own_frame():
    cfg = EmulatorConfig()
    f1, f2 = (v.frame for v in cfg.vehicles)
    assert (f1, f2) == DEFAULT_LOCAL_FRAMES and f1 != f2
    assert not f1.is_identity and not f2.is_identity
    cfg = EmulatorConfig.from_dict({"vehicle2": {"local_origin": [1, 2, 0], "local_yaw_deg": 5}})
    assert cfg.vehicles[1].frame == LocalFrame((1.0, 2.0, 0.0), 5.0)
    assert cfg.vehicles[0].frame == DEFAULT_LOCAL_FRAMES[0]


def _reading(p, heading, spread=0.005, speed=0.0, tilt=1.0):
    from groundstation.flight.align import VehicleReading

    return VehicleReading(np.asarray(p, float), heading, spread, speed, tilt, 100)


def test_solve_frames_inverts_what_the_vehicles_report():
    from groundstation.flight.align import Placement, solve_frames

    truth = (LocalFrame((0.3, -0.2, 0.0), 25.0), LocalFrame((-0.5, 0.4, 0.0), -60.0))
    placed = (np.array([-0.8, 0.0, 0.0]), np.array([0.8, 0.0, 0.0]))
    headings = (0.0, 10.0)
    readings = [
        _reading(f.position_to_local(p), math.degrees(f.yaw_to_local(math.radians(h))))
        for f, p, h in zip(truth, placed, headings, strict=True)
    ]
    frames = solve_frames(Placement(placed, headings), readings)
    for got, want in zip(frames, truth, strict=True):
        assert got.yaw_deg == pytest.approx(want.yaw_deg)
        np.testing.assert_allclose(got.origin, want.origin, atol=1e-9)


@pytest.mark.parametrize(
    "kw, why",
    [({"spread": 0.2}, "not still"), ({"speed": 0.5}, "not still"), ({"tilt": 30}, "level")],
)
def test_solve_frames_refuses_untrustworthy_readings(kw, why):
    from groundstation.flight.align import AlignError, Placement, solve_frames

    placed = (np.zeros(3), np.array([1.6, 0.0, 0.0]))
    with pytest.raises(AlignError, match=why):
        solve_frames(Placement(placed, (0.0, 0.0)), [_reading([0, 0, 0], 0.0, **kw)] * 2)


def test_a_known_spacing_defines_the_world_from_the_placement():
    """Vehicles surveyed only by a tape measure: the world is the placement's, rigidly."""
    from groundstation.flight.align import solve_frames, spacing_placement

    rng = np.random.default_rng(7)
    # Where they really stand (a world nobody surveyed), and their own local frames.
    p1 = np.array([2.0, -1.0, 0.0])
    bearing = 35.0  # of the line vehicle 1 -> vehicle 2 in that world
    d = 1.6
    p2 = p1 + d * np.array([math.cos(math.radians(bearing)), math.sin(math.radians(bearing)), 0])
    true_headings = (bearing + 10.0, bearing - 20.0)
    truth = [
        LocalFrame(tuple(rng.uniform(-1, 1, 3)), float(rng.uniform(-180, 180))) for _ in range(2)
    ]
    readings = [
        _reading(f.position_to_local(p), math.degrees(f.yaw_to_local(math.radians(h))))
        for f, p, h in zip(truth, (p1, p2), true_headings, strict=True)
    ]
    frames = solve_frames(spacing_placement(d, (10.0, -20.0), height_m=0.0), readings)
    # Each vehicle is where the placement says, and both frames differ from the truth by one
    # rotation about up (-bearing) and one translation: the two vehicles share one world.
    for f, r, want in zip(frames, readings, ([0, 0, 0], [d, 0, 0]), strict=True):
        np.testing.assert_allclose(f.position_to_world(r.position), want, atol=1e-9)
    for f, t in zip(frames, truth, strict=True):
        assert math.remainder(f.yaw_deg - t.yaw_deg + bearing, 360.0) == pytest.approx(0, abs=1e-9)
    probe = rng.uniform(-3, 3, 3)  # one world point, seen through both vehicles' frames
    pairs = zip(frames, truth, strict=True)
    seen = [f.position_to_world(t.position_to_local(probe)) for f, t in pairs]
    np.testing.assert_allclose(seen[0], seen[1], atol=1e-9)


@pytest.mark.parametrize("spacing", [0.0, -1.0, math.nan, math.inf])
def test_a_spacing_must_be_a_positive_distance(spacing):
    from groundstation.flight.align import AlignError, spacing_placement

    with pytest.raises(AlignError, match="positive distance"):
        spacing_placement(spacing)
