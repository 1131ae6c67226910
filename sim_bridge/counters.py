"""Counter sets of the emulator: named integers that end up in the exit stats.

The link's and the autopilot's counters are both :class:`Counters`: one way to
turn them into the ``sim-bridge: stats`` JSON.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

__all__ = ["Counters"]


@dataclass
class Counters:
    """Base of a dataclass of ``int`` counters."""

    def as_dict(self) -> dict[str, int]:
        """Every counter by name, in declaration order."""
        return {f.name: int(getattr(self, f.name)) for f in fields(self)}
