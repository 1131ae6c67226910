"""Acceptance: MAVSDK 4 (one Mavsdk, both vehicles) flies the emulator as it would PX4 SITL.

One emulator process, started on the ground: connect, see both vehicles as
connected PX4 autopilots, read telemetry, arm, start offboard with a 100 Hz
attitude stream and see both climb and tilt as commanded; stop offboard and
see the vehicles hold.
"""

from __future__ import annotations

import asyncio
import math
import time

import pytest
from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.offboard import Attitude
from mavsdk.plugins.telemetry import FlightMode, LandedState
from support.emulator import EmulatorProcess

from groundstation.core.frames import euler_from_quat_ned

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def emulator():
    with EmulatorProcess("indoor", ["--ground", "--seed", "3"]) as emu:
        yield emu


async def _until(predicate, timeout: float, what: str, period: float = 0.05):
    """Poll an async predicate until it is true, failing with ``what`` after ``timeout``."""
    deadline = time.monotonic() + timeout
    while True:
        value = await predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        await asyncio.sleep(period)


async def _connect(m: Mavsdk, ports: list[int]) -> dict[int, object]:
    for port in ports:
        await m.add_any_connection(f"udpin://0.0.0.0:{port}")

    async def both_px4():
        found = {}
        for s in await m.get_systems():
            # A system can appear before its first heartbeat: wait for connected AND PX4.
            if await s.is_connected() and await s.autopilot_type() == Autopilot.PX4:
                found[await s.get_system_id()] = s
        return found if {1, 2} <= set(found) else None

    return await _until(both_px4, 20.0, "both vehicles connected as PX4")


async def _stream(offboards, attitudes, duration: float, rate_hz: float = 100.0) -> int:
    """Send each vehicle its attitude at ``rate_hz`` on a deadline schedule; return ticks."""
    period = 1.0 / rate_hz
    t0 = time.monotonic()
    k = 0
    while time.monotonic() - t0 < duration:
        await asyncio.gather(
            *(o.set_attitude(a) for o, a in zip(offboards, attitudes, strict=True))
        )
        k += 1
        await asyncio.sleep(max(0.0, t0 + k * period - time.monotonic()))
    return k


async def _fly(emu: EmulatorProcess) -> dict[str, object]:
    import mavsdk as sdk

    sdk.log_subscribe(lambda *_a: True)  # keep MAVSDK's logs off stdout
    out: dict[str, object] = {}
    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as m:
        systems = await _connect(m, emu.gcs_ports)
        sys1, sys2 = systems[1], systems[2]
        tel = [TelemetryAsync(sys1), TelemetryAsync(sys2)]
        act = [ActionAsync(sys1), ActionAsync(sys2)]
        off = [OffboardAsync(sys1), OffboardAsync(sys2)]
        par = [ParamAsync(sys1), ParamAsync(sys2)]

        # Telemetry: position from LOCAL_POSITION_NED, landed state, health, mode.
        async def on_ground_and_healthy():
            states = [await t.landed_state() for t in tel]
            health = [await t.health() for t in tel]
            return all(s == LandedState.ON_GROUND for s in states) and all(
                h.is_local_position_ok and h.is_armable for h in health
            )

        await _until(on_ground_and_healthy, 10.0, "landed, healthy and armable")
        start = [await t.position_velocity_ned() for t in tel]
        out["start_down"] = [s.position.down_m for s in start]
        out["hover"] = [await p.get_param_float("MPC_THR_HOVER") for p in par]
        out["loss_action"] = await par[0].get_param_int("COM_OBL_RC_ACT")
        await par[1].set_param_float("MPC_XY_P", 1.1)  # MAVSDK waits for the PARAM_VALUE echo
        out["xy_p"] = [await p.get_param_float("MPC_XY_P") for p in par]

        for a in act:
            await a.arm()

        async def armed():
            return all([await t.armed() for t in tel])

        await _until(armed, 5.0, "both armed (heartbeat)")

        # Offboard needs a live stream first, as on PX4.
        climb = [Attitude(0.0, 0.0, 0.0, 0.7), Attitude(0.0, 0.0, 0.0, 0.7)]
        await _stream(off, climb, 0.3)
        for o in off:
            await o.start()

        async def offboard():
            return all([await t.flight_mode() == FlightMode.OFFBOARD for t in tel])

        await _until(offboard, 3.0, "OFFBOARD in the heartbeat")
        out["ticks"] = await _stream(off, climb, 2.0)
        mid = [await t.position_velocity_ned() for t in tel]
        out["climb_m"] = [
            s.position.down_m - m_.position.down_m for s, m_ in zip(start, mid, strict=True)
        ]
        # Tilt vehicle 1 (roll 8 deg) while vehicle 2 stays level: the attitude must follow.
        tilt = [Attitude(8.0, 0.0, 0.0, 0.55), Attitude(0.0, 0.0, 0.0, 0.55)]
        await _stream(off, tilt, 0.8)
        q = [await t.attitude_quaternion() for t in tel]
        out["roll_deg"] = [math.degrees(euler_from_quat_ned((x.w, x.x, x.y, x.z))[0]) for x in q]

        for o in off:
            await o.stop()  # MAVSDK asks for AUTO.LOITER

        async def holding():
            return all([await t.flight_mode() == FlightMode.HOLD for t in tel])

        await _until(holding, 3.0, "HOLD after offboard stop")
        out["in_air"] = [await t.landed_state() for t in tel]
    return out


def test_mavsdk_flies_both_vehicles(emulator: EmulatorProcess) -> None:
    out = asyncio.run(asyncio.wait_for(_fly(emulator), 90.0))
    # What the parameters say is what the world's thrust model and the failsafe default are.
    assert all(0.3 < h < 0.6 for h in out["hover"]), out["hover"]
    assert out["loss_action"] == 5  # PX4 encoding: Hold
    assert out["xy_p"] == [pytest.approx(0.95), pytest.approx(1.1)]  # set on vehicle 2 only
    assert out["ticks"] >= 150  # the 2 s stream ran near 100 Hz
    assert all(c > 0.3 for c in out["climb_m"]), out["climb_m"]  # physics responded
    assert abs(out["roll_deg"][0] - 8.0) < 2.5, out["roll_deg"]
    assert abs(out["roll_deg"][1]) < 2.5, out["roll_deg"]
    assert all(s == LandedState.IN_AIR for s in out["in_air"]), out["in_air"]
    stats = emulator.stop()
    assert emulator.returncode == 0
    for v in stats["vehicles"]:
        ap = v["autopilot"]
        # Our 100 Hz ticks plus MAVSDK's own 20 Hz re-sends, none refused.
        assert ap["setpoints_accepted"] >= out["ticks"], ap
        assert ap["setpoints_rejected"] == 0 and ap["failsafes"] == 0, ap
        assert v["armed"] and v["mode"] == "HOLD"
