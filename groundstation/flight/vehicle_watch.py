"""The ground station's own checks of both vehicles, every time the sequencer looks (pure).

What the station told each vehicle is an :class:`Expectations`: armed (from the
``arm`` phase on), airborne (from a hover start, or once the takeoff reached its
height), in OFFBOARD (once OFFBOARD was confirmed). Until the station itself
commands landing, holding or disarming, a vehicle that does otherwise is a fault
the mission policy acts on at once:

* **disarmed** while it should be armed (an in-air disarm: the vehicle falls);
* **landed** (``ON_GROUND``) while it should be airborne;
* **implausible telemetry** (:mod:`~groundstation.flight.plausibility`: a position or
  velocity jump physics does not allow, a forged or broken source);

each is ``policy.vehicle_fault`` (``abort``: both to ``policy.abort_action``;
``hover``: both hold). A vehicle that **left OFFBOARD** on its own (its failsafe,
a pilot) ends the flight with both holding, as before; if its router's watchdog
held it (the link was lost) and ``policy.stale_telemetry`` is ``resume``, the
flight holds and resumes once both links are back
(:mod:`~groundstation.flight.recovery`). A WiFi hop beyond the limits is
``policy.link_degraded`` (:mod:`~groundstation.flight.link_health`). The most
severe verdict wins.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

from groundstation.flight.config import AbortAction, PolicyAction, PolicyConfig
from groundstation.flight.judgement import SEVERITY
from groundstation.flight.plausibility import Implausible
from groundstation.flight.vehicle_link import LandedState, VehicleStatus

__all__ = ["Expectations", "WatchVerdict", "WatchedVehicle", "VehicleWatch"]


@dataclass
class Expectations:
    """What the station has told both vehicles to be."""

    armed: bool = False
    airborne: bool = False
    offboard: bool = False

    def released(self) -> None:
        """The station commands landing, holding or disarming: nothing is expected now."""
        self.armed = self.airborne = self.offboard = False


@dataclass(frozen=True)
class WatchVerdict:
    """What the checks want: ``kind`` (abort, hover, resume), the command, and why."""

    kind: PolicyAction
    action: AbortAction
    reason: str


class WatchedVehicle(Protocol):
    """What the checks read of a vehicle link."""

    @property
    def index(self) -> int: ...

    @property
    def status(self) -> VehicleStatus: ...

    @property
    def implausible(self) -> Sequence[Implausible]: ...


#: ``link(now)``: the link monitor's verdict (``policy.link_degraded``), None while fine.
LinkVerdict = Callable[[float], tuple[PolicyAction, str] | None]
#: ``tripped(index, now)``: whether vehicle ``index``'s router watchdog holds it now.
Tripped = Callable[[int, float], bool]


class VehicleWatch:
    """The checks of the module docstring.

    Parameters
    ----------
    policy
        The mission's ``[policy]``.
    tripped
        Whether a vehicle's router watchdog holds it (from its STATUSTEXT and
        NAMED_VALUE_INT); default: never known.
    link
        The link monitor's verdict; default: none.
    """

    def __init__(
        self,
        policy: PolicyConfig,
        *,
        tripped: Tripped | None = None,
        link: LinkVerdict | None = None,
    ) -> None:
        self.policy = policy
        self.expect = Expectations()
        self.tripped: Tripped = tripped or (lambda _i, _now: False)
        self.link: LinkVerdict = link or (lambda _now: None)
        self._seen: dict[int, Implausible | None] = {}

    def _fault(self, reason: str) -> WatchVerdict:
        p = self.policy
        kind = p.vehicle_fault
        action = AbortAction.HOLD if kind is PolicyAction.HOVER else p.abort_action
        return WatchVerdict(kind, action, f"vehicle fault: {reason}")

    def check(self, vehicles: Sequence[WatchedVehicle], now: float) -> WatchVerdict | None:
        """The most severe verdict on both vehicles now, None while all is as told."""
        verdicts: list[WatchVerdict] = []
        e = self.expect
        for v in vehicles:
            n, st = v.index + 1, v.status
            newest = v.implausible[-1] if v.implausible else None
            if newest is not None and newest is not self._seen.get(v.index):
                self._seen[v.index] = newest
                verdicts.append(self._fault(f"vehicle {n} telemetry implausible: {newest.reason}"))
            if e.armed and not st.armed:
                verdicts.append(self._fault(f"vehicle {n} disarmed without being told to"))
            if e.airborne and st.landed_state is LandedState.ON_GROUND:
                verdicts.append(self._fault(f"vehicle {n} landed without being told to"))
            if e.offboard and not st.in_offboard:
                verdicts.append(self._left_offboard(v, now))
        link = self.link(now)
        if link is not None and link[0] is not PolicyAction.CONTINUE:
            kind, reason = link
            action = AbortAction.HOLD if kind is PolicyAction.HOVER else self.policy.abort_action
            verdicts.append(WatchVerdict(kind, action, f"policy: {reason}"))
        if not verdicts:
            return None
        return max(verdicts, key=lambda d: SEVERITY[d.kind])

    def _left_offboard(self, v: WatchedVehicle, now: float) -> WatchVerdict:
        n, mode = v.index + 1, v.status.flight_mode.name
        if self.policy.stale_telemetry is PolicyAction.RESUME and self.tripped(v.index, now):
            return WatchVerdict(
                PolicyAction.RESUME,
                AbortAction.HOLD,
                f"vehicle {n} held by its router's watchdog (link lost; now {mode})",
            )
        # The autopilot (failsafe) or a pilot took over: do not fight it, hold.
        return WatchVerdict(
            PolicyAction.HOVER, AbortAction.HOLD, f"vehicle {n} left OFFBOARD (now {mode})"
        )

    def reset_seen(self, vehicles: Sequence[WatchedVehicle]) -> None:
        """Take the implausible samples so far as seen (the flight starts judging now)."""
        for v in vehicles:
            self._seen[v.index] = v.implausible[-1] if v.implausible else None
