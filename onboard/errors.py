"""Exception hierarchy of the onboard daemon."""

from __future__ import annotations

from twinlift.errors import ConfigError as TwinLiftConfigError
from twinlift.errors import TwinLiftError


class OnboardError(TwinLiftError):
    """Base class of every error raised by :mod:`onboard`."""


class ConfigError(OnboardError, TwinLiftConfigError):
    """A configuration value is wrong; ``key`` is its dotted key (``router.watchdog.timeout_s``)
    or the command-line option (``--fc``)."""


class EndpointError(ConfigError):
    """An endpoint specification (``udpin://HOST:PORT`` ...) cannot be parsed."""


class LinkError(OnboardError):
    """A link could not be opened or failed at run time."""
