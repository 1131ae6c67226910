"""MAVLink 2 signing at the byte level, the replay windows, and key files (issue 12)."""

from __future__ import annotations

import hashlib
import os
import stat
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import all as mavlink

from onboard.config import RouterConfig, load_config
from onboard.errors import ConfigError
from onboard.framing import MavFramer, crc_extra, x25_crc
from onboard.keys import KeyFileError, check_key_path, generate_key_file, load_key
from onboard.signing import (
    EPOCH_2015_UNIX,
    LINK_WINDOW_S,
    NEW_STREAM_WINDOW_S,
    START_GRACE_S,
    TICKS_PER_SECOND,
    FrameSigner,
    SignatureVerifier,
    SigningClock,
    Verdict,
    key_fingerprint,
    signature_timestamp,
    unix_to_ticks,
)

KEY = bytes(range(1, 33))
OTHER = bytes(range(101, 133))
NOW = 1_760_000_000.0  # a fixed Unix time (2025)


class Mono:
    """A monotonic clock the test moves."""

    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def _clock(mono: Mono | None = None, unix: float = NOW) -> SigningClock:
    return SigningClock(mono or Mono(), unix)


def _setpoint(mav: mavlink.MAVLink, thrust: float = 0.5) -> bytes:
    msg = mavlink.MAVLink_set_attitude_target_message(
        1, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, thrust
    )
    frame = bytes(msg.pack(mav))
    mav.seq = (mav.seq + 1) % 256
    return frame


def _pymavlink_rx(key: bytes) -> mavlink.MAVLink:
    rx = mavlink.MAVLink(None)
    rx.signing.secret_key = key
    return rx


# -- the bytes ---------------------------------------------------------------------------


def test_timestamps_count_10_us_since_2015() -> None:
    assert unix_to_ticks(EPOCH_2015_UNIX) == 0
    assert unix_to_ticks(EPOCH_2015_UNIX + 1.5) == 150_000
    assert unix_to_ticks(0) == 0  # a companion computer booted in 1970: clamped
    assert TICKS_PER_SECOND == 100_000


def test_signed_frame_layout_byte_by_byte() -> None:
    mono = Mono()
    signer = FrameSigner(KEY, 7, _clock(mono), resequence=False)
    raw = _setpoint(mavlink.MAVLink(None, 245, 190))
    signed = signer.sign(raw)
    plen = raw[1]
    assert len(signed) == len(raw) + 13
    # Header and payload kept, apart from the signed flag.
    assert signed[0] == 0xFD and signed[1] == plen
    assert signed[2] == raw[2] | 0x01
    assert signed[3:10] == raw[3:10]
    assert signed[10 : 10 + plen] == raw[10 : 10 + plen]
    # The CRC covers the new flags: recomputed, with the message's CRC_EXTRA.
    crc = x25_crc(signed[1 : 10 + plen] + crc_extra(raw[7]))  # type: ignore[operator]
    assert struct.unpack_from("<H", signed, 10 + plen)[0] == crc
    assert signed[10 + plen : 12 + plen] != raw[10 + plen : 12 + plen]
    # Link id, 48-bit timestamp (10 µs since 2015, from the clock), signature.
    assert signed[12 + plen] == 7
    assert signature_timestamp(signed) == unix_to_ticks(NOW)
    sha = hashlib.sha256(KEY + signed[:-6]).digest()[:6]
    assert signed[-6:] == sha


def test_our_signatures_check_out_in_pymavlink_and_theirs_in_ours() -> None:
    signer = FrameSigner(KEY, 3, SigningClock(time.monotonic, time.time()))
    ours = signer.sign(_setpoint(mavlink.MAVLink(None, 245, 190)))
    rx = _pymavlink_rx(KEY)
    msg = rx.decode(bytearray(ours))
    assert msg.get_signed() and rx.signing.goodsig_count == 1
    assert msg.thrust == pytest.approx(0.5)
    tx = mavlink.MAVLink(None, 245, 190)
    tx.signing.secret_key = KEY
    tx.signing.sign_outgoing = True
    tx.signing.link_id = 9
    tx.signing.timestamp = unix_to_ticks(time.time())
    theirs = _setpoint(tx)
    assert SignatureVerifier(KEY, SigningClock(time.monotonic, time.time())).verify(theirs) is (
        Verdict.OK
    )


def test_mavlink1_and_signed_frames_are_resigned_and_still_parse() -> None:
    mav = mavlink.MAVLink(None, 1, 1)
    hb = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)
    v1 = bytes(hb.pack(mav, force_mavlink1=True))
    signer = FrameSigner(KEY, 1, _clock())
    verifier = SignatureVerifier(KEY, _clock())
    v2 = signer.sign(v1)
    assert v2[0] == 0xFD and v2[2] == 0x01
    (frame,) = MavFramer(datagram=True).feed(v2)
    assert frame.msg.get_type() == "HEARTBEAT" and frame.msg.autopilot == 12
    assert verifier.verify(v2) is Verdict.OK
    # A frame signed by someone else (PX4 holding the key): our signature replaces theirs.
    foreign = FrameSigner(OTHER, 200, _clock()).sign(v1)
    again = signer.sign(foreign)
    assert again[:-13][:4] == v2[:4] and again[-13] == 1
    assert verifier.verify(again) is Verdict.OK


def test_extension_fields_beyond_our_dialect_are_kept_and_signed() -> None:
    # SET_ATTITUDE_TARGET.thrust_body is newer than pymavlink 2.4.50: 12 extra bytes.
    raw = bytearray(_setpoint(mavlink.MAVLink(None, 245, 190), thrust=0.7))
    plen = raw[1]
    ext = struct.pack("<3f", 0.1, 0.2, 0.3)
    body = raw[:10] + raw[10 : 10 + plen] + ext
    body[1] = plen + len(ext)
    crc = x25_crc(bytes(body[1:]) + crc_extra(82))  # type: ignore[operator]
    longer = bytes(body) + crc.to_bytes(2, "little")
    assert MavFramer(datagram=True).feed(longer)  # valid as it is
    signed = FrameSigner(KEY, 1, _clock()).sign(longer)
    assert signed[10 : 10 + plen + 12].endswith(ext)
    assert SignatureVerifier(KEY, _clock()).verify(signed) is Verdict.OK


def test_resequencing_gives_each_sender_a_gap_free_sequence() -> None:
    # MAVSDK numbers its frames once for all its vehicles: one vehicle sees every other one.
    signer = FrameSigner(KEY, 1, _clock())
    mavsdk = mavlink.MAVLink(None, 245, 190)
    gs_router = mavlink.MAVLink(None, 1, 240)
    seqs = []
    for i in range(600):
        raw = _setpoint(mavsdk)
        mavsdk.seq = (mavsdk.seq + 1) % 256  # the frame for the other vehicle
        if i % 100 == 0:
            seqs.append(("router", signer.sign(_setpoint(gs_router))[4]))
        seqs.append(("mavsdk", signer.sign(raw)[4]))
    mine = [s for who, s in seqs if who == "mavsdk"]
    assert mine == [i % 256 for i in range(600)]
    assert [s for who, s in seqs if who == "router"] == list(range(6))


def test_timestamps_strictly_increase_and_follow_the_clock() -> None:
    mono = Mono()
    clock = _clock(mono)
    signer = FrameSigner(KEY, 1, clock)
    mav = mavlink.MAVLink(None, 245, 190)
    burst = [signature_timestamp(signer.sign(_setpoint(mav))) for _ in range(5)]
    assert burst == [burst[0] + i for i in range(5)]  # same 10 µs tick: one up each
    mono.t += 2.0
    later = signature_timestamp(signer.sign(_setpoint(mav)))
    assert later == burst[0] + 2 * TICKS_PER_SECOND


def test_clock_adopts_a_newer_verified_peer_and_never_runs_back() -> None:
    mono = Mono()
    ours = _clock(mono, unix=NOW)
    ahead = FrameSigner(KEY, 1, _clock(Mono(), unix=NOW + 600))  # its clock 10 min ahead
    verifier = SignatureVerifier(KEY, ours)
    assert verifier.verify(ahead.sign(_setpoint(mavlink.MAVLink(None, 1, 1)))) is Verdict.OK
    assert ours.now() >= unix_to_ticks(NOW + 600)
    # A forged frame that claims a later time moves nothing.
    forged = FrameSigner(OTHER, 1, _clock(Mono(), unix=NOW + 9999))
    before = ours.now()
    assert verifier.verify(forged.sign(_setpoint(mavlink.MAVLink(None, 1, 1)))) is (
        Verdict.BAD_SIGNATURE
    )
    assert ours.now() == before


# -- verdicts -----------------------------------------------------------------------------


def test_unsigned_and_wrong_key_frames() -> None:
    verifier = SignatureVerifier(KEY, _clock())
    mav = mavlink.MAVLink(None, 245, 190)
    assert verifier.verify(_setpoint(mav)) is Verdict.UNSIGNED
    v1 = bytes(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav, force_mavlink1=True))
    assert verifier.verify(v1) is Verdict.UNSIGNED
    wrong = FrameSigner(OTHER, 1, _clock()).sign(_setpoint(mav))
    assert verifier.verify(wrong) is Verdict.BAD_SIGNATURE
    good = bytearray(FrameSigner(KEY, 1, _clock()).sign(_setpoint(mav)))
    good[-8] ^= 0x01  # the timestamp altered in transit: the signature covers it
    assert verifier.verify(bytes(good)) is Verdict.BAD_SIGNATURE


def test_replays_duplicates_and_late_frames_are_told_apart() -> None:
    mono = Mono()
    signer = FrameSigner(KEY, 1, _clock(mono))
    verifier = SignatureVerifier(KEY, _clock(mono))
    mav = mavlink.MAVLink(None, 245, 190)
    first = signer.sign(_setpoint(mav, 0.1))
    mono.t += 0.01
    second = signer.sign(_setpoint(mav, 0.2))
    assert verifier.verify(second) is Verdict.OK
    assert verifier.verify(second) is Verdict.DUPLICATE  # the network sent it twice
    assert verifier.verify(first) is Verdict.LATE  # overtaken on the way, never seen
    mono.t += LINK_WINDOW_S + 0.5
    assert verifier.verify(signer.sign(_setpoint(mav, 0.3))) is Verdict.OK
    assert verifier.verify(first) is Verdict.REPLAYED  # captured and sent again later
    assert verifier.verify(second) is Verdict.REPLAYED


def test_streams_are_separate_per_link_system_and_component() -> None:
    mono = Mono()
    verifier = SignatureVerifier(KEY, _clock(mono))
    a = FrameSigner(KEY, 1, _clock(mono))
    b = FrameSigner(KEY, 2, _clock(mono))
    mono.t += 0.5
    from_b = b.sign(_setpoint(mavlink.MAVLink(None, 245, 190)))  # later timestamp, link 2
    mono.t -= 0.4
    from_a = a.sign(_setpoint(mavlink.MAVLink(None, 245, 190)))  # earlier, link 1
    other_comp = a.sign(_setpoint(mavlink.MAVLink(None, 245, 191)))
    assert verifier.verify(from_b) is Verdict.OK
    assert verifier.verify(from_a) is Verdict.OK  # another stream: not compared with b's
    assert verifier.verify(other_comp) is Verdict.OK
    assert set(verifier.streams) == {(1, 245, 190), (2, 245, 190), (1, 245, 191)}


def test_new_streams_within_a_minute_and_not_from_before_the_start() -> None:
    mono = Mono()
    verifier = SignatureVerifier(KEY, _clock(mono, unix=NOW))
    mav = mavlink.MAVLink(None, 245, 190)
    # Captured before this router started (a replay across a restart): refused.
    old = FrameSigner(KEY, 1, _clock(Mono(), unix=NOW - START_GRACE_S - 0.5)).sign(_setpoint(mav))
    assert verifier.verify(old) is Verdict.REPLAYED
    # A peer a little behind us at start is fine (clocks differ), within the grace.
    slightly = FrameSigner(KEY, 2, _clock(Mono(), unix=NOW - START_GRACE_S / 2))
    assert verifier.verify(slightly.sign(_setpoint(mav))) is Verdict.OK
    # Later on, a new stream more than a minute behind our clock is refused.
    mono.t += 3 * NEW_STREAM_WINDOW_S
    stale = FrameSigner(KEY, 3, _clock(Mono(), unix=NOW + NEW_STREAM_WINDOW_S))
    assert verifier.verify(stale.sign(_setpoint(mav))) is Verdict.REPLAYED
    fresh = FrameSigner(KEY, 4, _clock(Mono(), unix=NOW + 2.5 * NEW_STREAM_WINDOW_S))
    assert verifier.verify(fresh.sign(_setpoint(mav))) is Verdict.OK


def test_a_forged_timestamp_cannot_lock_the_genuine_stream_out() -> None:
    # pymavlink records a stream's timestamp before it checks the signature.
    mono = Mono()
    verifier = SignatureVerifier(KEY, _clock(mono))
    genuine = FrameSigner(KEY, 1, _clock(mono))
    mav = mavlink.MAVLink(None, 245, 190)
    assert verifier.verify(genuine.sign(_setpoint(mav))) is Verdict.OK
    forged = bytearray(genuine.sign(_setpoint(mav)))
    forged[-12:-6] = (2**48 - 2).to_bytes(6, "little")  # far future, same link id
    assert verifier.verify(bytes(forged)) is Verdict.BAD_SIGNATURE
    mono.t += 0.01
    assert verifier.verify(genuine.sign(_setpoint(mav))) is Verdict.OK


def test_fingerprint_tells_keys_apart_without_showing_them() -> None:
    fp = key_fingerprint(KEY)
    assert len(fp) == 16 and fp != key_fingerprint(OTHER)
    assert KEY.hex()[:16] != fp


# -- key files ----------------------------------------------------------------------------


def test_keygen_writes_64_hex_characters_mode_0600(tmp_path: Path) -> None:
    path = tmp_path / "q1.key"
    old_umask = os.umask(0)  # even with a permissive umask
    try:
        key = generate_key_file(path)
    finally:
        os.umask(old_umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    text = path.read_text()
    assert text == key.hex() + "\n" and len(text.strip()) == 64
    assert load_key(path) == key
    # The form PX4's SETUP_SIGNING and pymavlink's setup_signing take as bytes.
    assert bytes.fromhex(text.strip()) == key and len(key) == 32


def test_keygen_refuses_to_overwrite_without_force(tmp_path: Path) -> None:
    path = tmp_path / "q1.key"
    first = generate_key_file(path)
    with pytest.raises(KeyFileError, match="exists; use --force"):
        generate_key_file(path)
    assert load_key(path) == first
    path.chmod(0o644)
    second = generate_key_file(path, force=True)
    assert second != first
    assert stat.S_IMODE(path.stat().st_mode) == 0o600  # not the old file's mode
    assert [p.name for p in tmp_path.iterdir()] == ["q1.key"]  # no temporary left


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o660, 0o606])
def test_a_key_file_others_may_access_is_refused(tmp_path: Path, mode: int) -> None:
    path = tmp_path / "q1.key"
    generate_key_file(path)
    path.chmod(mode)
    with pytest.raises(KeyFileError) as err:
        load_key(path, key="router.signing.key")
    assert err.value.key == "router.signing.key"
    message = str(err.value)
    assert f"mode {mode:04o}" in message and f"chmod 600 {path}" in message
    assert path.read_text().strip() not in message


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        ("abc\n", "holds 3 characters"),
        ("zz" * 32 + "\n", "64 hexadecimal characters"),
        ("00" * 32 + "\n", "all-zero key"),
        ("ab" * 32 + "\nsecond line\n", "64 hexadecimal characters"),
    ],
)
def test_a_malformed_key_file_is_refused_without_showing_it(
    tmp_path: Path, content: str, problem: str
) -> None:
    path = tmp_path / "bad.key"
    path.write_text(content)
    path.chmod(0o600)
    with pytest.raises(KeyFileError) as err:
        load_key(path)
    assert problem in str(err.value)
    assert content.strip() not in str(err.value)


def test_missing_key_file(tmp_path: Path) -> None:
    with pytest.raises(KeyFileError, match="cannot read key file"):
        load_key(tmp_path / "absent.key")


def test_configs_name_key_files_never_keys(tmp_path: Path) -> None:
    with pytest.raises(KeyFileError, match="looks like key material"):
        check_key_path(KEY.hex(), "--key")
    with pytest.raises(ConfigError) as err:
        RouterConfig.from_dict({"signing": {"key": OTHER.hex()}})
    assert err.value.key == "router.signing.key"
    # A relative path in a file is relative to the file.
    conf = tmp_path / "etc" / "onboard.toml"
    conf.parent.mkdir()
    conf.write_text(
        '[router]\nfc = "udpin:127.0.0.1:0"\ngcs = "udpout:127.0.0.1:9"\n'
        '[router.signing]\nkey = "keys/q1.key"\n'
    )
    assert load_config(conf).signing.key == conf.parent.resolve() / "keys" / "q1.key"


def test_a_router_needs_a_key_or_insecure() -> None:
    base = RouterConfig.from_dict({"fc": "udpin:127.0.0.1:0", "gcs": "udpout:127.0.0.1:9"})
    with pytest.raises(ConfigError) as err:
        base.check()
    assert err.value.key == "--key" and "onboard keygen" in str(err.value)
    endpoints = {"fc": "udpin:127.0.0.1:0", "gcs": "udpout:127.0.0.1:9"}
    both = RouterConfig.from_dict({**endpoints, "signing": {"key": "/k", "insecure": True}})
    with pytest.raises(ConfigError, match="not both"):
        both.check()


def _onboard(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "onboard.cli", *args],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=cwd,
    )


def test_cli_keygen_and_refusals(tmp_path: Path) -> None:
    path = tmp_path / "q1.key"
    done = _onboard("keygen", str(path))
    assert done.returncode == 0, done.stderr
    assert "fingerprint" in done.stdout and path.read_text().strip() not in done.stdout
    again = _onboard("keygen", str(path))
    assert again.returncode == 2
    assert "exists; use --force" in again.stderr
    assert _onboard("keygen", "--force", str(path)).returncode == 0
    # The router refuses to start unsigned by accident, or with a readable key.
    endpoints = ["--fc", "udpin:127.0.0.1:0", "--gcs", "udpout:127.0.0.1:9"]
    no_key = _onboard("router", *endpoints)
    assert no_key.returncode == 2
    assert "--key: MAVLink signing needs a key file" in no_key.stderr
    assert "--insecure" in no_key.stderr
    path.chmod(0o644)
    readable = _onboard("router", *endpoints, "--key", str(path))
    assert readable.returncode == 2
    assert "group or others may access it" in readable.stderr
    both = _onboard("router", *endpoints, "--key", str(path), "--insecure")
    assert both.returncode == 2 and "not both" in both.stderr
    ground = _onboard("router", "--role", "ground", *endpoints, "--insecure")
    assert ground.returncode == 2 and "use --local" in ground.stderr
