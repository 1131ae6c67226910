"""The MAVSDK 4 vehicle link against a minimal PX4-like fake (pymavlink over loopback UDP).

The fake speaks just enough PX4 for MAVSDK: heartbeats with PX4 custom modes,
LOCAL_POSITION_NED, ATTITUDE_QUATERNION, COMMAND_ACK for arm / set mode / land.
It records every SET_ATTITUDE_TARGET it receives with its arrival time.
"""

from __future__ import annotations

import asyncio
import math
import os
import socket
import threading
import time

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mav  # noqa: E402

from groundstation.core.frames import (  # noqa: E402
    q_enu_flu_to_ned_frd,
    q_ned_frd_to_enu_flu,
    quat_from_euler_ned,
)
from groundstation.flight.vehicle_link import (  # noqa: E402
    COMMAND_ATTEMPTS,
    VehicleCommandError,
    VehicleConnectError,
    VehicleLinkError,
    VehicleLinks,
)
from twinlift.px4 import FlightMode  # noqa: E402

pytestmark = pytest.mark.timeout(60)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class FakePx4:
    """A PX4-like autopilot in a thread: enough MAVLink for MAVSDK's telemetry and commands."""

    def __init__(self, gcs_port: int, sysid: int, *, refuse: set[int] = frozenset()) -> None:
        self.sysid = sysid
        self.refuse = set(refuse)
        #: Commands to ignore (no ack), with how many of their copies: a lossy uplink.
        self.deaf: dict[int, float] = {}
        self.position_ned = (1.0, 2.0, -3.0)
        self.velocity_ned = (0.1, 0.2, -0.3)
        self.q_ned = quat_from_euler_ned(0.1, -0.2, 0.3)
        self.armed = False
        self.mode = (4, 3)  # AUTO.LOITER
        self.setpoints: list[tuple[float, object]] = []
        self.commands: list[int] = []
        self.command_params: list[tuple[int, list[float]]] = []
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", 0))
        self._sock.settimeout(0.005)
        self._dst = ("127.0.0.1", gcs_port)
        sock, dst = self._sock, self._dst

        class _Out:
            def write(self, b: bytes) -> None:
                sock.sendto(b, dst)

        self._mav = mav.MAVLink(_Out(), srcSystem=sysid, srcComponent=1)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> FakePx4:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)
        self._sock.close()

    def _run(self) -> None:
        t0 = time.monotonic()
        next_hb = next_tel = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 0.2
                base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                if self.armed:
                    base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
                custom = (self.mode[0] << 16) | (self.mode[1] << 24)
                self._mav.heartbeat_send(
                    mav.MAV_TYPE_QUADROTOR,
                    mav.MAV_AUTOPILOT_PX4,
                    base,
                    custom,
                    mav.MAV_STATE_ACTIVE,
                )
            if now >= next_tel:
                next_tel = now + 0.02
                ms = int((now - t0) * 1000)
                self._mav.local_position_ned_send(ms, *self.position_ned, *self.velocity_ned)
                self._mav.attitude_quaternion_send(ms, *[float(c) for c in self.q_ned], 0, 0, 0)
            try:
                data, _ = self._sock.recvfrom(4096)
            except (TimeoutError, OSError):
                continue
            arrival = time.monotonic()
            for msg in self._mav.parse_buffer(data) or []:
                self._handle(msg, arrival)

    def _handle(self, msg, arrival: float) -> None:
        kind = msg.get_type()
        if kind == "SET_ATTITUDE_TARGET":
            self.setpoints.append((arrival, msg))
        elif kind == "COMMAND_LONG" and msg.target_system == self.sysid:
            cmd = msg.command
            self.commands.append(cmd)
            self.command_params.append(
                (
                    cmd,
                    [
                        msg.param1,
                        msg.param2,
                        msg.param3,
                        msg.param4,
                        msg.param5,
                        msg.param6,
                        msg.param7,
                    ],
                )
            )
            if cmd in (512, 511):  # MAVSDK's own requests: ignore quietly
                return
            if self.deaf.get(cmd, 0) > 0:
                self.deaf[cmd] -= 1
                return
            result = mav.MAV_RESULT_DENIED if cmd in self.refuse else mav.MAV_RESULT_ACCEPTED
            if result == mav.MAV_RESULT_ACCEPTED:
                if cmd == 400:
                    self.armed = msg.param1 > 0.5
                elif cmd == 176:
                    self.mode = (int(msg.param2), int(msg.param3))
                elif cmd == 21:
                    self.mode = (4, 6)
            self._mav.command_ack_send(cmd, result)


@pytest.fixture
def two_fakes():
    ports = [free_udp_port(), free_udp_port()]
    with FakePx4(ports[0], 1) as f1, FakePx4(ports[1], 2, refuse={21}) as f2:
        yield ports, (f1, f2)


def _urls(ports):
    return [f"udpin://127.0.0.1:{p}" for p in ports]


async def _wait(pred, timeout=5.0):
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, "condition not met in time"
        await asyncio.sleep(0.01)


def test_telemetry_arrives_in_enu_flu(two_fakes):
    ports, (f1, f2) = two_fakes
    f2.position_ned = (-4.0, 5.0, -1.5)

    async def main():
        async with VehicleLinks(_urls(ports), (1, 2), timeout_s=10) as (v1, v2):
            await _wait(lambda: v1.state is not None and v2.state is not None and v1.attitude)
            # NED (n, e, d) -> ENU (e, n, -d)
            np.testing.assert_allclose(v1.state.position, [2.0, 1.0, 3.0], atol=1e-6)
            np.testing.assert_allclose(v1.state.velocity, [0.2, 0.1, 0.3], atol=1e-6)
            np.testing.assert_allclose(v2.state.position, [5.0, -4.0, 1.5], atol=1e-6)
            np.testing.assert_allclose(
                v1.attitude.q_enu_flu, q_ned_frd_to_enu_flu(f1.q_ned), atol=1e-6
            )
            age = time.monotonic() - v1.state.t_mono
            assert 0.0 <= age < 0.5
            await _wait(lambda: v1.status.flight_mode is FlightMode.HOLD)
            assert v1.system_id == 1 and v2.system_id == 2

    asyncio.run(main())


def test_one_setpoint_per_call_and_no_resend(two_fakes):
    ports, (f1, f2) = two_fakes
    q_enu = np.array([math.cos(0.2), 0.0, math.sin(0.2), 0.0])  # pitch about ENU y
    q_ned = q_enu_flu_to_ned_frd(q_enu)

    async def main():
        async with VehicleLinks(_urls(ports), (1, 2), timeout_s=10) as (v1, v2):
            for _ in range(10):
                v1.send_attitude_target(q_enu, 0.42)  # ENU/FLU in, NED/FRD on the wire
                await asyncio.sleep(0.01)
            await _wait(lambda: len(f1.setpoints) >= 10, 2.0)
            stopped = time.monotonic()
            # A stalled sender sends nothing: MAVSDK's offboard re-send timer is not in play.
            await asyncio.sleep(0.3)
            late = [t for t, _ in f1.setpoints if t > stopped + 0.02]
            assert late == []
            assert len(f1.setpoints) == 10 and f2.setpoints == []
            msg = f1.setpoints[-1][1]
            np.testing.assert_allclose(msg.q, q_ned, atol=1e-6)
            assert msg.thrust == pytest.approx(0.42, abs=1e-6)
            assert msg.type_mask == 7 and msg.target_system == 1
            with pytest.raises(VehicleLinkError, match="thrust"):
                v1.send_attitude_target(q_enu, 1.5)
            with pytest.raises(VehicleLinkError, match="quaternion"):
                v1.send_attitude_target([math.nan, 0, 0, 0], 0.5)

    asyncio.run(main())


def test_the_streams_the_station_never_reads_are_turned_off(two_fakes):
    """ODOMETRY, ATTITUDE and GLOBAL_POSITION_INT: SET_MESSAGE_INTERVAL -1 to each vehicle."""
    from groundstation.flight.vehicle_link import UNUSED_STREAMS

    ports, fakes = two_fakes

    def silenced(f):
        return {int(p[0]) for c, p in f.command_params if c == 511 and p[1] == -1.0}

    async def main():
        async with VehicleLinks(_urls(ports), (1, 2), timeout_s=10):
            await _wait(lambda: all(silenced(f) == set(UNUSED_STREAMS) for f in fakes))

    asyncio.run(main())
    assert set(UNUSED_STREAMS) == {
        mav.MAVLINK_MSG_ID_ODOMETRY, mav.MAVLINK_MSG_ID_ATTITUDE,
        mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    }  # fmt: skip
    # The streams it reads are asked for, never turned off.
    read = {mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION}
    assert not any(silenced(f) & read for f in fakes)


def test_commands_acked_and_refused(two_fakes):
    ports, (f1, f2) = two_fakes

    async def main():
        async with VehicleLinks(_urls(ports), (1, 2), timeout_s=10) as (v1, v2):
            await v1.arm()
            await v1.wait_for(lambda s: s.armed, 3.0, "armed")
            await v1.set_mode(FlightMode.OFFBOARD)
            await v1.wait_for(lambda s: s.flight_mode is FlightMode.OFFBOARD, 3.0, "offboard")
            # The status says it by MAVSDK's name, the log by the same word.
            assert v1.status.in_offboard and v1.status.flight_mode.name == "OFFBOARD"
            await v1.land()
            await v1.wait_for(lambda s: s.flight_mode is FlightMode.LAND, 3.0, "land")
            with pytest.raises(VehicleCommandError, match="refused"):
                await v2.land()
            with pytest.raises(VehicleLinkError, match="vehicle 2: mode never"):
                await v2.wait_for(lambda s: s.flight_mode is FlightMode.LAND, 0.3, "mode never")

    asyncio.run(main())


def test_a_command_whose_ack_never_comes_is_sent_again_and_a_refusal_is_not(two_fakes):
    """A lost round of MAVSDK's re-sends (a lossy uplink) must not end the flight."""
    ports, (f1, f2) = two_fakes

    async def main():
        async with VehicleLinks(_urls(ports), (1, 2), timeout_s=10) as (v1, v2):
            # Never acked: sent COMMAND_ATTEMPTS rounds, then a clear error.
            f1.deaf[176] = math.inf
            with pytest.raises(VehicleCommandError, match=f"{COMMAND_ATTEMPTS} times") as lost:
                await v1.set_mode(FlightMode.OFFBOARD)
            assert lost.value.unacknowledged
            assert v1.command_retries == COMMAND_ATTEMPTS - 1
            per_round = f1.commands.count(176) / COMMAND_ATTEMPTS
            assert per_round >= 1 and per_round == int(per_round)
            # One round lost: the next one is acked, and the mode changes.
            f1.deaf[176] = per_round
            await v1.set_mode(FlightMode.OFFBOARD)
            await v1.wait_for(lambda s: s.flight_mode is FlightMode.OFFBOARD, 3.0, "offboard")
            assert v1.command_retries == COMMAND_ATTEMPTS
            # A refusal is an answer: asked once.
            with pytest.raises(VehicleCommandError, match="refused") as refused:
                await v2.land()
            assert not refused.value.unacknowledged
            assert f2.commands.count(21) == 1 and v2.command_retries == 0

    asyncio.run(main())


def test_missing_vehicle_is_named():
    port_ok, port_missing = free_udp_port(), free_udp_port()

    async def main():
        with (
            FakePx4(port_ok, 1),
            pytest.raises(
                VehicleConnectError, match=f"system 2 at udpin://127.0.0.1:{port_missing}"
            ),
        ):
            async with VehicleLinks(_urls([port_ok, port_missing]), (1, 2), timeout_s=1.5):
                pass

    asyncio.run(main())


def test_takeoff_sends_nan_for_keep_current_and_amsl_altitude(two_fakes):
    ports, (f1, f2) = two_fakes

    async def main():
        async with VehicleLinks(_urls(ports), (1, 2), timeout_s=10) as (v1, _v2):
            await v1.takeoff(490.5)
            (params,) = [p for c, p in f1.command_params if c == 22]
            # Pitch, (empty), (empty), yaw, lat, lon: NaN ("keep current / default");
            # param7 is the altitude AMSL as given.
            assert all(math.isnan(x) for x in params[:6]), params
            assert params[6] == pytest.approx(490.5)

    asyncio.run(main())


def test_connect_wait_ends_on_stop():
    port_ok, port_missing = free_udp_port(), free_udp_port()

    async def main():
        t0 = time.monotonic()
        with FakePx4(port_ok, 1), pytest.raises(VehicleConnectError, match="stopped: Ctrl-C"):
            async with VehicleLinks(
                _urls([port_ok, port_missing]),
                (1, 2),
                timeout_s=30,
                should_stop=lambda: "Ctrl-C" if time.monotonic() > t0 + 0.3 else None,
            ):
                pass
        assert time.monotonic() - t0 < 5.0

    asyncio.run(main())
