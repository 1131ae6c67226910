"""TwinLift's common ground: what every part of the stack shares, on the standard library alone.

``twinlift`` sits below every other package (``swing_sensor`` and ``onboard`` run on
small boards and import nothing else of TwinLift):

* :mod:`twinlift.errors` -- :class:`TwinLiftError`, the root of every error TwinLift
  raises on purpose, and :class:`ConfigError`, a wrong value named by its dotted key;
* :mod:`twinlift.tables` -- the one typed reader of TOML tables;
* :mod:`twinlift.px4` -- PX4's flight modes and their ``custom_mode`` encoding;
* :mod:`twinlift.procs` -- child processes and free loopback ports.
"""

from __future__ import annotations

from importlib import metadata

try:
    __version__ = metadata.version("twinlift")
except metadata.PackageNotFoundError:  # pragma: no cover - a source tree without install
    __version__ = "0+unknown"

__all__ = ["__version__"]
