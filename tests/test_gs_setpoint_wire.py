"""The loop's own SET_ATTITUDE_TARGET frames, read back by pymavlink and by the router."""

from __future__ import annotations

import os
import socket

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mav  # noqa: E402

from groundstation.flight.setpoint_wire import (  # noqa: E402
    SETPOINT_COMPID,
    SetpointSocket,
    pack_attitude_target,
    x25_crc,
)


def test_the_checksum_is_mavlinks():
    from pymavlink.mavutil import x25crc

    rng = np.random.default_rng(3)
    for n in (0, 1, 7, 64):
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        assert x25_crc(data) == x25crc(data).crc


@pytest.mark.parametrize("seq", [0, 1, 255, 256 + 7])
def test_a_frame_pymavlink_reads_as_what_was_packed(seq):
    rng = np.random.default_rng(seq)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    frame = pack_attitude_target(seq, 245, SETPOINT_COMPID, 2, q, 0.4375, 123456789)
    parser = mav.MAVLink(None)
    (msg,) = parser.parse_buffer(frame)
    assert msg.get_type() == "SET_ATTITUDE_TARGET"
    assert (msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq()) == (245, 25, seq & 0xFF)
    assert (msg.target_system, msg.target_component, msg.type_mask) == (2, 1, 7)
    np.testing.assert_allclose(msg.q, q.astype(np.float32))
    assert msg.thrust == np.float32(0.4375) and msg.time_boot_ms == 123456789
    assert msg.body_roll_rate == msg.body_pitch_rate == msg.body_yaw_rate == 0.0


def test_one_flipped_bit_is_refused():
    frame = bytearray(pack_attitude_target(0, 245, 25, 1, (1.0, 0.0, 0.0, 0.0), 0.5))
    frame[20] ^= 0x04
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    assert [m.get_type() for m in parser.parse_buffer(bytes(frame))] == ["BAD_DATA"]


def test_the_socket_sends_one_frame_per_call_where_the_address_says():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    where: dict[str, tuple[str, int] | None] = {"now": None}
    out = SetpointSocket(lambda: where["now"], 245, 1)
    try:
        assert out.send((1.0, 0.0, 0.0, 0.0), 0.5) is False  # no router yet: not sent
        where["now"] = rx.getsockname()
        assert out.send((1.0, 0.0, 0.0, 0.0), 0.5, 10) and out.send((1.0, 0.0, 0.0, 0.0), 0.6, 20)
        parser = mav.MAVLink(None)
        got = [parser.parse_buffer(rx.recv(1024))[0] for _ in range(2)]
        assert [(m.get_seq(), m.time_boot_ms) for m in got] == [(0, 10), (1, 20)]
    finally:
        out.close()
        rx.close()
