"""The flight log's channel catalogue: one MCAP channel per stream, JSON messages, jsonschemas.

This module is the single definition of what a TwinLift flight log (MCAP) holds.
The recorder registers every channel below at the start of a flight, the reader
and ``groundstation replay`` look channels up here, and
:func:`catalogue_markdown` renders the table documented in the README.

Conventions of every message (they follow the rest of TwinLift):

* world frame ENU (x east, y north, z up), metres, seconds, radians, newtons;
  body frame FLU; quaternions ``[w, x, y, z]`` body -> world;
  the MAVLink-side quaternion ``q_ned_frd`` is the one actually sent;
* vectors are JSON arrays (``[x, y, z]``), the 6-vectors of the controller are
  ``[quadrotor 1 (x, y, z), quadrotor 2 (x, y, z)]``;
* ``null`` stands for a number JSON cannot hold (NaN, +-inf);
* the MCAP ``log_time`` of a message is wall-clock nanoseconds (UNIX epoch),
  derived from the monotonic clock so it never jumps during a flight.

Schemas accept additional properties (so a stream can grow a field without
breaking older readers) but check the type and shape of every documented one;
optional fields may be ``null`` (not known yet).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Final, Literal

__all__ = [
    "SCHEMA_ENCODING",
    "MESSAGE_ENCODING",
    "METADATA_NAME",
    "END_METADATA_NAME",
    "METADATA_KEYS",
    "ChannelSpec",
    "CATALOGUE",
    "TOPICS",
    "VEHICLE_TELEMETRY_TOPICS",
    "SWING_TOPIC",
    "CONTROL_INPUT_TOPIC",
    "CONTROL_OUTPUT_TOPIC",
    "CONTROL_TIMING_TOPIC",
    "MISSION_EVENT_TOPIC",
    "TRUTH_TOPIC",
    "LINK_HEALTH_TOPIC",
    "TRANSPORT_PHASE",
    "channel",
    "expected_rates",
    "catalogue_markdown",
]

SCHEMA_ENCODING: Final = "jsonschema"
MESSAGE_ENCODING: Final = "json"
_DRAFT: Final = "https://json-schema.org/draft/2020-12/schema"

VEHICLE_TELEMETRY_TOPICS: Final = ("/vehicle1/telemetry", "/vehicle2/telemetry")
SWING_TOPIC: Final = "/swing/sample"
CONTROL_INPUT_TOPIC: Final = "/control/input"
CONTROL_OUTPUT_TOPIC: Final = "/control/output"
CONTROL_TIMING_TOPIC: Final = "/control/timing"
MISSION_EVENT_TOPIC: Final = "/mission/event"
TRUTH_TOPIC: Final = "/truth"
LINK_HEALTH_TOPIC: Final = "/link/health"

#: The mission phase whose start is time zero of Table I.
TRANSPORT_PHASE: Final = "transport"

#: Name of the MCAP metadata record written when the recorder opens.
METADATA_NAME: Final = "twinlift"
#: Name of the MCAP metadata record written when the recorder closes (absent after a crash).
END_METADATA_NAME: Final = "twinlift.end"

#: Keys of the ``twinlift`` metadata record (all values are strings, as MCAP requires).
METADATA_KEYS: Final[dict[str, str]] = {
    "mission_name": "mission name (built-in name or file stem)",
    "mission_path": "path of the mission file, if any",
    "mission_toml": "the mission file's TOML text, verbatim",
    "controller": "controller name (adaptive | pid | antiswing)",
    "reference": "the transport's reference kind (step | smooth | shaped | waypoints); the "
    "transport phase event holds its parameters and start",
    "control_rate_hz": "control loop rate the flight was configured for",
    "target_xi1": "JSON [x, y, z]: quadrotor 1's desired position (ENU, m)",
    "target_xi2": "JSON [x, y, z]: quadrotor 2's desired position (ENU, m)",
    "start_time_utc": "ISO 8601 UTC time the recorder opened",
    "start_time_ns": "the same, nanoseconds since the UNIX epoch (log_time base)",
    "version_twinlift": "package versions: twinlift, mavsdk, pymavlink, mcap, numpy, python",
    "git_revision": "git HEAD of the source tree, 'unknown' outside git or before a commit",
    "git_dirty": "'true' if the working tree had uncommitted changes, 'unknown' if not known",
    "hostname": "machine that recorded the flight",
}

# --------------------------------------------------------------------------- schema pieces

_NUM: Final[dict[str, Any]] = {"type": ["number", "null"]}
_INT: Final[dict[str, Any]] = {"type": "integer"}
_BOOL: Final[dict[str, Any]] = {"type": "boolean"}
_STR: Final[dict[str, Any]] = {"type": "string"}


def _num(description: str) -> dict[str, Any]:
    return {**_NUM, "description": description}


def _vec(n: int, description: str) -> dict[str, Any]:
    return {
        "type": "array",
        "items": _NUM,
        "minItems": n,
        "maxItems": n,
        "description": description,
    }


def _nullable(prop: dict[str, Any]) -> dict[str, Any]:
    kind = prop.get("type")
    if isinstance(kind, str):
        return {**prop, "type": [kind, "null"]}
    if isinstance(kind, list) and "null" not in kind:
        return {**prop, "type": [*kind, "null"]}
    return prop


def _schema(
    title: str, description: str, props: dict[str, Any], required: list[str]
) -> dict[str, Any]:
    missing = [r for r in required if r not in props]
    if missing:  # a typo here would make the schema unsatisfiable
        raise AssertionError(f"schema {title}: required {missing} not in properties")
    # Optional fields may be null (not known yet: no target before take-off,
    # no flight mode before the first heartbeat); required ones may not,
    # except numbers, where null stands for NaN.
    props = {k: (v if k in required else _nullable(v)) for k, v in props.items()}
    return {
        "$schema": _DRAFT,
        "title": title,
        "description": description,
        "type": "object",
        "properties": props,
        "required": required,
        "additionalProperties": True,
    }


_VEC3_ENU = "ENU, m"
_SETPOINT: Final[dict[str, Any]] = {
    "type": "object",
    "description": "attitude and thrust setpoint of one vehicle, as sent",
    "properties": {
        "vehicle": {"type": "integer", "minimum": 1, "maximum": 2},
        "q_enu_flu": _vec(4, "attitude setpoint, [w, x, y, z] FLU body -> ENU world"),
        "q_ned_frd": _vec(4, "the same as sent over MAVLink, [w, x, y, z] FRD -> NED"),
        "thrust_normalised": _num("normalised collective thrust 0..1, as sent"),
        "collective_thrust_n": _num("collective thrust the setpoint stands for, N"),
        "yaw_enu": _num("yaw setpoint, ENU, rad"),
        "tilt_saturated": _BOOL,
        "thrust_saturated": _BOOL,
    },
    "required": ["vehicle", "q_ned_frd", "thrust_normalised"],
    "additionalProperties": True,
}

VEHICLE_TELEMETRY_SCHEMA: Final = _schema(
    "twinlift.VehicleTelemetry",
    "One position/velocity sample of a vehicle, converted to ENU/FLU at the link, "
    "with the latest attitude and status known at that moment.",
    {
        "vehicle": {"type": "integer", "minimum": 1, "maximum": 2},
        "position": _vec(3, f"position, {_VEC3_ENU}"),
        "velocity": _vec(3, "velocity, ENU, m/s"),
        "attitude": _vec(4, "attitude, [w, x, y, z] FLU body -> ENU world"),
        "body_rates": _vec(3, "body rates, FLU, rad/s"),
        "sample_time_s": _num("autopilot timestamp of the sample, s"),
        "armed": _BOOL,
        "in_air": _BOOL,
        "flight_mode": _STR,
        "landed_state": _STR,
        "health_ok": _BOOL,
        "connected": _BOOL,
    },
    ["vehicle", "position", "velocity"],
)

SWING_SAMPLE_SCHEMA: Final = _schema(
    "twinlift.SwingSample",
    "One swing-angle sample from the cargo IMU, as received over MQTT.",
    {
        "swing_angle": _num("spatial swing angle theta_s, rad (IMU angle about its y axis)"),
        "swing_rate": _num("swing rate, rad/s"),
        "seq": _INT,
        "sensor_time_s": _num("sensor's own timestamp, s"),
        "calibrated": _BOOL,
        "age_s": _num("age of the sample when received, s"),
    },
    ["swing_angle"],
)

CONTROL_INPUT_SCHEMA: Final = _schema(
    "twinlift.ControlInput",
    "The state one control tick fed to the controller (freshest sample of every input).",
    {
        "t": _num("mission time of the tick, s"),
        "tick": _INT,
        "phase": _STR,
        "xi1": _vec(3, f"quadrotor 1 position, {_VEC3_ENU}"),
        "xi2": _vec(3, f"quadrotor 2 position, {_VEC3_ENU}"),
        "v1": _vec(3, "quadrotor 1 velocity, ENU, m/s"),
        "v2": _vec(3, "quadrotor 2 velocity, ENU, m/s"),
        "swing_angle": _num("theta_s, rad"),
        "swing_rate": _num("d theta_s / dt, rad/s"),
        "xi1_d": _vec(3, f"quadrotor 1 desired position, {_VEC3_ENU}"),
        "xi2_d": _vec(3, f"quadrotor 2 desired position, {_VEC3_ENU}"),
    },
    ["t", "xi1", "xi2", "v1", "v2", "swing_angle", "swing_rate"],
)

CONTROL_OUTPUT_SCHEMA: Final = _schema(
    "twinlift.ControlOutput",
    "What one control tick computed and sent: virtual control, internals, setpoints.",
    {
        "t": _num("mission time of the tick, s"),
        "tick": _INT,
        "controller": _STR,
        "thrust_vectors": _vec(6, "u: thrust force per quadrotor, world frame (ENU), N"),
        "error": _vec(6, "position error e = xi - xi_d, m"),
        "error_rate": _vec(6, "velocity error, m/s"),
        "G_t": _vec(6, "cable load at the current configuration, N"),
        "Phi_hat": _vec(6, "air drag compensation, N"),
        "omega_hat": {
            "type": "array",
            "items": {"anyOf": [_NUM, {"type": "array", "items": _NUM}]},
            "description": "adaptive estimates of the air drag coefficients, "
            "per axis of each quadrotor ((6, 2) nested, or flat)",
        },
        "setpoints": {"type": "array", "items": _SETPOINT, "minItems": 2, "maxItems": 2},
        "saturated": _BOOL,
        "mode": {
            "type": "string",
            "description": "antiswing: the law that ran (lqr | safe, the safe law)",
        },
        "degraded": {
            "type": "string",
            "description": "antiswing: why the safe law ran ('' while the LQR flies)",
        },
        "theta_ref": _num("antiswing: the swing the reference's acceleration implies, rad"),
        "lead": _vec(6, "antiswing: how far the vehicles lead the reference to fly it, m"),
        "internals": {"type": "object", "description": "any other controller internals"},
    },
    ["t", "controller", "thrust_vectors", "setpoints"],
)

CONTROL_TIMING_SCHEMA: Final = _schema(
    "twinlift.ControlTiming",
    "Loop health of one control tick.",
    {
        "tick": _INT,
        "period_s": _num("time since the previous tick started, s"),
        "lateness_s": _num("wake-up time minus deadline, s"),
        "compute_s": _num("time from wake-up to both setpoints sent, s"),
        "latency_s": _num("newest input sample to setpoint sent, s"),
        "input_ages": {
            "type": "object",
            "description": "age of the sample each input used, s",
            "properties": {
                "telemetry1": _NUM,
                "telemetry2": _NUM,
                "swing": _NUM,
            },
            "additionalProperties": _NUM,
        },
        "deadline_missed": _BOOL,
        "missed_deadlines": {"type": "integer", "minimum": 0, "description": "cumulative"},
        "stale_inputs": {
            "type": "object",
            "description": "cumulative count of ticks with a stale input, per input",
            "additionalProperties": {"type": "integer", "minimum": 0},
        },
        "saturations": {"type": "integer", "minimum": 0, "description": "cumulative"},
    },
    ["tick", "period_s", "missed_deadlines"],
)

MISSION_EVENT_SCHEMA: Final = _schema(
    "twinlift.MissionEvent",
    "A mission event: phase change, abort, fault, policy decision, note.",
    {
        "event": {
            "type": "string",
            "description": "phase | abort | fault | policy | warning | info",
        },
        "phase": {"type": "string", "description": "phase entered (event=phase) or in effect"},
        "previous_phase": _STR,
        "reason": _STR,
        "message": _STR,
        "target_xi1": _vec(3, f"quadrotor 1 target of this phase, {_VEC3_ENU}"),
        "target_xi2": _vec(3, f"quadrotor 2 target of this phase, {_VEC3_ENU}"),
        "reference": {
            "type": "object",
            "description": "transport phase: the reference flown (kind, description, start "
            "formation, geofence, duration_s, parameters, report of its peaks, holds), enough "
            "to plan it again, and its whole path sampled",
            "properties": {
                "kind": _STR,
                "description": _STR,
                "start": _vec(6, f"the formation it was planned from, {_VEC3_ENU}"),
                "duration_s": _num("its end time, s"),
                "parameters": {"type": "object"},
                "path": {
                    "type": "array",
                    "items": _vec(6, "[xi1, xi2]"),
                    "description": "the formations it passes through, in order (sampled at "
                    f"10 Hz; step: start, holds, target), {_VEC3_ENU}",
                },
            },
            "required": ["kind", "start"],
        },
        "details": {"type": "object"},
    },
    ["event"],
)

TRUTH_SCHEMA: Final = _schema(
    # Was "twinlift.Truth (emulator ground truth)" (a name with spaces) before issue 13;
    # readers find channels by topic, so older logs read the same.
    "twinlift.Truth",
    "GROUND TRUTH from the emulator's physics world: never seen by the controller.",
    {
        "t_sim_s": _num("simulation time, s"),
        "xi1": _vec(3, f"quadrotor 1 position, {_VEC3_ENU}"),
        "xi2": _vec(3, f"quadrotor 2 position, {_VEC3_ENU}"),
        "v1": _vec(3, "quadrotor 1 velocity, ENU, m/s"),
        "v2": _vec(3, "quadrotor 2 velocity, ENU, m/s"),
        "attitude1": _vec(4, "quadrotor 1 attitude, [w, x, y, z] FLU -> ENU"),
        "attitude2": _vec(4, "quadrotor 2 attitude, [w, x, y, z] FLU -> ENU"),
        "cargo_position": _vec(3, f"cargo position, {_VEC3_ENU}"),
        "cargo_velocity": _vec(3, "cargo velocity, ENU, m/s"),
        "swing_angle": _num("true theta_s, rad"),
        "swing_rate": _num("true d theta_s / dt, rad/s"),
        "cable_tensions": _vec(2, "cable tensions T1, T2, N"),
        "loop_delays": {
            "type": "array",
            "description": "[vehicle index, s]: physics time of the state a setpoint was "
            "computed from to the physics step that first flew it",
        },
    },
    ["xi1", "xi2", "swing_angle"],
)


LINK_HEALTH_SCHEMA: Final = _schema(
    "twinlift.LinkHealth",
    "Both vehicles' WiFi hops (from the ground routers' status and the vehicle routers' "
    "NAMED_VALUE_INT) and the swing sensor's MQTT link, once a second.",
    {
        "signing": {**_STR, "description": "MAVLink signing of the hops: on, OFF (--insecure)..."},
        "vehicles": {
            "type": "array",
            "items": {"type": "object"},
            "description": "per vehicle: loss_down, loss_up (fractions, 5 s window), rtt_ms, "
            "rejected (by reason, ground router), vehicle_rejected, foreign, watchdog_trips, "
            "gaps, longest_gap_s, in_gap_s, signing_ground, signing_vehicle",
        },
        "ground_routers": {"type": "array", "items": {"type": "object"}},
        "degraded": {**_STR, "description": "why a hop is beyond the limits, null if none"},
        "swing": {
            "type": "object",
            "description": "the swing receiver's counters and rejections by reason, the sensor "
            "clock's offset, drift (ppm), steps and drift_exceeded, connection counters",
        },
    },
    ["signing", "vehicles", "swing"],
)


# --------------------------------------------------------------------------- catalogue

RateKind = Literal["control", "fixed", "event"]


@dataclass(frozen=True)
class ChannelSpec:
    """One channel of the flight log.

    Attributes
    ----------
    topic
        MCAP topic.
    schema
        jsonschema (draft 2020-12) of its messages; ``schema["title"]`` is the
        MCAP schema name.
    rate
        ``"control"``: one message per control tick; ``"fixed"``: ``rate_hz``
        regardless of the control rate; ``"event"``: irregular.
    rate_hz
        Nominal rate for ``"fixed"`` channels.
    description
        One line for the README.
    truth
        Ground truth from the emulator (marked in the channel metadata).
    optional
        Not in every log (truth: emulated flights only; link health: flights with real
        links), so a log without it is not missing anything.
    """

    topic: str
    schema: dict[str, Any]
    rate: RateKind
    description: str
    rate_hz: float | None = None
    truth: bool = False
    metadata: dict[str, str] = field(default_factory=dict)
    optional: bool = False

    @property
    def schema_name(self) -> str:
        """MCAP schema name (the jsonschema title)."""
        return str(self.schema["title"])

    def channel_metadata(self) -> dict[str, str]:
        """Channel metadata written to the MCAP channel record."""
        md = {"description": self.description, "rate": self.rate, **self.metadata}
        if self.rate_hz is not None:
            md["rate_hz"] = f"{self.rate_hz:g}"
        if self.truth:
            md["truth"] = "true"
            md["source"] = "emulator ground truth"
        return md

    def expected_rate_hz(self, control_rate_hz: float) -> float | None:
        """Nominal message rate, or ``None`` for event channels."""
        if self.rate == "control":
            return float(control_rate_hz)
        if self.rate == "fixed":
            return self.rate_hz
        return None


CATALOGUE: Final[tuple[ChannelSpec, ...]] = (
    ChannelSpec(
        VEHICLE_TELEMETRY_TOPICS[0],
        VEHICLE_TELEMETRY_SCHEMA,
        "control",
        "quadrotor 1 telemetry sample (position, velocity ENU; attitude FLU->ENU; status), "
        "requested from the autopilot at the control rate",
    ),
    ChannelSpec(
        VEHICLE_TELEMETRY_TOPICS[1],
        VEHICLE_TELEMETRY_SCHEMA,
        "control",
        "quadrotor 2 telemetry sample",
    ),
    ChannelSpec(
        SWING_TOPIC,
        SWING_SAMPLE_SCHEMA,
        "fixed",
        "swing sensor sample received over MQTT (theta_s, rate); the IMU's 100 Hz",
        rate_hz=100.0,
    ),
    ChannelSpec(
        CONTROL_INPUT_TOPIC,
        CONTROL_INPUT_SCHEMA,
        "control",
        "state fed to the controller at each tick",
    ),
    ChannelSpec(
        CONTROL_OUTPUT_TOPIC,
        CONTROL_OUTPUT_SCHEMA,
        "control",
        "controller output at each tick: u, errors, G_t, Phi_hat, omega_hat, setpoints, "
        "saturation; antiswing: mode, degraded, theta_ref, lead",
    ),
    ChannelSpec(
        CONTROL_TIMING_TOPIC,
        CONTROL_TIMING_SCHEMA,
        "control",
        "loop timing at each tick: period, lateness, input ages, latency, missed deadlines",
    ),
    ChannelSpec(
        MISSION_EVENT_TOPIC,
        MISSION_EVENT_SCHEMA,
        "event",
        "phase changes, aborts, faults, policy decisions",
    ),
    ChannelSpec(
        LINK_HEALTH_TOPIC,
        LINK_HEALTH_SCHEMA,
        "fixed",
        "link health: both WiFi hops (loss each way, RTT, rejected frames by reason, gaps, "
        "signing) and the swing sensor's link (counters, sensor clock)",
        rate_hz=1.0,
        optional=True,
    ),
    ChannelSpec(
        TRUTH_TOPIC,
        TRUTH_SCHEMA,
        "fixed",
        "emulator GROUND TRUTH (only in emulated flights; never fed to the controller), "
        "the emulator's truth rate",
        rate_hz=100.0,
        truth=True,
        optional=True,
    ),
)

TOPICS: Final[tuple[str, ...]] = tuple(spec.topic for spec in CATALOGUE)
_BY_TOPIC: Final[dict[str, ChannelSpec]] = {spec.topic: spec for spec in CATALOGUE}


def channel(topic: str) -> ChannelSpec:
    """The catalogue entry of ``topic``.

    Raises
    ------
    KeyError
        Naming the topic and the known ones.
    """
    try:
        return _BY_TOPIC[topic]
    except KeyError:
        raise KeyError(f"unknown log topic {topic!r}; known: {', '.join(TOPICS)}") from None


def expected_rates(control_rate_hz: float = 100.0) -> dict[str, float]:
    """Nominal messages/s of every periodic channel (event channels are left out)."""
    rates = {}
    for spec in CATALOGUE:
        rate = spec.expected_rate_hz(control_rate_hz)
        if rate is not None:
            rates[spec.topic] = rate
    return rates


def catalogue_markdown(control_rate_hz: float = 100.0) -> str:
    """The channel catalogue as a Markdown table (for the README)."""
    lines = [
        "| topic | schema | rate | required fields | content |",
        "|---|---|---|---|---|",
    ]
    for spec in CATALOGUE:
        if spec.rate == "control":
            rate = f"control rate ({control_rate_hz:g} Hz)"
        elif spec.rate == "fixed":
            rate = f"{spec.rate_hz:g} Hz"
        else:
            rate = "on event"
        required = ", ".join(f"`{r}`" for r in spec.schema["required"])
        lines.append(
            f"| `{spec.topic}` | `{spec.schema_name}` | {rate} | {required} | {spec.description} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover - documentation helper
    print(catalogue_markdown())
