"""Round-trip time of the WiFi hop, measured with TIMESYNC between the two routers.

Each router sends a TIMESYNC request (``tc1 = 0``, ``ts1`` = its monotonic
clock in ns) once a second to its network side, addressed to the router at the
other end of the hop: the ground role's component (240) from the vehicle, the
vehicle role's (191) from the laptop, on the vehicle's system id. The router at
the other end answers it at once (``tc1`` = its clock, ``ts1`` mirrored) and
forwards neither. A response whose ``ts1`` is one of our recent requests is ours,
whoever answered it (so an answer from MAVSDK or PX4 counts too), and gives the
round-trip time; it is not forwarded either.

The request and the response both travel signed, so the figure is the hop as it
flies: WiFi, both routers' signing and verification, the operating systems.
The one-way latency is about half of it; the clocks at the two ends need not
agree, because only the requester's clock is used.

TIMESYNC's ``target_system`` and ``target_component`` are MAVLink 2 extension
fields newer than pymavlink 2.4.50, so the frames are written and read here at
the byte level.
"""

from __future__ import annotations

import struct
from collections import deque
from typing import Any

from onboard.framing import Frame

__all__ = ["PROBE_INTERVAL_S", "TIMESYNC", "LinkProbe", "timesync_payload"]

TIMESYNC = 111
PROBE_INTERVAL_S = 1.0
_PAYLOAD = struct.Struct("<qqBB")  # tc1, ts1, target_system, target_component
_KEPT_RTTS = 20
_OUTSTANDING = 8  # requests remembered while waiting for their answer


def timesync_payload(tc1: int, ts1: int, target_system: int, target_component: int) -> bytes:
    """The payload of a TIMESYNC with its target fields."""
    return _PAYLOAD.pack(tc1, ts1, target_system, target_component)


def _fields(frame: Frame) -> tuple[int, int, int, int]:
    raw = frame.raw
    header = 10 if raw[0] == 0xFD else 6
    payload = raw[header : header + raw[1]]
    # MAVLink 2 drops trailing zeros; an old sender has no target fields at all.
    tc1, ts1, target_system, target_component = _PAYLOAD.unpack(
        payload[: _PAYLOAD.size].ljust(_PAYLOAD.size, b"\0")
    )
    return tc1, ts1, target_system, target_component


class LinkProbe:
    """TIMESYNC requests, answers and round-trip times of one router's network side.

    Parameters
    ----------
    compid
        The router's own component id (requests to it are answered).
    peer_compid
        The component id of the router at the other end of the hop.
    """

    def __init__(self, compid: int, peer_compid: int) -> None:
        self.compid = compid
        self.peer_compid = peer_compid
        self.sent = 0
        self.answered = 0
        self.requests_answered = 0
        self.rtts_s: deque[float] = deque(maxlen=_KEPT_RTTS)
        # Our recent requests, and those already answered: with several network
        # endpoints (an observer too) one request may be answered twice, and the
        # second answer is ours as well -- consumed, not forwarded to PX4.
        self._requests: deque[int] = deque(maxlen=_OUTSTANDING)
        self._answered: deque[int] = deque(maxlen=_OUTSTANDING)

    def request(self, now_ns: int, vehicle_sysid: int) -> bytes:
        """The payload of the next request (remembered for the next few)."""
        self.sent += 1
        self._requests.append(now_ns)
        return timesync_payload(0, now_ns, vehicle_sysid, self.peer_compid)

    def handle(self, frame: Frame, now_ns: int, own_sysid: int) -> bytes | None:
        """A TIMESYNC from the network side, if it is the probe's business.

        Returns
        -------
        bytes or None
            ``None``: not ours, forward it. ``b""``: ours and done (a response to one
            of our requests). Otherwise the payload of the answer to send back.
        """
        tc1, ts1, target_system, target_component = _fields(frame)
        if tc1 != 0:
            if ts1 not in self._requests:
                return None
            if ts1 not in self._answered:  # the first answer gives the round trip
                self._answered.append(ts1)
                self.answered += 1
                self.rtts_s.append((now_ns - ts1) / 1e9)
            return b""
        if target_component != self.compid or target_system not in (own_sysid, 0):
            return None
        self.requests_answered += 1
        return timesync_payload(now_ns, ts1, frame.sysid, frame.compid)

    def status(self) -> dict[str, Any]:
        """JSON-ready snapshot (the ``link`` part of the router status)."""
        rtts = list(self.rtts_s)
        ms = [round(r * 1000, 3) for r in rtts]
        return {
            "probes_sent": self.sent,
            "probes_answered": self.answered,
            "requests_answered": self.requests_answered,
            "rtt_ms_last": ms[-1] if ms else None,
            "rtt_ms_min": min(ms) if ms else None,
            "rtt_ms_max": max(ms) if ms else None,
            "rtt_ms_mean": round(sum(ms) / len(ms), 3) if ms else None,
        }

    def last_rtt_us(self) -> int:
        """The last round-trip time in µs (-1: none yet), for NAMED_VALUE_INT."""
        return int(self.rtts_s[-1] * 1e6) if self.rtts_s else -1
