"""SET_ATTITUDE_TARGET on the wire: packed here, sent from the loop's own socket.

MAVSDK 4's ``MavlinkDirect.send_message`` takes the message as JSON, which its C++ side
parses and packs: 0.2-0.4 ms of CPU per setpoint, two per tick, the costliest thing the
control loop does (``bench/bench_stack.py --profile``, ``bench/bench_send_path.py``).
With the ground station's own signing router in between, the setpoints need not pass
through MAVSDK at all: :func:`pack_attitude_target` packs the MAVLink 2 frame (one
``struct.pack`` and the X.25 checksum), and :class:`SetpointSocket` sends it, in the
tick, to the router's local socket, which signs it like every frame of MAVSDK's. The
tick still sends exactly one setpoint (no tick, no setpoint), nothing re-sends it.

The frames carry the station's MAVLink system id (MAVSDK's, so the vehicle's router
counts them as the same ground station) and a component id of their own
(:data:`SETPOINT_COMPID`), so their sequence numbers are a stream of their own for the
routers' loss counters.
"""

from __future__ import annotations

import socket
import struct
from collections.abc import Callable, Sequence
from typing import Any

__all__ = ["SETPOINT_COMPID", "pack_attitude_target", "SetpointSocket", "x25_crc"]

#: MAV_COMP_ID_USER1: TwinLift's control loop (MAVSDK itself is 190, the routers 191/240).
SETPOINT_COMPID = 25
_MSGID = 82  # SET_ATTITUDE_TARGET
_CRC_EXTRA_BYTE = bytes((49,))  # SET_ATTITUDE_TARGET's CRC_EXTRA
#: time_boot_ms, q[4], body rates[3], thrust, target_system, target_component, type_mask
_PAYLOAD = struct.Struct("<IffffffffBBB")
_HEADER = struct.Struct("<BBBBBBBHB")
_TYPE_MASK = 7  # body rates ignored: attitude and thrust


def _table() -> tuple[int, ...]:
    out = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0x8408 if crc & 1 else crc >> 1
        out.append(crc)
    return tuple(out)


_CRC_TABLE = _table()


def x25_crc(data: bytes, crc: int = 0xFFFF) -> int:
    """MAVLink's checksum (CRC-16/MCRF4XX) of ``data``, continued from ``crc``."""
    table = _CRC_TABLE
    for b in data:
        crc = (crc >> 8) ^ table[(crc ^ b) & 0xFF]
    return crc


def pack_attitude_target(
    seq: int,
    sysid: int,
    compid: int,
    target_system: int,
    q_ned_frd: Sequence[float] | Any,
    thrust: float,
    time_boot_ms: int = 0,
) -> bytes:
    """One MAVLink 2 SET_ATTITUDE_TARGET frame (unsigned: the router signs it).

    The payload stops before the ``thrust_body`` extension (receivers read it as zeros,
    as MAVLink 2's trailing-zero truncation would send it anyway).
    """
    payload = _PAYLOAD.pack(
        time_boot_ms & 0xFFFFFFFF,
        float(q_ned_frd[0]),
        float(q_ned_frd[1]),
        float(q_ned_frd[2]),
        float(q_ned_frd[3]),
        0.0,
        0.0,
        0.0,
        float(thrust),
        target_system,
        1,
        _TYPE_MASK,
    )
    header = _HEADER.pack(
        0xFD, len(payload), 0, 0, seq & 0xFF, sysid, compid, _MSGID & 0xFFFF, _MSGID >> 16
    )
    crc = x25_crc(header[1:] + payload + _CRC_EXTRA_BYTE)  # the checksum skips the magic byte
    return header + payload + struct.pack("<H", crc)


class SetpointSocket:
    """Sends one vehicle's setpoints to where ``address()`` says (its ground router).

    Parameters
    ----------
    address
        The ground router's local socket now (it changes when the router is restarted),
        or None while there is none: :meth:`send` then returns False.
    sysid, target_system
        The station's MAVLink system id, and the vehicle's.
    """

    def __init__(
        self,
        address: Callable[[], tuple[str, int] | None],
        sysid: int,
        target_system: int,
    ) -> None:
        self.address = address
        self.sysid = sysid
        self.target_system = target_system
        self.seq = 0
        self.errors = 0
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setblocking(False)

    def send(self, q_ned_frd: Sequence[float] | Any, thrust: float, time_boot_ms: int = 0) -> bool:
        """Pack and send one setpoint now; False if it did not leave (counted)."""
        to = self.address()
        if to is None:
            return False
        frame = pack_attitude_target(
            self.seq, self.sysid, SETPOINT_COMPID, self.target_system, q_ned_frd, thrust,
            time_boot_ms,
        )  # fmt: skip
        self.seq = (self.seq + 1) & 0xFF
        try:
            self._sock.sendto(frame, to)
        except OSError:  # a full buffer, a router between restarts: UDP is lossy
            self.errors += 1
            return False
        return True

    def close(self) -> None:
        self._sock.close()
