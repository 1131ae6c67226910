"""Fakes for tests and benchmarks: a PX4-like autopilot, a ground station, a router process.

All of them talk UDP on 127.0.0.1 with ports chosen by the kernel, run their
I/O on daemon threads, and are context managers that clean up on exit. The
router process is a :class:`twinlift.procs.ChildProcess`, like every daemon
TwinLift starts.

A fake given a ``key`` signs what it sends with pymavlink's signing, its
timestamp kept on the wall clock as a correct signer does (pymavlink alone
only counts up from its start). :func:`key_file` writes a key file the way
``onboard keygen`` does.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import all as mavlink

from onboard.framing import MavFramer
from onboard.keys import generate_key_file
from onboard.launch import READY, parse_ready_line
from onboard.signing import unix_to_ticks
from twinlift.procs import ChildProcess
from twinlift.px4 import BASE_MODE_CUSTOM_ARMED, FlightMode, MainMode, encode_custom_mode

LOOPBACK = "127.0.0.1"


@dataclass(slots=True)
class Received:
    """A frame received by a fake, with its arrival time (``time.monotonic``)."""

    t: float
    raw: bytes
    msg: Any


def pack(mav: Any, msg: Any, seq_stride: int = 1) -> bytes:
    """Encode ``msg`` with pymavlink encoder ``mav`` and its next sequence number.

    A signing encoder's timestamp is kept on the wall clock first: pymavlink alone
    counts it up by one per frame from its start, so it falls behind real time.
    ``seq_stride`` 2 numbers frames like MAVSDK talking to two vehicles (one
    counter for all its connections: each vehicle sees every other number).
    """
    signing = mav.signing
    if signing.sign_outgoing:
        signing.timestamp = max(signing.timestamp, unix_to_ticks(time.time()))
    frame = bytes(msg.pack(mav))
    mav.seq = (mav.seq + seq_stride) % 256
    return frame


def key_file(path: Any) -> tuple[Any, bytes]:
    """Write a new key file at ``path`` (mode 0600, as ``onboard keygen``): (path, key)."""
    from pathlib import Path

    p = Path(path)
    return p, generate_key_file(p)


def wait_until(predicate: Callable[[], Any], timeout: float, what: str = "condition") -> Any:
    """Poll ``predicate`` until truthy; raise ``TimeoutError`` naming ``what``."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.005)


class MavSocket:
    """A UDP socket on 127.0.0.1 with a pymavlink encoder and a receive log.

    Parameters
    ----------
    sysid, compid
        Identity of the frames this socket sends.
    peer
        Where :meth:`send` goes; ``None``: to whoever sent last.
    port
        Local port (0: any free one).
    key
        Sign what it sends with this 32-byte key (MAVLink 2 signing).
    link_id
        The link id of its signatures.
    """

    def __init__(
        self,
        sysid: int,
        compid: int,
        peer: tuple[str, int] | None = None,
        port: int = 0,
        *,
        key: bytes | None = None,
        link_id: int = 0,
    ) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, port))
        self.sock.settimeout(0.05)
        self.port: int = self.sock.getsockname()[1]
        self.peer = peer
        # Without a fixed peer: answer whoever sent last (like MAVSDK's udpin).
        self.follow_sender = peer is None
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = link_id
        #: 2: number frames like MAVSDK with two vehicles (see :func:`pack`).
        self.seq_stride = 1
        self.received: list[Received] = []
        self.datagrams: list[bytes] = []
        self._lock = threading.Lock()
        self._framer = MavFramer(datagram=True)
        self._stop = threading.Event()
        self._handlers: list[Callable[[Received], None]] = []
        self._thread = threading.Thread(target=self._rx_loop, daemon=True)

    def start(self) -> MavSocket:
        """Start the receive thread."""
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the thread and close the socket."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2)
        self.sock.close()

    def __enter__(self) -> MavSocket:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def on_receive(self, handler: Callable[[Received], None]) -> None:
        """Call ``handler`` (on the receive thread) for every frame."""
        self._handlers.append(handler)

    def pack(self, msg: Any) -> bytes:
        """Encode ``msg`` with this socket's identity and next sequence number."""
        with self._lock:
            return pack(self.mav, msg, self.seq_stride)

    def send(self, msg: Any) -> bytes:
        """Encode and send ``msg``; return the bytes sent."""
        frame = self.pack(msg)
        self.send_raw(frame)
        return frame

    def send_raw(self, data: bytes) -> None:
        """Send ``data`` as one datagram."""
        if self.peer is not None:
            self.sock.sendto(data, self.peer)

    def _rx_loop(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            now = time.monotonic()
            if self.peer is None or self.follow_sender:
                self.peer = addr
            frames = self._framer.feed(data)
            with self._lock:
                self.datagrams.append(data)
                items = [Received(now, f.raw, f.msg) for f in frames]
                self.received.extend(items)
            for item in items:
                for handler in self._handlers:
                    handler(item)

    def messages(self, mtype: str | None = None, since: float = -math.inf) -> list[Received]:
        """Frames received so far (of type ``mtype``, after ``since``)."""
        with self._lock:
            return [
                r
                for r in self.received
                if r.t >= since and (mtype is None or r.msg.get_type() == mtype)
            ]

    def wait_for(
        self,
        mtype: str,
        predicate: Callable[[Any], bool] = lambda m: True,
        *,
        timeout: float = 5.0,
        since: float = -math.inf,
    ) -> Received:
        """First frame of ``mtype`` matching ``predicate`` (waits up to ``timeout``)."""

        def find() -> Received | None:
            return next((r for r in self.messages(mtype, since) if predicate(r.msg)), None)

        return wait_until(find, timeout, f"{mtype} at port {self.port}")


class FakeAutopilot(MavSocket):
    """A PX4-like flight controller: HEARTBEAT with a mode, DO_SET_MODE with COMMAND_ACK.

    Parameters
    ----------
    router_port
        The router's ``udpin`` FC port (this fake sends to it).
    sysid
        Vehicle system id (component 1).
    mode
        Initial PX4 ``custom_mode``.
    heartbeat_s
        Heartbeat period (PX4 sends 1 Hz; tests use faster to see modes quickly).

    Attributes
    ----------
    armed : bool
        Cleared by COMPONENT_ARM_DISARM with param1 0 (a force-disarm too), set by 1.
    """

    def __init__(
        self,
        router_port: int,
        sysid: int = 1,
        mode: int = FlightMode.HOLD.custom_mode,
        heartbeat_s: float = 0.05,
    ) -> None:
        super().__init__(sysid, 1, (LOOPBACK, router_port))
        self.mode = mode
        self.armed = True
        self.heartbeat_s = heartbeat_s
        self.mode_commands: list[Received] = []
        self.accept_mode_changes = True
        self.on_receive(self._handle)
        self._hb_thread = threading.Thread(target=self._hb_loop, daemon=True)

    def start(self) -> FakeAutopilot:
        super().start()
        self._hb_thread.start()
        return self

    def __enter__(self) -> FakeAutopilot:
        return self.start()

    def close(self) -> None:
        self._stop.set()
        if self._hb_thread.is_alive():
            self._hb_thread.join(timeout=2)
        super().close()

    def heartbeat(self) -> None:
        """Send one HEARTBEAT now."""
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        self.send(
            mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_QUADROTOR,
                mavlink.MAV_AUTOPILOT_PX4,
                base,
                self.mode,
                mavlink.MAV_STATE_ACTIVE,
                3,
            )
        )

    def _hb_loop(self) -> None:
        while not self._stop.wait(self.heartbeat_s):
            with contextlib.suppress(OSError):
                self.heartbeat()

    def _handle(self, r: Received) -> None:
        msg = r.msg
        if msg.get_type() in ("COMMAND_LONG", "COMMAND_INT") and (
            msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
        ):
            self.armed = msg.param1 == 1  # param2 21196 forces it in the air
            return
        if msg.get_type() == "SET_MODE":
            self.mode = msg.custom_mode
            return
        if msg.get_type() == "COMMAND_LONG" and msg.command == mavlink.MAV_CMD_DO_SET_MODE:
            self.mode_commands.append(r)
            ok = self.accept_mode_changes
            if ok:
                self.mode = encode_custom_mode(int(msg.param2) & 0xFF, int(msg.param3) & 0xFF)
            hdr = msg.get_header()
            self.send(
                mavlink.MAVLink_command_ack_message(
                    msg.command,
                    mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_DENIED,
                    0,
                    0,
                    hdr.srcSystem,
                    hdr.srcComponent,
                )
            )
            if ok:
                self.heartbeat()


@dataclass
class SetpointPlan:
    """What a :class:`FakeGroundStation` sends: ``live``, ``frozen`` or ``silent`` setpoints.

    ``last_changed_t`` / ``last_heartbeat_t``: when the last changed setpoint /
    heartbeat left (``time.monotonic``).
    """

    mode: str = "live"
    rate_hz: float = 100.0
    heartbeat: bool = True
    heartbeat_period_s: float = 1.0
    last_changed_t: float = field(default=-math.inf)
    last_heartbeat_t: float = field(default=-math.inf)


class FakeGroundStation(MavSocket):
    """A ground station streaming SET_ATTITUDE_TARGET and HEARTBEAT.

    ``plan.mode``: ``live`` (content changes every tick), ``frozen`` (the last
    setpoint re-sent, like MAVSDK's 50 ms timer) or ``silent``.
    ``plan.last_changed_t`` records when the last *changed* setpoint left.
    """

    def __init__(
        self,
        sysid: int = 245,
        compid: int = 190,
        target_sysid: int = 1,
        port: int = 0,
        *,
        key: bytes | None = None,
        link_id: int = 0,
    ) -> None:
        super().__init__(sysid, compid, None, port, key=key, link_id=link_id)
        self.target_sysid = target_sysid
        self.plan = SetpointPlan(mode="silent")
        self.thrust = 0.5
        self._tick = 0
        self._tx = threading.Thread(target=self._tx_loop, daemon=True)

    def start(self) -> FakeGroundStation:
        super().start()
        self._tx.start()
        return self

    def __enter__(self) -> FakeGroundStation:
        return self.start()

    def close(self) -> None:
        self._stop.set()
        if self._tx.is_alive():
            self._tx.join(timeout=2)
        super().close()

    def setpoint(self, thrust: float, time_boot_ms: int) -> Any:
        """A SET_ATTITUDE_TARGET for this fake's target."""
        return mavlink.MAVLink_set_attitude_target_message(
            time_boot_ms, self.target_sysid, 1, 7, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, thrust
        )

    def enter_offboard(self, timeout_s: float = 10.0) -> Received:
        """Ask for OFFBOARD until it is accepted; the accepting COMMAND_ACK.

        PX4 (and the emulated one) refuses OFFBOARD until it has received a live
        setpoint stream, and a router whose watchdog tripped drops commands until a
        signed live stream is back: right after a stream starts, the first request can
        be refused or go unanswered. Asked again after each refusal, or after a second
        without an answer, as a ground station would, until ``timeout_s``.
        """
        deadline = time.monotonic() + timeout_s
        result = "no answer"
        while time.monotonic() < deadline:
            t = time.monotonic()
            self.request_offboard()
            try:
                ack = self.wait_for(
                    "COMMAND_ACK",
                    lambda m: m.command == mavlink.MAV_CMD_DO_SET_MODE,
                    timeout=1.0,
                    since=t,
                )
            except TimeoutError:
                continue  # dropped (a locked router): that second was the wait
            if ack.msg.result == mavlink.MAV_RESULT_ACCEPTED:
                return ack
            result = f"result {ack.msg.result}"
            # Refused at once: ask again at the vehicle's next heartbeat.
            self.wait_for(
                "HEARTBEAT", lambda m: m.autopilot != mavlink.MAV_AUTOPILOT_INVALID, since=ack.t
            )
        raise AssertionError(f"OFFBOARD not accepted within {timeout_s} s ({result})")

    def request_offboard(self) -> bytes:
        """Send DO_SET_MODE OFFBOARD (as MAVSDK's ``offboard.start()``)."""
        return self.send(
            mavlink.MAVLink_command_long_message(
                self.target_sysid,
                1,
                mavlink.MAV_CMD_DO_SET_MODE,
                0,
                float(BASE_MODE_CUSTOM_ARMED),
                float(MainMode.OFFBOARD),
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            )
        )

    def _tx_loop(self) -> None:
        t0 = time.monotonic()
        next_hb = t0
        next_sp = t0
        while not self._stop.is_set():
            now = time.monotonic()
            if self.peer is None:
                self._stop.wait(0.01)
                continue
            plan = self.plan
            try:
                if plan.heartbeat and now >= next_hb:
                    self.send(
                        mavlink.MAVLink_heartbeat_message(
                            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
                        )
                    )
                    plan.last_heartbeat_t = time.monotonic()
                    next_hb = now + plan.heartbeat_period_s
                if now >= next_sp:
                    next_sp += 1.0 / plan.rate_hz
                    if next_sp < now:
                        next_sp = now + 1.0 / plan.rate_hz
                    ms = int((now - t0) * 1000)
                    if plan.mode == "live":
                        self._tick += 1
                        self.thrust = 0.5 + 0.001 * (self._tick % 100)
                        self.send(self.setpoint(self.thrust, ms))
                        plan.last_changed_t = time.monotonic()
                    elif plan.mode == "frozen":
                        self.send(self.setpoint(self.thrust, ms))
            except OSError:
                pass
            self._stop.wait(max(0.0, min(next_sp, next_hb) - time.monotonic()))


_READY_LINE = re.compile(rf"^{re.escape(READY)} (?P<fields>.*)$")


class RouterProcess(ChildProcess):
    """``python -m onboard.cli router ...`` as a child process.

    Entering waits for the ready line and parses the bound addresses; leaving
    stops it (SIGTERM to its process group, then SIGKILL), so no router outlives
    a failed test. Its stdout and stderr are kept (:meth:`log`).

    Parameters
    ----------
    args
        Arguments after ``router``.
    ready_timeout
        How long the child may take to print ``onboard: ready``.
    prefix
        Run it under this command (``["ip", "netns", "exec", "tl-v1"]``: in a namespace).
    """

    def __init__(
        self, args: Sequence[str], ready_timeout: float = 20.0, prefix: Sequence[str] = ()
    ) -> None:
        super().__init__(
            "onboard router",
            [*prefix, sys.executable, "-m", "onboard.cli", "router", *args],
            keep_lines=20_000,
        )
        self.ready_timeout = ready_timeout
        self.local_address = ""
        self.network_addresses: list[str] = []
        self.signing = ""

    @property
    def fc_address(self) -> str:
        """The router's local endpoint (the FC in the vehicle role)."""
        return self.local_address

    @property
    def gcs_addresses(self) -> list[str]:
        """The router's network endpoints (the ground stations in the vehicle role)."""
        return self.network_addresses

    @property
    def local_port(self) -> int:
        """Port of the router's local endpoint."""
        return int(self.local_address.rsplit(":", 1)[1])

    @property
    def network_port(self) -> int:
        """Port of the router's first network endpoint."""
        return int(self.network_addresses[0].rsplit(":", 1)[1])

    @property
    def fc_port(self) -> int:
        """Port of the router's FC endpoint."""
        return self.local_port

    def __enter__(self) -> RouterProcess:
        self.start()
        try:
            ready = self.wait_line(_READY_LINE, self.ready_timeout)
        except BaseException:
            self.stop()
            raise
        line = parse_ready_line(ready.group(0))
        assert line is not None, ready.group(0)
        self.local_address = line.local
        self.network_addresses = list(line.network)
        self.signing = "on" if line.signing else "off"
        return self

    def log(self) -> str:
        """What the child printed so far (stdout and stderr)."""
        return "\n".join(self.output())

    def stop(self, timeout_s: float = 10.0, sig: int = signal.SIGTERM) -> int | None:
        """Send ``sig`` (SIGKILL after ``timeout_s``) and wait; its exit code."""
        return super().stop(timeout_s, sig)


@contextlib.contextmanager
def pty_pair() -> Iterator[tuple[int, str]]:
    """A raw pseudo-terminal: ``(master_fd, slave_path)``; closed on exit."""
    import tty

    master, slave = os.openpty()
    tty.setraw(master)
    path = os.ttyname(slave)
    os.close(slave)
    try:
        yield master, path
    finally:
        with contextlib.suppress(OSError):
            os.close(master)


# -- an attacker on the network side, as a process of its own ----------------------------

ATTACKS = (
    "force-disarm",
    "force-disarm-int",
    "disarm",
    "arm",
    "mode-land",
    "set-mode-land",
    "setpoints",
    "takeover",
    "replay",
    "telemetry",
)


def _attack_frames(what: str, target: int, i: int) -> list[Any]:
    """The messages of one round of attack ``what`` (round ``i``)."""
    arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    land = FlightMode.LAND
    if what == "force-disarm":  # the in-air force-disarm: param2 21196
        return [mavlink.MAVLink_command_long_message(target, 1, arm, 0, 0, 21196, 0, 0, 0, 0, 0)]
    if what == "force-disarm-int":
        return [
            mavlink.MAVLink_command_int_message(
                target, 1, 0, arm, 0, 0, 0.0, 21196.0, 0, 0, 0, 0, 0.0
            )
        ]
    if what == "disarm":
        return [mavlink.MAVLink_command_long_message(target, 1, arm, 0, 0, 0, 0, 0, 0, 0, 0)]
    if what == "arm":
        return [mavlink.MAVLink_command_long_message(target, 1, arm, 0, 1, 0, 0, 0, 0, 0, 0)]
    if what == "mode-land":
        return [
            mavlink.MAVLink_command_long_message(
                target, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                float(BASE_MODE_CUSTOM_ARMED), float(land.main), float(land.sub), 0, 0, 0, 0,
            )
        ]  # fmt: skip
    if what == "set-mode-land":
        return [mavlink.MAVLink_set_mode_message(target, BASE_MODE_CUSTOM_ARMED, land.custom_mode)]
    if what == "telemetry":  # to the ground station: the vehicle disarmed in LAND, 5 m away
        return [
            mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, land.custom_mode,
                mavlink.MAV_STATE_ACTIVE, 3,
            ),
            mavlink.MAVLink_local_position_ned_message(i, 5.0, 5.0, -5.0, 3.0, 0.0, 0.0),
        ]  # fmt: skip
    setpoint = mavlink.MAVLink_set_attitude_target_message(
        i,
        target,
        1,
        7,
        [1.0, 0.0, 0.0, 0.0],
        0,
        0,
        0,
        1e-4 * (i % 100),  # thrust ~0: a fall
    )
    if what == "setpoints":
        return [setpoint]
    if what == "takeover":
        out: list[Any] = [setpoint]
        if i % 10 == 0:
            out.append(
                mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
                )
            )
        if i % 20 == 10:
            out.append(
                mavlink.MAVLink_command_long_message(
                    target, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                    float(BASE_MODE_CUSTOM_ARMED), float(MainMode.OFFBOARD), 0, 0, 0, 0, 0,
                )
            )  # fmt: skip
        return out
    raise ValueError(f"unknown attack {what!r}")


def attack(argv: Sequence[str]) -> int:
    """``mavfakes.py attack``: send an attack from this process and say how many datagrams."""
    import argparse

    p = argparse.ArgumentParser(prog="attack")
    p.add_argument("what", choices=ATTACKS)
    p.add_argument("--to", required=True, help="HOST:PORT of the router's network side")
    p.add_argument("--sysid", type=int, default=245, help="the identity to claim")
    p.add_argument("--compid", type=int, default=190)
    p.add_argument("--target", type=int, default=1, help="the vehicle's sysid")
    p.add_argument("--count", type=int, default=1, help="rounds")
    p.add_argument("--rate", type=float, default=100.0, help="rounds per second")
    p.add_argument("--key-hex", help="sign with this key (not the fleet's: a wrong key)")
    p.add_argument("--frames", help="replay: a file of captured datagrams, one hex per line")
    args = p.parse_args(argv)
    host, port = args.to.rsplit(":", 1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    key = bytes.fromhex(args.key_hex) if args.key_hex else None
    mav = mavlink.MAVLink(None, srcSystem=args.sysid, srcComponent=args.compid)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 66
    sent = 0
    if args.what == "replay":
        with open(args.frames, encoding="ascii") as f:
            datagrams = [bytes.fromhex(line) for line in f if line.strip()]
    else:
        datagrams = []
    t0 = time.monotonic()
    for i in range(args.count):
        deadline = t0 + i / args.rate
        while (delay := deadline - time.monotonic()) > 0:
            time.sleep(delay)
        if args.what == "replay":
            batch = datagrams
        else:
            batch = [pack(mav, m) for m in _attack_frames(args.what, args.target, i)]
        for d in batch:
            sock.sendto(d, (host, int(port)))
            sent += 1
    print(f"attack: sent {sent} datagrams", flush=True)
    return 0


def run_attack(what: str, to: tuple[str, int], *args: str, timeout: float = 30.0) -> int:
    """Run an attack in a process of its own; the number of datagrams it sent."""
    import subprocess

    proc = subprocess.run(
        [sys.executable, __file__, "attack", what, "--to", f"{to[0]}:{to[1]}", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    if proc.returncode != 0:
        raise RuntimeError(f"attack {what} failed ({proc.returncode}):\n{proc.stderr}")
    m = re.search(r"attack: sent (\d+) datagrams", proc.stdout)
    assert m is not None, proc.stdout
    return int(m.group(1))


if __name__ == "__main__":
    if sys.argv[1:2] == ["attack"]:
        sys.exit(attack(sys.argv[2:]))
    sys.exit(f"usage: {sys.argv[0]} attack WHAT --to HOST:PORT ...")
