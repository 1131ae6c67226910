"""What one emulated autopilot has received and done (SYS_STATUS and the exit stats)."""

from __future__ import annotations

from dataclasses import dataclass

from sim_bridge.counters import Counters

__all__ = ["AutopilotCounters"]


@dataclass
class AutopilotCounters(Counters):
    """What the autopilot has received and done (for SYS_STATUS and the exit summary)."""

    messages: int = 0
    wrong_target: int = 0
    unhandled: int = 0
    setpoints_accepted: int = 0
    setpoints_clamped: int = 0
    setpoints_rejected: int = 0
    setpoints_no_thrust: int = 0
    commands_accepted: int = 0
    commands_denied: int = 0
    commands_unsupported: int = 0
    params_set: int = 0
    param_sets_refused: int = 0
    failsafes: int = 0
    auto_disarms: int = 0
