"""MavFramer and the per-direction counters: pure, no I/O."""

from __future__ import annotations

import random

import pytest
from pymavlink.dialects.v20 import all as mavlink

from onboard.framing import MavFramer, x25_crc
from onboard.stats import DirectionCounters


def _encoder(sysid: int = 1, compid: int = 1, *, signed: bool = False) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if signed:
        mav.signing.secret_key = bytes(range(32))
        mav.signing.link_id = 3
        mav.signing.timestamp = 123456
        mav.signing.sign_outgoing = True
    return mav


def _pack(mav: mavlink.MAVLink, msg, *, v1: bool = False) -> bytes:
    frame = bytes(msg.pack(mav, force_mavlink1=v1))
    mav.seq = (mav.seq + 1) % 256
    return frame


def _random_messages(rng: random.Random, n: int) -> list:
    out = []
    for i in range(n):
        kind = rng.randrange(5)
        if kind == 0:
            out.append(mavlink.MAVLink_heartbeat_message(2, 12, 129, rng.randrange(2**32), 4, 3))
        elif kind == 1:
            out.append(
                mavlink.MAVLink_attitude_message(
                    i, rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-3, 3), 0.0, 0.0, 0.0
                )
            )
        elif kind == 2:
            text = "".join(rng.choice("abc xyz") for _ in range(rng.randrange(1, 50)))
            out.append(mavlink.MAVLink_statustext_message(6, text.encode()))
        elif kind == 3:
            q = [rng.uniform(-1, 1) for _ in range(4)]
            out.append(mavlink.MAVLink_set_attitude_target_message(i, 1, 1, 7, q, 0, 0, 0, 0.5))
        else:
            # Zeros at the end: MAVLink 2 truncates the payload.
            out.append(mavlink.MAVLink_param_value_message(b"MPC_XY_P", 0.0, 9, 100, i))
    return out


def test_stream_split_anywhere_gives_back_every_byte() -> None:
    rng = random.Random(7)
    mav, mav_signed = _encoder(), _encoder(5, 191, signed=True)
    frames = [_pack(mav, m) for m in _random_messages(rng, 200)]
    frames += [_pack(mav, mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), v1=True)]
    frames += [_pack(mav_signed, m) for m in _random_messages(rng, 20)]
    rng.shuffle(frames)
    stream = b"".join(frames)
    framer = MavFramer(datagram=False)
    got: list[bytes] = []
    i = 0
    while i < len(stream):
        step = rng.randrange(1, 90)
        got += [f.raw for f in framer.feed(stream[i : i + step])]
        i += step
    assert got == frames
    assert framer.malformed_total == 0
    assert framer.dropped_bytes == 0


def test_signed_frame_passes_unchanged_with_its_signature() -> None:
    mav = _encoder(signed=True)
    frame = _pack(mav, mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    assert frame[2] & 0x01  # signed flag
    (got,) = MavFramer(datagram=True).feed(frame)
    assert got.raw == frame
    assert got.msg.get_type() == "HEARTBEAT"
    assert (got.sysid, got.compid, got.msgid) == (1, 1, 0)


def test_corrupt_crc_is_dropped_and_counted_once_neighbours_survive() -> None:
    mav = _encoder()
    msgs = _random_messages(random.Random(1), 5)
    frames = [_pack(mav, m) for m in msgs]
    bad = bytearray(frames[2])
    bad[-1] ^= 0xFF
    framer = MavFramer(datagram=True)
    got = framer.feed(b"".join([frames[0], frames[1], bytes(bad), frames[3], frames[4]]))
    assert [f.raw for f in got] == [frames[0], frames[1], frames[3], frames[4]]
    assert framer.malformed == {"bad_crc": 1}
    assert framer.dropped_bytes == len(bad)


def test_corrupted_payload_byte_is_a_bad_crc() -> None:
    mav = _encoder()
    frame = bytearray(_pack(mav, mavlink.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0, 0, 0)))
    frame[12] ^= 0x01
    framer = MavFramer(datagram=True)
    assert framer.feed(bytes(frame)) == []
    assert framer.malformed["bad_crc"] == 1


def test_garbage_with_false_start_bytes_does_not_eat_following_frames() -> None:
    rng = random.Random(3)
    mav = _encoder()
    frames = [_pack(mav, m) for m in _random_messages(rng, 10)]
    # A false v2 start byte announcing a long payload, then noise.
    garbage = b"\xfd\xf0\x00" + bytes(rng.randrange(256) for _ in range(40)) + b"\xfe\x05"
    stream = frames[0] + garbage + b"".join(frames[1:])
    framer = MavFramer(datagram=False)
    got = [f.raw for f in framer.feed(stream)]
    assert got == frames
    # One run of garbage between two valid frames: one malformed piece.
    assert framer.malformed_total == 1
    assert framer.dropped_bytes == len(garbage)


def test_garbage_only_datagram_is_counted() -> None:
    framer = MavFramer(datagram=True)
    assert framer.feed(b"hello world, not mavlink") == []
    assert framer.malformed == {"garbage": 1}


def test_truncated_datagram_is_counted() -> None:
    mav = _encoder()
    frame = _pack(mav, mavlink.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0, 0, 0))
    framer = MavFramer(datagram=True)
    assert framer.feed(frame[:-5]) == []
    assert framer.malformed == {"truncated": 1}
    # The next datagram starts clean.
    assert [f.raw for f in framer.feed(frame)] == [frame]


def test_stream_waits_for_the_rest_of_a_frame() -> None:
    mav = _encoder()
    frame = _pack(mav, mavlink.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0, 0, 0))
    framer = MavFramer(datagram=False)
    assert framer.feed(frame[:7]) == []
    assert [f.raw for f in framer.feed(frame[7:])] == [frame]
    assert framer.malformed_total == 0


def test_unknown_message_id_and_bad_flags_are_dropped() -> None:
    mav = _encoder()
    frame = bytearray(_pack(mav, mavlink.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0, 0, 0)))
    unknown = bytearray(frame)
    unknown[7:10] = (0xFFFFF0).to_bytes(3, "little")
    flags = bytearray(frame)
    flags[2] = 0x04
    framer = MavFramer(datagram=True)
    assert framer.feed(bytes(unknown)) == []
    assert framer.feed(bytes(flags)) == []
    assert framer.malformed["unknown_msgid"] == 1
    assert framer.malformed["bad_flags"] >= 1


def _forge(msgid: int, payload: bytes, seq: int = 0) -> bytes:
    header = bytes([0xFD, len(payload), 0, 0, seq, 1, 1]) + msgid.to_bytes(3, "little")
    crc = mavlink.x25crc(header[1:] + payload)
    crc.accumulate(bytes([mavlink.mavlink_map[msgid].crc_extra]))
    return header + payload + crc.crc.to_bytes(2, "little")


def test_longer_payload_is_a_newer_extension_and_passes() -> None:
    # MAVLink 2: bytes beyond the fields we know are extensions of a newer
    # dialect (e.g. SET_ATTITUDE_TARGET.thrust_body); the CRC still checks.
    mav = _encoder()
    frame = _pack(
        mav, mavlink.MAVLink_set_attitude_target_message(1, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5)
    )
    longer = _forge(82, frame[10:-2] + bytes(range(1, 13)))
    for decode in (None, ()):
        framer = MavFramer(datagram=True, decode=decode)
        (got,) = framer.feed(longer)
        assert got.raw == longer
        assert framer.malformed_total == 0


def test_wrong_length_field_is_dropped() -> None:
    mav = _encoder()
    frame = bytearray(_pack(mav, mavlink.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0, 0, 0)))
    shorter, longer = bytearray(frame), bytearray(frame)
    shorter[1] -= 4  # the CRC no longer lines up
    longer[1] += 4  # claims bytes the datagram does not have
    framer = MavFramer(datagram=True)
    assert framer.feed(bytes(shorter)) == []
    assert framer.feed(bytes(longer)) == []
    assert framer.malformed["bad_crc"] == 1
    assert framer.malformed["truncated"] == 1


@pytest.mark.parametrize(
    ("seqs", "gaps", "lost", "dups"),
    [
        ([0, 1, 2, 3], 0, 0, 0),
        ([0, 1, 4, 5, 9], 2, 5, 0),
        ([253, 254, 255, 0, 1], 0, 0, 0),
        ([254, 1], 1, 2, 0),
        ([5, 5, 6], 0, 0, 1),
    ],
)
def test_sequence_gaps_per_source(seqs: list[int], gaps: int, lost: int, dups: int) -> None:
    counters = DirectionCounters("test")
    for s in seqs:
        counters.count_frame(1, 1, s, 20)
        # An interleaved second source with a perfect sequence adds nothing.
        counters.count_frame(245, 190, counters.frames // 2 % 256, 20)
    src = counters.sources[(1, 1)]
    assert (src.seq_gaps, src.lost, src.duplicates) == (gaps, lost, dups)
    assert counters.sources[(245, 190)].seq_gaps == 0
    assert counters.frames == 2 * len(seqs)
    assert counters.to_dict()["seq_gaps"] == gaps


def test_c_crc_equals_pymavlink_crc() -> None:
    rng = random.Random(9)
    for _ in range(300):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 300)))
        assert x25_crc(data) == mavlink.x25crc(data).crc


@pytest.mark.parametrize("datagram", [True, False])
def test_validate_only_path_agrees_with_full_pymavlink_decode(datagram: bool) -> None:
    rng = random.Random(21)
    mav = _encoder()
    pieces = []
    for m in _random_messages(rng, 300):
        frame = bytearray(_pack(mav, m, v1=rng.random() < 0.1))
        if rng.random() < 0.15:  # flip a random bit
            k = rng.randrange(len(frame))
            frame[k] ^= 1 << rng.randrange(8)
        if rng.random() < 0.05:
            frame += bytes(rng.randrange(256) for _ in range(rng.randrange(1, 20)))
        pieces.append(bytes(frame))
    full = MavFramer(datagram=datagram, decode=None)
    fast = MavFramer(datagram=datagram, decode=())
    got_full, got_fast = [], []
    for piece in pieces:
        got_full += full.feed(piece)
        got_fast += fast.feed(piece)
    assert [f.raw for f in got_fast] == [f.raw for f in got_full]
    assert all(f.msg is None for f in got_fast)
    assert fast.malformed == full.malformed
    assert fast.dropped_bytes == full.dropped_bytes
    assert 0 < full.malformed_total < len(pieces)


def test_setpoint_target_and_content_read_from_bytes_match_pymavlink() -> None:
    from onboard.messages import setpoint_content, setpoint_target

    rng = random.Random(8)
    mav = _encoder(245, 190)
    framer = MavFramer(datagram=True, decode=())
    decoder = MavFramer(datagram=True)
    for i in range(200):
        target = rng.choice([0, 1, 2, 255])
        kind = rng.randrange(3)
        if kind == 0:
            q = [rng.uniform(-1, 1) for _ in range(4)]
            msg = mavlink.MAVLink_set_attitude_target_message(i, target, 1, 7, q, 0, 0, 0, 0.5)
        elif kind == 1:
            vals = [rng.choice([0.0, rng.uniform(-5, 5)]) for _ in range(11)]
            msg = mavlink.MAVLink_set_position_target_local_ned_message(
                i, target, 0, 1, 0b110111111000, *vals
            )
        else:
            msg = mavlink.MAVLink_set_position_target_global_int_message(
                i, target, 0, 6, 0, 473977000, 85456000, 10.0, *([0.0] * 8)
            )
        frame = _pack(mav, msg, v1=rng.random() < 0.2)
        (fast,) = framer.feed(frame)
        (full,) = decoder.feed(frame)
        assert fast.msg is None
        assert setpoint_target(fast) == full.msg.target_system == target
        # Same content at another time (and another sequence number): same key.
        later = type(msg)(i + 1000, *[getattr(msg, f) for f in msg.get_fieldnames()[1:]])
        (same,) = framer.feed(_pack(mav, later))
        assert setpoint_content(same) == setpoint_content(fast)
    a = mavlink.MAVLink_set_attitude_target_message(1, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5)
    b = mavlink.MAVLink_set_attitude_target_message(1, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.51)
    (fa,) = framer.feed(_pack(mav, a))
    (fb,) = framer.feed(_pack(mav, b))
    assert setpoint_content(fa) != setpoint_content(fb)
