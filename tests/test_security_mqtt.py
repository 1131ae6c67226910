"""Acceptance (issue 12, MQTT): authentication, the ACL, TLS, validation, staleness, readers.

Every attacker or client runs in a process of its own or on a connection of its
own, against mosquitto with the ground station's users and ACL
(:mod:`swing_sensor.acl`) and TLS with a throwaway CA. mosquitto drops a publish
the ACL refuses without an error (the publisher even gets its PUBACK), so what
counts is what a subscriber receives: after each attempt the sensor publishes a
sentinel, and since the broker handles one client's packets at a time and
delivers to a subscriber in order, an attempt that had been let through would
have arrived before the sentinel.
"""

from __future__ import annotations

import asyncio
import os
import re
import shutil
import signal
import subprocess
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from swing_helpers import (
    SWING_SENSOR,
    ground_station_view,
    hex_steps,
    publish_from_process,
    run,
    stream_ticks,
    wait_until,
)

from swing_sensor.acl import (
    GROUNDSTATION_USER,
    SENSOR_USER,
    identities,
    make_passwords,
    render_acl,
    router_topics,
    router_user,
)
from swing_sensor.broker import Broker, find_mosquitto, probe
from swing_sensor.mqtt_address import BrokerAddress, TlsSettings
from swing_sensor.payload import SAMPLE_TOPIC, STATUS_TOPIC, SwingSample
from swing_sensor.pki import make_throwaway_pki
from swing_sensor.pty_imu import PtyImu
from swing_sensor.session import BrokerSession
from twinlift.procs import ChildProcess, free_tcp_port

pytest_plugins = ["swing_fixtures"]

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy" / "groundstation"
GS_TOPICS = [SAMPLE_TOPIC, STATUS_TOPIC, *router_topics("q1")]


@dataclass
class Secure:
    """A broker as the ground station's: users, the ACL, TLS; with the clients' password files."""

    broker: Broker
    passwords: dict[str, str]
    files: dict[str, Path]

    def address(self, user: str | None = None) -> BrokerAddress:
        return self.broker.address(user, self.passwords.get(user or ""))


@pytest.fixture
def secure(tmp_path) -> Iterator[Secure]:
    if find_mosquitto() is None:
        pytest.skip("mosquitto not installed (bash .ci/setup installs it)")
    passwords, files = make_passwords(tmp_path, [i.username for i in identities()])
    with Broker("mosquitto", users=passwords, acl=render_acl(identities()), tls=True) as broker:
        yield Secure(broker, passwords, files)


def sentinel(secure: Secure, text: bytes = b"sentinel") -> dict:
    return publish_from_process(
        secure.address(SENSOR_USER),
        hex_steps(STATUS_TOPIC, text),
        password=secure.passwords[SENSOR_USER],
    )


async def in_thread(fn, *args, **kw):
    return await asyncio.to_thread(fn, *args, **kw)


# -- authentication and the ACL -----------------------------------------------------------


def test_anonymous_and_wrong_password_publishes_are_refused(secure):
    async def scenario():
        async with ground_station_view(secure.address(GROUNDSTATION_USER), GS_TOPICS) as view:
            anonymous = await in_thread(
                publish_from_process, secure.broker.address(), hex_steps(SAMPLE_TOPIC, b"anon")
            )
            wrong = await in_thread(
                publish_from_process,
                secure.broker.address(SENSOR_USER),
                hex_steps(SAMPLE_TOPIC, b"wrong password"),
                password="not-" + secure.passwords[SENSOR_USER],
            )
            assert (await in_thread(sentinel, secure))["outcome"] == "published"
            await view.wait_for(b"sentinel")
            return anonymous, wrong, view.payloads()

    anonymous, wrong, seen = run(scenario())
    for attempt in (anonymous, wrong):
        assert attempt["outcome"] == "refused" and "Not authorized" in attempt["error"]
    assert seen == [b"sentinel"]


def test_the_acl_drops_publishes_outside_each_identitys_grants(secure):
    attempts = [
        # The ground station may only subscribe: its publish to the sample topic.
        (GROUNDSTATION_USER, SAMPLE_TOPIC, b"gs forges a sample"),
        (GROUNDSTATION_USER, router_topics("q1")[1], b"gs forges a router event"),
        # The sensor may publish its two topics only.
        (SENSOR_USER, router_topics("q1")[0], b"sensor poses as router q1"),
        (SENSOR_USER, "twinlift/swing/other", b"sensor elsewhere"),
        # A router may not pose as the sensor, nor as the other router.
        (router_user("q1"), SAMPLE_TOPIC, b"router forges a sample"),
        (router_user("q2"), router_topics("q1")[0], b"q2 poses as q1"),
    ]

    async def scenario():
        async with ground_station_view(secure.address(GROUNDSTATION_USER), GS_TOPICS) as view:
            outcomes = []
            for user, topic, payload in attempts:
                outcomes.append(
                    await in_thread(
                        publish_from_process,
                        secure.address(user),
                        hex_steps(topic, payload),
                        password=secure.passwords[user],
                    )
                )
            # What each may do does arrive (the grants are not just empty).
            await in_thread(
                publish_from_process,
                secure.address(router_user("q1")),
                hex_steps(router_topics("q1")[0], b"q1 status"),
                password=secure.passwords[router_user("q1")],
            )
            await in_thread(sentinel, secure)
            await view.wait_for(b"sentinel")
            return outcomes, view.payloads()

    outcomes, seen = run(scenario())
    # Logged in, PUBACKed: mosquitto says nothing of the drop ...
    assert all(o["outcome"] == "published" for o in outcomes)
    # ... the subscriber tells: none of them arrived.
    assert seen == [b"q1 status", b"sentinel"]


# -- validation on receipt ----------------------------------------------------------------


def test_hostile_samples_from_the_sensors_identity_are_rejected_and_counted(secure):
    # 120 good samples (1.2 s: the clock relation settles), the hostile ones, 20 good.
    good = [{"topic": SAMPLE_TOPIC, "sample": {"seq": k}, "sleep": 0.01} for k in range(120)]
    hostile = [
        {"topic": SAMPLE_TOPIC, "hex": b'{"v":1,"t":17656'.hex()},  # malformed
        {"topic": SAMPLE_TOPIC, "hex": (b" " * 3000 + b"{}").hex()},  # oversized
        {"topic": SAMPLE_TOPIC, "hex": (b"[" * 200 + b"]" * 200).hex()},  # deeply nested
        {"topic": SAMPLE_TOPIC, "hex": (b'{"v":1,"t":1,"seq":' + b"9" * 450 + b"}").hex()},
        {"topic": SAMPLE_TOPIC, "sample": {"seq": 119, "angle": 2.5}},  # beyond 90 degrees
        {"topic": SAMPLE_TOPIC, "sample": {"seq": 100, "dt": -0.5}},  # out of order
        {"topic": SAMPLE_TOPIC, "sample": {"seq": 119}},
        {"topic": SAMPLE_TOPIC, "repeat_last": True},  # duplicate
        {"topic": SAMPLE_TOPIC, "sample": {"seq": 121, "dt": 30.0}},  # from the future
    ]
    tail = [{"topic": SAMPLE_TOPIC, "sample": {"seq": k}, "sleep": 0.01} for k in range(122, 142)]
    steps = good[:-1] + hostile + tail  # good seq 0..118, 119 among the hostile ones

    async def scenario():
        async with ground_station_view(secure.address(GROUNDSTATION_USER), GS_TOPICS) as view:
            outcome = await in_thread(
                publish_from_process,
                secure.address(SENSOR_USER),
                steps,
                password=secure.passwords[SENSOR_USER],
            )
            await wait_until(lambda: len(view.raw) >= len(steps), 10, "every message")
            return outcome, view

    outcome, view = run(scenario())
    receiver = view.receiver
    assert outcome["outcome"] == "published"
    counts = receiver.counts()
    for reason in (
        "not_json",
        "oversized",
        "too_deep",
        "huge_number",
        "out_of_range",
        "out_of_order",
        "duplicate",
        "future",
    ):
        assert counts[f"rejected_{reason}"] == 1, (reason, counts)
    # The reader went on: every good sample accepted, fresh ones after the attack too.
    assert counts["accepted"] == 119 + 1 + 20
    assert receiver.stream.counters.lost == 2  # seq 120 never sent, 121 refused
    errors = [r.error for r in view.received if r.kind == "rejected"]
    assert any("'swing_angle' is 2.5 rad" in e for e in errors)
    assert any("seq 121" in e and "from the future" in e for e in errors)


# -- the sensor daemon against the secure broker ------------------------------------------


def sensor_config(tmp_path: Path, secure: Secure, imu: PtyImu) -> Path:
    config = tmp_path / "swing-sensor.toml"
    config.write_text(
        f'port = "{imu.device}"\n'
        f'broker = "{secure.broker.url}"\n'
        f'ca_file = "{secure.broker.ca_file}"\n'
        f'username = "{SENSOR_USER}"\n'
        f'password_file = "{secure.files[SENSOR_USER]}"\n'
        'client_id = "swing-acceptance"\n'
        "[calibration]\noffset_rad = 0.0\n"
    )
    return config


def daemon(config: Path, *extra: str) -> ChildProcess:
    argv = [*SWING_SENSOR, "run", "--config", str(config), "--log-level", "INFO", *extra]
    return ChildProcess("swing-sensor", argv).start()


def test_a_stalled_then_flushed_backlog_is_judged_stale_by_sensor_time(secure, tmp_path, imu):
    config = sensor_config(tmp_path, secure, imu)
    stall_s = 1.0

    async def scenario():
        view_cm = ground_station_view(secure.address(GROUNDSTATION_USER), GS_TOPICS)
        async with view_cm as view:
            with daemon(config) as sensor:
                await wait_until(
                    lambda: any(r.kind == "status" for r in view.received), 15, "online status"
                )
                # 2 s of live stream (the clock relation settles), then the broker freezes.
                await stream_ticks(imu, [0.1] * 200, [0.0] * 200)
                os.kill(secure.broker.pid, signal.SIGSTOP)
                try:
                    await stream_ticks(imu, [0.2] * 100, [0.0] * 100)  # the stall: 1 s
                finally:
                    os.kill(secure.broker.pid, signal.SIGCONT)
                await stream_ticks(imu, [0.3] * 100, [0.0] * 100)
                await wait_until(
                    lambda: sum(1 for r in view.received if r.kind == "sample") >= 400,
                    10,
                    "every sample",
                )
                assert sensor.returncode is None
            return view

    view = run(scenario(), timeout=60)
    samples = [(r, a) for r, (_, _, a) in zip(view.received, view.raw, strict=True)]
    stalled = [(r, a) for r, a in samples if r.kind == "sample" and r.sample.swing_angle > 0.15]
    backlog = [(r, a) for r, a in stalled if r.sample.swing_angle < 0.25]
    stale = [(r, a) for r, a in backlog if r.verdict.stale]
    assert all(r.verdict.accepted for r, _ in backlog)  # in order, not copies: just old
    # All but the last ~50 ms of the stall are stale by their own timestamps ...
    assert len(stale) >= 0.8 * stall_s * 100, [round(r.verdict.age_s, 3) for r, _ in backlog]
    oldest = max(r.verdict.age_s for r, _ in stale)
    assert oldest > 0.7 * stall_s
    # ... although they arrived in one burst: by arrival alone they looked fresh.
    arrivals = [a for _, a in stale]
    assert max(arrivals) - min(arrivals) < 0.5 * stall_s
    # Once the broker runs again, the live samples are fresh.
    after = [r for r, _ in stalled if r.sample.swing_angle > 0.25]
    assert after and not any(r.verdict.stale for r in after[-50:])


def test_tls_connects_with_the_right_ca_and_is_refused_with_a_wrong_one(secure, tmp_path, imu):
    config = sensor_config(tmp_path, secure, imu)
    wrong = make_throwaway_pki(tmp_path / "wrong")

    async def scenario():
        async with ground_station_view(secure.address(GROUNDSTATION_USER), GS_TOPICS) as view:
            with daemon(config, "--ca-file", str(wrong.ca_file)) as impostor_ca:
                verify_failed = re.compile(r"unavailable .*CERTIFICATE_VERIFY_FAILED")
                await asyncio.to_thread(impostor_ca.wait_line, verify_failed, 15)
                assert impostor_ca.returncode is None  # keeps retrying, reports once
            refused = list(view.received)
            with daemon(config) as good:
                await wait_until(
                    lambda: any(
                        r.kind == "status" and r.status.state == "online" for r in view.received
                    ),
                    15,
                    "online status with the right CA",
                )
                good.stop()
            return refused, good.output()

    refused, log = run(scenario(), timeout=60)
    assert refused == []  # nothing got through with the wrong CA
    assert any("connected to broker mqtts://127.0.0.1" in line for line in log)
    # And plain MQTT to the TLS listener gets nowhere.
    assert not probe(secure.broker.host, secure.broker.port)


def test_the_sensors_last_will_passes_the_acl(secure, tmp_path, imu):
    config = sensor_config(tmp_path, secure, imu)

    async def scenario():
        async with ground_station_view(secure.address(GROUNDSTATION_USER), GS_TOPICS) as view:
            sensor = daemon(config)
            try:
                await wait_until(
                    lambda: any(r.kind == "status" for r in view.received), 15, "online"
                )
            finally:
                sensor.stop(sig=signal.SIGKILL)  # no clean "offline": the will must say it
            await wait_until(
                lambda: any(
                    r.kind == "status" and r.status.state == "offline" for r in view.received
                ),
                20,
                "the last will",
            )

    run(scenario(), timeout=60)


# -- readers that never die silently -------------------------------------------------------


def test_the_monitor_survives_hostile_messages_and_a_broker_restart(secure):
    gs = secure.address(GROUNDSTATION_USER)
    env_password = {"TWINLIFT_MQTT_PASSWORD": secure.passwords[GROUNDSTATION_USER]}
    argv = [
        *SWING_SENSOR,
        "monitor",
        "--broker",
        secure.broker.url,
        "--ca-file",
        str(secure.broker.ca_file),
        "--username",
        GROUNDSTATION_USER,
        "--count",
        "30",
    ]
    sensor = secure.address(SENSOR_USER)
    pw = secure.passwords[SENSOR_USER]
    with ChildProcess("monitor", argv, env=env_password) as monitor:
        online = {"topic": STATUS_TOPIC, "hex": b'{"v":1,"state":"online"}'.hex(), "retain": True}
        publish_from_process(sensor, [online], password=pw)
        monitor.wait_line("status SwingStatus", 15)  # subscribed: it got the retained status
        hostile = (b"{", b"[" * 200 + b"]" * 200, b'{"v":1,"seq":' + b"9" * 400 + b"}")
        publish_from_process(sensor, hex_steps(SAMPLE_TOPIC, *hostile), password=pw)
        monitor.wait_line("rejected (huge_number)", 10)
        secure.broker.restart()  # same port, same certificates
        monitor.wait_line("unavailable", 10)
        monitor.wait_line(f"broker {secure.broker.url} back", 15)
        steps = [{"topic": SAMPLE_TOPIC, "sample": {"seq": k}, "sleep": 0.01} for k in range(40)]
        publish_from_process(sensor, steps, password=pw)
        assert monitor.wait(15) == 0
    out = "\n".join(monitor.output())
    assert "rejected (not_json)" in out and "rejected (too_deep)" in out
    assert len(re.findall(r"theta_s=\+0\.01000 rad", out)) == 30
    assert gs.password not in out


def test_a_session_that_hits_a_bug_reports_it_and_reconnects(secure, caplog):
    calls = {"n": 0}

    def status():
        calls["n"] += 1
        if calls["n"] == 1:
            raise RuntimeError("a bug in the status report")
        from swing_sensor.payload import SwingStatus

        return SwingStatus(state="online", counters={"n": calls["n"]})

    async def scenario():
        async with ground_station_view(secure.address(GROUNDSTATION_USER), GS_TOPICS) as view:
            session = BrokerSession(
                secure.address(SENSOR_USER),
                SAMPLE_TOPIC,
                STATUS_TOPIC,
                client_id="swing-bug",
                keepalive_s=5,
                status_interval_s=0.2,
                status=status,
                unsent=lambda: 0,
            )
            stop = asyncio.Event()
            task = asyncio.create_task(session.run(stop))
            try:
                await wait_until(lambda: session.reconnects >= 1, 10, "a reconnection")
                await asyncio.wait_for(session.connected.wait(), 5)
                sample = SwingSample(
                    t=time.time(), seq=7, swing_angle=0.0, swing_rate=0.0, quality="ok"
                )
                assert session.publisher.offer(sample) == 0
                await wait_until(
                    lambda: any(r.kind == "sample" for r in view.received), 5, "a sample"
                )
                await wait_until(
                    lambda: any(r.kind == "status" for r in view.received), 5, "a status"
                )
            finally:
                stop.set()
                session.wake()
                await asyncio.wait_for(task, 10)
            return session

    caplog.set_level("INFO", logger="swing_sensor")
    session = run(scenario(), timeout=40)
    assert session.session_errors == 1
    failures = [r for r in caplog.records if "broker session to" in r.getMessage()]
    assert len(failures) == 1 and failures[0].exc_info is not None  # with its traceback
    assert "a bug in the status report" in caplog.text


# -- the shipped ground-station configuration (deploy/groundstation/) ----------------------


def test_the_shipped_acl_is_the_acl_module():
    assert (DEPLOY / "acl").read_text() == render_acl(identities())


def _conf_lines(text: str) -> list[list[str]]:
    return [line.split() for line in text.splitlines() if line.strip() and not line.startswith("#")]


def test_the_shipped_mosquitto_conf_listens_on_one_address_and_locks_everything():
    lines = _conf_lines((DEPLOY / "mosquitto.conf").read_text())
    settings = {words[0]: words[1:] for words in lines if words[0] != "listener"}
    assert settings["allow_anonymous"] == ["false"]
    assert settings["per_listener_settings"] == ["false"]  # the auth applies to every listener
    assert settings["persistence"] == ["false"]
    assert settings["set_tcp_nodelay"] == ["true"]
    assert settings["password_file"] == ["/etc/mosquitto/twinlift/passwd"]
    assert settings["acl_file"] == ["/etc/mosquitto/twinlift/acl"]
    listeners = [words for words in lines if words[0] == "listener"]
    # Never all interfaces: every listener names its address.
    assert listeners == [["listener", "8883", "192.168.1.10"], ["listener", "1883", "127.0.0.1"]]
    wifi = lines[lines.index(listeners[0]) + 1 : lines.index(listeners[1])]
    assert {w[0] for w in wifi} >= {"cafile", "certfile", "keyfile"}  # TLS on the WiFi side


def _can_drop_to_mosquitto() -> str | None:
    if find_mosquitto() is None:
        return "mosquitto not installed (bash .ci/setup installs it)"
    if os.geteuid() != 0:
        return "needs root (mosquitto drops from root to user mosquitto)"
    try:
        import pwd

        pwd.getpwnam("mosquitto")
    except KeyError:
        return "no user mosquitto (apt install mosquitto creates it)"
    if shutil.which("mosquitto_passwd") is None or shutil.which("runuser") is None:
        return "mosquitto_passwd or runuser missing"
    return None


@pytest.fixture
def installed() -> Iterator[dict]:
    """The setup script run into a sandbox that user mosquitto can traverse."""
    why = _can_drop_to_mosquitto()
    if why:
        pytest.skip(why)
    base = Path(tempfile.mkdtemp(prefix="twinlift-deploy-", dir="/tmp"))
    try:
        base.chmod(0o755)  # mosquitto (the user) must reach its files in here
        env = {
            **os.environ,
            "MOSQUITTO_ETC": str(base / "etc"),
            "TWINLIFT_MQTT_SECRETS": str(base / "secrets"),
        }
        r = subprocess.run(
            [str(DEPLOY / "twinlift-mqtt-setup"), "install", "127.0.0.1"],
            env=env,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert r.returncode == 0, r.stdout + r.stderr
        # The shipped ports may be taken on a shared machine: the same file on free ones.
        conf = (base / "etc" / "conf.d" / "twinlift.conf").read_text()
        tls_port, local_port = free_tcp_port(), free_tcp_port()
        conf = conf.replace("listener 8883 ", f"listener {tls_port} ")
        conf = conf.replace("listener 1883 ", f"listener {local_port} ")
        test_conf = base / "test.conf"
        test_conf.write_text(conf + "log_dest stdout\n")
        yield {
            "base": base,
            "env": env,
            "conf": test_conf,
            "tls_port": tls_port,
            "local_port": local_port,
            "ca": base / "etc" / "twinlift" / "ca.crt",
            "secrets": base / "secrets",
        }
    finally:
        shutil.rmtree(base, ignore_errors=True)


def _start_shipped(inst: dict) -> ChildProcess:
    # Started as root without "user root": it drops to user mosquitto, as on the laptop.
    exe = find_mosquitto()
    assert exe is not None
    m = ChildProcess("mosquitto", [exe, "-c", str(inst["conf"])]).start()
    ctx = TlsSettings(str(inst["ca"])).context()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and m.returncode is None:
        if probe("127.0.0.1", inst["tls_port"], tls=ctx):
            return m
        time.sleep(0.05)
    return m


def test_the_setup_script_gives_mosquitto_what_it_can_read_and_nobody_else(installed):
    import pwd

    uid = pwd.getpwnam("mosquitto").pw_uid
    etc = installed["base"] / "etc" / "twinlift"
    for name in ("passwd", "acl", "server.key"):
        st = (etc / name).stat()
        assert (st.st_uid, st.st_mode & 0o777) == (uid, 0o600), name
    for name in ("ca.key", *(f"{i.username}.password" for i in identities())):
        st = (installed["secrets"] / name).stat()
        assert (st.st_uid, st.st_mode & 0o777) == (0, 0o600), name
    assert (installed["secrets"].stat().st_mode & 0o777) == 0o700
    check = subprocess.run(
        [str(DEPLOY / "twinlift-mqtt-setup"), "check"],
        env=installed["env"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert check.returncode == 0 and "owners and modes: ok" in check.stdout


def test_the_shipped_broker_runs_as_mosquitto_and_enforces_users_acl_and_tls(installed, tmp_path):
    secrets_dir = installed["secrets"]
    passwords = {
        i.username: (secrets_dir / f"{i.username}.password").read_text().strip()
        for i in identities()
    }
    tls = TlsSettings(str(installed["ca"]))

    def at(user: str | None, port: int | None = None, tls_on: bool = True) -> BrokerAddress:
        return BrokerAddress(
            "127.0.0.1", port or installed["tls_port"], user, None, tls if tls_on else None
        )

    wrong_ca = make_throwaway_pki(tmp_path / "wrong")
    with _start_shipped(installed) as broker:
        assert broker.returncode is None, broker.tail()
        uid_line = next(
            line for line in Path(f"/proc/{broker.pid}/status").read_text().splitlines()
            if line.startswith("Uid:")
        )  # fmt: skip
        import pwd

        assert int(uid_line.split()[1]) == pwd.getpwnam("mosquitto").pw_uid  # dropped root

        async def scenario():
            gs = BrokerAddress(
                "127.0.0.1", installed["tls_port"], GROUNDSTATION_USER,
                passwords[GROUNDSTATION_USER], tls,
            )  # fmt: skip
            async with ground_station_view(gs, GS_TOPICS) as view:
                out = {
                    "anonymous": await in_thread(
                        publish_from_process, at(None), hex_steps(SAMPLE_TOPIC, b"anon")
                    ),
                    "wrong password": await in_thread(
                        publish_from_process,
                        at(SENSOR_USER),
                        hex_steps(SAMPLE_TOPIC, b"bad"),
                        password="x",
                    ),
                    "gs publishes": await in_thread(
                        publish_from_process,
                        at(GROUNDSTATION_USER),
                        hex_steps(SAMPLE_TOPIC, b"gs sample"),
                        password=passwords[GROUNDSTATION_USER],
                    ),
                    "oversized packet": await in_thread(
                        publish_from_process,
                        at(SENSOR_USER),
                        hex_steps(STATUS_TOPIC, b"x" * 70000),
                        password=passwords[SENSOR_USER],
                    ),
                    "loopback, no TLS": await in_thread(
                        publish_from_process,
                        at(SENSOR_USER, installed["local_port"], tls_on=False),
                        hex_steps(STATUS_TOPIC, b"over loopback"),
                        password=passwords[SENSOR_USER],
                    ),
                    "sensor": await in_thread(
                        publish_from_process,
                        at(SENSOR_USER),
                        hex_steps(STATUS_TOPIC, b"sentinel"),
                        password=passwords[SENSOR_USER],
                    ),
                }
                await view.wait_for(b"sentinel")
                return out, view.payloads()

        outcomes, seen = run(scenario(), timeout=60)
        wrong = BrokerAddress("127.0.0.1", installed["tls_port"], SENSOR_USER, None,
                              TlsSettings(str(wrong_ca.ca_file)))  # fmt: skip
        wrong_ca_outcome = publish_from_process(
            wrong, hex_steps(STATUS_TOPIC, b"wrong ca"), password=passwords[SENSOR_USER]
        )
        assert broker.returncode is None
    assert outcomes["anonymous"]["outcome"] == "refused"
    assert outcomes["wrong password"]["outcome"] == "refused"
    assert outcomes["gs publishes"]["outcome"] == "published"  # ... and dropped:
    assert outcomes["oversized packet"]["outcome"] == "refused"  # disconnected by the broker
    assert seen == [b"over loopback", b"sentinel"]
    assert wrong_ca_outcome["outcome"] == "refused"
    assert "CERTIFICATE_VERIFY_FAILED" in wrong_ca_outcome["error"]


def test_a_root_only_password_file_stops_the_shipped_broker_and_check_says_so(installed):
    # The trap the setup script avoids: what mosquitto does if the file stays root's.
    os.chown(installed["base"] / "etc" / "twinlift" / "passwd", 0, 0)
    with _start_shipped(installed) as broker:
        assert broker.wait(10) is not None
    assert "Unable to open pwfile" in "\n".join(broker.output())
    check = subprocess.run(
        [str(DEPLOY / "twinlift-mqtt-setup"), "check"],
        env=installed["env"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert check.returncode != 0 and "user mosquitto cannot read" in check.stderr
    # Re-issuing a password puts the owner right again.
    again = subprocess.run(
        [str(DEPLOY / "twinlift-mqtt-setup"), "passwd", SENSOR_USER],
        env=installed["env"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert again.returncode == 0, again.stderr
    with _start_shipped(installed) as broker:
        assert broker.returncode is None, broker.tail()


def test_the_setup_script_refuses_bad_input():
    why = _can_drop_to_mosquitto()
    if why:
        pytest.skip(why)
    r = subprocess.run(
        [str(DEPLOY / "twinlift-mqtt-setup"), "install", "1.2.3.4; rm -rf /"],
        capture_output=True,
        text=True,
        timeout=30,
        env={
            **os.environ,
            "MOSQUITTO_ETC": "/nonexistent",
            "TWINLIFT_MQTT_SECRETS": "/nonexistent",
        },
    )
    assert r.returncode != 0 and "ADDRESS must be" in r.stderr


def test_the_broker_command_can_run_as_the_ground_stations_broker(tmp_path):
    if find_mosquitto() is None:
        pytest.skip("mosquitto not installed (bash .ci/setup installs it)")
    port = free_tcp_port()
    argv = [*SWING_SENSOR, "broker", "--port", str(port), "--secure", str(tmp_path)]
    with ChildProcess("broker", argv) as cmd:
        cmd.wait_line(f"broker at mqtts://127.0.0.1:{port}", 15)
        tls = TlsSettings(str(tmp_path / "ca.crt"))

        def password(user: str) -> str:
            return (tmp_path / f"{user}.password").read_text().strip()

        async def scenario():
            gs = BrokerAddress(
                "127.0.0.1", port, GROUNDSTATION_USER, password(GROUNDSTATION_USER), tls
            )
            async with ground_station_view(gs, GS_TOPICS) as view:
                sensor = BrokerAddress("127.0.0.1", port, SENSOR_USER, None, tls)
                gs_pub = BrokerAddress("127.0.0.1", port, GROUNDSTATION_USER, None, tls)
                dropped = await in_thread(
                    publish_from_process,
                    gs_pub,
                    hex_steps(SAMPLE_TOPIC, b"gs"),
                    password=password(GROUNDSTATION_USER),
                )
                ok = await in_thread(
                    publish_from_process,
                    sensor,
                    hex_steps(STATUS_TOPIC, b"sentinel"),
                    password=password(SENSOR_USER),
                )
                await view.wait_for(b"sentinel")
                return dropped, ok, view.payloads()

        dropped, ok, seen = run(scenario())
    assert dropped["outcome"] == ok["outcome"] == "published" and seen == [b"sentinel"]
