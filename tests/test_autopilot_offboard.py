"""Offboard control of the emulated autopilot, in sim time: validation, entry, loss failsafe."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink
from support.emulator import AutopilotHarness

from groundstation.core.frames import euler_from_quat_ned, q_enu_flu_to_ned_frd, quat_from_euler_ned
from sim_bridge.autopilot.setpoints import SetpointStream, Verdict, check_attitude_target
from twinlift.px4 import FlightMode

LEVEL = (1.0, 0.0, 0.0, 0.0)  # NED/FRD identity: level, facing north


@pytest.mark.parametrize(
    ("mask", "q", "thrust", "verdict"),
    [
        (0b111, LEVEL, 0.5, Verdict.ACCEPTED),
        (0b111, LEVEL, 1.5, Verdict.CLAMPED),
        (0b111, LEVEL, -0.2, Verdict.CLAMPED),
        (0b111, LEVEL, math.nan, Verdict.REJECTED),
        (0b111, (math.nan, 0, 0, 0), 0.5, Verdict.REJECTED),
        (0b111, (0.5, 0.0, 0.0, 0.0), 0.5, Verdict.REJECTED),
        (0b111, (0.0, 0.0, 0.0, 0.0), 0.5, Verdict.REJECTED),
        (0b0100_0111, LEVEL, 0.5, Verdict.NO_THRUST),
        (0b1000_0000, LEVEL, 0.5, Verdict.REJECTED),
        (0b0010_0111, LEVEL, 0.5, Verdict.REJECTED),
    ],
)
def test_setpoint_validation(mask, q, thrust, verdict) -> None:
    check = check_attitude_target(mask, q, thrust)
    assert check.verdict == verdict
    if check.flown:
        assert 0.0 <= check.thrust <= 1.0
    else:
        assert check.thrust is None and check.reason


def test_setpoint_converted_to_enu_flu() -> None:
    q_ned = quat_from_euler_ned(0.1, -0.2, 0.3)
    check = check_attitude_target(0b111, q_ned, 0.4)
    # Back through the one frames module: the round trip must be the identity.
    assert np.allclose(q_enu_flu_to_ned_frd(check.q_enu_flu), q_ned, atol=1e-12)
    # A slightly non-unit quaternion (float32 rounding) is normalised, not refused.
    check = check_attitude_target(0b111, np.array(q_ned) * 1.001, 0.4)
    assert check.verdict == Verdict.ACCEPTED
    assert np.linalg.norm(check.q_enu_flu) == pytest.approx(1.0)


def test_stream_liveness() -> None:
    s = SetpointStream()
    assert not s.is_live(0.0, 0.5) and s.age(0.0) == math.inf
    s.push(0.0, np.array(LEVEL), 0.5)
    assert not s.is_live(0.01, 0.5)  # one setpoint is not a stream
    s.push(0.02, np.array(LEVEL), 0.5)
    assert s.is_live(0.3, 0.5)
    assert not s.is_live(0.6, 0.5)  # older than the timeout


def _setpoint(h: AutopilotHarness, i: int, thrust: float, q=LEVEL, mask=0b111, target=None):
    enc = h.encoder()
    return h.send(
        i,
        enc.set_attitude_target_encode(0, target or i + 1, 1, mask, list(q), 0.0, 0.0, 0.0, thrust),
    )


def _set_mode(h: AutopilotHarness, i: int, main: int, sub: int = 0) -> int:
    h.send(i, h.encoder().command_long_encode(i + 1, 1, 176, 0, 1, main, sub, 0, 0, 0, 0))
    (ack,) = [a for a in h.sent(i, "COMMAND_ACK") if a.command == 176]
    return ack.result


def _stream(h: AutopilotHarness, i: int, thrust: float, seconds: float, rate: float = 100.0):
    steps = int(round(1.0 / (rate * h.world.dt)))
    end = h.world.t + seconds
    while h.world.t < end - 1e-9:
        _setpoint(h, i, thrust)
        for _ in range(steps):
            h.step()


def test_offboard_needs_a_live_stream() -> None:
    h = AutopilotHarness()
    assert _set_mode(h, 0, 6) == mavlink.MAV_RESULT_DENIED
    # Attitude without thrust is not an offboard signal.
    for _ in range(10):
        _setpoint(h, 0, 0.5, mask=0b0100_0111)
        h.run(0.01)
    assert _set_mode(h, 0, 6) == mavlink.MAV_RESULT_DENIED
    _stream(h, 0, 0.5, 0.1)
    assert _set_mode(h, 0, 6) == mavlink.MAV_RESULT_ACCEPTED
    assert h.autopilots[0].mode == FlightMode.OFFBOARD
    (hb,) = h.sent(0, "HEARTBEAT")[-1:]  # sent at once on the mode change
    assert hb.custom_mode == FlightMode.OFFBOARD.custom_mode


def test_offboard_setpoint_reaches_the_world_at_once() -> None:
    h = AutopilotHarness()
    hover = h.autopilots[0].params["MPC_THR_HOVER"]
    _stream(h, 0, hover, 0.1)
    assert _set_mode(h, 0, 6) == mavlink.MAV_RESULT_ACCEPTED
    # Facing east as the world starts (NED yaw 90 deg), rolled 10 deg right.
    q = quat_from_euler_ned(math.radians(10), 0.0, math.radians(90))
    assert _setpoint(h, 0, 0.6, q=q)  # True: a new world command, flown by the next step
    assert not _setpoint(h, 0, 0.6, q=q, target=2)  # for the other vehicle: ignored
    assert h.autopilots[0].counters.wrong_target == 1
    h.run(0.4)
    q_ned = q_enu_flu_to_ned_frd(h.world.vehicles[0].attitude)
    roll, _, yaw = euler_from_quat_ned(q_ned)
    assert math.degrees(roll) == pytest.approx(10.0, abs=1.5)
    assert math.degrees(yaw) == pytest.approx(90.0, abs=3.0)


@pytest.mark.parametrize(("action", "mode"), [(5, FlightMode.HOLD), (4, FlightMode.LAND)])
def test_loss_failsafe_fires_at_the_timeout(action: int, mode: FlightMode) -> None:
    h = AutopilotHarness(params={"COM_OBL_RC_ACT": action, "COM_OF_LOSS_T": 0.4})
    ap = h.autopilots[1]
    hover = ap.params["MPC_THR_HOVER"]
    _stream(h, 1, hover * 1.1, 0.2)
    assert _set_mode(h, 1, 6) == mavlink.MAV_RESULT_ACCEPTED
    _stream(h, 1, hover * 1.1, 0.5)
    _setpoint(h, 1, hover * 1.1)
    t_last = h.world.t
    h.sent(1)
    t_fs = h.run(2.0, until=lambda: ap.mode != FlightMode.OFFBOARD)
    assert ap.mode == mode
    assert 0.4 <= t_fs - t_last <= 0.4 + 3 * h.world.dt
    assert ap.counters.failsafes == 1
    texts = [m.text for m in h.sent(1, "STATUSTEXT")]
    assert "Failsafe: offboard signal lost" in texts
    # The failsafe flies: the vehicle neither falls nor flies away in the next second.
    z0 = h.world.vehicles[1].position[2]
    h.run(1.0)
    dz = h.world.vehicles[1].position[2] - z0
    if mode == FlightMode.HOLD:
        assert abs(dz) < 0.3, dz
    else:
        assert -0.8 < dz < -0.2, dz  # descending at about MPC_LAND_SPEED (0.5 m/s)


def test_garbage_setpoints_do_not_keep_offboard_alive() -> None:
    h = AutopilotHarness()
    ap = h.autopilots[0]
    _stream(h, 0, 0.5, 0.2)
    assert _set_mode(h, 0, 6) == mavlink.MAV_RESULT_ACCEPTED
    _setpoint(h, 0, 0.5)
    t_last = h.world.t
    # A stream of NaNs and non-unit quaternions: rejected, so the loss timer runs on.
    for k in range(60):
        _setpoint(h, 0, math.nan) if k % 2 else _setpoint(h, 0, 0.5, q=(2.0, 0.0, 0.0, 0.0))
        h.run(0.01)
        if ap.mode != FlightMode.OFFBOARD:
            break
    assert ap.mode == FlightMode.HOLD
    assert h.world.t - t_last == pytest.approx(0.5, abs=0.011)
    assert ap.counters.setpoints_rejected >= 40
