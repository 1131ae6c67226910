"""The MAVLink the router reads or writes itself (everything else it only forwards).

* which messages it looks into: setpoints (read from their bytes, 100 Hz),
  HEARTBEAT, SET_MODE, COMMAND_LONG/INT and COMMAND_ACK (decoded by pymavlink);
* what a setpoint targets and what it says (:func:`setpoint_target`,
  :func:`setpoint_content`) without decoding it;
* whether a frame asks for OFFBOARD (:func:`is_offboard_request`);
* the router's own frames (:class:`OwnFrames`): its failsafe command to the
  flight controller, its STATUSTEXT and NAMED_VALUE_INT to the ground stations.
"""

from __future__ import annotations

import math
from collections.abc import Hashable
from typing import Any

from pymavlink.dialects.v20 import all as mavlink

from onboard.framing import Frame, crc_extra, payload_offset, x25_crc
from twinlift.px4 import MainMode, is_offboard

__all__ = [
    "COMMAND_IDS",
    "encode_v2",
    "INSPECTED",
    "SETPOINT_IDS",
    "STATUSTEXT_LEN",
    "OwnFrames",
    "is_offboard_request",
    "setpoint_content",
    "setpoint_target",
    "statustext_messages",
]

SETPOINT_IDS = frozenset(
    {
        mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
        mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
        mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT,
    }
)
COMMAND_IDS = frozenset({mavlink.MAVLINK_MSG_ID_COMMAND_LONG, mavlink.MAVLINK_MSG_ID_COMMAND_INT})
HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
SET_MODE = mavlink.MAVLINK_MSG_ID_SET_MODE
COMMAND_ACK = mavlink.MAVLINK_MSG_ID_COMMAND_ACK
DO_SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
CUSTOM_MODE_FLAG = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
ARMED_FLAG = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
STATUSTEXT_LEN = 50  # bytes of text in one STATUSTEXT
#: Frames whose fields the router reads; all others are validated, not decoded.
#: Setpoints (100 Hz) are read from their bytes: target_system and the content.
INSPECTED = frozenset({HEARTBEAT, SET_MODE, COMMAND_ACK, *COMMAND_IDS})

_TARGET_OFFSET = {m: payload_offset(m, "target_system") for m in SETPOINT_IDS}
# time_boot_ms is the first payload field of every setpoint message (wire order),
# so "same setpoint" is "same payload after byte 4" (trailing zeros are truncated
# by MAVLink 2, hence rstrip). Checked here against pymavlink's definitions.
if any(payload_offset(m, "time_boot_ms") != 0 for m in SETPOINT_IDS):  # pragma: no cover
    raise ImportError("pymavlink setpoint layout changed: time_boot_ms is not first")


def _header_len(raw: bytes) -> int:
    return 10 if raw[0] == 0xFD else 6


def setpoint_target(frame: Frame) -> int:
    """The ``target_system`` of a setpoint frame, read from its bytes."""
    raw = frame.raw
    offset = _TARGET_OFFSET[frame.msgid]
    # MAVLink 2 drops trailing zero bytes: a missing byte is a 0 (broadcast).
    return raw[_header_len(raw) + offset] if offset < raw[1] else 0


def setpoint_content(frame: Frame) -> Hashable:
    """What a setpoint says, without its timestamp: equal for a re-sent setpoint."""
    raw = frame.raw
    header = _header_len(raw)
    # The msgid is part of the content: equal payload bytes of two messages differ.
    return frame.msgid, raw[header + 4 : header + raw[1]].rstrip(b"\x00")


def _param_int(value: float) -> int:
    # A NaN or infinite parameter is no mode at all (int() would raise).
    return int(value) if math.isfinite(value) else -1


def is_offboard_request(msg: Any) -> bool:
    """Whether a decoded SET_MODE or COMMAND_LONG/INT asks the flight controller for OFFBOARD."""
    mid = msg.get_msgId()
    if mid == SET_MODE:
        return bool(msg.base_mode & CUSTOM_MODE_FLAG) and is_offboard(msg.custom_mode)
    if mid not in COMMAND_IDS:
        return False
    return (
        msg.command == DO_SET_MODE
        and _param_int(msg.param1) & CUSTOM_MODE_FLAG != 0
        and _param_int(msg.param2) == MainMode.OFFBOARD
    )


def statustext_messages(severity: int, data: bytes, text_id: int) -> list[Any]:
    """STATUSTEXT messages carrying the UTF-8 ``data``; ``text_id`` ties the pieces together.

    MAVLink 2 chunking: texts over :data:`STATUSTEXT_LEN` bytes go out in pieces
    sharing an id; a piece shorter than that ends the text (QGC and MAVSDK reassemble).
    """
    n = STATUSTEXT_LEN
    if len(data) <= n:
        return [mavlink.MAVLink_statustext_message(severity, data)]
    pieces = [data[i : i + n] for i in range(0, len(data), n)]
    if len(pieces[-1]) == n:
        pieces.append(b"")
    return [
        mavlink.MAVLink_statustext_message(severity, piece, text_id, seq)
        for seq, piece in enumerate(pieces)
    ]


def encode_v2(msgid: int, payload: bytes, seq: int, sysid: int, compid: int) -> bytes:
    """A MAVLink 2 frame from raw payload bytes (for fields newer than pymavlink's dialect).

    Trailing zero bytes are dropped, as MAVLink 2 senders do (one byte stays).
    """
    extra = crc_extra(msgid)
    if extra is None:
        raise ValueError(f"message id {msgid} is unknown")
    body = payload.rstrip(b"\x00") or payload[:1]
    header = bytes(
        (
            0xFD,
            len(body),
            0,
            0,
            seq & 0xFF,
            sysid,
            compid,
            msgid & 0xFF,
            msgid >> 8 & 0xFF,
            msgid >> 16,
        )
    )
    crc = x25_crc(header[1:] + body + extra)
    return header + body + crc.to_bytes(2, "little")


class OwnFrames:
    """Encoder of the router's own frames: one identity, one sequence per side.

    The sides are the router's (:mod:`onboard.router`): *local* (the flight
    controller, or MAVSDK in the ground role) and *network* (the WiFi hop, where
    the hop re-signs and re-sequences them anyway).

    Parameters
    ----------
    sysid
        The vehicle's system id (the router speaks as a component of it).
    compid
        The router's component id.
    """

    def __init__(self, sysid: int, compid: int) -> None:
        self._local = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._network = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.compid = compid

    @property
    def sysid(self) -> int:
        """The system id the frames carry (learned from the vehicle when not configured)."""
        return int(self._local.srcSystem)

    @sysid.setter
    def sysid(self, sysid: int) -> None:
        self._local.srcSystem = self._network.srcSystem = sysid

    def to_local(self, msg: Any) -> bytes:
        """``msg`` encoded for the local link (the flight controller, or MAVSDK)."""
        return self._pack(self._local, msg)

    def to_network(self, msg: Any) -> bytes:
        """``msg`` encoded for the network links (the ground stations, or the vehicle)."""
        return self._pack(self._network, msg)

    def raw_to_network(self, msgid: int, payload: bytes) -> bytes:
        """A frame of raw ``payload`` for the network links (TIMESYNC with its target fields)."""
        mav = self._network
        frame = encode_v2(msgid, payload, mav.seq, mav.srcSystem, mav.srcComponent)
        mav.seq = (mav.seq + 1) % 256
        return frame

    @staticmethod
    def _pack(mav: Any, msg: Any) -> bytes:
        frame = bytes(msg.pack(mav))
        mav.seq = (mav.seq + 1) % 256
        return frame
