"""The ground station's own checks, pure: [links] trust settings, plausibility, link health, watch.

No processes, no clocks: every time is an argument.
"""

from __future__ import annotations

import os
from collections import deque
from pathlib import Path

import numpy as np
import pytest

from groundstation.flight.config import (
    FlightConfig,
    FlightConfigError,
    LinksConfig,
    PolicyAction,
    PolicyConfig,
)
from groundstation.flight.fly_cli import with_insecure
from groundstation.flight.link_health import LinkHealth, LossWindow
from groundstation.flight.plausibility import Implausible, TelemetryPlausibility
from groundstation.flight.vehicle_link import LandedState, VehicleStatus
from groundstation.flight.vehicle_messages import TextAssembler
from groundstation.flight.vehicle_watch import VehicleWatch
from onboard.keys import generate_key_file
from twinlift.px4 import FlightMode
from twinlift.tables import dump_toml

# ------------------------------------------------------------------------------ [links]


def _mission_file(tmp_path: Path, links: dict) -> str:
    path = tmp_path / "m.toml"
    path.write_text(dump_toml({"links": links}))
    return str(path)


def test_key_files_are_paths_relative_to_the_mission_file(tmp_path):
    generate_key_file(tmp_path / "q1.key")
    generate_key_file(tmp_path / "q2.key")
    source = _mission_file(tmp_path, {})
    c = FlightConfig.from_raw({"links": {"keys": ["q1.key", "q2.key"]}}, source)
    assert c.links.keys == (str(tmp_path / "q1.key"), str(tmp_path / "q2.key"))
    assert c.links.signing and c.links.signing_problem() is None


def test_signing_is_on_by_default_and_insecure_must_be_said():
    c = FlightConfig.from_raw({})
    problem = c.links.signing_problem()
    assert problem is not None and problem.key == "links.keys"
    assert "--insecure" in str(problem) and "onboard keygen" in str(problem)
    assert with_insecure(c, True).links.insecure
    with pytest.raises(FlightConfigError, match="links.keys"):
        with_insecure(c, False)
    # No ground routers: MAVSDK connects to the vehicles itself; nothing to sign here.
    assert (
        FlightConfig.from_raw({"links": {"ground_routers": False}}).links.signing_problem() is None
    )


@pytest.mark.parametrize(
    ("links", "key", "words"),
    [
        ({"keys": ["a" * 64, "b.key"]}, "links.keys[0]", "looks like key material"),
        ({"keys": ["a.key"]}, "links.keys", "list of 2"),
        ({"keys": ["a.key", "b.key"], "insecure": True}, "links.insecure", "not both"),
        ({"vehicles": ["udpout://1.2.3.4:5", "udpin://0.0.0.0:6"]}, "links.vehicles[0]", "udpin"),
        ({"mqtt": "tcp://h:1"}, "links.mqtt", "mqtts://"),
        ({"mqtt_ca_file": "ca.crt"}, "links.mqtt_ca_file", "not mqtts://"),
        (
            {"mqtt": "mqtts://127.0.0.1:8883", "mqtt_ca_file": "missing.crt"},
            "links.mqtt_ca_file",
            "",
        ),
        ({"mqtt_password_file": "missing.pw"}, "links.mqtt_password_file", "cannot read"),
        ({"router_status_interval_s": 0}, "links.router_status_interval_s", ""),
    ],
)
def test_bad_trust_settings_name_their_key(tmp_path, links, key, words):
    with pytest.raises(FlightConfigError) as e:
        FlightConfig.from_raw({"links": links}, _mission_file(tmp_path, links))
    assert e.value.key == key, e.value
    assert words in str(e.value)


def test_a_key_file_others_can_read_is_refused_at_start(tmp_path):
    for name in ("q1.key", "q2.key"):
        generate_key_file(tmp_path / name)
    os.chmod(tmp_path / "q2.key", 0o644)
    source = _mission_file(tmp_path, {})
    c = FlightConfig.from_raw({"links": {"keys": ["q1.key", "q2.key"]}}, source)
    problem = c.links.signing_problem()
    assert problem is not None and problem.key == "links.keys[1]" and "chmod 600" in str(problem)


def test_mqtt_credentials_come_from_files_never_from_the_mission(tmp_path, monkeypatch):
    pw = tmp_path / "gs.password"
    pw.write_text("s3cret\n")
    pw.chmod(0o600)
    monkeypatch.delenv("TWINLIFT_MQTT_PASSWORD", raising=False)
    links = {"mqtt_username": "twinlift-groundstation", "mqtt_password_file": "gs.password"}
    c = FlightConfig.from_raw({"links": links}, _mission_file(tmp_path, links))
    address = c.links.broker_address()
    assert address.username == "twinlift-groundstation" and address.password == "s3cret"
    assert "s3cret" not in repr(c.links) and "s3cret" not in repr(address)
    # The password from the environment, when no file is named.
    monkeypatch.setenv("TWINLIFT_MQTT_PASSWORD", "from-env")
    assert LinksConfig().broker_address().password == "from-env"
    with pytest.raises(FlightConfigError, match="unknown key"):
        FlightConfig.from_raw({"links": {"mqtt_password": "inline"}})


def test_policy_resume_is_for_stale_telemetry_only_and_faults_cannot_be_ignored():
    p = FlightConfig.from_raw({"policy": {"stale_telemetry": "resume"}}).policy
    assert p.stale_telemetry is PolicyAction.RESUME and p.resume_timeout_s == 10.0
    with pytest.raises(FlightConfigError, match="policy.stale_swing"):
        FlightConfig.from_raw({"policy": {"stale_swing": "resume"}})
    with pytest.raises(FlightConfigError, match="policy.vehicle_fault.*cannot be ignored"):
        FlightConfig.from_raw({"policy": {"vehicle_fault": "continue"}})
    assert FlightConfig.from_raw({}).policy.vehicle_fault is PolicyAction.ABORT


# ------------------------------------------------------------------------------ plausibility


def test_plausible_flight_passes_and_jumps_do_not():
    check = TelemetryPlausibility(10.0, 40.0, period_s=0.01)
    t, p, v = 0.0, np.zeros(3), np.array([1.0, 0.0, 0.0])
    for _ in range(200):  # 1 m/s with a little noise: fine
        t += 0.01
        p = p + v * 0.01 + np.random.default_rng(1).normal(0, 0.003, 3)
        assert check.check(t, p, v) is None
    # Samples that queued up arrive together: each was still taken a period apart.
    assert check.check(t + 0.0001, p + v * 0.01, v) is None
    jumped = check.check(t + 0.01, p + [2.0, 0.0, 0.0], v)
    assert jumped is not None and "position jumped 1.99 m" in jumped
    # The forged sample did not become the reference: the genuine stream goes on fine.
    assert check.check(t + 0.02, p + v * 0.02, v) is None
    assert "velocity jumped" in check.check(t + 0.03, p, v + [5.0, 0, 0])
    assert "speed 12.0" in check.check(t + 0.04, p, np.array([12.0, 0, 0]))
    assert "non-finite" in check.check(t + 0.05, [np.nan, 0, 0], v)
    assert check.implausible == 4


def test_after_a_gap_the_vehicle_may_have_moved_further():
    check = TelemetryPlausibility(10.0, 40.0)
    assert check.check(0.0, [0, 0, 1], [2, 0, 0]) is None
    # 2 s without telemetry (a blackout): 4 m further at 2 m/s is possible.
    assert check.check(2.0, [4, 0, 1], [2, 0, 0]) is None


# ------------------------------------------------------------------------------ link health


def _status(frames, lost, rejected=None, foreign=0, last=None, rtt=1.5, enabled=True):
    return {
        "from_network": {"frames": frames, "lost": lost, "foreign": foreign},
        "link": {"rtt_ms_last": rtt, "rtt_ms_max": rtt},
        "signing": {
            "enabled": enabled,
            "insecure": not enabled,
            "rejected_by_reason": rejected
            or {"unsigned": 0, "bad_signature": 0, "replayed": 0, "duplicate": 0, "late": 0},
            "last_rejected": last,
        },
    }


def test_loss_window_over_the_last_seconds_and_a_restarted_counter():
    w = LossWindow(5.0)
    assert w.loss() is None
    for k in range(11):
        w.add(float(k), 100 * k, 5 * k)  # 5 lost per 105
    assert w.loss() == pytest.approx(5 / 105)
    w.add(11.0, 3, 0)  # the far end restarted: counters back to 0
    assert w.loss() is None


def test_link_health_loss_rtt_rejections_and_forgeries():
    h = LinkHealth(0, 1)
    notes = h.router_status(0.0, _status(0, 0))
    assert any("hop signed" in n.message for n in notes)
    h.router_status(1.0, _status(900, 100))
    assert h.down.loss() == pytest.approx(0.1)
    rejected = {"unsigned": 12, "bad_signature": 3, "replayed": 0, "duplicate": 4, "late": 0}
    last = {"t": 1.0, "source": "1/1", "msgid": 32, "reason": "unsigned"}
    notes = h.router_status(2.0, _status(1900, 110, rejected, foreign=2, last=last))
    text = " ".join(n.message for n in notes)
    assert "12 unsigned" in text and "3 bad_signature" in text and "4 duplicate" in text
    assert "claiming vehicle 1's system id 1" in text  # forged telemetry
    assert "another system id" in text and h.foreign == 2
    snap = h.snapshot(2.0)
    assert snap["rejected"]["unsigned"] == 12 and snap["rtt_ms"] == 1.5
    assert h.degraded(0.5, 500.0) is None
    assert "downlink loses" in h.degraded(0.05, 500.0)
    # The same counters again: nothing new to say.
    assert h.router_status(3.0, _status(2900, 110, rejected, foreign=2, last=last)) == []


def test_uplink_from_the_vehicle_routers_named_values():
    h = LinkHealth(1, 2)
    for t, down, lost in ((0.0, 0, 0), (1.0, 800, 200), (2.0, 1600, 400)):
        h.named_value(t, 191, "obr_down", down)
        h.named_value(t, 191, "obr_nlost", lost)
    assert h.up.loss() == pytest.approx(0.2)
    assert h.named_value(2.0, 1, "obr_down", 5) == []  # not the router's: ignored
    notes = h.named_value(2.0, 191, "obr_sign", 0)
    assert "does NOT sign" in notes[0].message
    notes = h.named_value(2.0, 191, "obr_rej", 7) + h.named_value(2.0, 191, "obr_trips", 1)
    assert "rejected 7" in notes[0].message and notes[1].kind == "fault"
    # After a ground-router restart the jump in its sequence numbers is not loss.
    h.ground_router_restarted(3.0)
    h.named_value(3.5, 191, "obr_down", 1700)
    h.named_value(3.5, 191, "obr_nlost", 900)
    h.named_value(6.0, 191, "obr_down", 2700)
    h.named_value(6.0, 191, "obr_nlost", 900)
    assert h.up.loss() == 0.0


def test_a_new_peer_of_the_ground_router_is_reported():
    h = LinkHealth(0, 1)
    status = _status(10, 0)
    status["network_links"] = [{"endpoint": "udpin:0.0.0.0:14540", "peer": "10.0.0.2:4000"}]
    assert any("speaks from 10.0.0.2:4000" in n.message for n in h.router_status(0.0, status))
    status["network_links"][0]["peer"] = "10.0.0.9:5000"
    notes = h.router_status(1.0, status)
    assert notes[0].kind == "warning" and "were from 10.0.0.2:4000" in notes[0].message
    assert h.snapshot(1.0)["peer_changes"] == 1


def test_a_ground_router_talking_to_itself_is_a_warning():
    h = LinkHealth(0, 1)
    status = _status(10, 0)
    h.router_status(0.0, status)
    status["own_datagrams"] = 3
    notes = h.router_status(1.0, status)
    assert [n.kind for n in notes] == ["warning"]
    assert "3 datagrams from its own sockets" in notes[0].message
    assert h.router_status(2.0, status) == []  # said once, not at every status


def test_gaps_start_and_end():
    h = LinkHealth(0, 1, gap_s=0.5)
    assert h.telemetry(10.0, 9.99) == []
    start = h.telemetry(10.6, 10.0)
    assert start[0].kind == "fault" and "no telemetry" in start[0].message
    assert h.telemetry(11.0, 10.0) == []
    end = h.telemetry(12.05, 12.0)
    assert "back after 2.00 s" in end[0].message and h.gaps == 1 and h.longest_gap_s == 2.0


# ------------------------------------------------------------------------------ the watch


class Watched:
    def __init__(self, index: int) -> None:
        self.index = index
        self.status = VehicleStatus(
            connected=True, armed=True, flight_mode=FlightMode.OFFBOARD,
            landed_state=LandedState.IN_AIR,
        )  # fmt: skip
        self.implausible: deque[Implausible] = deque()


def _watch(**policy) -> tuple[VehicleWatch, list[Watched]]:
    w = VehicleWatch(PolicyConfig(**policy))
    w.expect.armed = w.expect.airborne = w.expect.offboard = True
    return w, [Watched(0), Watched(1)]


def test_uncommanded_disarm_landing_and_implausible_telemetry_are_vehicle_faults():
    w, (v1, v2) = _watch()
    assert w.check([v1, v2], 0.0) is None
    v2.status.armed = False
    verdict = w.check([v1, v2], 0.0)
    assert verdict.kind is PolicyAction.ABORT and verdict.action == "land"
    assert "vehicle 2 disarmed without being told to" in verdict.reason
    v2.status.armed = True
    v1.status.landed_state = LandedState.ON_GROUND
    assert "vehicle 1 landed without being told to" in w.check([v1, v2], 0.0).reason
    v1.status.landed_state = LandedState.IN_AIR
    v1.implausible.append(Implausible(1.0, "position jumped 3.00 m in 10 ms"))
    assert "telemetry implausible: position jumped" in w.check([v1, v2], 1.0).reason
    assert w.check([v1, v2], 1.1) is None  # reported once
    # Told to land: nothing is expected any more.
    w.expect.released()
    v1.status.armed = False
    assert w.check([v1, v2], 2.0) is None


def test_vehicle_fault_policy_hover_holds_both():
    w, (v1, v2) = _watch(vehicle_fault="hover")
    v1.status.armed = False
    verdict = w.check([v1, v2], 0.0)
    assert verdict.kind is PolicyAction.HOVER and verdict.action == "hold"


def test_leaving_offboard_holds_and_resumes_only_after_a_watchdog_trip():
    w, (v1, v2) = _watch(stale_telemetry="resume")
    v1.status.flight_mode = FlightMode.HOLD
    assert w.check([v1, v2], 0.0).kind is PolicyAction.HOVER  # a pilot, a failsafe: hold
    w.tripped = lambda i, _now: i == 0  # its router's watchdog held it: the link was lost
    verdict = w.check([v1, v2], 0.0)
    assert verdict.kind is PolicyAction.RESUME and "watchdog" in verdict.reason
    # Resume is the policy's choice: without it the flight ends holding.
    w.policy = PolicyConfig()
    assert w.check([v1, v2], 0.0).kind is PolicyAction.HOVER


def test_a_degraded_link_acts_by_its_policy():
    w, vs = _watch(link_degraded="hover")
    w.link = lambda _now: (PolicyAction.HOVER, "link degraded: vehicle 1 link: uplink loses 60 %")
    verdict = w.check(vs, 0.0)
    assert verdict.kind is PolicyAction.HOVER and "uplink loses 60 %" in verdict.reason
    w.link = lambda _now: (PolicyAction.CONTINUE, "link degraded")
    assert w.check(vs, 0.0) is None


# ------------------------------------------------------------------------------ STATUSTEXT


def test_statustext_chunks_are_joined():
    a = TextAssembler()
    assert a.feed(191, 0, 0, "short") == ["short"]
    assert a.feed(191, 7, 0, "x" * 50) == []
    assert a.feed(191, 7, 1, "tail") == ["x" * 50 + "tail"]
    assert a.feed(240, 8, 0, "y" * 50) == []
    # A chunked text that never ends is given out when the next one starts.
    assert a.feed(240, 9, 0, "z" * 10) == ["y" * 50, "z" * 10]


# ------------------------------------------------------------------------------ the monitor


def test_link_monitor_logs_changes_records_health_and_feeds_the_policy():
    import collections
    import time as _time

    from groundstation.flight.config import LimitsConfig
    from groundstation.flight.ground_routers import RouterEvent
    from groundstation.flight.link_monitor import LinkMonitor
    from groundstation.flight.vehicle_link import StateSample
    from groundstation.flight.vehicle_messages import NamedValue

    class Router:
        def __init__(self, i):
            self.index, self.name, self.pid, self.alive, self.restarts = (
                i,
                f"gs-q{i + 1}",
                1,
                True,
                0,
            )
            self.status, self.status_t, self.died_t = None, 0.0, None

    class Routers:
        def __init__(self):
            self.routers = [Router(0), Router(1)]
            self.events = collections.deque()

    class Messages:
        def __init__(self):
            self.named = collections.deque()
            self.last_trip_text_t = None

    class Vehicle:
        def __init__(self, i):
            self.index, self.system_id, self.messages = i, i + 1, Messages()
            self.state = StateSample(np.zeros(3), np.zeros(3), _time.monotonic())

    class Swing:
        secure = False

        def health(self):
            return {"counts": {"accepted": 1}}

    events, records = [], []
    routers, vehicles = Routers(), [Vehicle(0), Vehicle(1)]
    mon = LinkMonitor(
        vehicles, Swing(), routers,
        LimitsConfig(max_link_loss=0.1), PolicyConfig(link_degraded="hover"),
        event=lambda kind, **f: events.append((kind, f)),
        record=lambda topic, m: records.append((topic, m)),
        signing="on",
    )  # fmt: skip
    now = _time.monotonic()
    routers.events.append(RouterEvent(now, 0, "fault", "ground router gs-q1 died; restarting"))
    for t, frames, lost in ((now, 0, 0), (now + 1, 600, 200)):
        routers.routers[0].status, routers.routers[0].status_t = _status(frames, lost), t
        mon.poll(t)
    vehicles[1].messages.named.append(NamedValue(now, 191, "obr_wdg", 2))
    mon.poll(now + 1.1)
    kinds = [(k, f.get("reason") or f.get("message")) for k, f in events]
    assert ("fault", "vehicle 1: ground router gs-q1 died; restarting") in kinds
    assert any("link degraded: vehicle 1 link: downlink loses 25 %" in (m or "") for _, m in kinds)
    assert mon.decision(now) == (
        PolicyAction.HOVER, "link degraded: vehicle 1 link: downlink loses 25 % (limit 10 %)"
    )  # fmt: skip
    assert mon.tripped(1, now) and not mon.tripped(0, now)
    # A ground router found dead: its vehicle is held for a lost link, whatever the
    # vehicle's router has said yet (its report comes only over the new ground router).
    routers.routers[0].died_t = now
    assert mon.tripped(0, now + 0.5) and not mon.tripped(0, now + 60)
    assert records[0][0] == "/link/health" and records[0][1]["signing"] == "on"
    assert "mqtt INSECURE" in mon.summary() and "v1 loss↓25.0%" in mon.summary()
