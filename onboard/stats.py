"""Per-direction traffic counters of the router (pure bookkeeping)."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any


@dataclass(slots=True)
class SourceCounters:
    """Counters of one MAVLink source (sysid, compid) in one direction."""

    frames: int = 0
    seq_gaps: int = 0
    lost: int = 0
    duplicates: int = 0
    last_seq: int = -1


@dataclass(slots=True)
class DirectionCounters:
    """Traffic in one direction (``from_local`` or ``from_network``).

    ``seq_gaps`` counts jumps in a source's sequence number (link-loss events),
    ``lost`` the frames those jumps skipped. ``track_sequence=False`` counts frames
    but no gaps: on the ground role's local side MAVSDK numbers its frames once
    across all its connections, so the gaps one router sees are frames that went
    to the other vehicle, not losses.
    """

    name: str
    track_sequence: bool = True
    frames: int = 0
    bytes: int = 0
    forwarded: int = 0
    blocked: int = 0
    #: Signed frames from another system id than the vehicle's (ground role): dropped.
    foreign: int = 0
    send_errors: int = 0
    malformed: Counter[str] = field(default_factory=Counter)
    dropped_bytes: int = 0
    sources: dict[tuple[int, int], SourceCounters] = field(default_factory=dict)

    def count_frame(self, sysid: int, compid: int, seq: int, nbytes: int) -> None:
        """Account one valid frame and its sequence number."""
        self.frames += 1
        self.bytes += nbytes
        src = self.sources.get((sysid, compid))
        if src is None:
            src = self.sources[(sysid, compid)] = SourceCounters()
        src.frames += 1
        if self.track_sequence and src.last_seq >= 0:
            if seq == src.last_seq:
                src.duplicates += 1
            else:
                skipped = (seq - src.last_seq - 1) & 0xFF
                if skipped:
                    src.seq_gaps += 1
                    src.lost += skipped
        src.last_seq = seq

    @property
    def seq_gaps(self) -> int:
        """Sequence gaps over all sources."""
        return sum(s.seq_gaps for s in self.sources.values())

    @property
    def lost(self) -> int:
        """Frames missing according to the sequence numbers, over all sources."""
        return sum(s.lost for s in self.sources.values())

    @property
    def malformed_total(self) -> int:
        """Malformed pieces dropped."""
        return sum(self.malformed.values())

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready snapshot."""
        return {
            "frames": self.frames,
            "bytes": self.bytes,
            "forwarded": self.forwarded,
            "blocked": self.blocked,
            "foreign": self.foreign,
            "send_errors": self.send_errors,
            "malformed": self.malformed_total,
            "malformed_by_reason": dict(self.malformed),
            "dropped_bytes": self.dropped_bytes,
            "seq_gaps": self.seq_gaps,
            "lost": self.lost,
            "sequence_tracked": self.track_sequence,
            "sources": {
                f"{sysid}/{compid}": {
                    "frames": s.frames,
                    "seq_gaps": s.seq_gaps,
                    "lost": s.lost,
                    "duplicates": s.duplicates,
                }
                for (sysid, compid), s in sorted(self.sources.items())
            },
        }

    def summary(self) -> str:
        """One-line summary for the log."""
        return (
            f"{self.name}: {self.frames} frames {self.bytes} B, "
            f"{self.malformed_total} malformed, {self.seq_gaps} gaps ({self.lost} lost), "
            f"{self.blocked} blocked"
        )
