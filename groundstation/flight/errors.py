"""Errors of the flight app that end a flight (the links have their own).

All derive from :class:`groundstation.errors.GroundStationError`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from groundstation.errors import GroundStationError

if TYPE_CHECKING:
    from groundstation.flight.preflight import PreflightReport

__all__ = ["FlightError", "PreflightError"]


class FlightError(GroundStationError):
    """The flight could not be flown as planned (and was ended safely)."""


class PreflightError(FlightError):
    """A preflight check failed; nothing was armed.

    Attributes
    ----------
    report
        The checklist as far as it went (None when the failure came before the checks,
        e.g. a busy truth port).
    """

    def __init__(self, message: str, report: PreflightReport | None = None) -> None:
        super().__init__(message)
        self.report = report
