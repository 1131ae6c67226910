"""The emulator's ground-truth side channel (JSON over UDP), recorded as ``/truth``.

Only emulated flights have it; the controller never sees it. :func:`truth_message`
turns one record of ``sim_bridge.truth`` into the log's message (the two speak
the same frames: ENU, FLU bodies).
"""

from __future__ import annotations

import asyncio
import json
import socket
from collections.abc import Callable
from typing import Any

from groundstation.flight.config import parse_host_port
from groundstation.flight.errors import PreflightError

__all__ = ["truth_message", "TruthReceiver", "listen_for_truth"]


def truth_message(record: dict[str, Any]) -> dict[str, Any]:
    """The log's ``/truth`` message of one emulator truth record (``sim_bridge.truth``).

    A record already in the log's shape (``xi1``...) passes through unchanged.
    """
    vehicles = record.get("vehicles")
    if not isinstance(vehicles, list) or len(vehicles) != 2:
        return record
    v1, v2 = vehicles
    cargo = record.get("cargo") or {}
    return {
        "truth": True,
        "seq": record.get("seq"),
        "t_sim_s": record.get("t"),
        "xi1": v1.get("position"),
        "xi2": v2.get("position"),
        "v1": v1.get("velocity"),
        "v2": v2.get("velocity"),
        "attitude1": v1.get("attitude"),
        "attitude2": v2.get("attitude"),
        "thrust": [v1.get("thrust"), v2.get("thrust")],
        "on_ground": [v1.get("on_ground"), v2.get("on_ground"), cargo.get("on_ground")],
        "cargo_position": cargo.get("position"),
        "cargo_velocity": cargo.get("velocity"),
        "swing_angle": record.get("swing_angle"),
        "swing_rate": record.get("swing_rate"),
        "cable_tensions": record.get("cable_tensions"),
        **({"loop_delays": record["loop_delays"]} if record.get("loop_delays") else {}),
    }


class TruthReceiver(asyncio.DatagramProtocol):
    """Counts truth datagrams and hands each valid JSON object to ``on_message``."""

    def __init__(self, on_message: Callable[[dict[str, Any]], None]) -> None:
        self.on_message = on_message
        self.received = 0
        self.bad = 0

    def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
        """One truth record; anything but a JSON object is counted in ``bad``."""
        try:
            msg = json.loads(data)
            if not isinstance(msg, dict):
                raise ValueError("not an object")
        except ValueError:
            self.bad += 1
            return
        self.received += 1
        self.on_message(msg)


async def listen_for_truth(
    url: str, on_message: Callable[[dict[str, Any]], None]
) -> asyncio.DatagramTransport:
    """Listen on ``links.truth`` (``udp://HOST:PORT``); a busy port is a :class:`PreflightError`."""
    host, port = parse_host_port(url, "links.truth")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        # SO_REUSEADDR: `sim` holds the port reserved until this bind takes it over
        # (twinlift.procs.UdpPortReservation).
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        sock.setblocking(False)
        transport, _ = await asyncio.get_running_loop().create_datagram_endpoint(
            lambda: TruthReceiver(on_message), sock=sock
        )
    except OSError as e:
        sock.close()
        raise PreflightError(
            f'links.truth: cannot listen on {url} ({e}); free the port or set links.truth = ""'
        ) from e
    return transport
