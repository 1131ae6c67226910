"""Foxglove: the well-known messages in the written log, the live server, a log served again."""

from __future__ import annotations

import asyncio
import json
import math
import struct
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader

from groundstation.flightlog import scene
from groundstation.flightlog.live import FoxgloveServer, load_flight, serve_log
from groundstation.flightlog.reader import read_log
from groundstation.flightlog.recorder import FlightRecorder

NS = 1_000_000_000
FENCE = [[-3.0, -3.0, 0.0], [3.0, 3.0, 4.0]]
TARGETS = ([1.0, 0.0, 2.0], [1.0, 1.5, 2.0])


def write_flight(path: Path, seconds: float = 3.0, live: FoxgloveServer | None = None) -> None:
    """A 100 Hz flight with every input the scene draws: telemetry, truth, u, events."""
    with FlightRecorder(path, mission="indoor", controller="adaptive", live=live) as rec:
        base = rec.now_ns()
        rec.event("phase", base, phase="takeoff")
        rec.event(
            "phase",
            base + NS // 2,
            phase="transport",
            target_xi1=TARGETS[0],
            target_xi2=TARGETS[1],
            reference={"kind": "step", "start": [0.0] * 6, "geofence": FENCE},
        )
        rec.event("warning", base + NS, message="links: MAVLink signing OFF")
        for k in range(int(seconds * 100)):
            t = base + k * 10_000_000
            s = k / 100
            p1 = [0.1 * s, 0.0, 2.0]
            p2 = [0.1 * s, 1.5, 2.0]
            yaw = 0.1 * s
            q = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
            for i, p in enumerate((p1, p2), 1):
                rec.record(
                    f"/vehicle{i}/telemetry",
                    t,
                    {"vehicle": i, "position": p, "velocity": [0.1, 0, 0], "attitude": q},
                )
            rec.record(
                "/control/input",
                t,
                {
                    "t": s,
                    "xi1": p1,
                    "xi2": p2,
                    "v1": [0, 0, 0],
                    "v2": [0, 0, 0],
                    "swing_angle": 0.0,
                    "swing_rate": 0.0,
                    "xi1_d": [0.2 * s, 0.0, 2.0],
                    "xi2_d": [0.2 * s, 1.5, 2.0],
                },
            )
            rec.record(
                "/control/output",
                t,
                {
                    "t": s,
                    "controller": "adaptive",
                    "thrust_vectors": [0.5, 0.0, 15.0, 0.0, -0.5, 15.0],
                    "setpoints": [],
                },
            )
            rec.record(
                "/truth",
                t,
                {
                    "xi1": p1,
                    "xi2": p2,
                    "attitude1": q,
                    "attitude2": q,
                    "cargo_position": [0.1 * s, 0.75, 1.2],
                    "swing_angle": 0.0,
                    "cable_tensions": [4.0 + s, 4.0],
                },
            )
        rec.event("abort", base + 3 * NS, reason="operator")


def message_class(name: str, data: bytes):
    """The protobuf class of a schema as the log holds it (a FileDescriptorSet)."""
    pool = descriptor_pool.DescriptorPool()
    for fd in descriptor_pb2.FileDescriptorSet.FromString(data).file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


@pytest.fixture(scope="module")
def flight_log(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("fox") / "flight.mcap"
    write_flight(path)
    return path


def test_every_well_known_message_in_the_log_fits_its_schema(flight_log):
    decoded: dict[str, list] = {}
    with open(flight_log, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        for s in summary.schemas.values():
            assert " " not in s.name
        classes = {}
        for sch, ch, msg in reader.iter_messages():
            if not sch.name.startswith("foxglove."):
                assert ch.message_encoding == "json"
                continue
            assert (sch.encoding, ch.message_encoding) == ("protobuf", "protobuf")
            cls = classes.setdefault(sch.id, message_class(sch.name, sch.data))
            m = cls.FromString(msg.data)
            assert m.IsInitialized()
            # Every byte is a field of the schema: re-encoding gives the bytes written.
            assert m.SerializeToString(deterministic=True) == msg.data, ch.topic
            decoded.setdefault(ch.topic, []).append(m)
    assert set(decoded) == {c.topic for c in scene.DERIVED}
    children = {m.child_frame_id for m in decoded[scene.TF_TOPIC]}
    assert children == {"vehicle1", "vehicle2", "cargo"}
    assert all(m.parent_frame_id == "world" for m in decoded[scene.TF_TOPIC])
    # 25 Hz of a 3 s flight, per frame.
    assert 60 <= sum(m.child_frame_id == "vehicle1" for m in decoded[scene.TF_TOPIC]) <= 80
    ids = {e.id for m in decoded[scene.SCENE_TOPIC] for e in m.entities}
    assert {"quadrotor1", "quadrotor2", "thrust1", "thrust2", "cable1", "cable2", "cargo"} <= ids
    assert {"target", "reference", "geofence"} <= ids
    last = {e.id: e for m in decoded[scene.SCENE_TOPIC] for e in m.entities}
    assert len(last["geofence"].lines[0].points) == 24
    # A step logged without its sampled path (as before it had one): start -> target.
    drawn = [[(q.x, q.y, q.z) for q in line.points] for line in last["reference"].lines]
    assert drawn == [[(0.0, 0.0, 0.0), tuple(t)] for t in TARGETS]
    # The cable whose tension grew is redder than the other.
    assert last["cable1"].lines[0].color.r > last["cable2"].lines[0].color.r
    assert last["thrust1"].arrows[0].shaft_length > 0.3
    assert all(len(m.poses) == 2 for m in decoded[scene.ESTIMATES_TOPIC])
    assert all(len(m.poses) == 3 for m in decoded[scene.TRUTH_POSES_TOPIC])
    logs = [(m.level, m.message) for m in decoded[scene.LOG_TOPIC]]
    assert (2, "phase takeoff") in logs  # Info
    assert (3, "warning: links: MAVLink signing OFF") in logs
    assert (4, "abort: operator") in logs  # Error


def test_the_twinlift_reader_skips_the_foxglove_channels(flight_log):
    log = read_log(flight_log)
    assert log.complete and log.decode_errors == 0 and log.note is None
    assert not any(t.startswith("/foxglove/") for t in log.topics)


def test_a_scene_input_that_cannot_be_drawn_is_ignored():
    b = scene.SceneBuilder()
    assert b.feed("/vehicle1/telemetry", 0, b"{not json") == []
    assert b.feed("/vehicle1/telemetry", NS, b'{"position": [1, "x", 2]}') == []
    assert b.feed("/swing/sample", 0, b"{}") == []


def _transport_scene(kind: str) -> tuple[dict[str, Any], dict[str, Any], Any]:
    """The transport's phase event of an indoor flight of ``kind`` as the sequencer logs it,
    and the entities of the first scene a builder (with the mission's model) makes of it."""
    import numpy as np

    from groundstation.flight.config import FlightConfig
    from groundstation.flight.transport import TransportPlan
    from groundstation.missions import load_mission
    from twinlift.tables import dump_toml

    mission = load_mission("indoor")
    plan = TransportPlan.for_flight(mission, FlightConfig.from_raw(mission.raw), kind)
    start = np.concatenate([mission.start.xi1, mission.start.xi2]) + 0.01  # measured, off it
    event = {
        "event": "phase",
        "phase": "transport",
        "target_xi1": list(mission.target.xi1),
        "target_xi2": list(mission.target.xi2),
        "reference": plan.describe(plan.plan(start), start),
    }
    estimate = scene.cargo_estimate_from_mission(dump_toml(mission.raw))
    builder = scene.SceneBuilder(cargo_estimate=estimate)
    out = builder.feed("/mission/event", NS, json.dumps(event).encode())
    (first,) = [data for topic, _t, data in out if topic == scene.SCENE_TOPIC]
    up = message_class("foxglove.SceneUpdate", scene.DERIVED[1].schema.data)
    entities = {e.id: e for e in up.FromString(first).entities}
    return event, entities, estimate


def _drawn(line) -> list[tuple[float, float, float]]:
    return [(p.x, p.y, p.z) for p in line.points]


def test_the_first_scene_of_a_step_transport_draws_start_to_target():
    event, entities, estimate = _transport_scene("step")
    start, ref = event["reference"]["start"], entities["reference"]
    t1, t2 = event["target_xi1"], event["target_xi2"]
    assert ref.frame_id == "world"
    vehicle1, vehicle2, cargo = (_drawn(line) for line in ref.lines)
    # Straight segments; the cargo's at rest under each end (the model's, swing angle 0).
    for drawn, begin, end in (
        (vehicle1, start[:3], t1),
        (vehicle2, start[3:], t2),
        (cargo, estimate((*start, 0.0)), estimate((*t1, *t2, 0.0))),
    ):
        assert len(drawn) == 2
        assert math.dist(drawn[0], begin) < 1e-3 and math.dist(drawn[1], end) < 1e-3


def test_the_first_scene_of_a_smooth_transport_draws_its_whole_planned_path():
    """From the transport's start, before anything is flown: the whole path, not a trail."""
    from groundstation.flight.transport import PATH_RATE_HZ

    event, entities, _estimate = _transport_scene("smooth")
    reference = event["reference"]
    vehicle1, vehicle2, cargo = (_drawn(line) for line in entities["reference"].lines)
    assert len(vehicle1) == len(vehicle2) == len(cargo) == len(reference["path"])
    assert math.dist(vehicle1[0], reference["start"][:3]) < 1e-4
    assert math.dist(vehicle2[0], reference["start"][3:]) < 1e-4
    assert math.dist(vehicle1[-1], event["target_xi1"]) < 1e-4
    assert math.dist(vehicle2[-1], event["target_xi2"]) < 1e-4
    # No gaps: consecutive points no further apart than a tenth of a second at full speed.
    max_step = reference["parameters"]["max_speed_mps"] / PATH_RATE_HZ + 1e-3
    for path in (vehicle1, vehicle2):
        assert max(math.dist(a, b) for a, b in zip(path, path[1:], strict=False)) <= max_step


# ------------------------------------------------------------------------------ the live server


async def _client(
    port: int,
    want: set[str],
    enough: Callable[[dict[str, list[bytes]]], bool],
    started: threading.Event | None = None,
    frame_timeout_s: float = 20.0,
):
    """Connect with subprotocol foxglove.sdk.v1, subscribe to ``want``, collect messages
    (topic -> payloads) until ``enough`` of them."""
    import websockets

    channels: dict[int, dict] = {}
    got: dict[str, list[bytes]] = {}
    url = f"ws://127.0.0.1:{port}"
    # (The SDK server does not answer the close handshake: do not wait the default 10 s.)
    async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"], close_timeout=0.2) as ws:
        assert ws.subprotocol == "foxglove.sdk.v1"
        first = json.loads(await ws.recv())
        assert first["op"] == "serverInfo"
        subscribed: dict[int, str] = {}
        while not enough(got):
            try:
                frame = await asyncio.wait_for(ws.recv(), frame_timeout_s)
            except websockets.ConnectionClosed:
                # The server went away (the flight ended) first: say what had come.
                counts = {topic: len(v) for topic, v in got.items()}
                raise AssertionError(
                    f"the server closed before enough had come: {counts} of {sorted(want)}"
                ) from None
            if isinstance(frame, str):
                doc = json.loads(frame)
                if doc["op"] == "advertise":
                    for c in doc["channels"]:
                        channels[c["id"]] = c
                        if c["topic"] in want:
                            sid = len(subscribed) + 1
                            subscribed[sid] = c["topic"]
                            sub = {"id": sid, "channelId": c["id"]}
                            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [sub]}))
                    if started is not None and set(subscribed.values()) == want:
                        started.set()
                continue
            assert frame[0] == 1  # message data: opcode, subscription, log time, payload
            sid, _log_time = struct.unpack_from("<IQ", frame, 1)
            got.setdefault(subscribed[sid], []).append(frame[13:])
    return channels, got


def _at_least(n: int) -> Callable[[dict[str, list[bytes]]], bool]:
    return lambda got: sum(len(v) for v in got.values()) >= n


def test_live_server_advertises_every_channel_and_streams_messages(tmp_path):
    with FoxgloveServer(port=0) as server:
        want = {"/control/output", scene.TF_TOPIC, scene.SCENE_TOPIC}
        started = threading.Event()
        result: list = []

        def client() -> None:
            result.append(asyncio.run(_client(server.port, want, _at_least(60), started)))

        th = threading.Thread(target=client)
        th.start()
        # The channels are advertised when the log opens; the client subscribes, then the
        # flight starts (a recorder's open() advertises before anything is published).
        rec = FlightRecorder(tmp_path / "live.mcap", live=server)
        with rec:
            assert started.wait(20), "the client never saw the channels advertised"
            for k in range(300):
                t = rec.now_ns() + k * 10_000_000
                rec.record(
                    "/vehicle1/telemetry",
                    t,
                    {"vehicle": 1, "position": [k, 0, 1], "velocity": [0, 0, 0]},
                )
                rec.record(
                    "/vehicle2/telemetry",
                    t,
                    {"vehicle": 2, "position": [k, 1, 1], "velocity": [0, 0, 0]},
                )
                rec.record(
                    "/control/output",
                    t,
                    {
                        "t": k / 100,
                        "controller": "pid",
                        "thrust_vectors": [0, 0, 15, 0, 0, 15],
                        "setpoints": [],
                    },
                )
            rec.flush()
            th.join(30)
        assert not th.is_alive()
    channels, got = result[0]
    topics = {c["topic"]: c for c in channels.values()}
    assert {"/control/output", "/truth", "/mission/event", scene.SCENE_TOPIC} <= set(topics)
    assert topics["/control/output"]["schemaEncoding"] == "jsonschema"
    assert topics[scene.TF_TOPIC]["schemaName"] == "foxglove.FrameTransform"
    assert json.loads(got["/control/output"][0])["controller"] == "pid"
    tf_cls = message_class("foxglove.FrameTransform", scene.DERIVED[0].schema.data)
    assert tf_cls.FromString(got[scene.TF_TOPIC][0]).parent_frame_id == "world"


def test_a_recorded_flight_is_served_again(flight_log):
    flight = load_flight(flight_log)
    assert not flight.derived  # the log has its Foxglove channels
    assert scene.SCENE_TOPIC in flight.channels and "/control/output" in flight.channels
    with FoxgloveServer(port=0) as server:
        sleeps: list[float] = []
        now = [0.0]

        def sleep(s: float) -> None:  # a fake clock: sleeping advances it
            sleeps.append(s)
            now[0] += s

        sent = serve_log(flight, server, speed=1000.0, loops=2, sleep=sleep, clock=lambda: now[0])
        assert sent == 2 * len(flight.messages) and server.published == sent
        # 3 s of flight at 1000 x, twice: 3 ms of paced waits each time
        span_s = (flight.messages[-1][0] - flight.messages[0][0]) * 1e-9
        assert sum(sleeps) == pytest.approx(2 * span_s / 1000.0)


def test_an_old_log_gets_its_scene_derived_when_served(tmp_path):
    # A log with TwinLift channels only, as written before the Foxglove channels.
    from mcap.writer import Writer

    path = tmp_path / "old.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("twinlift.VehicleTelemetry", "jsonschema", b"{}")
        cids = [w.register_channel(f"/vehicle{i}/telemetry", "json", sid) for i in (1, 2)]
        for k in range(50):
            for i, cid in enumerate(cids):
                msg = {"vehicle": i + 1, "position": [k * 0.1, i, 1.0], "velocity": [0, 0, 0]}
                t = k * 10_000_000 + i
                w.add_message(cid, t, json.dumps(msg).encode(), t)
        w.finish()
    flight = load_flight(path)
    assert flight.derived
    topics = {topic for _, topic, _ in flight.messages}
    assert {scene.TF_TOPIC, scene.SCENE_TOPIC, scene.ESTIMATES_TOPIC} <= topics


def test_replay_cli_serves_a_log_until_stopped(flight_log):
    import re
    import signal
    import subprocess
    import sys

    exe = Path(sys.executable).parent / "groundstation"
    proc = subprocess.Popen(
        [str(exe), "replay", str(flight_log), "--foxglove=0"],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()
        m = re.search(r"at ws://127\.0\.0\.1:(\d+); Ctrl-C stops", line)
        assert m, line
        started = threading.Event()
        # 3 s of flight: 300 control outputs a loop; more than one loop's worth proves it repeats.
        _channels, got = asyncio.run(
            _client(int(m.group(1)), {"/control/output"}, _at_least(400), started)
        )
        assert len(got["/control/output"]) >= 400
        proc.send_signal(signal.SIGINT)
        assert proc.wait(20) == 0
    finally:
        proc.kill()
        proc.wait()


def test_fly_and_sim_take_foxglove_with_or_without_a_port():
    from groundstation.cli import build_parser

    for cmd in ("fly", "sim"):
        argv = [cmd, "indoor"]
        assert build_parser(argv).parse_args(argv).foxglove is None
        argv = [cmd, "indoor", "--foxglove"]
        assert build_parser(argv).parse_args(argv).foxglove == 8765
        argv = [cmd, "indoor", "--foxglove=9000"]
        assert build_parser(argv).parse_args(argv).foxglove == 9000


def test_the_shipped_layout_is_the_generated_one_and_shows_what_the_log_holds():
    from groundstation.flightlog import schema as logschema
    from groundstation.flightlog.layout import layout_json

    shipped = Path(__file__).resolve().parents[1] / "docs" / "foxglove" / "twinlift-layout.json"
    assert shipped.read_text() == layout_json()
    doc = json.loads(shipped.read_text())
    panels = []

    def walk(node):
        if node.get("type") == "panel":
            panels.append(node)
        for item in node.get("items", []):
            walk(item["content"])

    walk(doc["content"])
    kinds = [p["panelType"] for p in panels]
    assert sorted(kinds) == sorted(["ThreeDee", "Plot", "Plot", "Log"])
    known = set(logschema.TOPICS) | {c.topic for c in scene.DERIVED}
    for p in panels:
        for series in p["config"].get("paths", []):
            assert series["value"].split(".")[0] in known, series
    three_d = next(p for p in panels if p["panelType"] == "ThreeDee")
    assert three_d["config"]["topics"][scene.SCENE_TOPIC]["visible"] is True
    log = next(p for p in panels if p["panelType"] == "Log")
    assert log["config"]["topicToRender"] == scene.LOG_TOPIC


def test_without_truth_the_cargo_comes_from_the_model(tmp_path):
    """A real flight has no truth: the cargo frame, its pose and the cables come from the
    mission's model, both vehicles' positions and the measured swing angle."""
    import numpy as np

    from groundstation.core.model import DualLiftModel
    from groundstation.missions import load_mission

    mission = load_mission("indoor")
    xi1, xi2 = (np.asarray(mission.start.xi1, float), np.asarray(mission.start.xi2, float))
    theta = 0.1
    with FlightRecorder.for_mission(mission, "pid", log_dir=tmp_path) as rec:
        base = rec.now_ns()
        path = rec.path
        for k in range(50):
            t = base + k * 10_000_000
            for i, p in enumerate((xi1, xi2), 1):
                rec.record(
                    f"/vehicle{i}/telemetry",
                    t,
                    {"vehicle": i, "position": p, "velocity": [0, 0, 0]},
                )
            rec.record(
                "/control/input",
                t,
                {
                    "t": 0.0,
                    "xi1": xi1,
                    "xi2": xi2,
                    "v1": [0, 0, 0],
                    "v2": [0, 0, 0],
                    "swing_angle": theta,
                    "swing_rate": 0.0,
                },
            )
    expected = DualLiftModel(mission.system).cargo_position([*xi1, *xi2, theta])
    tf = message_class("foxglove.FrameTransform", scene.DERIVED[0].schema.data)
    up = message_class("foxglove.SceneUpdate", scene.DERIVED[1].schema.data)
    cargo, ids = [], set()
    with open(path, "rb") as f:
        for _s, ch, msg in make_reader(f).iter_messages():
            if ch.topic == scene.TF_TOPIC:
                m = tf.FromString(msg.data)
                if m.child_frame_id == "cargo":
                    cargo.append([m.translation.x, m.translation.y, m.translation.z])
            elif ch.topic == scene.SCENE_TOPIC:
                ids |= {e.id for e in up.FromString(msg.data).entities}
    assert cargo and np.allclose(cargo[-1], expected)
    assert {"cable1", "cable2", "cargo"} <= ids


def test_sim_and_fly_hand_their_flights_to_the_live_server(monkeypatch, capsys):
    """``--foxglove=0``: one server for the command, set as every runner's live tap."""
    import sim_bridge.stack as stack
    from groundstation.cli import main
    from groundstation.flight import fly_cli
    from groundstation.flight.phases import Outcome
    from groundstation.flight.runner import FlightResult

    seen: list = []

    class FakeRunner:
        def __init__(self, *a, **kw):
            self.live = None

    async def fake_fly_emulated(mission, controller, *, on_runner=None, **kw):
        runner = FakeRunner()
        on_runner(runner, None)
        seen.append(runner.live)
        return FlightResult(Outcome.PREFLIGHT_FAILED, "fake", None, controller)

    monkeypatch.setattr(stack, "fly_emulated", fake_fly_emulated)
    assert main(["sim", "indoor", "--controller", "pid,adaptive", "--foxglove=0", "--json"]) == 1
    assert len(seen) == 2 and seen[0] is seen[1] and isinstance(seen[0], FoxgloveServer)
    assert "groundstation sim: Foxglove live at ws://127.0.0.1:" in capsys.readouterr().err

    async def fake_fly(mission, controller, *, live=None, **kw):
        seen.append(live)
        return FlightResult(Outcome.PREFLIGHT_FAILED, "fake", None, controller)

    monkeypatch.setattr(fly_cli, "fly", fake_fly)
    assert main(["fly", "indoor", "--foxglove=0", "--insecure", "--json"]) == 1
    assert isinstance(seen[-1], FoxgloveServer) and seen[-1] is not seen[0]
    assert "groundstation fly: Foxglove live at ws://127.0.0.1:" in capsys.readouterr().err
    assert main(["fly", "indoor", "--insecure", "--json"]) == 1
    assert seen[-1] is None  # no --foxglove: no server


# ----------------------------------------------------------------- groundstation sim --foxglove


@pytest.mark.timeout(240)
def test_sim_streams_its_flight_live_to_a_foxglove_client(tmp_path):
    """``groundstation sim MISSION --foxglove=PORT`` as a user runs it: a client on PORT is
    advertised the flight's channels, receives its messages live (the very ones the log
    holds) and the transport's whole planned path, and the flight ends normally with its log
    written."""
    from groundstation.flightlog import schema as logschema
    from groundstation.missions import load_mission
    from twinlift.procs import ChildProcess, console_command, free_tcp_port
    from twinlift.tables import dump_toml

    raw = json.loads(json.dumps(load_mission("indoor").raw))
    # A short transport. The planned path is in the scene's slow part (1 Hz), and a client
    # that lags on a loaded machine loses messages (the SDK drops a slow client's oldest):
    # 4 s gives it four or more chances, where 2 s once gave it none it received (ci9).
    raw["mission"].update(name="fox-e2e", duration_s=4.0)
    raw["flight"] = {"hover_s": 0.0, "land": False}
    # Not the subject: a swing sample late under the machine's load flies on.
    raw["policy"] = {"stale_swing": "continue", "stale_grace_s": 0.5}
    mission = tmp_path / "fox-e2e.toml"
    mission.write_text(dump_toml(raw))
    logs = tmp_path / "logs"
    port = free_tcp_port()
    argv = [*console_command("groundstation"), "sim", str(mission), "--no-view"]
    argv += ["--log-dir", str(logs), f"--foxglove={port}"]
    want = {scene.TF_TOPIC, scene.SCENE_TOPIC, logschema.SWING_TOPIC}
    up_cls = message_class("foxglove.SceneUpdate", scene.DERIVED[1].schema.data)
    # The scene's reference entities, as they come (the planned path from the transport's start).
    references: list[Any] = []

    def enough(got: dict[str, list[bytes]]) -> bool:
        for data in got.get(scene.SCENE_TOPIC, [])[len(references) :]:
            entities = up_cls.FromString(data).entities
            references.append(next((e for e in entities if e.id == "reference"), None))
        planned = any(r is not None and len(r.lines) == 3 for r in references)
        return planned and all(len(got.get(topic, [])) >= 5 for topic in want)

    with ChildProcess("groundstation sim", argv, cwd=tmp_path) as gs:
        gs.wait_line(f"Foxglove live at ws://127.0.0.1:{port}", 60)
        # The channels appear when the flight's log opens, after the stack is up.
        channels, got = asyncio.run(_client(port, want, enough, frame_timeout_s=120))
        rc = gs.wait(150)
        assert rc == 0, gs.tail(40)

    by_topic = {c["topic"]: c for c in channels.values()}
    assert {c.topic for c in scene.DERIVED} <= set(by_topic)
    assert {logschema.CONTROL_OUTPUT_TOPIC, logschema.TRUTH_TOPIC, logschema.SWING_TOPIC} <= set(
        by_topic
    )
    assert by_topic[scene.TF_TOPIC]["schemaName"] == "foxglove.FrameTransform"
    assert by_topic[scene.SCENE_TOPIC]["schemaName"] == "foxglove.SceneUpdate"
    assert by_topic[logschema.SWING_TOPIC]["schemaName"] == "twinlift.SwingSample"
    tf_cls = message_class("foxglove.FrameTransform", scene.DERIVED[0].schema.data)
    tfs = [tf_cls.FromString(d) for d in got[scene.TF_TOPIC]]
    assert {m.parent_frame_id for m in tfs} == {"world"}
    assert {m.child_frame_id for m in tfs} <= {"vehicle1", "vehicle2", "cargo"}
    ids = {e.id for d in got[scene.SCENE_TOPIC] for e in up_cls.FromString(d).entities}
    assert {"quadrotor1", "quadrotor2"} <= ids
    for d in got[logschema.SWING_TOPIC]:
        assert math.isfinite(json.loads(d)["swing_angle"])
    # The step's whole path, live: both vehicles (and the cargo) from where they were to the target.
    path = next(r for r in references if r is not None and len(r.lines) == 3)
    for line, target in zip(path.lines, (raw["target"]["xi1"], raw["target"]["xi2"]), strict=False):
        assert len(line.points) == 2
        assert math.dist(_drawn(line)[-1], target) < 1e-3

    (log_path,) = logs.glob("*.mcap")
    log = read_log(log_path)
    assert log.complete, log.note
    assert log.info["mission_name"] == "fox-e2e"
    # What the client got live is what the log holds, byte for byte.
    logged: dict[str, set[bytes]] = {topic: set() for topic in want}
    with open(log_path, "rb") as f:
        for _s, ch, msg in make_reader(f).iter_messages(topics=sorted(want)):
            logged[ch.topic].add(msg.data)
    for topic in want:
        assert set(got[topic]) <= logged[topic], topic
