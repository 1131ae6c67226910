"""The router on a serial flight-controller link (a pseudo-terminal), including re-plugging."""

from __future__ import annotations

import os
import random
import select
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import all as mavlink
from support.mavfakes import MavSocket, RouterProcess, key_file, pty_pair, wait_until

from onboard.framing import MavFramer

pytestmark = pytest.mark.timeout(60)


def _frames(mav: mavlink.MAVLink, rng: random.Random, n: int) -> list[bytes]:
    out = []
    for i in range(n):
        msg = mavlink.MAVLink_attitude_message(i, *(rng.uniform(-1, 1) for _ in range(6)))
        out.append(bytes(msg.pack(mav)))
        mav.seq = (mav.seq + 1) % 256
    return out


def _fc_frames_at(gcs: MavSocket) -> bytes:
    return b"".join(r.raw for r in gcs.messages() if r.msg.get_header().srcComponent != 191)


def _read_master(master: int, want: int, timeout: float = 5.0) -> bytes:
    data = b""
    deadline = time.monotonic() + timeout
    while len(data) < want and time.monotonic() < deadline:
        ready, _, _ = select.select([master], [], [], 0.05)
        if ready:
            data += os.read(master, 4096)
    return data


def test_serial_link_passes_traffic_and_survives_replugging(tmp_path: Path) -> None:
    rng = random.Random(4)
    fc_mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    link = tmp_path / "ttyFC"  # a stable name, like a udev symlink
    with pty_pair() as (master, slave), MavSocket(245, 190) as gcs:
        link.symlink_to(slave)
        args = ["--fc", f"serial:{link}:921600", "--gcs", f"udpout:127.0.0.1:{gcs.port}"]
        args.append("--insecure")  # byte for byte both ways (signing: test_onboard_signing_*)
        with RouterProcess(args) as router:
            assert router.fc_address == f"serial:{link}:921600"
            # FC -> GCS: a stream written in odd-sized pieces, with line noise in between.
            frames = _frames(fc_mav, rng, 40)
            stream = b"".join(frames[:20]) + b"\x55\xaa\x00noise" + b"".join(frames[20:])
            for i in range(0, len(stream), 37):
                os.write(master, stream[i : i + 37])
            wait_until(lambda: len(_fc_frames_at(gcs)) >= len(b"".join(frames)), 5, "frames")
            assert _fc_frames_at(gcs) == b"".join(frames)
            # GCS -> FC.
            down = _frames(gcs.mav, rng, 5)
            for d in down:
                gcs.send_raw(d)
            assert _read_master(master, sum(map(len, down))) == b"".join(down)

            # Unplug: the pty disappears; the router reports and keeps running.
            os.close(master)
            gcs.wait_for("STATUSTEXT", lambda m: "link down" in m.text, timeout=5)
            link.unlink()
            with pty_pair() as (master2, slave2):
                link.symlink_to(slave2)
                gcs.wait_for("STATUSTEXT", lambda m: "link up" in m.text, timeout=5)
                before = len(_fc_frames_at(gcs))
                again = _frames(fc_mav, rng, 5)
                os.write(master2, b"".join(again))
                wait_until(
                    lambda: len(_fc_frames_at(gcs)) >= before + len(b"".join(again)),
                    5,
                    "frames after replugging",
                )
                assert _fc_frames_at(gcs)[before:] == b"".join(again)
                d = _frames(gcs.mav, rng, 1)[0]
                gcs.send_raw(d)
                got = _read_master(master2, len(d))
                (frame,) = MavFramer(datagram=False).feed(got)
                assert frame.raw == d
            assert router.running


def test_missing_serial_port_at_start_is_waited_for(tmp_path: Path) -> None:
    link = tmp_path / "ttyLATE"
    path, key = key_file(tmp_path / "q1.key")
    with MavSocket(245, 190) as gcs:
        args = ["--fc", f"serial:{link}", "--gcs", f"udpout:127.0.0.1:{gcs.port}"]
        args += ["--key", str(path)]
        with RouterProcess(args) as router, pty_pair() as (master, slave):
            link.symlink_to(slave)
            gcs.wait_for("STATUSTEXT", lambda m: "link up" in m.text, timeout=5)
            frame = _frames(mavlink.MAVLink(None, 1, 1), random.Random(1), 1)[0]
            os.write(master, frame)
            got = wait_until(lambda: gcs.messages("ATTITUDE"), 5, "frame from the late port")[0]
            # Signed on the way out: pymavlink with the key accepts it, same message.
            rx = mavlink.MAVLink(None)
            rx.signing.secret_key = key
            msg = rx.decode(bytearray(got.raw))
            assert msg.get_signed() and rx.signing.goodsig_count == 1
            assert msg.get_payload() == mavlink.MAVLink(None).decode(bytearray(frame)).get_payload()
            assert router.running
