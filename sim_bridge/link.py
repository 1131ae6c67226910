"""One vehicle's MAVLink 2 UDP link, like PX4 SITL's offboard-API link.

The vehicle binds ``bind`` and sends to ``gcs``; once a valid MAVLink frame
arrives it answers to that sender (PX4 does the same), so ``udpin`` and
``udpout`` clients both work. Each datagram is parsed on its own: a
truncated frame is dropped and counted instead of swallowing the next one.
"""

from __future__ import annotations

import contextlib
import socket
import struct
import time
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.counters import Counters
from sim_bridge.errors import LinkError

__all__ = ["LinkCounters", "MavlinkUdpLink", "Datagram"]

# Linux: kernel receive timestamps (CLOCK_REALTIME), to measure setpoint latency from arrival.
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
_TIMESPEC = struct.Struct("@qq")
# Below the loopback and Ethernet MTUs with room for IP/UDP headers: no fragmentation.
_MAX_DATAGRAM = 1200


@dataclass
class LinkCounters(Counters):
    """What a link has received and sent."""

    datagrams: int = 0
    messages: int = 0
    bad_frames: int = 0  # garbage, CRC failures, unknown message ids
    truncated: int = 0  # datagrams ending in an incomplete frame
    sent: int = 0  # frames
    send_errors: int = 0  # datagrams that could not be sent


@dataclass(frozen=True)
class Datagram:
    """Messages decoded from one datagram, its sender and arrival time (ns, CLOCK_REALTIME)."""

    messages: list[Any]
    sender: tuple[str, int]
    arrival_ns: int


class MavlinkUdpLink:
    """Non-blocking UDP MAVLink endpoint for system ``sysid``, component 1.

    Parameters
    ----------
    sysid
        The vehicle's system id (source of everything it sends).
    bind
        Local address; port 0 picks a free one (see :attr:`local_address`).
    gcs
        Where to send until a client speaks.
    """

    def __init__(self, sysid: int, bind: tuple[str, int], gcs: tuple[str, int]) -> None:
        self.sysid = sysid
        self.gcs = gcs
        self.remote = gcs
        self.counters = LinkCounters()
        self._out = bytearray()
        self.mav = mavlink.MAVLink(self, srcSystem=sysid, srcComponent=1)
        self.mav.robust_parsing = True
        self._parser = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self._parser.robust_parsing = True
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setblocking(False)
            with contextlib.suppress(OSError):
                self._sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
            self._sock.bind(bind)
        except OSError as e:
            self._sock.close()
            raise LinkError(
                f"vehicle sysid {sysid}: cannot bind UDP {bind[0]}:{bind[1]}: {e}"
            ) from e

    @property
    def local_address(self) -> tuple[str, int]:
        """The bound address."""
        host, port = self._sock.getsockname()
        return str(host), int(port)

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has closed the socket."""
        return self._sock.fileno() == -1

    def fileno(self) -> int:
        """For ``select``."""
        return self._sock.fileno()

    # pymavlink calls write() from MAVLink.send()
    def write(self, buf: bytes) -> None:
        """Queue one packed frame; :meth:`flush` sends the queue as one datagram.

        Frames of one physics step share a datagram (as PX4 packs its UDP
        output): fewer system calls, and MAVLink parsers read byte streams.
        """
        self._out += buf
        self.counters.sent += 1
        if len(self._out) > _MAX_DATAGRAM:
            self.flush()

    def flush(self) -> None:
        """Send what :meth:`write` queued to the current remote (never blocks)."""
        if not self._out:
            return
        try:
            self._sock.sendto(self._out, self.remote)
        except OSError:
            # ICMP port unreachable from an earlier send, or a full buffer: UDP is lossy.
            self.counters.send_errors += 1
        self._out = bytearray()

    def receive(self) -> list[Datagram]:
        """Read every pending datagram and decode its messages (bad data counted, dropped)."""
        out: list[Datagram] = []
        while True:
            try:
                data, anc, _flags, sender = self._sock.recvmsg(65535, 64)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:
                self.counters.send_errors += 1
                continue
            arrival = time.time_ns()
            for level, kind, payload in anc:
                if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS:
                    sec, nsec = _TIMESPEC.unpack_from(payload)
                    arrival = sec * 1_000_000_000 + nsec
            out.append(Datagram(self._decode(data), sender, arrival))
        return out

    def _decode(self, data: bytes) -> list[Any]:
        c = self.counters
        c.datagrams += 1
        p = self._parser
        msgs = []
        try:
            parsed = p.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - a parser bug must not stop the vehicle
            parsed = []
            c.bad_frames += 1
        for m in parsed:
            if m.get_type() == "BAD_DATA":
                c.bad_frames += 1
            else:
                msgs.append(m)
        if p.buf_len() > 0:
            # A frame cut short by the end of the datagram: drop it, start clean.
            c.truncated += 1
            p.buf = bytearray()
            p.buf_index = 0
            p.expected_length = mavlink.HEADER_LEN_V1 + 2
        c.messages += len(msgs)
        return msgs

    def close(self) -> None:
        """Send what is queued and close the socket."""
        self.flush()
        with contextlib.suppress(OSError):
            self._sock.close()
