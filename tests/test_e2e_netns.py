"""End-to-end under WiFi-like faults: the station and each vehicle in a network namespace.

``ip netns``: one namespace for the ground station (``groundstation fly``, its ground
routers, the broker, the emulator and the swing sensor), one per vehicle (its
``onboard router``), veth pairs between them, and ``support/impair.py`` as a process
in front of each ground router on the station's side (there is no netem here). The
routers sign the hop; each vehicle mirrors its MAVLink to an observer that reads the
modes from the heartbeats (outside the impaired path).

Expected: the mission completes at 5 % loss, with 20 +- 10 ms jitter, with reordering
and duplicates (counted as the network's doing, apart from attacks) and with 30 %
one-way loss of the uplink (reported as such); at 20 % loss it completes or holds by
the policy, never aborting; after a 2 s blackout both vehicles hold, the station
reports it and resumes (``policy.stale_telemetry = "resume"``) or lands (``abort``).
Skipped, saying why, where namespaces cannot be made.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import pytest
from support.field import Field, ModeObserver, Topology, netns_problem

from groundstation.flightlog.reader import iter_messages, read_log
from groundstation.missions import load_mission
from twinlift.tables import dump_toml

pytestmark = pytest.mark.timeout(180)

OFFBOARD_MAIN = 6
AUTO_MAIN, LAND_SUB = 4, 6
TRANSPORT_S = 8.0


@pytest.fixture(scope="module")
def topology():
    problem = netns_problem()
    if problem is not None:
        pytest.skip(f"no network namespaces here: {problem}")
    topo = Topology.netns()
    try:
        yield topo
    finally:
        topo.close()


def _mission(tmp: Path, **policy: Any) -> Path:
    raw = json.loads(json.dumps(load_mission("indoor").raw))
    raw["mission"]["duration_s"] = TRANSPORT_S
    raw["mission"]["name"] = "netns"
    raw["flight"] = {"hover_s": 0.0, "land": False}
    # The swing link is not impaired here: a sample late under the machine's load flies on;
    # and a stall of the whole (shared, 2-core) machine is not a WiFi fault: half a second of
    # grace before stale telemetry acts (a blackout of 2 s is four times that).
    raw["policy"] = {"stale_swing": "continue", "stale_grace_s": 0.5, **policy}
    # Fast heartbeats: the observer sees mode changes within 50 ms.
    raw["emulator"] = {"telemetry": {"heartbeat_hz": 20.0}}
    path = tmp / "netns.toml"
    path.write_text(dump_toml(raw))
    return path


def _fly(topology: Topology, tmp: Path, relay: list[str], *, fault=None, **policy: Any):
    """Fly the field with ``relay`` on both hops; ``fault(field, observer)`` during transport."""
    field = Field(_mission(tmp, **policy), tmp / "field", topology, relays=[relay, relay])
    with field:
        observer = topology.in_gs(
            ModeObserver, field.mirror_ports, [topology.station_host(i) for i in range(2)]
        )
        with observer:
            station = field.fly("--controller", "pid")
            t_off = observer.wait(lambda m, _s: m == OFFBOARD_MAIN, 90, "both in OFFBOARD")
            if fault is not None:
                while time.monotonic() < t_off + 1.5:  # in the transport by now
                    time.sleep(0.05)
                fault(field, observer)
            station.finish(120)
            doc = station.json()
            relays = [r.stop() for r in field.relays if r is not None]
            vehicle_status = [field.router_status(i) for i in range(2)]
    for ns in topology.namespaces:
        ns.kill_all()
    return doc, relays, vehicle_status, observer


def _health(doc: dict) -> list[dict]:
    return [m for _, m in iter_messages(read_log(doc["log"]), "/link/health")]


def _events(doc: dict) -> list[dict]:
    return [m for _, m in iter_messages(read_log(doc["log"]), "/mission/event")]


def _no_trip(doc: dict, vehicle_status: list[dict]) -> None:
    """No router watchdog tripped while the mission flew (before its final hover or hold).

    At the very end a policy (a late swing sample under load) may stop the stream while a
    vehicle's HOLD is still on its way; its router then holds it: safe, and not counted.
    """
    events = _events(doc)
    end = next(
        (i for i, e in enumerate(events) if e["event"] == "phase" and e["phase"] == "hover"),
        len(events),
    )
    trips = [e for e in events[:end] if "watchdog" in (e.get("message") or e.get("reason", ""))]
    assert trips == [], trips
    for s in vehicle_status:
        assert s["signing"]["rejected_by_reason"]["unsigned"] == 0


def _loss(health: list[dict], key: str) -> list[float]:
    """The last windowed loss figure of each vehicle's hop."""
    out = []
    for v in (0, 1):
        figures = [h["vehicles"][v][key] for h in health if h["vehicles"][v][key] is not None]
        out.append(figures[-1] if figures else float("nan"))
    return out


def test_five_percent_loss_completes(topology, tmp_path):
    doc, relays, vehicles, _ = _fly(topology, tmp_path, ["--loss", "0.05", "--seed", "5"])
    assert doc["outcome"] == "completed", doc
    _no_trip(doc, vehicles)
    health = _health(doc)
    assert health[-1]["signing"] == "on"
    down, up = _loss(health, "loss_down"), _loss(health, "loss_up")
    print(f"5 %: loss down {down}, up {up}; relays {relays}")
    assert all(0.0 < x < 0.15 for x in down + up), (down, up)


def test_twenty_percent_loss_completes_or_holds_never_aborts(topology, tmp_path):
    doc, relays, vehicles, _ = _fly(topology, tmp_path, ["--loss", "0.2", "--seed", "20"])
    assert doc["outcome"] in ("completed", "hover"), doc
    # The heartbeat check does not trip while the signed setpoint stream is alive.
    _no_trip(doc, vehicles)
    down, up = _loss(_health(doc), "loss_down"), _loss(_health(doc), "loss_up")
    print(f"20 %: {doc['outcome']} {doc['reason']!r}; loss down {down}, up {up}")
    assert all(0.12 < x < 0.3 for x in down + up), (down, up)


def test_jitter_completes(topology, tmp_path):
    doc, _relays, vehicles, _ = _fly(topology, tmp_path, ["--delay-ms", "20", "--jitter-ms", "10"])
    assert doc["outcome"] == "completed", doc
    _no_trip(doc, vehicles)
    rtts = [h["vehicles"][0]["rtt_ms"] for h in _health(doc) if h["vehicles"][0]["rtt_ms"]]
    print(f"jitter: rtt {min(rtts):.1f}..{max(rtts):.1f} ms")
    assert 25.0 < max(rtts) < 120.0  # two ways of 20 +- 10 ms


def test_reordering_and_duplicates_are_the_networks_not_attacks(topology, tmp_path):
    doc, relays, vehicles, _ = _fly(
        topology, tmp_path, ["--reorder", "0.05", "--duplicate", "0.05", "--seed", "7"]
    )
    assert doc["outcome"] == "completed", doc
    _no_trip(doc, vehicles)
    last = _health(doc)[-1]["vehicles"]
    for v, s in zip(last, vehicles, strict=True):
        # Both ends drop the copies and the overtaken frames and count them apart.
        assert v["rejected"]["duplicate"] > 0 and v["rejected"]["late"] > 0, v
        assert v["rejected"]["unsigned"] == v["rejected"]["bad_signature"] == 0
        assert v["rejected"]["replayed"] == 0
        r = s["signing"]["rejected_by_reason"]
        assert r["duplicate"] > 0 and r["late"] > 0 and r["replayed"] == 0, r


def test_one_way_loss_is_reported_on_its_way(topology, tmp_path):
    # The relay's "down" is towards its front: the vehicle. 30 % of the uplink lost.
    doc, _relays, vehicles, _ = _fly(topology, tmp_path, ["--loss-down", "0.3", "--seed", "3"])
    assert doc["outcome"] == "completed", doc
    _no_trip(doc, vehicles)
    down, up = _loss(_health(doc), "loss_down"), _loss(_health(doc), "loss_up")
    print(f"one-way: loss down {down}, up {up}")
    assert all(x < 0.02 for x in down), down
    assert all(0.2 < x < 0.4 for x in up), up


def _blackout(field: Field, observer: ModeObserver) -> None:
    field.blackout()
    # Both vehicles hold on their own: their routers' watchdogs trip.
    observer.wait(lambda m, _s: m == AUTO_MAIN, 3, "both holding in the blackout")


def test_blackout_holds_then_resumes(topology, tmp_path):
    doc, _relays, vehicles, observer = _fly(
        topology,
        tmp_path,
        ["--blackout-on-signal", "2"],
        fault=_blackout,
        stale_telemetry="resume",
    )
    assert doc["outcome"] == "completed", doc
    assert "recover" in doc["phases"], doc["phases"]
    events = _events(doc)
    gaps = [e for e in events if "no telemetry" in e.get("reason", "")]
    assert {g["reason"][:14] for g in gaps} == {"vehicle 1 link", "vehicle 2 link"}, gaps
    resumed = [e["message"] for e in events if e.get("message", "").startswith("resumed")]
    assert resumed, [e.get("message") or e.get("reason") for e in events]
    for s in vehicles:
        assert s["watchdog"]["trips"] == 1  # the blackout, once
    # Back in OFFBOARD after the hold.
    t_hold = min(t for t, main, _s, _a in observer.modes[1] if main == AUTO_MAIN)
    assert all(observer.seen(sysid, lambda m, _s: m == OFFBOARD_MAIN, t_hold) for sysid in (1, 2))
    print(f"blackout/resume: {resumed[0]}")


def test_blackout_holds_then_lands_by_the_policy(topology, tmp_path):
    doc, _relays, _vehicles, observer = _fly(
        topology,
        tmp_path,
        ["--blackout-on-signal", "2"],
        fault=_blackout,
        stale_telemetry="abort",
        abort_action="land",
    )
    assert doc["outcome"] == "aborted" and doc["reason"] == "policy: stale telemetry", doc
    events = _events(doc)
    assert any("no telemetry" in e.get("reason", "") for e in events)
    # The LAND command gets through once the link is back.
    observer.wait(lambda m, s: (m, s) == (AUTO_MAIN, LAND_SUB), 10, "both landing")
