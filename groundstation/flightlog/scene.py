"""Foxglove's well-known messages, derived from a flight's TwinLift messages on the writer's side.

A Foxglove user opening a TwinLift log (or the live stream) gets a 3D panel and a
log panel with no set-up, because next to every TwinLift channel the log holds:

======================  ========================  =============================================
topic                   schema                    content
======================  ========================  =============================================
``/foxglove/tf``        ``foxglove.FrameTransform``  ``world`` -> ``vehicle1``, ``vehicle2``
                                                  (telemetry: what the ground station sees),
                                                  ``world`` -> ``cargo`` (truth when the
                                                  emulator sends it, else the mission model's
                                                  cargo from both positions and the measured
                                                  θs); world ENU, bodies FLU
``/foxglove/scene``     ``foxglove.SceneUpdate``  both quadrotors, their thrust vectors u as
                                                  arrows, both cables coloured by tension
                                                  (green slack .. red at twice the cargo's
                                                  share), the cargo; once a second the target
                                                  formation, the reference path (the whole
                                                  planned path of both vehicles and the
                                                  cargo at rest under it, from the
                                                  transport's start; before it, or in an
                                                  older log of a kind other than ``step``,
                                                  the reference flown so far) and the geofence
``/foxglove/estimates`` ``foxglove.PosesInFrame`` both vehicles' estimated poses, the model's cargo
``/foxglove/truth``     ``foxglove.PosesInFrame`` emulator ground truth: both vehicles, cargo
``/foxglove/log``       ``foxglove.Log``          mission events: phases, warnings, faults
======================  ========================  =============================================

The messages are built with the Foxglove SDK (``foxglove.messages``) and encoded
with its encoders (protobuf, with the SDK's schemas), never hand-written copies.

:class:`SceneBuilder` runs where the log is written (the recorder's writer
thread), never in the control tick: it is fed the JSON bytes the recorder writes,
decodes only what it draws (the scene at :attr:`SceneBuilder.rate_hz`, not every
100 Hz message) and returns the derived messages, encoded.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Final

from foxglove import messages as fm

from groundstation.flightlog import schema as logschema

__all__ = [
    "TF_TOPIC",
    "SCENE_TOPIC",
    "ESTIMATES_TOPIC",
    "TRUTH_POSES_TOPIC",
    "LOG_TOPIC",
    "DERIVED",
    "DerivedChannel",
    "SceneBuilder",
    "Derived",
    "CargoEstimate",
    "cargo_estimate_from_mission",
]

TF_TOPIC: Final = "/foxglove/tf"
SCENE_TOPIC: Final = "/foxglove/scene"
ESTIMATES_TOPIC: Final = "/foxglove/estimates"
TRUTH_POSES_TOPIC: Final = "/foxglove/truth"
LOG_TOPIC: Final = "/foxglove/log"

WORLD: Final = "world"

#: One derived message: topic, log time (ns), encoded bytes.
Derived = tuple[str, int, bytes]


@dataclass(frozen=True)
class DerivedChannel:
    """A channel of Foxglove well-known messages: its topic, SDK message class, description."""

    topic: str
    message_type: Any
    description: str

    @property
    def schema(self) -> Any:
        """The SDK's schema (``name``, ``encoding``, ``data``)."""
        return self.message_type.get_schema()


DERIVED: Final[tuple[DerivedChannel, ...]] = (
    DerivedChannel(
        TF_TOPIC, fm.FrameTransform, "world -> vehicle1, vehicle2 (telemetry), cargo (truth)"
    ),
    DerivedChannel(
        SCENE_TOPIC,
        fm.SceneUpdate,
        "quadrotors, thrust arrows, cables coloured by tension, cargo, target, reference, fence",
    ),
    DerivedChannel(ESTIMATES_TOPIC, fm.PosesInFrame, "estimated poses of both vehicles"),
    DerivedChannel(TRUTH_POSES_TOPIC, fm.PosesInFrame, "ground truth: vehicles and cargo"),
    DerivedChannel(LOG_TOPIC, fm.Log, "mission events (phases, warnings, faults, aborts)"),
)

_LEVELS: Final = {
    "phase": fm.LogLevel.Info,
    "info": fm.LogLevel.Info,
    "end": fm.LogLevel.Info,
    "policy": fm.LogLevel.Warning,
    "warning": fm.LogLevel.Warning,
    "fault": fm.LogLevel.Error,
    "abort": fm.LogLevel.Error,
}

_VEHICLE_COLOURS: Final = ((0.12, 0.47, 0.71), (1.0, 0.5, 0.05))
#: Arrow length per newton of thrust (a 15 N hover thrust is a 0.45 m arrow).
_ARROW_M_PER_N: Final = 0.03
#: Points kept of the reference flown so far (per vehicle).
_MAX_TRAIL: Final = 3000
#: The cargo's colour: its box and its planned path.
_CARGO_COLOUR: Final = (0.55, 0.35, 0.15)


def _stamp(log_time_ns: int) -> fm.Timestamp:
    return fm.Timestamp(log_time_ns // 1_000_000_000, log_time_ns % 1_000_000_000)


def _vec3(value: Any) -> tuple[float, float, float] | None:
    if not isinstance(value, list | tuple) or len(value) != 3:
        return None
    if any(not isinstance(v, int | float) or not math.isfinite(v) for v in value):
        return None
    return float(value[0]), float(value[1]), float(value[2])


def _quat(value: Any) -> fm.Quaternion:
    """``[w, x, y, z]`` (TwinLift) as a Foxglove quaternion; identity if unknown."""
    if (
        isinstance(value, list | tuple)
        and len(value) == 4
        and all(isinstance(v, int | float) and math.isfinite(v) for v in value)
    ):
        w, x, y, z = (float(v) for v in value)
        n = math.sqrt(w * w + x * x + y * y + z * z)
        if n > 1e-9:
            return fm.Quaternion(x=x / n, y=y / n, z=z / n, w=w / n)
    return fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)


def _p(v: Sequence[float]) -> fm.Point3:
    return fm.Point3(x=v[0], y=v[1], z=v[2])


def _pose(v: Sequence[float], q: fm.Quaternion | None = None) -> fm.Pose:
    return fm.Pose(
        position=fm.Vector3(x=v[0], y=v[1], z=v[2]),
        orientation=q or fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
    )


def _colour(rgb: Sequence[float], a: float = 1.0) -> fm.Color:
    return fm.Color(r=rgb[0], g=rgb[1], b=rgb[2], a=a)


def tension_colour(tension_n: float | None, nominal_n: float | None) -> fm.Color:
    """Green (slack) to red (twice the nominal share); grey when unknown."""
    if tension_n is None or not nominal_n or not math.isfinite(tension_n):
        return _colour((0.6, 0.6, 0.6))
    f = max(0.0, min(1.0, tension_n / (2.0 * nominal_n)))
    return _colour((f, 1.0 - f, 0.1))


def _arrow_orientation(u: Sequence[float]) -> fm.Quaternion | None:
    """The rotation taking +x to the direction of ``u`` (None for a zero vector)."""
    n = math.sqrt(u[0] ** 2 + u[1] ** 2 + u[2] ** 2)
    if n < 1e-9:
        return None
    dx, dy, dz = u[0] / n, u[1] / n, u[2] / n
    # axis = x cross d, angle = acos(x . d)
    ax, ay, az = 0.0, -dz, dy
    s = math.sqrt(ay * ay + az * az)
    if s < 1e-9:
        return (
            fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
            if dx > 0
            else fm.Quaternion(x=0.0, y=0.0, z=1.0, w=0.0)
        )
    angle = math.atan2(s, dx)
    k = math.sin(angle / 2) / s
    return fm.Quaternion(x=ax * k, y=ay * k, z=az * k, w=math.cos(angle / 2))


def _box_edges(lo: Sequence[float], hi: Sequence[float]) -> list[fm.Point3]:
    """The 12 edges of an axis-aligned box as a line list (24 points)."""
    c = [(x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    pts: list[fm.Point3] = []
    for i in range(8):
        for j in range(i + 1, 8):
            if sum(a != b for a, b in zip(c[i], c[j], strict=True)) == 1:
                pts += [_p(c[i]), _p(c[j])]
    return pts


#: The cargo's position from both vehicles' positions and the swing angle, ``(xi1, xi2, θs)``.
CargoEstimate = Callable[[Sequence[float]], "tuple[float, float, float] | None"]


def cargo_estimate_from_mission(mission_toml: str | None) -> CargoEstimate | None:
    """The model's cargo position for the mission in a log's metadata (None if it cannot say)."""
    if not mission_toml:
        return None
    from groundstation.core.model import DualLiftModel
    from groundstation.errors import TwinLiftError
    from groundstation.missions import load_mission_text

    try:
        model = DualLiftModel(load_mission_text(mission_toml).system)
    except (TwinLiftError, ValueError, TypeError, KeyError):
        return None

    def estimate(q: Sequence[float]) -> tuple[float, float, float] | None:
        try:
            p = model.cargo_position(list(q))
        except (ValueError, ArithmeticError):
            return None
        return _vec3([float(v) for v in p])

    return estimate


#: One line of the scene: points in the world frame (ENU, m).
_Path3 = list[tuple[float, float, float]]


def _planned_paths(
    ref: dict[str, Any],
    targets: Sequence[Sequence[float] | None],
    cargo_estimate: CargoEstimate | None,
) -> list[_Path3] | None:
    """Both vehicles' planned paths and the cargo's at rest under them (when the model can
    say), from a logged ``reference``: its sampled ``path``; a ``step`` logged before it had
    one: start, holds, ``targets``. None if it says too little."""
    formations = ref.get("path")
    if not isinstance(formations, list) and ref.get("kind") == "step":
        holds = ref.get("holds")
        pairs = [*(holds if isinstance(holds, list) else []), list(targets)]
        formations = [ref.get("start")] + [
            [*pair[0], *pair[1]]
            for pair in pairs
            if isinstance(pair, list | tuple)
            and len(pair) == 2
            and all(isinstance(v, list | tuple) for v in pair)
        ]
    if not isinstance(formations, list):
        return None
    out: list[_Path3] = [[], [], []]
    for x in formations:
        xi1 = _vec3(x[:3]) if isinstance(x, list) else None
        xi2 = _vec3(x[3:]) if isinstance(x, list) else None
        if xi1 is None or xi2 is None:
            continue
        out[0].append(xi1)
        out[1].append(xi2)
        cargo = cargo_estimate((*xi1, *xi2, 0.0)) if cargo_estimate else None
        if cargo is not None:
            out[2].append(cargo)
    return out if len(out[0]) >= 2 else None


class _Throttle:
    """Whether a message at ``t_ns`` is due, at most ``rate_hz`` per key."""

    def __init__(self, rate_hz: float) -> None:
        self.period_ns = int(1e9 / rate_hz)
        self._next: dict[str, int] = {}

    def due(self, key: str, t_ns: int) -> bool:
        if t_ns < self._next.get(key, -1):
            return False
        self._next[key] = t_ns + self.period_ns
        return True


class SceneBuilder:
    """Derives Foxglove messages from TwinLift ones (see the module docstring).

    Parameters
    ----------
    rate_hz
        Rate of the frame transforms, the poses and the moving part of the scene.
    nominal_tension_n
        Cable tension drawn half-way between green and red (the cargo's weight share);
        ``None``: learnt from the first truth messages.
    """

    #: Rate of the slow part of the scene (target, reference flown, geofence).
    STATIC_RATE_HZ = 1.0

    def __init__(
        self,
        rate_hz: float = 25.0,
        nominal_tension_n: float | None = None,
        cargo_estimate: CargoEstimate | None = None,
    ) -> None:
        self.rate_hz = float(rate_hz)
        self.nominal_tension_n = nominal_tension_n
        self.cargo_estimate = cargo_estimate
        self._cargo_est: tuple[float, float, float] | None = None
        self._truth_seen = False
        self._fast = _Throttle(rate_hz)
        self._slow = _Throttle(self.STATIC_RATE_HZ)
        self._trail = _Throttle(10.0)
        self._positions: list[tuple[float, float, float] | None] = [None, None]
        self._attitudes: list[Any] = [None, None]
        self._thrust: list[tuple[float, float, float] | None] = [None, None]
        self._cargo: tuple[float, float, float] | None = None
        self._tensions: list[float | None] = [None, None]
        self._targets: list[tuple[float, float, float] | None] = [None, None]
        self._fence: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
        self._paths: list[list[tuple[float, float, float]]] = [[], []]
        #: the transport's planned path: vehicle 1, vehicle 2, the cargo (may be empty)
        self._planned: list[_Path3] | None = None
        self._handlers: dict[str, Callable[[int, bytes], list[Derived]]] = {
            logschema.VEHICLE_TELEMETRY_TOPICS[0]: lambda t, d: self._telemetry(0, t, d),
            logschema.VEHICLE_TELEMETRY_TOPICS[1]: lambda t, d: self._telemetry(1, t, d),
            logschema.TRUTH_TOPIC: self._truth,
            logschema.CONTROL_OUTPUT_TOPIC: self._output,
            logschema.CONTROL_INPUT_TOPIC: self._input,
            logschema.MISSION_EVENT_TOPIC: self._event,
        }

    def feed(self, topic: str, log_time_ns: int, data: bytes) -> list[Derived]:
        """The derived messages one TwinLift message (JSON bytes as written) gives rise to."""
        handler = self._handlers.get(topic)
        if handler is None:
            return []
        try:
            return handler(log_time_ns, data)
        except (ValueError, TypeError, KeyError, IndexError, AttributeError):
            return []  # a message the scene cannot use must not stop the writer

    # ---------------------------------------------------------------- inputs

    def _telemetry(self, i: int, t: int, data: bytes) -> list[Derived]:
        if not self._fast.due(f"tm{i}", t):
            return []
        msg = json.loads(data)
        pos = _vec3(msg.get("position"))
        if pos is None:
            return []
        self._positions[i] = pos
        self._attitudes[i] = msg.get("attitude")
        q = _quat(self._attitudes[i])
        out: list[Derived] = [
            (TF_TOPIC, t, self._tf(t, f"vehicle{i + 1}", pos, q)),
        ]
        if i == 1:  # both vehicles once per round: poses and the moving scene
            if not self._truth_seen and self._cargo_est is not None:
                self._cargo = self._cargo_est  # no truth (a real flight): the model's cargo
                out.append((TF_TOPIC, t, self._tf(t, "cargo", self._cargo_est, None)))
            out.append((ESTIMATES_TOPIC, t, self._estimates(t)))
            out.append((SCENE_TOPIC, t, self._moving_scene(t)))
        if self._slow.due("static", t):
            out.append((SCENE_TOPIC, t, self._static_scene(t)))
        return out

    def _truth(self, t: int, data: bytes) -> list[Derived]:
        if not self._fast.due("truth", t):
            return []
        msg = json.loads(data)
        cargo = _vec3(msg.get("cargo_position"))
        self._truth_seen = self._truth_seen or cargo is not None
        tensions = msg.get("cable_tensions")
        if isinstance(tensions, list) and len(tensions) == 2:
            self._tensions = [
                float(x) if isinstance(x, int | float) and math.isfinite(x) else None
                for x in tensions
            ]
            known = [x for x in self._tensions if x is not None and x > 0]
            if self.nominal_tension_n is None and known:
                self.nominal_tension_n = sum(known) / len(known)
        out: list[Derived] = []
        poses = []
        for i in range(2):
            xi = _vec3(msg.get(f"xi{i + 1}"))
            if xi is not None:
                poses.append(_pose(xi, _quat(msg.get(f"attitude{i + 1}"))))
        if cargo is not None:
            self._cargo = cargo
            out.append((TF_TOPIC, t, self._tf(t, "cargo", cargo, None)))
            poses.append(_pose(cargo))
        if poses:
            out.append(
                (
                    TRUTH_POSES_TOPIC,
                    t,
                    fm.PosesInFrame(timestamp=_stamp(t), frame_id=WORLD, poses=poses).encode(),
                )
            )
        return out

    def _output(self, t: int, data: bytes) -> list[Derived]:
        if not self._fast.due("out", t):
            return []
        u = json.loads(data).get("thrust_vectors")
        if isinstance(u, list) and len(u) == 6:
            self._thrust = [_vec3(u[0:3]), _vec3(u[3:6])]
        return []

    def _input(self, t: int, data: bytes) -> list[Derived]:
        fast = self.cargo_estimate is not None and self._fast.due("in", t)
        trail = self._trail.due("trail", t)
        if not (fast or trail):
            return []
        msg = json.loads(data)
        if fast and self.cargo_estimate is not None:
            xi1, xi2 = _vec3(msg.get("xi1")), _vec3(msg.get("xi2"))
            theta = msg.get("swing_angle")
            if xi1 is not None and xi2 is not None and isinstance(theta, int | float):
                self._cargo_est = self.cargo_estimate((*xi1, *xi2, float(theta)))
        if not trail:
            return []
        for i in range(2):
            xd = _vec3(msg.get(f"xi{i + 1}_d"))
            path = self._paths[i]
            if xd is None:
                continue
            if not path or math.dist(path[-1], xd) > 0.01:
                path.append(xd)
                if len(path) > _MAX_TRAIL:
                    del path[: len(path) - _MAX_TRAIL]
        return []

    def _event(self, t: int, data: bytes) -> list[Derived]:
        msg = json.loads(data)
        kind = str(msg.get("event", ""))
        for i in range(2):
            target = _vec3(msg.get(f"target_xi{i + 1}"))
            if target is not None:
                self._targets[i] = target
        ref = msg.get("reference")
        if isinstance(ref, dict):
            fence = ref.get("geofence")
            if isinstance(fence, list) and len(fence) == 2:
                lo, hi = _vec3(fence[0]), _vec3(fence[1])
                if lo is not None and hi is not None:
                    self._fence = (lo, hi)
            planned = _planned_paths(ref, self._targets, self.cargo_estimate)
            self._planned = planned or self._planned
        words = [kind]
        if msg.get("phase"):
            words.append(str(msg["phase"]))
        text = " ".join(words)
        detail = msg.get("reason") or msg.get("message")
        if detail:
            text += f": {detail}"
        log = fm.Log(
            timestamp=_stamp(t),
            level=_LEVELS.get(kind, fm.LogLevel.Info),
            message=text,
            name="twinlift.mission",
        )
        out: list[Derived] = [(LOG_TOPIC, t, log.encode())]
        if msg.get("target_xi1") is not None or isinstance(ref, dict):
            out.append((SCENE_TOPIC, t, self._static_scene(t)))
        return out

    # ---------------------------------------------------------------- outputs

    @staticmethod
    def _tf(t: int, child: str, pos: Sequence[float], q: fm.Quaternion | None) -> bytes:
        return fm.FrameTransform(
            timestamp=_stamp(t),
            parent_frame_id=WORLD,
            child_frame_id=child,
            translation=fm.Vector3(x=pos[0], y=pos[1], z=pos[2]),
            rotation=q or fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
        ).encode()

    def _estimates(self, t: int) -> bytes:
        poses = [
            _pose(p, _quat(self._attitudes[i]))
            for i, p in enumerate(self._positions)
            if p is not None
        ]
        if self._cargo_est is not None:
            poses.append(_pose(self._cargo_est))
        return fm.PosesInFrame(timestamp=_stamp(t), frame_id=WORLD, poses=poses).encode()

    def _moving_scene(self, t: int) -> bytes:
        stamp = _stamp(t)
        entities = []
        for i, pos in enumerate(self._positions):
            if pos is None:
                continue
            colour = _colour(_VEHICLE_COLOURS[i])
            frame = f"vehicle{i + 1}"
            rotors = [
                fm.CylinderPrimitive(
                    pose=_pose((0.16 * sx, 0.16 * sy, 0.03)),
                    size=fm.Vector3(x=0.18, y=0.18, z=0.01),
                    color=_colour((0.2, 0.2, 0.2), 0.8),
                )
                for sx in (-1, 1)
                for sy in (-1, 1)
            ]
            entities.append(
                fm.SceneEntity(
                    timestamp=stamp,
                    frame_id=frame,
                    id=f"quadrotor{i + 1}",
                    frame_locked=True,
                    cubes=[
                        fm.CubePrimitive(
                            pose=_pose((0.0, 0.0, 0.0)),
                            size=fm.Vector3(x=0.4, y=0.06, z=0.04),
                            color=colour,
                        ),
                        fm.CubePrimitive(
                            pose=_pose((0.0, 0.0, 0.0)),
                            size=fm.Vector3(x=0.06, y=0.4, z=0.04),
                            color=colour,
                        ),
                    ],
                    cylinders=rotors,
                    texts=[
                        fm.TextPrimitive(
                            pose=_pose((0.0, 0.0, 0.25)),
                            billboard=True,
                            font_size=14.0,
                            scale_invariant=True,
                            color=_colour((1.0, 1.0, 1.0)),
                            text=f"quadrotor {i + 1}",
                        )
                    ],
                )
            )
            u = self._thrust[i]
            arrows = []
            q = _arrow_orientation(u) if u is not None else None
            if u is not None and q is not None:
                length = _ARROW_M_PER_N * math.sqrt(u[0] ** 2 + u[1] ** 2 + u[2] ** 2)
                arrows.append(
                    fm.ArrowPrimitive(
                        pose=_pose(pos, q),
                        shaft_length=max(length - 0.08, 0.01),
                        shaft_diameter=0.03,
                        head_length=0.08,
                        head_diameter=0.07,
                        color=_colour((0.85, 0.1, 0.1)),
                    )
                )
            entities.append(
                fm.SceneEntity(timestamp=stamp, frame_id=WORLD, id=f"thrust{i + 1}", arrows=arrows)
            )
            if self._cargo is not None:
                entities.append(
                    fm.SceneEntity(
                        timestamp=stamp,
                        frame_id=WORLD,
                        id=f"cable{i + 1}",
                        lines=[
                            fm.LinePrimitive(
                                type=fm.LinePrimitiveLineType.LineStrip,
                                thickness=0.02,
                                points=[_p(pos), _p(self._cargo)],
                                color=tension_colour(self._tensions[i], self.nominal_tension_n),
                            )
                        ],
                    )
                )
        if self._cargo is not None:
            entities.append(
                fm.SceneEntity(
                    timestamp=stamp,
                    frame_id="cargo",
                    id="cargo",
                    frame_locked=True,
                    cubes=[
                        fm.CubePrimitive(
                            pose=_pose((0.0, 0.0, 0.0)),
                            size=fm.Vector3(x=0.25, y=0.25, z=0.2),
                            color=_colour(_CARGO_COLOUR),
                        )
                    ],
                )
            )
        return fm.SceneUpdate(entities=entities).encode()

    def _static_scene(self, t: int) -> bytes:
        stamp = _stamp(t)
        entities = []
        targets = [p for p in self._targets if p is not None]
        if targets:
            entities.append(
                fm.SceneEntity(
                    timestamp=stamp,
                    frame_id=WORLD,
                    id="target",
                    spheres=[
                        fm.SpherePrimitive(
                            pose=_pose(p),
                            size=fm.Vector3(x=0.25, y=0.25, z=0.25),
                            color=_colour((0.2, 0.8, 0.2), 0.4),
                        )
                        for p in targets
                    ],
                    lines=[
                        fm.LinePrimitive(
                            thickness=0.01,
                            points=[_p(p) for p in targets],
                            color=_colour((0.2, 0.8, 0.2), 0.6),
                        )
                    ]
                    if len(targets) == 2
                    else [],
                )
            )
        paths = self._planned or self._paths
        colours = (*_VEHICLE_COLOURS, _CARGO_COLOUR)
        lines = [
            fm.LinePrimitive(
                thickness=0.015,
                points=[_p(p) for p in path],
                color=_colour(colours[i], 0.6),
            )
            for i, path in enumerate(paths)
            if len(path) >= 2
        ]
        entities.append(
            fm.SceneEntity(timestamp=stamp, frame_id=WORLD, id="reference", lines=lines)
        )
        if self._fence is not None:
            entities.append(
                fm.SceneEntity(
                    timestamp=stamp,
                    frame_id=WORLD,
                    id="geofence",
                    lines=[
                        fm.LinePrimitive(
                            type=fm.LinePrimitiveLineType.LineList,
                            thickness=0.01,
                            points=_box_edges(*self._fence),
                            color=_colour((0.9, 0.2, 0.2), 0.5),
                        )
                    ],
                )
            )
        return fm.SceneUpdate(entities=entities).encode()
