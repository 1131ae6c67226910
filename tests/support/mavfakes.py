"""Fakes for tests and benchmarks: a PX4-like autopilot, a ground station, a router process.

All of them talk UDP on 127.0.0.1 with ports chosen by the kernel, run their
I/O on daemon threads, and are context managers that clean up on exit. The
router process is a :class:`twinlift.procs.ChildProcess`, like every daemon
TwinLift starts.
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

from onboard.cli import READY
from onboard.framing import MavFramer
from twinlift.procs import ChildProcess
from twinlift.px4 import BASE_MODE_CUSTOM_ARMED, FlightMode, MainMode, encode_custom_mode

LOOPBACK = "127.0.0.1"


@dataclass(slots=True)
class Received:
    """A frame received by a fake, with its arrival time (``time.monotonic``)."""

    t: float
    raw: bytes
    msg: Any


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
    """

    def __init__(
        self, sysid: int, compid: int, peer: tuple[str, int] | None = None, port: int = 0
    ) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, port))
        self.sock.settimeout(0.05)
        self.port: int = self.sock.getsockname()[1]
        self.peer = peer
        # Without a fixed peer: answer whoever sent last (like MAVSDK's udpin).
        self.follow_sender = peer is None
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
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
            frame = bytes(msg.pack(self.mav))
            self.mav.seq = (self.mav.seq + 1) % 256
        return frame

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
        self, sysid: int = 245, compid: int = 190, target_sysid: int = 1, port: int = 0
    ) -> None:
        super().__init__(sysid, compid, None, port)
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
    """

    def __init__(self, args: Sequence[str], ready_timeout: float = 20.0) -> None:
        super().__init__(
            "onboard router",
            [sys.executable, "-m", "onboard.cli", "router", *args],
            keep_lines=20_000,
        )
        self.ready_timeout = ready_timeout
        self.fc_address = ""
        self.gcs_addresses: list[str] = []

    @property
    def fc_port(self) -> int:
        """Port of the router's FC endpoint."""
        return int(self.fc_address.rsplit(":", 1)[1])

    def __enter__(self) -> RouterProcess:
        self.start()
        try:
            ready = self.wait_line(_READY_LINE, self.ready_timeout)
        except BaseException:
            self.stop()
            raise
        fields = dict(part.split("=", 1) for part in ready["fields"].split())
        self.fc_address = fields["fc"]
        self.gcs_addresses = fields["gcs"].split(",")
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
