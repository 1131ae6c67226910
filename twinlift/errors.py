"""The root of TwinLift's exceptions.

Every package has one root of its own under :class:`TwinLiftError`
(``SwingSensorError``, ``OnboardError``, ``GroundStationError``, ``SimBridgeError``),
so a caller can catch one package's errors or all of TwinLift's. A wrong value in a
file or on the command line is a :class:`ConfigError` naming its dotted key; each
package's own config error derives from both its root and this class.
"""

from __future__ import annotations

__all__ = ["TwinLiftError", "ConfigError"]


class TwinLiftError(Exception):
    """Base class of every error TwinLift raises on purpose."""


class ConfigError(TwinLiftError, ValueError):
    """A configuration value is wrong.

    Parameters
    ----------
    key
        Dotted key of the offending value (``system.m1``, ``router.watchdog.failsafe``)
        or the command-line option (``--fc``); empty for the file as a whole.
    message
        What is wrong with it.
    source
        Where the value came from (a file path, ``built-in mission 'indoor'``).
    """

    def __init__(self, key: str, message: str, source: str | None = None) -> None:
        self.key = key
        self.message = message
        self.source = source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{key}: {message}" if key else f"{where}{message}")
