"""How one vehicle's WiFi hop is doing, from both of its ends (pure: times are arguments).

The two routers of a vehicle's hop each count what reaches them, per sender
(system id, component id), from the sequence numbers the other end gives every
sender on the hop (``onboard.hop``), and measure the round trip with TIMESYNC:

* the **downlink** (vehicle -> station) from the ground router's JSON status file
  (``from_network``: ``frames``, ``lost`` over all its sources; ``foreign`` frames of
  another system id; ``signing``: ``rejected_by_reason``, ``last_rejected``;
  ``link.rtt_ms_*``);
* the **uplink** (station -> vehicle) from the vehicle router's NAMED_VALUE_INT
  (component 191): ``obr_down`` frames it received from the network and
  ``obr_nlost`` frames the hop lost on the way, ``obr_sign``, ``obr_rej``
  (unsigned + badly signed + replayed frames it refused), ``obr_wdg``, ``obr_trips``,
  ``obr_rtt``;
* **gaps**: no telemetry from the vehicle for ``gap_s``.

:class:`LinkHealth` turns those into figures over a sliding window (loss in each
direction, RTT, rejections by reason, gaps and the longest) and into
:class:`LinkNote` s for the log when something changes: frames rejected (with
who claimed to send them), frames of another system id, the vehicle router's
watchdog tripping, a gap starting and ending, the hop's signing state. The
mission policy reads :meth:`LinkHealth.degraded` (``policy.link_degraded``).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

__all__ = ["LinkNote", "LossWindow", "LinkHealth", "VEHICLE_ROUTER_COMPID"]

VEHICLE_ROUTER_COMPID = 191
#: Frames a window must hold before its loss is reported.
MIN_FRAMES = 30


@dataclass(frozen=True)
class LinkNote:
    """Something about a link worth a mission event."""

    kind: Literal["fault", "warning", "info"]
    message: str
    details: Mapping[str, Any] = field(default_factory=dict)


class LossWindow:
    """Loss over the last ``window_s`` from cumulative (frames, lost) counters."""

    def __init__(self, window_s: float = 5.0) -> None:
        self.window_s = window_s
        self._samples: deque[tuple[float, int, int]] = deque()

    def add(self, t: float, frames: int, lost: int) -> None:
        """Cumulative counters at ``t`` (a counter that went back: the far end restarted)."""
        s = self._samples
        if s and (frames < s[-1][1] or lost < s[-1][2]):
            s.clear()
        s.append((t, frames, lost))
        while len(s) > 2 and s[1][0] <= t - self.window_s:
            s.popleft()

    def loss(self) -> float | None:
        """Fraction lost over the window (None: too few frames yet)."""
        s = self._samples
        if len(s) < 2:
            return None
        frames = s[-1][1] - s[0][1]
        lost = s[-1][2] - s[0][2]
        if frames + lost < MIN_FRAMES:
            return None
        return lost / (frames + lost)


def _int(x: Any) -> int:
    return int(x) if isinstance(x, int | float) and not isinstance(x, bool) else 0


class LinkHealth:
    """One vehicle's hop (see the module docstring).

    Parameters
    ----------
    index
        0 or 1 (vehicle 1 or 2).
    sysid
        The vehicle's system id (a rejected frame claiming it is a forgery of this vehicle).
    window_s
        The loss window.
    gap_s
        No telemetry for this long is a gap.
    """

    def __init__(
        self, index: int, sysid: int, *, window_s: float = 5.0, gap_s: float = 0.5
    ) -> None:
        self.index = index
        self.sysid = sysid
        self.gap_s = gap_s
        self.down = LossWindow(window_s)
        self.up = LossWindow(window_s)
        self.rtt_ms: float | None = None
        self.rtt_ms_max: float | None = None
        #: Signing as each end reports it (None: not heard yet).
        self.ground_signing: bool | None = None
        self.vehicle_signing: bool | None = None
        self.rejected: dict[str, int] = {}
        self.last_rejected: Mapping[str, Any] | None = None
        self.foreign = 0
        #: Frames the vehicle's router refused (``obr_rej``).
        self.vehicle_rejected = 0
        self.watchdog_state: int | None = None
        self.watchdog_trips = 0
        self.gaps = 0
        self.longest_gap_s = 0.0
        self.gap_since: float | None = None
        #: The vehicle router's address, as the ground router last verified it.
        self.peer: str | None = None
        self.peer_changes = 0
        #: Datagrams the ground router dropped as its own (a port collision).
        self.own_datagrams = 0
        self._named: dict[str, int] = {}
        self._up_frames: int | None = None
        self._router_seen = False
        self._up_settle_until = -math.inf

    def ground_router_restarted(self, now: float, settle_s: float = 2.5) -> None:
        """The ground router restarted: its senders' sequences start again at 0.

        The vehicle's router counts that jump as frames lost once; its counters of the
        next ``settle_s`` start a fresh uplink window instead of counting as loss.
        """
        self.up = LossWindow(self.up.window_s)
        self.down = LossWindow(self.down.window_s)
        self._up_settle_until = now + settle_s

    @property
    def label(self) -> str:
        return f"vehicle {self.index + 1} link"

    # -- the ground router's status --------------------------------------------------------

    def router_status(self, now: float, status: Mapping[str, Any]) -> list[LinkNote]:
        """Take a ground router's JSON status (``onboard router --status-file``)."""
        notes: list[LinkNote] = []
        net = status.get("from_network")
        net = net if isinstance(net, Mapping) else {}
        self.down.add(now, _int(net.get("frames")), _int(net.get("lost")))
        foreign = _int(net.get("foreign"))
        if foreign > self.foreign:
            notes.append(
                LinkNote(
                    "warning",
                    f"{self.label}: {foreign - self.foreign} signed frames from another system "
                    f"id than {self.sysid} dropped by the ground router ({foreign} in all): a "
                    "second source on the hop (another vehicle's traffic, or a miswiring)",
                    {"foreign": foreign},
                )
            )
        self.foreign = max(self.foreign, foreign)
        looped = _int(status.get("own_datagrams"))
        if looped > self.own_datagrams:
            notes.append(
                LinkNote(
                    "warning",
                    f"{self.label}: the ground router dropped {looped - self.own_datagrams} "
                    "datagrams from its own sockets: two of its endpoints share a port (a port "
                    "collision), so it is talking to itself",
                    {"own_datagrams": looped},
                )
            )
        self.own_datagrams = max(self.own_datagrams, looped)
        link = status.get("link")
        if isinstance(link, Mapping):
            rtt = link.get("rtt_ms_last")
            self.rtt_ms = float(rtt) if isinstance(rtt, int | float) else self.rtt_ms
            top = link.get("rtt_ms_max")
            self.rtt_ms_max = float(top) if isinstance(top, int | float) else self.rtt_ms_max
        signing = status.get("signing")
        if isinstance(signing, Mapping):
            notes += self._signing(signing)
        notes += self._peer(status.get("network_links"))
        if not self._router_seen:
            self._router_seen = True
            state = "signed" if self.ground_signing else "NOT signed (--insecure)"
            notes.append(
                LinkNote(
                    "info" if self.ground_signing else "warning",
                    f"{self.label}: ground router up, hop {state}",
                )
            )
        return notes

    def _signing(self, signing: Mapping[str, Any]) -> list[LinkNote]:
        notes: list[LinkNote] = []
        self.ground_signing = bool(signing.get("enabled", False)) and not bool(
            signing.get("insecure", False)
        )
        by_reason = signing.get("rejected_by_reason")
        if not isinstance(by_reason, Mapping):
            return notes
        now_rejected = {str(k): _int(v) for k, v in by_reason.items()}
        grown = {k: v - self.rejected.get(k, 0) for k, v in now_rejected.items()}
        grown = {k: v for k, v in grown.items() if v > 0}
        last = signing.get("last_rejected")
        if grown:
            # duplicate / late are the network's doing (WiFi), the rest are not genuine frames.
            forged = {k: v for k, v in grown.items() if k not in ("duplicate", "late")}
            what = ", ".join(f"{v} {k}" for k, v in sorted(grown.items()))
            claim = ""
            if isinstance(last, Mapping):
                src = last.get("source") or last.get("claimed") or ""
                claim = f"; last from {src} msg {last.get('msgid', '?')} ({last.get('reason')})"
                if self._claims_vehicle(last):
                    claim += f", claiming vehicle {self.index + 1}'s system id {self.sysid}"
            notes.append(
                LinkNote(
                    "warning" if forged else "info",
                    f"{self.label}: ground router rejected {what}{claim}",
                    {"rejected": now_rejected},
                )
            )
        self.rejected = now_rejected
        self.last_rejected = last if isinstance(last, Mapping) else self.last_rejected
        return notes

    def _peer(self, links: Any) -> list[LinkNote]:
        """Whom the ground router talks to: the vehicle's router, as its verified frames say."""
        if not isinstance(links, list) or not links or not isinstance(links[0], Mapping):
            return []
        peer = links[0].get("peer")
        if not isinstance(peer, str) or peer == self.peer:
            return []
        before, self.peer = self.peer, peer
        self.peer_changes += before is not None
        if before is None:
            return [LinkNote("info", f"{self.label}: the vehicle's router speaks from {peer}")]
        return [
            LinkNote(
                "warning",
                f"{self.label}: verified frames now come from {peer} (were from {before}): a "
                "second source with this vehicle's key, or its router restarted",
                {"peer": peer, "previous_peer": before},
            )
        ]

    def _claims_vehicle(self, last: Mapping[str, Any]) -> bool:
        src = last.get("source") or last.get("claimed")
        sysid = last.get("sysid")
        if isinstance(sysid, int):
            return sysid == self.sysid
        return isinstance(src, str) and src.split("/", 1)[0] == str(self.sysid)

    # -- the vehicle router's NAMED_VALUE_INT -------------------------------------------------

    def named_value(self, now: float, compid: int, name: str, value: int) -> list[LinkNote]:
        """Take one NAMED_VALUE_INT of the vehicle's components (only the router's count)."""
        if compid != VEHICLE_ROUTER_COMPID:
            return []
        notes: list[LinkNote] = []
        self._named[name] = value
        if name == "obr_down":
            self._up_frames = value
        elif name == "obr_nlost" and self._up_frames is not None:
            if now < self._up_settle_until:
                self.up = LossWindow(self.up.window_s)  # a fresh baseline after a restart
            self.up.add(now, self._up_frames, value)
        elif name == "obr_sign":
            signing = bool(value)
            if self.vehicle_signing is None or signing != self.vehicle_signing:
                notes.append(
                    LinkNote(
                        "info" if signing else "warning",
                        f"{self.label}: the vehicle's router "
                        + ("signs the hop" if signing else "does NOT sign (--insecure)"),
                    )
                )
            self.vehicle_signing = signing
        elif name == "obr_rej":
            if value > self.vehicle_rejected:
                notes.append(
                    LinkNote(
                        "warning",
                        f"{self.label}: the vehicle's router rejected "
                        f"{value - self.vehicle_rejected} frames (unsigned, badly signed or "
                        f"replayed; {value} in all)",
                        {"vehicle_rejected": value},
                    )
                )
            self.vehicle_rejected = max(self.vehicle_rejected, value)
        elif name == "obr_wdg":
            self.watchdog_state = value
        elif name == "obr_trips":
            if value > self.watchdog_trips:
                notes.append(
                    LinkNote(
                        "fault",
                        f"{self.label}: the vehicle's router watchdog tripped ({value} in all)",
                        {"watchdog_trips": value},
                    )
                )
            self.watchdog_trips = max(self.watchdog_trips, value)
        return notes

    # -- gaps ------------------------------------------------------------------------------------

    def telemetry(self, now: float, last_sample: float | None) -> list[LinkNote]:
        """Check for a gap at ``now`` given the newest telemetry's receive time."""
        if last_sample is None:
            return []
        if self.gap_since is None:
            if now - last_sample > self.gap_s:
                self.gap_since = last_sample
                return [
                    LinkNote(
                        "fault",
                        f"{self.label}: no telemetry for {now - last_sample:.2f} s",
                        {"gap_since_s": round(now - last_sample, 3)},
                    )
                ]
            return []
        if now - last_sample <= self.gap_s and last_sample > self.gap_since:
            length = last_sample - self.gap_since
            self.gap_since = None
            self.gaps += 1
            self.longest_gap_s = max(self.longest_gap_s, length)
            return [
                LinkNote(
                    "info",
                    f"{self.label}: back after {length:.2f} s without telemetry",
                    {"gap_s": round(length, 3)},
                )
            ]
        return []

    # -- figures ---------------------------------------------------------------------------------

    def degraded(self, max_loss: float, max_rtt_ms: float) -> str | None:
        """Why the hop is beyond the limits now, None if it is not."""
        down, up = self.down.loss(), self.up.loss()
        for name, loss in (("downlink", down), ("uplink", up)):
            if loss is not None and loss > max_loss:
                return f"{self.label}: {name} loses {100 * loss:.0f} % (limit {100 * max_loss:g} %)"
        if self.rtt_ms is not None and self.rtt_ms > max_rtt_ms:
            return f"{self.label}: round trip {self.rtt_ms:.0f} ms (limit {max_rtt_ms:g} ms)"
        return None

    def snapshot(self, now: float) -> dict[str, Any]:
        """The figures for the log (``/link/health``) and the live view."""
        down, up = self.down.loss(), self.up.loss()
        return {
            "vehicle": self.index + 1,
            "loss_down": down,
            "loss_up": up,
            "rtt_ms": self.rtt_ms,
            "rtt_ms_max": self.rtt_ms_max,
            "signing_ground": self.ground_signing,
            "signing_vehicle": self.vehicle_signing,
            "rejected": dict(self.rejected),
            "vehicle_rejected": self.vehicle_rejected,
            "foreign": self.foreign,
            "watchdog_state": self.watchdog_state,
            "watchdog_trips": self.watchdog_trips,
            "peer": self.peer,
            "peer_changes": self.peer_changes,
            "gaps": self.gaps,
            "longest_gap_s": self.longest_gap_s,
            "in_gap_s": None if self.gap_since is None else now - self.gap_since,
        }

    def summary(self) -> str:
        """A short line for the live view."""

        def pct(x: float | None) -> str:
            return "--" if x is None or not math.isfinite(x) else f"{100 * x:.1f}%"

        rtt = "--" if self.rtt_ms is None else f"{self.rtt_ms:.1f}ms"
        rej = sum(v for k, v in self.rejected.items() if k not in ("duplicate", "late"))
        rej += self.vehicle_rejected
        gap = " GAP" if self.gap_since is not None else ""
        return (
            f"v{self.index + 1} loss↓{pct(self.down.loss())} ↑{pct(self.up.loss())} "
            f"rtt {rtt} rej {rej}{gap}"
        )
