"""Commands, modes, arming and the autopilot's own flying (takeoff, hold, land), in sim time."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink
from support.emulator import AutopilotHarness

from sim_bridge.autopilot.commands import FLOWN_MODES
from sim_bridge.config import VioConfig
from twinlift.px4 import FlightMode, MainMode, decode_custom_mode, encode_custom_mode

ACCEPTED, DENIED, UNSUPPORTED = (
    mavlink.MAV_RESULT_ACCEPTED,
    mavlink.MAV_RESULT_DENIED,
    mavlink.MAV_RESULT_UNSUPPORTED,
)


def test_px4_custom_mode_encoding_and_the_modes_flown() -> None:
    # PX4: custom_mode = main << 16 | sub << 24
    assert encode_custom_mode(4, 3) == 0x03040000
    assert decode_custom_mode(FlightMode.LAND.custom_mode) == (4, 6)
    assert decode_custom_mode(FlightMode.OFFBOARD.custom_mode) == (6, 0)
    assert FlightMode.from_main_sub(4, 3) is FlightMode.HOLD
    assert FlightMode.from_main_sub(4, 0) is FlightMode.HOLD
    assert FlightMode.from_main_sub(4, 2) is FlightMode.TAKEOFF
    assert FlightMode.from_main_sub(6, 0) is FlightMode.OFFBOARD
    assert FlightMode.from_main_sub(3, 0) is FlightMode.POSCTL
    # Modes PX4 has and the emulator does not fly.
    assert FlightMode.from_main_sub(MainMode.ACRO, 0) not in FLOWN_MODES
    assert FlightMode.from_main_sub(4, 5) not in FLOWN_MODES  # RTL
    assert FlightMode.from_main_sub(9, 0) is FlightMode.UNKNOWN
    assert {
        FlightMode.HOLD,
        FlightMode.POSCTL,
        FlightMode.TAKEOFF,
        FlightMode.LAND,
        FlightMode.OFFBOARD,
    } == FLOWN_MODES
    with pytest.raises(ValueError):
        encode_custom_mode(256, 0)


def _cmd(h: AutopilotHarness, i: int, command: int, *p: float, target: int | None = None):
    params = list(p) + [0.0] * (7 - len(p))
    h.send(i, h.encoder().command_long_encode(target or i + 1, 1, command, 0, *params))
    acks = [a for a in h.sent(i, "COMMAND_ACK") if a.command == command]
    return acks[-1].result if acks else None


def _heartbeat(h: AutopilotHarness, i: int):
    h.autopilots[i].send_heartbeat(h.world.t)
    return h.sent(i, "HEARTBEAT")[-1]


def test_every_command_gets_an_ack_with_the_right_result() -> None:
    h = AutopilotHarness()
    assert _cmd(h, 0, 31000) == UNSUPPORTED
    assert _cmd(h, 0, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH) == UNSUPPORTED
    assert _cmd(h, 0, 176, 1, 1, 0) == DENIED  # MANUAL: not emulated
    assert _cmd(h, 0, 176, 0, 4, 3) == DENIED  # no custom-mode flag
    assert _cmd(h, 0, 176, 1, 4, 3) == ACCEPTED
    assert _cmd(h, 0, 511, 9999, 1000) == DENIED  # not a stream this vehicle has
    assert _cmd(h, 0, 400, 1, 0, target=2) is None  # for another system: ignored, no ack
    assert h.autopilots[0].counters.wrong_target == 1
    c = h.autopilots[0].counters
    assert (c.commands_unsupported, c.commands_denied, c.commands_accepted) == (2, 3, 1)
    # COMMAND_INT goes the same way.
    h.send(0, h.encoder().command_int_encode(1, 1, 0, 21, 0, 0, 0, 0, 0, 0, 0, 0, 0.0))
    assert h.sent(0, "COMMAND_ACK")[-1].result == ACCEPTED  # NAV_LAND while armed


def test_requested_and_streamed_messages() -> None:
    h = AutopilotHarness()
    assert _cmd(h, 0, 512, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == ACCEPTED
    (ver,) = h.sent(0, "AUTOPILOT_VERSION")
    assert ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert _cmd(h, 0, 512, mavlink.MAVLINK_MSG_ID_HOME_POSITION) == ACCEPTED
    assert len(h.sent(0, "HOME_POSITION")) == 1
    h.sent(0)
    h.run(1.0)
    counts = {}
    for m in h.sent(0):
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    assert counts["ATTITUDE_QUATERNION"] == 100 and counts["LOCAL_POSITION_NED"] == 100
    assert counts["HEARTBEAT"] == 1 and counts["SYS_STATUS"] == 1
    assert counts["ODOMETRY"] == 30 and counts["EXTENDED_SYS_STATE"] == 5
    # SET_MESSAGE_INTERVAL: LOCAL_POSITION_NED at 20 Hz, then off, then default.
    assert _cmd(h, 0, 511, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50_000) == ACCEPTED
    h.run(1.0)
    assert len(h.sent(0, "LOCAL_POSITION_NED")) == 20
    assert _cmd(h, 0, 511, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, -1) == ACCEPTED
    h.run(0.5)
    assert h.sent(0, "LOCAL_POSITION_NED") == []
    assert _cmd(h, 0, 510, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED) == ACCEPTED
    assert h.sent(0, "MESSAGE_INTERVAL")[-1].interval_us == -1
    assert _cmd(h, 0, 511, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 0) == ACCEPTED
    h.run(0.5)
    assert len(h.sent(0, "LOCAL_POSITION_NED")) == 50


def test_telemetry_is_ned_and_matches_the_world() -> None:
    h = AutopilotHarness(positions=((1.0, 2.0, 3.0), (1.0, 3.5, 3.0)))
    h.run(0.2)
    lpos = h.sent(0, "LOCAL_POSITION_NED")[-1]
    # ENU (1, 2, 3) is NED (2, 1, -3).
    assert (lpos.x, lpos.y, lpos.z) == pytest.approx((2.0, 1.0, -3.0), abs=0.02)
    odo = h.sent(0, "ODOMETRY")[-1]
    assert (odo.x, odo.y, odo.z) == pytest.approx((2.0, 1.0, -3.0), abs=0.02)
    assert odo.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_VIO
    ext = h.sent(0, "EXTENDED_SYS_STATE")[-1]
    assert ext.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
    gpos = h.sent(0, "GLOBAL_POSITION_INT")[-1]
    assert gpos.lat > 47.0e7 and gpos.lon > 8.0e7  # north and east of the origin
    assert gpos.alt == pytest.approx(403_000, abs=30)


def test_arming_checks_on_the_ground() -> None:
    vio = VioConfig(latency_s=0.05, position_noise_m=0.0, velocity_noise_mps=0.0)
    h = AutopilotHarness(on_ground=True, vio=vio)
    ap = h.autopilots[0]
    # Before the first VIO estimate and the land detector: denied, with a reason.
    assert _cmd(h, 0, 400, 1) == DENIED
    assert any("Arming denied" in t.text for t in h.sent(0, "STATUSTEXT"))
    h.run(0.3)
    h.sent(0)
    ap.send_message(mavlink.MAVLINK_MSG_ID_SYS_STATUS, h.world.t)
    status = h.sent(0, "SYS_STATUS")[-1]
    assert status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
    assert _cmd(h, 0, 176, 1, 4, 6) == ACCEPTED  # LAND mode: arming not allowed there
    assert _cmd(h, 0, 400, 1) == DENIED
    assert _cmd(h, 0, 176, 1, 4, 3) == ACCEPTED
    assert _cmd(h, 0, 400, 1) == ACCEPTED
    assert _heartbeat(h, 0).base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert _cmd(h, 0, 400, 0) == ACCEPTED  # on the ground disarming is fine
    assert not ap.armed
    # Forced arming skips the checks (here: LAND mode).
    assert _cmd(h, 0, 176, 1, 4, 6) == ACCEPTED
    assert _cmd(h, 0, 400, 1, 21196) == ACCEPTED


def test_disarm_in_the_air_needs_force() -> None:
    h = AutopilotHarness()
    assert _cmd(h, 1, 400, 0) == DENIED
    assert h.autopilots[1].armed
    assert _cmd(h, 1, 400, 0, 21196) == ACCEPTED
    z0 = h.world.vehicles[1].position[2]
    h.run(0.3)
    assert h.world.vehicles[1].position[2] < z0 - 0.2  # motors off: it falls


def test_hover_start_holds_with_the_cargo() -> None:
    h = AutopilotHarness()
    p0 = [v.position.copy() for v in h.world.vehicles]
    h.run(5.0)
    for v, p in zip(h.world.vehicles, p0, strict=True):
        assert math.dist(v.position, p) < 0.05
    theta, _ = h.world.swing_angle()
    assert abs(math.degrees(theta)) < 1.0


def test_takeoff_hold_land_and_auto_disarm() -> None:
    h = AutopilotHarness(on_ground=True, params={"COM_DISARM_LAND": 1.0, "MIS_TAKEOFF_ALT": 2.5})
    aps = h.autopilots
    h.run(0.3)
    assert _cmd(h, 0, 22, 0, 0, 0, 0, 0, 0, 1.5) == DENIED  # disarmed
    for i in (0, 1):
        assert _cmd(h, i, 400, 1) == ACCEPTED
        # param7 NaN (as MAVSDK's takeoff()): MIS_TAKEOFF_ALT above home.
        assert _cmd(h, i, 22, 0, 0, 0, math.nan, 0, 0, math.nan) == ACCEPTED
    assert aps[0].mode == FlightMode.TAKEOFF
    z_home = [ap.home[2] for ap in aps]
    h.run(8.0, until=lambda: all(ap.mode == FlightMode.HOLD for ap in aps))
    assert all(ap.mode == FlightMode.HOLD for ap in aps)
    h.run(3.0)
    for i in range(2):
        z = h.world.vehicles[i].position[2]
        assert z - z_home[i] == pytest.approx(2.5, abs=0.15)
    assert h.world.cargo.position[2] > 0.5  # the cargo was lifted off the ground
    for i in (0, 1):
        assert _cmd(h, i, 21) == ACCEPTED
    h.sent(0)
    h.run(15.0, until=lambda: not any(ap.armed for ap in aps))
    assert not any(ap.armed for ap in aps), [ap.mode for ap in aps]
    assert all(v.on_ground for v in h.world.vehicles)
    assert all(ap.counters.auto_disarms == 1 for ap in aps)
    states = {m.landed_state for m in h.sent(0, "EXTENDED_SYS_STATE")}
    assert {mavlink.MAV_LANDED_STATE_LANDING, mavlink.MAV_LANDED_STATE_ON_GROUND} <= states


def test_no_takeoff_after_arming_disarms() -> None:
    h = AutopilotHarness(on_ground=True, params={"COM_DISARM_PRFLT": 2.0})
    h.run(0.3)
    assert _cmd(h, 0, 400, 1) == ACCEPTED
    h.run(1.5)
    assert h.autopilots[0].armed
    h.run(1.0)
    assert not h.autopilots[0].armed


def test_a_changed_interval_keeps_the_streams_common_phase():
    from sim_bridge.autopilot.streams import StreamSchedule
    from sim_bridge.config import TelemetryConfig

    s = StreamSchedule(TelemetryConfig())
    s.stagger(0.0, spacing=0.0)
    # The rate requests arrive mid-period, at different times: both streams stay on the
    # 10 ms grid the others share, so a tick finds attitude and position of one instant.
    assert s.set_interval("ATTITUDE_QUATERNION", 10_000, 0.0437)
    assert s.set_interval("LOCAL_POSITION_NED", 10_000, 0.0462)
    sent = {}
    for k in range(44, 80):
        for msgid in s.due(k * 1e-3):
            sent.setdefault(s.name_of(msgid), []).append(k)
    assert sent["ATTITUDE_QUATERNION"] == [50, 60, 70]
    assert sent["LOCAL_POSITION_NED"] == [50, 60, 70]
