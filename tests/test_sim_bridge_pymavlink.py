"""Acceptance with pymavlink against the emulator process: parameters, failsafe, bad input.

One emulator (hover start, armed, HOLD) shared by the tests of this module;
each test talks to it through its own ``udpin`` socket on the vehicle's
ground-station port.
"""

from __future__ import annotations

import math
import socket
import struct
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink
from support.emulator import EmulatorProcess

from sim_bridge.autopilot.params import decode_param_value
from twinlift.px4 import FlightMode, decode_custom_mode

pytestmark = pytest.mark.timeout(120)

HOLD = FlightMode.HOLD.custom_mode
LAND = FlightMode.LAND.custom_mode
OFFBOARD = FlightMode.OFFBOARD.custom_mode


@pytest.fixture(scope="module")
def emulator():
    with EmulatorProcess("indoor", ["--hover", "--seed", "5"]) as emu:
        yield emu


class Gcs:
    """A pymavlink ground station on one vehicle's port."""

    def __init__(self, port: int, sysid: int) -> None:
        self.sysid = sysid
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=250, source_component=190
        )
        self.mav = self.conn.mav
        self.texts: list[str] = []

    def close(self) -> None:
        self.conn.close()

    def recv(self, kind: str, timeout: float = 3.0, cond=None):
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            msg = self.conn.recv_match(blocking=True, timeout=left)
            if msg is None:
                continue
            if msg.get_type() == "STATUSTEXT":
                self.texts.append(msg.text)
            if msg.get_type() == kind and (cond is None or cond(msg)):
                return msg
        raise AssertionError(f"no {kind} within {timeout} s")

    def heartbeat(self, timeout: float = 3.0, mode: int | None = None):
        return self.recv(
            "HEARTBEAT",
            timeout,
            lambda m: m.get_srcSystem() == self.sysid and (mode is None or m.custom_mode == mode),
        )

    def param(self, name: str):
        self.mav.param_request_read_send(self.sysid, 1, name.encode(), -1)
        return self.recv("PARAM_VALUE", cond=lambda m: m.param_id == name)

    def set_param(self, name: str, value: float, mav_type: int = mavlink.MAV_PARAM_TYPE_REAL32):
        if mav_type == mavlink.MAV_PARAM_TYPE_INT32:
            value = struct.unpack("<f", struct.pack("<i", int(value)))[0]  # PX4: bytewise
        self.mav.param_set_send(self.sysid, 1, name.encode(), value, mav_type)
        return self.recv("PARAM_VALUE", cond=lambda m: m.param_id == name)

    def command(self, command: int, *params: float, target: int | None = None):
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(target or self.sysid, 1, command, 0, *p)
        return self.recv("COMMAND_ACK", cond=lambda m: m.command == command)

    def attitude(self, thrust: float, q=(1.0, 0.0, 0.0, 0.0), type_mask: int = 0b111, target=None):
        self.mav.set_attitude_target_send(
            0, target or self.sysid, 1, type_mask, list(q), 0.0, 0.0, 0.0, thrust, [0.0] * 3
        )


@pytest.fixture
def gcs1(emulator):
    g = Gcs(emulator.gcs_ports[0], 1)
    g.heartbeat()
    yield g
    g.close()


@pytest.fixture
def gcs2(emulator):
    g = Gcs(emulator.gcs_ports[1], 2)
    g.heartbeat()
    yield g
    g.close()


def test_heartbeat_is_px4_quadrotor_in_hold(gcs1: Gcs) -> None:
    hb = gcs1.heartbeat()
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # hover start: armed
    assert decode_custom_mode(hb.custom_mode) == (4, 3)  # AUTO.LOITER
    assert gcs1.conn.flightmode == "LOITER"  # pymavlink's own PX4 decoding agrees


def test_params_read_and_set(gcs1: Gcs) -> None:
    from sim_bridge.physics.config import WorldConfig

    hover = gcs1.param("MPC_THR_HOVER")
    fac = gcs1.param("THR_MDL_FAC")
    v = WorldConfig().vehicles[0]
    # The parameters describe the world's thrust model: hover thrust lifts the vehicle alone.
    lift = v.max_thrust * (
        (1 - fac.param_value) * hover.param_value + fac.param_value * hover.param_value**2
    )
    assert lift == pytest.approx(v.mass * WorldConfig().g, rel=1e-5)
    assert fac.param_value == pytest.approx(v.thrust_curve)

    gcs1.mav.param_request_list_send(1, 1)
    first = gcs1.recv("PARAM_VALUE")
    names = {first.param_id}
    while len(names) < first.param_count:
        names.add(gcs1.recv("PARAM_VALUE").param_id)
    for required in ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MC_ROLL_P", "MC_PITCHRATE_P"):
        assert required in names

    echo = gcs1.set_param("MPC_XY_P", 1.25)
    assert echo.param_value == pytest.approx(1.25)
    assert gcs1.param("MPC_XY_P").param_value == pytest.approx(1.25)
    # Out of range: refused, the answer carries the value in force.
    assert gcs1.set_param("MPC_XY_P", 99.0).param_value == pytest.approx(1.25)
    # Integer parameter, PX4's bytewise encoding; an action the emulator does not fly is refused.
    act = gcs1.set_param("COM_OBL_RC_ACT", 6, mavlink.MAV_PARAM_TYPE_INT32)
    assert decode_param_value(act.param_value, act.param_type) == 5
    gcs1.set_param("MPC_XY_P", 0.95)


def test_inner_loop_gain_is_settable(gcs2: Gcs) -> None:
    echo = gcs2.set_param("MC_ROLL_P", 10.0)
    assert echo.param_value == pytest.approx(10.0)
    gcs2.set_param("MC_ROLL_P", 12.0)


def test_commands_acked_with_px4_results(gcs1: Gcs) -> None:
    assert gcs1.command(31337).result == mavlink.MAV_RESULT_UNSUPPORTED
    # Disarming in the air is refused without the force code.
    assert gcs1.command(400, 0.0).result == mavlink.MAV_RESULT_DENIED
    # Offboard without a setpoint stream is refused.
    assert gcs1.command(176, 1, 6, 0).result == mavlink.MAV_RESULT_DENIED
    assert gcs1.command(512, mavlink.MAVLINK_MSG_ID_HOME_POSITION).result == 0
    home = gcs1.recv("HOME_POSITION")
    assert home.z == pytest.approx(0.0, abs=1e-3)  # hover start: home on the ground below
    assert gcs1.command(512, 424242).result == mavlink.MAV_RESULT_DENIED
    # Message intervals are honoured: ATTITUDE at 50 Hz.
    assert gcs1.command(511, mavlink.MAVLINK_MSG_ID_ATTITUDE, 20000).result == 0
    first = gcs1.recv("ATTITUDE")
    t0, n = time.monotonic(), 0
    while time.monotonic() - t0 < 1.0:
        gcs1.recv("ATTITUDE")
        n += 1
    assert 40 <= n <= 60, n
    gcs1.command(511, mavlink.MAVLINK_MSG_ID_ATTITUDE, 0)
    assert first.time_boot_ms > 0
    # TIMESYNC is answered with our ts1.
    gcs1.mav.timesync_send(0, 123456789)
    ts = gcs1.recv("TIMESYNC", cond=lambda m: m.ts1 == 123456789)
    assert ts.tc1 > 0


def _offboard_then_stop(gcs: Gcs, expect_mode: int) -> float:
    hover = gcs.param("MPC_THR_HOVER").param_value
    thrust = min(0.9, hover * 1.12)  # roughly hover with half the cargo
    t_end = time.monotonic() + 0.3
    while time.monotonic() < t_end:
        gcs.attitude(thrust)
        time.sleep(0.01)  # the setpoint stream's own 100 Hz period, not a wait for a condition
    ack = gcs.command(176, 1, 6, 0)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    period, k, t0 = 0.01, 0, time.monotonic()
    got_offboard = False
    while time.monotonic() - t0 < 1.0:
        gcs.attitude(thrust)
        k += 1
        while (left := t0 + k * period - time.monotonic()) > 0:
            msg = gcs.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=left)
            if msg is not None and msg.custom_mode == OFFBOARD:
                got_offboard = True
    assert got_offboard, "heartbeat never showed OFFBOARD"
    gcs.attitude(thrust)
    t_last = time.monotonic()
    hb = gcs.heartbeat(timeout=3.0, mode=expect_mode)
    assert hb is not None
    return time.monotonic() - t_last


def test_setpoint_loss_triggers_hold_within_timeout(gcs1: Gcs) -> None:
    timeout = gcs1.param("COM_OF_LOSS_T").param_value
    delay = _offboard_then_stop(gcs1, HOLD)
    # Within COM_OF_LOSS_T + 0.1 s, and not before the timeout.
    assert timeout - 0.05 <= delay <= timeout + 0.1, delay
    assert "Failsafe: offboard signal lost" in gcs1.texts, gcs1.texts


def test_setpoint_loss_with_land_action(gcs2: Gcs) -> None:
    act = gcs2.set_param("COM_OBL_RC_ACT", 4, mavlink.MAV_PARAM_TYPE_INT32)
    assert decode_param_value(act.param_value, act.param_type) == 4
    gcs2.set_param("COM_OF_LOSS_T", 0.3)
    delay = _offboard_then_stop(gcs2, LAND)
    assert 0.25 <= delay <= 0.4, delay
    ext = gcs2.recv("EXTENDED_SYS_STATE")
    assert ext.landed_state == mavlink.MAV_LANDED_STATE_LANDING
    # Back to hold for the other tests.
    assert gcs2.command(176, 1, 4, 3).result == mavlink.MAV_RESULT_ACCEPTED
    gcs2.set_param("COM_OF_LOSS_T", 0.5)
    gcs2.set_param("COM_OBL_RC_ACT", 5, mavlink.MAV_PARAM_TYPE_INT32)


def test_bad_input_is_survived_and_counted(emulator: EmulatorProcess, gcs1: Gcs) -> None:
    host, port = emulator.vehicle_addresses[0]
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        enc = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
        good = enc.param_request_read_encode(1, 1, b"MPC_Z_P", -1).pack(enc)
        bad_crc = bytearray(good)
        bad_crc[-1] ^= 0xFF
        for data in (
            b"\x00garbage\xff" * 5,  # no frame at all
            good[:9],  # truncated
            bytes(bad_crc),  # corrupt checksum
            good[:5] + good,  # a truncated frame, then a good one in the same datagram
        ):
            raw.sendto(data, (host, port))
        # Wrong target system: a setpoint and a command meant for vehicle 2.
        gcs1.attitude(0.9, target=2)
        gcs1.mav.command_long_send(2, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)
        # Setpoints it must not fly.
        gcs1.attitude(math.nan)
        gcs1.attitude(0.5, q=(0.5, 0.0, 0.0, 0.0))
        gcs1.attitude(1.5)  # clamped
        gcs1.attitude(0.5, type_mask=0b0100_0111)  # thrust ignored: not an offboard signal
        # Still alive and answering.
        assert gcs1.param("MPC_Z_P").param_value == pytest.approx(1.0)
        status = gcs1.recv("SYS_STATUS", cond=lambda m: m.errors_count3 >= 2, timeout=3.0)
        assert status.errors_comm >= 2 and status.errors_count2 >= 2
        hb = gcs1.heartbeat()
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # the forced disarm was not ours
    finally:
        raw.close()
    stats = emulator.stop()
    v1 = stats["vehicles"][0]
    assert emulator.returncode == 0
    assert v1["link"]["bad_frames"] >= 2
    assert v1["link"]["truncated"] >= 1
    assert v1["autopilot"]["wrong_target"] >= 2
    assert v1["autopilot"]["setpoints_rejected"] >= 2
    assert v1["autopilot"]["setpoints_clamped"] >= 1
    assert v1["autopilot"]["setpoints_no_thrust"] >= 1
    assert v1["armed"]
