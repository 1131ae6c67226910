"""End-to-end: ``groundstation sim`` with real processes on loopback.

mosquitto (or the embedded broker), two ``onboard router`` processes,
``sim-bridge`` (real UDP MAVLink), ``swing-sensor`` on the emulator's IMU
pseudo-terminal, and the ground station flying in the ``groundstation sim``
process. Faults are injected from outside: SIGSTOP of the ground station,
SIGKILL of the swing sensor, SIGINT (Ctrl-C). The routers mirror each
vehicle's MAVLink to an observer here, which reads the modes from the
heartbeats.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from groundstation.flightlog.replay import RERUN_TOLERANCE_N

os.environ.setdefault("MAVLINK20", "1")

from support.field import ModeObserver  # noqa: E402

from groundstation.flightlog.reader import channel_rates, iter_messages, read_log  # noqa: E402
from groundstation.flightlog.schema import expected_rates  # noqa: E402
from groundstation.missions import load_mission  # noqa: E402
from sim_bridge.config import VioConfig  # noqa: E402
from twinlift.tables import dump_toml  # noqa: E402

VENV_BIN = Path(sys.executable).parent
OFFBOARD_MAIN = 6


def derived_mission(tmp: Path, base: str, name: str, **tables: dict[str, Any]) -> Path:
    """A copy of built-in mission ``base`` with some tables replaced/merged, as a TOML file."""
    raw = json.loads(json.dumps(load_mission(base).raw))
    raw.setdefault("mission", {})["name"] = name
    for table, values in tables.items():
        if isinstance(raw.get(table), dict):
            raw[table].update(values)
        else:
            raw[table] = values
    path = tmp / f"{name}.toml"
    path.write_text(dump_toml(raw))
    load_mission(path)  # fail here, not in the child, if the copy is wrong
    return path


def two_free_ports() -> tuple[int, int]:
    """Two consecutive free UDP ports on 127.0.0.1 (for --mirror-base-port)."""
    for _ in range(50):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            p = s.getsockname()[1]
        if p >= 65535:
            continue
        with (
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as a,
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as b,
        ):
            try:
                a.bind(("127.0.0.1", p))
                b.bind(("127.0.0.1", p + 1))
            except OSError:
                continue
        return p, p + 1
    raise RuntimeError("no two consecutive free UDP ports")


class GroundStation:
    """``groundstation ARGS`` as a child in its own session; stdout/stderr collected by threads."""

    def __init__(self, args: list[str], cwd: Path) -> None:
        self.args = [str(VENV_BIN / "groundstation"), *args]
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            self.args,
            cwd=cwd,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            stdin=subprocess.DEVNULL,
            text=True,
            env=env,
            start_new_session=True,
        )
        self.out: list[str] = []
        self.err: list[str] = []
        self._threads = [
            threading.Thread(target=self._pump, args=(self.proc.stdout, self.out), daemon=True),
            threading.Thread(target=self._pump, args=(self.proc.stderr, self.err), daemon=True),
        ]
        for t in self._threads:
            t.start()

    @staticmethod
    def _pump(stream, sink: list[str]) -> None:
        for line in stream:
            sink.append(line.rstrip("\n"))

    def wait_stderr(self, pattern: str, timeout: float) -> re.Match[str]:
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        while True:
            for line in list(self.err):
                m = rx.search(line)
                if m:
                    return m
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(
                    f"no {pattern!r} from {self.args} (rc {self.proc.poll()}):\n" + self.tail()
                )
            time.sleep(0.05)

    def finish(self, timeout: float) -> int:
        try:
            rc = self.proc.wait(timeout)
        except subprocess.TimeoutExpired as e:
            raise AssertionError(
                f"{self.args} did not finish in {timeout} s:\n{self.tail()}"
            ) from e
        for t in self._threads:
            t.join(5)
        return rc

    def json(self) -> Any:
        text = "\n".join(self.out)
        try:
            return json.loads(text)
        except ValueError as e:
            raise AssertionError(f"stdout is not JSON ({e}):\n{self.tail()}") from e

    def tail(self, n: int = 40) -> str:
        return "\n".join(["-- stdout:", *self.out[-n:], "-- stderr:", *self.err[-n:]])

    def kill(self) -> None:
        """End it whatever state it is in (teardown): SIGCONT, SIGINT, then SIGKILL."""
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.proc.pid, signal.SIGCONT)
                os.kill(self.proc.pid, signal.SIGINT)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(10)


# =============================================================================== fixtures

pytestmark = pytest.mark.timeout(240)

#: Transport time of the paper missions here (Table I's error window is 6-17 s; by 16 s every
#: flight that converges at all is within 3.5 cm offline, and the test set stays short).
PAPER_DURATION_S = 16.0


@pytest.fixture
def procs():
    started: list[GroundStation] = []
    yield started
    for p in started:
        p.kill()


def _sim(procs, tmp: Path, mission: Path, *extra: str) -> GroundStation:
    gs = GroundStation(
        ["sim", str(mission), "--json", "--no-view", "--log-dir", str(tmp / "logs"), *extra], tmp
    )
    procs.append(gs)
    return gs


@pytest.fixture(scope="module")
def paper_flights(tmp_path_factory):
    """Both paper missions, each flown with both controllers by one ``groundstation sim``."""
    tmp = tmp_path_factory.mktemp("paper")
    flights = {}
    started: list[GroundStation] = []
    try:
        for base in ("indoor", "outdoor"):
            path = derived_mission(
                tmp,
                base,
                f"{base}-e2e",
                mission={"duration_s": PAPER_DURATION_S},
                flight={"hover_s": 0.0, "land": False},
            )
            gs = _sim(started, tmp, path, "--controller", "both")
            rc = gs.finish(200)
            docs = gs.json()
            # The tests judge each flight; the exit code only says whether all completed.
            assert rc == (0 if all(d["outcome"] == "completed" for d in docs) else 1)
            flights[base] = {"mission": path, "docs": {d["controller"]: d for d in docs}, "gs": gs}
        yield flights
    finally:
        for p in started:
            p.kill()


def _transport(log) -> tuple[int, int]:
    t0 = t1 = None
    for t, ev in iter_messages(log, "/mission/event"):
        if ev.get("event") == "phase":
            if ev.get("phase") == "transport":
                t0 = t
            elif t0 is not None and t1 is None and ev.get("phase") not in ("transport", "hover"):
                t1 = t
    assert t0 is not None, "no transport phase in the log"
    return t0, t1 if t1 is not None else log.end_ns


# =============================================================================== missions


FLIGHTS = [("indoor", "adaptive"), ("indoor", "pid"), ("outdoor", "adaptive"), ("outdoor", "pid")]


@pytest.mark.parametrize(("base", "controller"), FLIGHTS)
def test_paper_missions_complete_with_decaying_swing(paper_flights, base, controller):
    doc = paper_flights[base]["docs"][controller]
    label = f"{base}/{controller}"
    assert doc["outcome"] == "completed", (label, doc["reason"], doc["loop"])
    assert doc["phases"] == ["preflight", "arm", "offboard", "transport", "hover", "hold"]
    assert doc["loop"]["stale"]["telemetry1"] < 10 and doc["loop"]["stale"]["telemetry2"] < 10
    # Decaying swing, from the emulator's truth: the last 3 s swing far less than the peak.
    log = read_log(doc["log"])
    t0, t1 = _transport(log)
    truth = [(t, m["swing_angle"]) for t, m in iter_messages(log, "/truth") if t0 <= t < t1]
    theta = np.abs(np.array([a for _, a in truth]))
    t = (np.array([t for t, _ in truth]) - t0) * 1e-9
    peak, late = theta.max(), theta[t > t[-1] - 3.0].max()
    assert math.degrees(peak) > 5.0, label  # the transport does excite the swing
    assert late < 0.5 * peak, (label, math.degrees(peak), math.degrees(late))


#: The emulated VIO's position noise (sim_bridge.config.VioConfig, per axis, 1 sigma): the
#: measured final error is the true one plus one sample of it.
VIO_NOISE_M = VioConfig.position_noise_m


@pytest.mark.parametrize(("base", "controller"), FLIGHTS)
def test_paper_missions_reach_targets_within_5cm(paper_flights, base, controller):
    doc = paper_flights[base]["docs"][controller]
    truth = doc["table_one"]["truth"]["final_error_m"]
    measured = doc["table_one"]["measured"]["final_error_m"]
    if (base, controller) == ("outdoor", "adaptive"):
        # As printed, (35) has no integral action: the outdoor world's steady 1 m/s wind
        # leaves it off target by about rotor drag * wind / kp (8-11 cm; the offline
        # simulator shows the same, tests/test_simulate.py). Assert that behaviour.
        assert all(0.05 < f < 0.20 for f in truth), (base, controller, truth)
    else:
        # Where the vehicles are: within 5 cm. (In the gusty outdoor world PID's error
        # wanders 2-4 cm at 16 s, so the measured figure alone, 4.2/5.2 cm in one CI run
        # with the truth at 4.1/4.1 cm, would judge the sensor's noise, not the flight.)
        assert max(truth) < 0.05, (base, controller, truth)
    # What the station measured agrees with the truth to the sensor's noise (5 sigma of
    # the 3-axis norm): the final error is judged on what the vehicles did.
    for m, t in zip(measured, truth, strict=True):
        assert abs(m - t) < 5 * math.sqrt(3) * VIO_NOISE_M, (base, controller, measured, truth)


def test_log_holds_every_channel_at_its_rate(paper_flights):
    doc = paper_flights["indoor"]["docs"]["adaptive"]
    log = read_log(doc["log"])
    assert log.complete, log.note
    info = log.info
    assert info["controller"] == "adaptive" and "[target]" in info["mission_toml"]
    assert "git_revision" in info and info["mission_name"] == "indoor-e2e"
    rates = channel_rates(log, expected_rates(100.0))
    for topic, expected in expected_rates(100.0).items():
        assert 0.85 * expected <= rates[topic] <= 1.15 * expected, (topic, rates[topic])
    phases = [m["phase"] for _, m in iter_messages(log, "/mission/event") if m["event"] == "phase"]
    assert phases[:4] == ["preflight", "arm", "offboard", "transport"], phases
    out = next(m for _, m in iter_messages(log, "/control/output"))
    for key in ("thrust_vectors", "error", "G_t", "Phi_hat", "omega_hat", "setpoints", "saturated"):
        assert key in out, key
    timing = next(m for _, m in iter_messages(log, "/control/timing"))
    assert set(timing["input_ages"]) >= {"telemetry1", "telemetry2", "swing"}
    truth = next(m for _, m in iter_messages(log, "/truth"))
    assert truth["truth"] is True and len(truth["xi1"]) == 3


def test_replay_gives_the_table_the_flight_printed(paper_flights, tmp_path):
    doc = paper_flights["outdoor"]["docs"]["pid"]
    out = subprocess.run(
        [str(VENV_BIN / "groundstation"), "replay", doc["log"], "--json"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stderr
    replayed = json.loads(out.stdout)
    for source in ("measured", "truth"):
        assert replayed[source] == doc["table_one"][source]


def test_offline_simulate_agrees_with_emulated_sim(paper_flights, tmp_path):
    """Offline ``simulate`` and emulated ``sim`` of the same mission: Table I within tolerances.

    The two are different experiments of the same plant model: the emulated
    flight adds VIO latency (20 ms) and noise, a real 100 Hz MAVLink/MQTT path
    with unsynchronised samples (0-10 ms old), an IMU pseudo-terminal and the
    calibration of the swing sensor, and it starts after a short offboard
    warm-up instead of exactly at rest. Those shift the swing's phase a little,
    so: peak |theta_s| within 3 deg, mean |theta_s| within 1.5 deg, mean errors
    within 3 cm per axis, both final errors under 5 cm. t_s is the end of a
    threshold crossing of a ~3 s oscillation and moves by a half period for a
    fraction of a degree, so it is only required to agree within 4 s.
    """
    flight = paper_flights["indoor"]
    out = subprocess.run(
        [
            str(VENV_BIN / "groundstation"),
            "simulate",
            str(flight["mission"]),
            "--controller",
            "both",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stderr
    offline = json.loads(out.stdout)
    for controller in ("adaptive", "pid"):
        sim = flight["docs"][controller]["table_one"]["truth"]
        off = offline[controller]
        label = (controller, sim, off)
        assert abs(sim["theta_max_deg"] - off["theta_max_deg"]) < 3.0, label
        assert abs(sim["theta_mean_deg"] - off["theta_mean_deg"]) < 1.5, label
        for k in ("e_xi1", "e_xi2"):
            assert np.max(np.abs(np.subtract(sim[k], off[k]))) < 0.03, label
        assert max(sim["final_error_m"]) < 0.05 and max(off["final_error_m"]) < 0.05, label
        if sim["t_s"] is not None and off["t_s"] is not None:
            assert abs(sim["t_s"] - off["t_s"]) < 4.0, label


def test_full_mission_from_the_ground_to_the_ground(procs, tmp_path):
    mission = derived_mission(
        tmp_path,
        "indoor",
        "ground-e2e",
        mission={"duration_s": 6.0},
        start={"on_ground": True},
        flight={"takeoff": "offboard", "hover_s": 0.5, "land": True},
    )
    gs = _sim(procs, tmp_path, mission)
    assert gs.finish(150) == 0, gs.tail()
    doc = gs.json()
    assert doc["outcome"] == "completed", doc["reason"]
    assert doc["phases"] == [
        "preflight",
        "arm",
        "offboard",
        "takeoff",
        "transport",
        "hover",
        "land",
        "disarm",
    ]
    log = read_log(doc["log"])
    for topic in ("/vehicle1/telemetry", "/vehicle2/telemetry"):
        tel = [m for m in log.topic(topic).messages if m["landed_state"] != "UNKNOWN"]
        assert tel[0]["landed_state"] == "ON_GROUND" and not tel[0]["armed"]
        assert max(m["position"][2] for m in tel) > 1.4  # it flew
        assert tel[-1]["landed_state"] == "ON_GROUND"
    # Disarmed at the end, as the heartbeats said (after the last position sample).
    armed = [
        m["message"]
        for _, m in iter_messages(log, "/mission/event")
        if " armed: " in m.get("message", "")
    ]
    assert armed[-2:] in (
        ["vehicle 1 armed: False", "vehicle 2 armed: False"],
        ["vehicle 2 armed: False", "vehicle 1 armed: False"],
    ), armed


def test_ground_start_with_the_autopilots_takeoff(procs, tmp_path):
    """takeoff = "autopilot": NAV_TAKEOFF, then offboard holds there and ramps to xi_0."""
    mission = derived_mission(
        tmp_path,
        "indoor",
        "aptakeoff-e2e",
        mission={"duration_s": 2.0},
        start={"on_ground": True},
        flight={"takeoff": "autopilot", "hover_s": 0.0, "land": False},
    )
    gs = _sim(procs, tmp_path, mission)
    assert gs.finish(150) == 0, gs.tail()
    doc = gs.json()
    assert doc["outcome"] == "completed", doc["reason"]
    assert doc["phases"] == [
        "preflight",
        "arm",
        "takeoff",
        "offboard",
        "transport",
        "hover",
        "hold",
    ]


# =============================================================================== faults


def _fault_mission(tmp: Path, name: str, **policy) -> Path:
    return derived_mission(
        tmp,
        "indoor",
        name,
        mission={"duration_s": 12.0},
        flight={"hover_s": 0.0, "land": True},
        policy=policy,
        # Fast heartbeats: the observer sees mode changes within 50 ms.
        emulator={"telemetry": {"heartbeat_hz": 20.0}},
    )


def test_stalled_ground_station_puts_both_vehicles_into_failsafe(procs, tmp_path):
    ports = two_free_ports()
    mission = _fault_mission(tmp_path, "stall-e2e")
    with ModeObserver(ports, ["127.0.0.1", "127.0.0.1"]) as obs:
        gs = _sim(procs, tmp_path, mission, "--mirror-base-port", str(ports[0]))
        t_off = obs.wait(lambda m, _s: m == OFFBOARD_MAIN, 90, "both vehicles in OFFBOARD", gs)
        while time.monotonic() < t_off + 1.0:  # the ground station is in its transport by now
            time.sleep(0.05)
        t_stop = time.monotonic()
        os.kill(gs.proc.pid, signal.SIGSTOP)
        try:
            t_safe = obs.wait(lambda m, _s: m != OFFBOARD_MAIN, 5, "failsafe after SIGSTOP")
        finally:
            os.kill(gs.proc.pid, signal.SIGCONT)
        print(f"failsafe {t_safe - t_stop:.3f} s after SIGSTOP; modes {obs.last()}")
        assert t_safe - t_stop < 1.0, t_safe - t_stop
        modes = {s: obs.main_mode(s) for s in (1, 2)}
        assert all(m == 4 for m in modes.values()), modes  # AUTO (hold or land), not offboard
        assert gs.finish(60) == 1, gs.tail()
    doc = gs.json()
    # Woken up, the ground station finds inputs that went stale long before the grace (the
    # policy holds at once) or the vehicles out of offboard: either way it leaves them holding.
    assert doc["outcome"] == "hover", doc
    assert (
        doc["reason"] in ("policy: stale telemetry", "policy: stale swing sensor")
        or "left OFFBOARD" in doc["reason"]
    ), doc
    assert doc["loop"]["missed_deadlines"] > 0
    # The stall is measured from the deadline it began at (not from the one skipped to).
    assert doc["loop"]["max_lateness_s"] > 0.25, doc["loop"]


def test_dead_swing_sensor_triggers_the_mission_policy(procs, tmp_path):
    ports = two_free_ports()
    mission = _fault_mission(tmp_path, "deadsensor-e2e", stale_swing="hover")
    with ModeObserver(ports, ["127.0.0.1", "127.0.0.1"]) as obs:
        gs = _sim(procs, tmp_path, mission, "--mirror-base-port", str(ports[0]))
        pid = int(gs.wait_stderr(r"swing-sensor (\d+);", 90).group(1))
        obs.wait(lambda m, _s: m == OFFBOARD_MAIN, 90, "both vehicles in OFFBOARD", gs)
        os.kill(pid, signal.SIGKILL)
        obs.wait(
            lambda m, _s: m == 4, 5, "both vehicles holding (AUTO.LOITER) after the sensor died"
        )
        assert gs.finish(60) == 1, gs.tail()
    doc = gs.json()
    assert doc["outcome"] == "hover" and doc["reason"] == "policy: stale swing sensor", doc
    log = read_log(doc["log"])
    events = [m for _, m in iter_messages(log, "/mission/event")]
    assert any(e["event"] == "fault" and "swing-sensor" in e.get("reason", "") for e in events)
    assert any(e["event"] == "policy" and "stale swing" in e.get("reason", "") for e in events)


def test_ctrl_c_mid_flight_lands_and_closes_the_log(procs, tmp_path):
    ports = two_free_ports()
    mission = _fault_mission(tmp_path, "ctrlc-e2e")
    with ModeObserver(ports, ["127.0.0.1", "127.0.0.1"]) as obs:
        gs = _sim(procs, tmp_path, mission, "--mirror-base-port", str(ports[0]))
        t_off = obs.wait(lambda m, _s: m == OFFBOARD_MAIN, 90, "both vehicles in OFFBOARD", gs)
        while time.monotonic() < t_off + 1.0:  # well into the transport
            time.sleep(0.05)
        os.kill(gs.proc.pid, signal.SIGINT)
        obs.wait(lambda m, _s: m == 4, 5, "both vehicles landing after Ctrl-C")
        assert gs.finish(60) == 1, gs.tail()
    doc = gs.json()
    assert doc["outcome"] == "aborted" and doc["reason"] == "operator stop (SIGINT)", doc
    log = read_log(doc["log"])
    assert log.complete, log.note
    events = [m for _, m in iter_messages(log, "/mission/event")]
    assert any(e["event"] == "abort" for e in events)
    assert any(e.get("message", "").startswith("LAND commanded") for e in events), events


@pytest.mark.parametrize("controller", ["adaptive", "pid"])
def test_logged_flight_replays_through_a_fresh_controller(paper_flights, controller):
    """Controllers are pure and deterministic: the log's inputs give the log's outputs again."""
    from groundstation.flightlog.replay import rerun_controller

    doc = paper_flights["indoor"]["docs"][controller]
    r = rerun_controller(doc["log"])
    assert r.controller == controller
    assert r.ticks > 0.9 * PAPER_DURATION_S * 100
    assert r.max_abs_difference_n == 0.0


# =============================================================================== anti-swing

#: Transport time of the anti-swing flight: it arrives within 5 s, then holds.
ANTISWING_DURATION_S = 10.0


@pytest.fixture(scope="module")
def antiswing_flight(tmp_path_factory):
    """``groundstation sim indoor --controller antiswing --reference smooth`` (its best)."""
    tmp = tmp_path_factory.mktemp("antiswing")
    path = derived_mission(
        tmp,
        "indoor",
        "indoor-antiswing-e2e",
        mission={"duration_s": ANTISWING_DURATION_S},
        flight={"hover_s": 0.0, "land": False},
        # A shared CI machine can starve the swing sensor's process for 0.2 s; the policy
        # still acts after half a second (a stall of the machine is not what this tests).
        policy={"stale_grace_s": 0.5},
    )
    started: list[GroundStation] = []
    try:
        gs = _sim(started, tmp, path, "--controller", "antiswing", "--reference", "smooth")
        rc = gs.finish(150)
        doc = gs.json()
        assert rc == (0 if doc["outcome"] == "completed" else 1), gs.tail()
        yield {"mission": path, "doc": doc, "gs": gs}
    finally:
        for p in started:
            p.kill()


def test_antiswing_on_the_emulated_stack_meets_the_swing_and_arrival_margins(antiswing_flight):
    """Issue 15's goal, emulated: measured max |theta_s| <= 3.5 deg, arrival <= 5 s, <= 1 cm."""
    doc = antiswing_flight["doc"]
    assert doc["outcome"] == "completed", (doc["reason"], doc["loop"])
    assert doc["controller"] == "antiswing" and doc["reference"] == "smooth"
    assert doc["phases"] == ["preflight", "arm", "offboard", "transport", "hover", "hold"]
    measured, truth = doc["table_one"]["measured"], doc["table_one"]["truth"]
    print("antiswing emulated:", measured, doc["metrics"])
    assert measured["theta_max_deg"] <= 3.5, measured
    # never above 5 deg: t_s is the first swing sample's time
    assert measured["t_s"] < 0.05 and doc["metrics"]["measured"]["time_above_5_deg_s"] == 0.0
    arrival = doc["metrics"]["measured"]["arrival_s"]
    assert arrival is not None and arrival <= 5.0, doc["metrics"]
    assert max(truth["final_error_m"]) <= 0.01, truth  # (a measured sample has 5 mm VIO noise)
    # The swing it flies is planned: never the paper's 19 deg, and decays once arrived.
    log = read_log(doc["log"])
    t0, t1 = _transport(log)
    out = [m for t, m in iter_messages(log, "/control/output") if t0 <= t < t1]
    assert {m["mode"] for m in out} == {"lqr"} and all(m["degraded"] == "" for m in out)
    peak_ref = max(abs(m["theta_ref"]) for m in out)
    assert math.degrees(peak_ref) == pytest.approx(3.0, abs=0.05)  # reference.max_swing_deg


def test_antiswing_flight_replays_through_a_fresh_controller(antiswing_flight):
    """The re-run plans the logged reference again: the logged thrust vectors, exactly."""
    from groundstation.flightlog.replay import logged_reference, rerun_controller

    doc = antiswing_flight["doc"]
    ref = logged_reference(read_log(doc["log"]))
    assert ref is not None and ref["kind"] == "smooth" and len(ref["start"]) == 6
    r = rerun_controller(doc["log"])
    assert r.controller == "antiswing" and r.ticks > 0.9 * ANTISWING_DURATION_S * 100
    # designed in the flight's planner process: LAPACK's last bit may differ
    assert r.max_abs_difference_n <= RERUN_TOLERANCE_N


def test_offline_simulate_agrees_with_the_emulated_antiswing_flight(antiswing_flight, tmp_path):
    """Offline and emulated anti-swing flights of the same mission and reference agree.

    The emulated one adds the VIO's 20 ms latency and noise, the MAVLink/MQTT path and
    the swing sensor; the swing the reference plans (3 deg) dominates both, so: peak
    |theta_s| within 1 deg, arrival within 0.5 s, final errors under 1 cm.
    """
    out = subprocess.run(
        [
            str(VENV_BIN / "groundstation"),
            "simulate",
            str(antiswing_flight["mission"]),
            "--controller",
            "antiswing",
            "--reference",
            "smooth",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stderr
    off = json.loads(out.stdout)
    doc = antiswing_flight["doc"]
    sim, metrics = doc["table_one"]["truth"], doc["metrics"]["truth"]
    label = (sim, metrics, off)
    assert abs(sim["theta_max_deg"] - off["theta_max_deg"]) < 1.0, label
    assert metrics["arrival_s"] is not None and off["arrival_s"] is not None, label
    assert abs(metrics["arrival_s"] - off["arrival_s"]) < 0.5, label
    assert max(sim["final_error_m"]) < 0.01 and max(off["final_error_m"]) < 0.01, label
