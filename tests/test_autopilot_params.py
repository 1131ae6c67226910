"""The autopilot's parameters: table, PX4 encoding, PARAM protocol, effect on the vehicle."""

from __future__ import annotations

import math
import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink
from support.emulator import AutopilotHarness

from groundstation.core.frames import euler_from_quat_ned, q_enu_flu_to_ned_frd, quat_from_euler_ned
from sim_bridge.autopilot.params import (
    PARAM_TYPE_FLOAT,
    PARAM_TYPE_INT32,
    ParamSpec,
    ParamTable,
    decode_param_value,
    encode_param_value,
)
from sim_bridge.errors import ParamError


def test_table_checks_values() -> None:
    t = ParamTable(
        [
            ParamSpec("A_FLOAT", 0.5, 0.0, 1.0),
            ParamSpec("B_ENUM", 5, 0, 7, integer=True, allowed=(0, 4, 5)),
            ParamSpec("C_FIXED", 1, 1, 254, integer=True, read_only=True),
        ],
        {"A_FLOAT": 0.25},
    )
    assert t["A_FLOAT"] == 0.25 and t.names == ["A_FLOAT", "B_ENUM", "C_FIXED"]
    assert t.set("B_ENUM", 4) == 4
    for name, value in (("A_FLOAT", 1.5), ("A_FLOAT", math.nan), ("B_ENUM", 6), ("B_ENUM", 4.5)):
        with pytest.raises(ParamError, match=name):
            t.set(name, value)
    with pytest.raises(ParamError, match="read-only"):
        t.set("C_FIXED", 3)
    with pytest.raises(ParamError, match="unknown parameter"):
        ParamTable([ParamSpec("A", 1.0)], {"NOPE": 1.0})
    with pytest.raises(ValueError, match="16"):
        ParamSpec("THIS_NAME_IS_TOO_LONG", 1.0)
    # Stored as float32, as a client reads it back.
    assert t.set("A_FLOAT", 0.1) == struct.unpack("<f", struct.pack("<f", 0.1))[0]


def test_px4_bytewise_int_encoding() -> None:
    wire = encode_param_value(5, PARAM_TYPE_INT32)
    assert struct.pack("<f", wire) == struct.pack("<i", 5)  # the int's bytes, not 5.0
    assert decode_param_value(wire, PARAM_TYPE_INT32) == 5
    assert decode_param_value(encode_param_value(-3, PARAM_TYPE_INT32), PARAM_TYPE_INT32) == -3
    assert encode_param_value(0.75, PARAM_TYPE_FLOAT) == 0.75


def _param_value(h: AutopilotHarness, i: int, name: str):
    h.send(i, h.encoder().param_request_read_encode(i + 1, 1, name.encode(), -1))
    (pv,) = h.sent(i, "PARAM_VALUE")
    return pv


def test_param_protocol() -> None:
    h = AutopilotHarness()
    enc = h.encoder()
    h.send(0, enc.param_request_list_encode(1, 1))
    values = h.sent(0, "PARAM_VALUE")
    assert [v.param_index for v in values] == list(range(len(values)))
    assert all(v.param_count == len(values) for v in values)
    names = {v.param_id for v in values}
    for n in ("MPC_THR_HOVER", "THR_MDL_FAC", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MC_ROLLRATE_P"):
        assert n in names
    h.send(0, enc.param_request_read_encode(1, 1, b"", 3))
    assert h.sent(0, "PARAM_VALUE")[0].param_id == values[3].param_id
    loss = _param_value(h, 0, "COM_OF_LOSS_T")
    assert loss.param_value == pytest.approx(0.5)  # our default (PX4's is 1.0)
    act = _param_value(h, 0, "COM_OBL_RC_ACT")
    assert act.param_type == PARAM_TYPE_INT32 and decode_param_value(act.param_value, 6) == 5
    # A set answers with the value in force, taken or not.
    h.send(0, enc.param_set_encode(1, 1, b"COM_OF_LOSS_T", 0.75, PARAM_TYPE_FLOAT))
    assert h.sent(0, "PARAM_VALUE")[0].param_value == pytest.approx(0.75)
    h.send(0, enc.param_set_encode(1, 1, b"COM_OF_LOSS_T", -1.0, PARAM_TYPE_FLOAT))
    assert h.sent(0, "PARAM_VALUE")[0].param_value == pytest.approx(0.75)
    assert any("refused" in t.text for t in h.sent(0, "STATUSTEXT"))
    h.send(0, enc.param_set_encode(1, 1, b"NO_SUCH_PARAM", 1.0, PARAM_TYPE_FLOAT))
    assert h.sent(0, "PARAM_VALUE") == []
    assert h.autopilots[0].counters.param_sets_refused == 2
    # Vehicle 2 has its own table.
    assert _param_value(h, 1, "COM_OF_LOSS_T").param_value == pytest.approx(0.5)
    assert decode_param_value(_param_value(h, 1, "MAV_SYS_ID").param_value, 6) == 2


def _roll_after(h: AutopilotHarness, seconds: float) -> float:
    """Offboard roll step of 15 deg on vehicle 1; its roll after ``seconds`` (deg)."""
    enc = h.encoder()
    hover = h.autopilots[0].params["MPC_THR_HOVER"]
    level = quat_from_euler_ned(0.0, 0.0, math.radians(90))  # facing east, as the world starts
    for _ in range(5):
        h.send(0, enc.set_attitude_target_encode(0, 1, 1, 7, list(level), 0, 0, 0, hover))
        h.run(0.01)
    h.send(0, enc.command_long_encode(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0))
    assert h.sent(0, "COMMAND_ACK")[-1].result == mavlink.MAV_RESULT_ACCEPTED
    q = quat_from_euler_ned(math.radians(15), 0.0, math.radians(90))
    h.send(0, enc.set_attitude_target_encode(0, 1, 1, 7, list(q), 0, 0, 0, hover))
    h.run(seconds)
    return math.degrees(euler_from_quat_ned(q_enu_flu_to_ned_frd(h.world.vehicles[0].attitude))[0])


def test_inner_loop_gain_changes_the_response() -> None:
    stock = _roll_after(AutopilotHarness(), 0.08)
    soft = AutopilotHarness()
    enc = soft.encoder()
    soft.send(0, enc.param_set_encode(1, 1, b"MC_ROLL_P", 3.0, PARAM_TYPE_FLOAT))
    assert soft.sent(0, "PARAM_VALUE")[0].param_value == pytest.approx(3.0)
    slow = _roll_after(soft, 0.08)
    # A quarter of the attitude gain: clearly slower on the same step.
    assert slow < 0.7 * stock, (slow, stock)


def test_hover_thrust_parameter_describes_the_world() -> None:
    h = AutopilotHarness()
    v = h.world.config.vehicles[0]
    s = h.autopilots[0].params["MPC_THR_HOVER"]
    k = h.autopilots[0].params["THR_MDL_FAC"]
    assert k == pytest.approx(v.thrust_curve)
    assert v.max_thrust * ((1 - k) * s + k * s * s) == pytest.approx(
        v.mass * h.world.config.g, rel=1e-6
    )


def test_inner_loop_gains_go_through_the_worlds_public_setter() -> None:
    h = AutopilotHarness(params={"MC_PITCHRATE_P": 30.0})
    # The [emulator.params] override is flown from the start, on that vehicle's loop.
    assert h.world.inner_loop_gain(0, "rate_p", 1) == pytest.approx(30.0)
    assert h.world.inner_loop_gain(1, "rate_p", 1) == pytest.approx(30.0)
    enc = h.encoder()
    h.send(1, enc.param_set_encode(2, 1, b"MC_YAWRATE_D", 0.25, PARAM_TYPE_FLOAT))
    assert h.sent(1, "PARAM_VALUE")[-1].param_value == pytest.approx(0.25)
    assert h.world.inner_loop_gain(1, "rate_d", 2) == pytest.approx(0.25)
    assert h.world.inner_loop_gain(0, "rate_d", 2) == 0.0
    # A gain the world refuses (an attitude P of 0) is refused, the old value answered.
    before = h.world.inner_loop_gain(0, "attitude_p", 0)
    h.send(0, enc.param_set_encode(1, 1, b"MC_ROLL_P", 0.0, PARAM_TYPE_FLOAT))
    echo = h.sent(0, "PARAM_VALUE")[-1]
    assert echo.param_value == pytest.approx(before)
    assert h.autopilots[0].params["MC_ROLL_P"] == pytest.approx(before)
    assert h.world.inner_loop_gain(0, "attitude_p", 0) == before
    assert h.autopilots[0].counters.param_sets_refused == 1
    texts = [m.text for m in h.sent(0, "STATUSTEXT")]
    assert any("MC_ROLL_P" in t and "> 0" in t for t in texts), texts


def test_a_gain_the_world_refuses_in_the_mission_is_a_config_error() -> None:
    from sim_bridge.bridge import Bridge
    from sim_bridge.config import EmulatorConfig
    from sim_bridge.errors import EmulatorConfigError
    from sim_bridge.physics.world import World

    cfg = EmulatorConfig.from_dict(
        {"imu": {"enabled": False}, "truth": {"enabled": False}, "params": {"MC_ROLLRATE_P": 0.0}}
    )
    bridge = Bridge(World(), cfg.with_overrides(gcs_ports=(9, 9)), on_ground=False)
    with pytest.raises(EmulatorConfigError, match="emulator.params.*MC_ROLLRATE_P"), bridge:
        pass
    assert all(link.closed for link in bridge.links)  # closed on the error


def test_every_position_gain_has_its_parameter() -> None:
    from dataclasses import fields

    from sim_bridge.autopilot.position_control import PositionGains
    from sim_bridge.autopilot.px4_params import POSITION_PARAMS

    gains = sorted(f.name for f in fields(PositionGains))
    assert gains == sorted(field for field, *_ in POSITION_PARAMS.values())
