"""Ground truth side channel: JSON datagrams over UDP, clearly labelled as truth.

One datagram per sample (100 Hz by default), UTF-8 JSON, validated by
:data:`TRUTH_SCHEMA` (the ground station records it to MCAP with this
schema). Everything is in the world frame (ENU, z up), bodies FLU,
quaternions ``(w, x, y, z)`` body -> world, SI units. This is what the
physics world knows, not what any sensor measures: never feed it to a
controller in a flight that is meant to be realistic.
"""

from __future__ import annotations

import contextlib
import functools
import json
import math
import socket
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from sim_bridge.errors import SimBridgeError

if TYPE_CHECKING:
    from sim_bridge.physics import CargoState, VehicleState, World

__all__ = [
    "TRUTH_SCHEMA",
    "TRUTH_SCHEMA_NAME",
    "TruthError",
    "truth_record",
    "encode_truth",
    "decode_truth",
    "TruthPublisher",
]

TRUTH_SCHEMA_NAME = "twinlift.Truth"

_VEC3 = {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}
_QUAT = {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4}
_VEHICLE = {
    "type": "object",
    "required": ["position", "velocity", "attitude", "body_rates", "thrust", "on_ground"],
    "properties": {
        "position": _VEC3,
        "velocity": _VEC3,
        "attitude": _QUAT,
        "body_rates": _VEC3,
        "thrust": {"type": "number"},
        "on_ground": {"type": "boolean"},
    },
}

TRUTH_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": TRUTH_SCHEMA_NAME,
    "description": "Emulator ground truth (ENU world, FLU bodies, quaternions w,x,y,z, SI units)",
    "type": "object",
    "required": [
        "truth",
        "seq",
        "t",
        "vehicles",
        "cargo",
        "swing_angle",
        "swing_rate",
        "cable_tensions",
    ],
    "properties": {
        "truth": {"const": True, "description": "always true: this is ground truth"},
        "seq": {"type": "integer", "minimum": 0},
        "t": {"type": "number", "description": "sim time, s"},
        "vehicles": {"type": "array", "items": _VEHICLE, "minItems": 2, "maxItems": 2},
        "cargo": {
            "type": "object",
            "required": ["position", "velocity", "on_ground"],
            "properties": {"position": _VEC3, "velocity": _VEC3, "on_ground": {"type": "boolean"}},
        },
        "swing_angle": {"type": "number", "description": "theta_s, rad"},
        "swing_rate": {"type": "number", "description": "d theta_s / dt, rad/s"},
        "cable_tensions": {"type": "array", "items": {"type": "number"}, "minItems": 2},
        "loop_delays": {
            "type": "array",
            "description": "[vehicle index, s]: state time of a setpoint to the step flying it",
            "items": {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2},
        },
    },
}


class TruthError(SimBridgeError, ValueError):
    """A datagram that is not a valid truth record."""


def _v(x: Any) -> list[float]:
    return x.tolist() if hasattr(x, "tolist") else [float(c) for c in x]


def truth_record(
    world: World,
    seq: int,
    *,
    vehicles: Sequence[VehicleState] | None = None,
    cargo: CargoState | None = None,
    swing: tuple[float, float] | None = None,
    loop_delays: Sequence[tuple[int, float]] = (),
) -> dict[str, Any]:
    """The truth record of ``world`` now (see the physics contract).

    ``vehicles``, ``cargo`` and ``swing`` may pass snapshots of ``world.vehicles``,
    ``world.cargo`` and ``world.swing_angle()`` taken now (read once for several users).
    ``loop_delays``: ``(vehicle index, s)`` of the setpoints first flown since the previous
    record, from the physics time of the state each was computed from (its
    ``time_boot_ms``) to the step that flew it; the key is left out when there are none.
    """
    theta, theta_rate = world.swing_angle() if swing is None else swing
    cargo = world.cargo if cargo is None else cargo
    return {
        "truth": True,
        "seq": seq,
        "t": float(world.t),
        "vehicles": [
            {
                "position": _v(v.position),
                "velocity": _v(v.velocity),
                "attitude": _v(v.attitude),
                "body_rates": _v(v.body_rates),
                "thrust": float(v.thrust),
                "on_ground": bool(v.on_ground),
            }
            for v in (world.vehicles if vehicles is None else vehicles)
        ],
        "cargo": {
            "position": _v(cargo.position),
            "velocity": _v(cargo.velocity),
            "on_ground": bool(cargo.on_ground),
        },
        "swing_angle": float(theta),
        "swing_rate": float(theta_rate),
        "cable_tensions": _v(world.cable_tensions),
        **({"loop_delays": [[int(i), float(d)] for i, d in loop_delays]} if loop_delays else {}),
    }


def encode_truth(record: dict[str, Any]) -> bytes:
    """UTF-8 JSON of a record (NaN refused: JSON has none)."""
    return json.dumps(record, separators=(",", ":"), allow_nan=False).encode()


@functools.cache
def _validator() -> Any:
    # Built once: jsonschema.validate() rebuilds it per call (milliseconds).
    import jsonschema

    return jsonschema.Draft202012Validator(TRUTH_SCHEMA)


def decode_truth(data: bytes, *, validate: bool = True) -> dict[str, Any]:
    """Parse a truth datagram; raise :class:`TruthError` naming what is wrong."""
    try:
        record = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise TruthError(f"truth datagram is not JSON: {e}") from e
    if not isinstance(record, dict) or record.get("truth") is not True:
        raise TruthError('truth datagram lacks "truth": true')
    if validate:
        import jsonschema

        try:
            _validator().validate(record)
        except jsonschema.ValidationError as e:
            where = "/".join(str(p) for p in e.absolute_path) or "(root)"
            raise TruthError(f"truth datagram invalid at {where}: {e.message}") from e
    return record


class TruthPublisher:
    """Sends truth records to one UDP address; never blocks, counts what it drops."""

    def __init__(self, host: str, port: int) -> None:
        self.address = (host, port)
        self.sent = 0
        self.dropped = 0
        self._seq = 0
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setblocking(False)

    def publish(
        self,
        world: World,
        *,
        vehicles: Sequence[VehicleState] | None = None,
        cargo: CargoState | None = None,
        swing: tuple[float, float] | None = None,
        loop_delays: Sequence[tuple[int, float]] = (),
    ) -> None:
        """Send the current truth of ``world`` (the snapshots: see :func:`truth_record`)."""
        record = truth_record(
            world, self._seq, vehicles=vehicles, cargo=cargo, swing=swing, loop_delays=loop_delays
        )
        self._seq += 1
        if not all(math.isfinite(x) for x in (record["t"], record["swing_angle"])):
            self.dropped += 1
            return
        try:
            self._sock.sendto(encode_truth(record), self.address)
            self.sent += 1
        except (OSError, ValueError):
            # No listener (ICMP refused) or a full buffer: truth is best effort.
            self.dropped += 1

    def close(self) -> None:
        """Close the socket."""
        with contextlib.suppress(OSError):
            self._sock.close()
