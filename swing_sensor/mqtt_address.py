"""Where the MQTT broker is and how to log in to it, with the swing sensor's errors (stdlib only).

The definition lives in :mod:`twinlift.mqtt_address`, which the onboard router's
status output uses too (``onboard`` and ``swing_sensor`` may not import each other).
This module is the same API; its functions raise the swing sensor's own
:class:`~swing_sensor.errors.ConfigError` (so ``swing-sensor`` exits 2 on them).

Example
-------
>>> address = broker_address("mqtts://192.168.1.10", username="twinlift-groundstation",
...                          password_file="/etc/twinlift/mqtt-password",
...                          ca_file="/etc/twinlift/mqtt-ca.crt")      # doctest: +SKIP
>>> client = aiomqtt.Client(**address.client_options(), identifier="gs")  # doctest: +SKIP
"""

from __future__ import annotations

import os
from collections.abc import Mapping

from swing_sensor.errors import ConfigError
from twinlift import mqtt_address as _impl
from twinlift.mqtt_address import (
    ENV_PASSWORD,
    ENV_USERNAME,
    BrokerAddress,
    TlsSettings,
    secret_file_warning,
)

__all__ = [
    "ENV_PASSWORD",
    "ENV_USERNAME",
    "BrokerAddress",
    "TlsSettings",
    "broker_address",
    "parse_broker_url",
    "read_password_file",
    "secret_file_warning",
]


def parse_broker_url(
    url: str, key: str = "broker", source: str | None = None, *, allow_password: bool = True
) -> BrokerAddress:
    """:func:`twinlift.mqtt_address.parse_broker_url`, raising the swing sensor's ConfigError."""
    return _impl.parse_broker_url(
        url, key, source, allow_password=allow_password, error=ConfigError
    )


def read_password_file(
    path: str | os.PathLike[str], key: str = "password_file", source: str | None = None
) -> str:
    """:func:`twinlift.mqtt_address.read_password_file`, raising the swing sensor's ConfigError."""
    return _impl.read_password_file(path, key, source, error=ConfigError)


def broker_address(
    url: str,
    *,
    username: str | None = None,
    password: str | None = None,
    password_file: str | os.PathLike[str] | None = None,
    ca_file: str | None = None,
    cert_file: str | None = None,
    key_file: str | None = None,
    env: Mapping[str, str] | None = None,
    key_prefix: str = "",
    source: str | None = None,
) -> BrokerAddress:
    """:func:`twinlift.mqtt_address.broker_address`, raising the swing sensor's ConfigError."""
    return _impl.broker_address(
        url,
        username=username,
        password=password,
        password_file=password_file,
        ca_file=ca_file,
        cert_file=cert_file,
        key_file=key_file,
        env=env,
        key_prefix=key_prefix,
        source=source,
        error=ConfigError,
    )
