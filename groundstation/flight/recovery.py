"""``policy.stale_telemetry = "resume"``: hold through a lost link, then carry on.

A WiFi blackout, a dead ground router or a vehicle held by its router's watchdog
end in both vehicles holding (the routers' watchdogs trip 0.3 s after the last
setpoint; the station commands hold too, and keeps asking until it is heard). With
``resume`` the flight does not end there: :func:`recover` waits until both links
are back -- fresh telemetry from both, connected, armed and in the air, for
``policy.resume_after_s`` -- then streams setpoints holding where the vehicles are,
asks for OFFBOARD again (a signed router lets a fresh signed stream take over after
a trip; an ``--insecure`` one never does, and the flight ends), ramps back to the
target the loop held when the link went -- or, inside a transport whose reference
still moves, plans that reference again from where the vehicles hold -- and hands
the flight back to the phase it interrupted. Links not back within
``policy.resume_timeout_s`` end the flight in ``policy.abort_action`` (the vehicles
keep holding on their own meanwhile).
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Awaitable, Callable, Sequence
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from groundstation.errors import TwinLiftError
from groundstation.flight.config import AbortAction, FlightConfig, PolicyAction
from groundstation.flight.phases import EventKind, FlightState, Phase, StopFlight
from groundstation.flight.vehicle_link import LandedState, StateSample, VehicleStatus
from groundstation.flight.vehicle_watch import Expectations
from twinlift.px4 import FlightMode

__all__ = ["RecoverableFlight", "recover"]

Vec = NDArray[np.float64]

#: How long the vehicles may take to be back in OFFBOARD once asked.
OFFBOARD_WAIT_S = 5.0


class _Vehicle(Protocol):
    @property
    def index(self) -> int: ...

    @property
    def status(self) -> VehicleStatus: ...

    @property
    def state(self) -> StateSample | None: ...

    async def set_mode(self, mode: FlightMode) -> None: ...

    async def hold(self) -> None: ...


class _Loop(Protocol):
    target: tuple[Vec, Vec] | None
    reference: Any

    def set_target(self, xi1_d: Any, xi2_d: Any) -> None: ...

    def set_reference(self, reference: Any) -> None: ...


class RecoverableFlight(Protocol):
    """What :func:`recover` needs of the phase sequencer."""

    config: FlightConfig
    state: FlightState

    @property
    def vehicles(self) -> Sequence[_Vehicle]: ...

    @property
    def expect(self) -> Expectations: ...

    @property
    def loop(self) -> Any: ...

    def enter(self, phase: Phase, **fields: Any) -> None: ...

    def check(self) -> None: ...

    async def stop_loop(self) -> None: ...

    def restart_loop(self) -> None: ...

    def event(self, kind: str, **fields: Any) -> None: ...

    async def ramp(self, a: tuple[Vec, Vec], b: tuple[Vec, Vec]) -> None: ...

    # The transport, to plan it again from where the vehicles are (a PhaseSequencer's).
    transport: Any
    reference: Any
    reference_t0: float
    transport_end: float

    async def plan_transport(self, start: Vec) -> Any: ...


def _fresh(v: _Vehicle, now: float, max_age: float) -> bool:
    st, s = v.status, v.state
    return (
        s is not None
        and now - s.t_mono <= max_age
        and st.connected
        and st.armed
        and st.landed_state is not LandedState.ON_GROUND
    )


async def _keep_asking(
    command: Callable[[_Vehicle], Awaitable[None]], vehicles: Sequence[_Vehicle]
) -> None:
    """Send ``command`` to each vehicle until it is acknowledged (the link may be down)."""

    async def one(v: _Vehicle) -> None:
        while True:
            try:
                await command(v)
                return
            except TwinLiftError:
                await asyncio.sleep(0.2)

    await asyncio.gather(*(one(v) for v in vehicles))


async def recover(flight: RecoverableFlight, reason: str) -> float:
    """Hold, wait for both links, take offboard again (see the module); the seconds it took.

    Raises
    ------
    StopFlight
        The links did not come back in time, OFFBOARD was refused, or the operator
        stopped the flight meanwhile.
    """
    policy = flight.config.policy
    limits = flight.config.limits
    t0 = time.monotonic()
    interrupted = flight.state.phase
    loop = flight.loop
    target = loop.target if loop is not None else None
    reference = loop.reference if loop is not None else None
    flight.enter(Phase.RECOVER, reason=reason)
    flight.event(
        EventKind.POLICY,
        reason=f"{reason}: both vehicles hold; resuming once both links are back "
        f"(policy.stale_telemetry = resume, within {policy.resume_timeout_s:g} s)",
    )
    await flight.stop_loop()
    flight.expect.offboard = False
    vehicles = list(flight.vehicles)
    holding = asyncio.create_task(_keep_asking(lambda v: v.hold(), vehicles))
    try:
        await _wait_for_links(flight, t0, reason)
    finally:
        holding.cancel()
        with contextlib.suppress(BaseException):
            await holding
    back = time.monotonic()
    flight.event(
        EventKind.INFO,
        message=f"both links back after {back - t0:.2f} s; taking OFFBOARD again",
    )
    positions = []
    for v in vehicles:
        s = v.state
        assert s is not None  # _wait_for_links saw fresh telemetry
        positions.append(np.asarray(s.position, dtype=float).copy())
    here = (positions[0], positions[1])
    assert loop is not None
    loop.set_target(*here)
    flight.restart_loop()
    await _sleep_checked(flight, flight.config.flight.offboard_warmup_s)
    await _offboard(flight, vehicles, reason)
    flight.expect.offboard = True
    replanned = await _replanned(flight, interrupted, here)
    if replanned is None:
        if target is not None:
            await flight.ramp(here, target)
        if reference is not None:
            loop.set_reference(reference)
    flight.state.phase = interrupted
    loop.phase = interrupted
    took = time.monotonic() - t0
    flight.event(
        EventKind.INFO,
        message=f"resumed {interrupted} after {took:.2f} s (telemetry age limit "
        f"{limits.telemetry_max_age_s:g} s)"
        + ("" if replanned is None else f"; {replanned['description']} re-planned from here"),
        **({} if replanned is None else {"reference": replanned}),
    )
    return took


async def _replanned(
    flight: RecoverableFlight, interrupted: Phase, here: tuple[Vec, Vec]
) -> dict[str, Any] | None:
    """A transport's moving reference planned again from where the vehicles hold, or None.

    Its clock ran on through the hold: flown again, it would jump the vehicles to where
    it is by now. Planned again from here (off the loop, with a fresh controller, as at
    the transport's start), it starts where they are. A reference that has ended, a
    ``step``'s or one with waypoint holds is restored as it was. What the log keeps of
    the new reference (``describe``), None when not re-planned.
    """
    loop, ref = flight.loop, flight.reference
    if interrupted is not Phase.TRANSPORT or ref is None or flight.transport.holds:
        return None
    now = time.monotonic()
    if ref.end_time <= 0.0 or now - flight.reference_t0 >= ref.end_time:
        return None
    start = np.concatenate(here)
    try:
        prepared = await flight.plan_transport(start)
    except StopFlight as e:  # not from here: fly on as before (the old reference's end holds)
        flight.event(EventKind.WARNING, message=f"the transport not re-planned: {e.reason}")
        return None
    fresh = prepared.reference
    t_mono = loop.restart(controller=prepared.controller, reference=fresh)
    flight.reference, flight.reference_t0 = fresh, t_mono
    flight.transport_end = max(flight.transport_end, t_mono + fresh.end_time)
    return dict(flight.transport.describe(fresh, start))


async def _wait_for_links(flight: RecoverableFlight, t0: float, reason: str) -> None:
    policy, limits = flight.config.policy, flight.config.limits
    deadline = t0 + policy.resume_timeout_s
    fresh_since: float | None = None
    while True:
        _check(flight)
        now = time.monotonic()
        if all(_fresh(v, now, limits.telemetry_max_age_s * 4) for v in flight.vehicles):
            fresh_since = now if fresh_since is None else fresh_since
            if now - fresh_since >= policy.resume_after_s:
                return
        else:
            fresh_since = None
        if now > deadline:
            raise StopFlight(
                PolicyAction.ABORT,
                policy.abort_action,
                f"{reason}; links not back within policy.resume_timeout_s "
                f"{policy.resume_timeout_s:g} s",
            )
        await asyncio.sleep(0.02)


async def _offboard(flight: RecoverableFlight, vehicles: Sequence[_Vehicle], reason: str) -> None:
    asking = asyncio.create_task(_keep_asking(lambda v: v.set_mode(FlightMode.OFFBOARD), vehicles))
    try:
        deadline = time.monotonic() + OFFBOARD_WAIT_S
        while not all(v.status.in_offboard for v in vehicles):
            _check(flight)
            if time.monotonic() > deadline:
                modes = [v.status.flight_mode.name for v in vehicles]
                raise StopFlight(
                    PolicyAction.HOVER,
                    AbortAction.HOLD,
                    f"{reason}; OFFBOARD refused after the link came back (modes {modes}; "
                    "an --insecure router never lets a station take over after a trip)",
                )
            await asyncio.sleep(0.02)
    finally:
        asking.cancel()
        with contextlib.suppress(BaseException):
            await asking


async def _sleep_checked(flight: RecoverableFlight, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        _check(flight)
        await asyncio.sleep(0.02)


def _check(flight: RecoverableFlight) -> None:
    """The sequencer's checks; anything they raise ends the recovery (no nested one)."""
    try:
        flight.check()
    except StopFlight as e:  # as it says, but never a resume
        if e.kind is PolicyAction.RESUME:
            raise StopFlight(PolicyAction.HOVER, AbortAction.HOLD, e.reason) from e
        raise
    except Exception as e:
        raise StopFlight(PolicyAction.ABORT, flight.config.policy.abort_action, str(e)) from e
