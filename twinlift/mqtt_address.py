"""Where the MQTT broker is and how to log in to it: URL, credentials, TLS (stdlib only).

One definition for every MQTT client of TwinLift: the swing sensor and its
``monitor``, the onboard router's status output, and the ground station's
subscriber. It is here, at the bottom of the stack, because ``onboard`` and
``swing_sensor`` may not import each other; ``swing_sensor.mqtt_address`` is the
same with the swing sensor's own :class:`~swing_sensor.errors.ConfigError`. Every
function that can refuse takes ``error=``: the :class:`twinlift.errors.ConfigError`
subclass to raise (default: that class itself).

URLs: ``mqtt://HOST[:PORT]`` (port 1883) and ``mqtts://HOST[:PORT]`` (TLS,
port 8883). With ``mqtts`` the broker's certificate is verified against
``ca_file`` (else the system's trusted CAs) and must name ``HOST`` (an IP
address needs an IP entry in the certificate); ``cert_file``/``key_file`` add
a client certificate. TLS settings with an ``mqtt://`` URL are an error, not
a silently unencrypted connection.

Credentials. The username comes from the first of: the ``username`` given,
``$TWINLIFT_MQTT_USERNAME``, the URL. The password from the first of: the
password file given (its first line), ``$TWINLIFT_MQTT_PASSWORD``, the
``password`` given, the URL (a URL in a config file). Never from the command
line: every local user can read a process's arguments (``ps``), and shells keep
them in their history; :func:`parse_broker_url` refuses a password in a URL
given there (``allow_password=False``). A password file that other users may
read is used, with a warning naming the ``chmod`` that fixes it.

Example
-------
>>> address = broker_address("mqtts://192.168.1.10", username="twinlift-groundstation",
...                          password_file="/etc/twinlift/mqtt-password",
...                          ca_file="/etc/twinlift/mqtt-ca.crt")      # doctest: +SKIP
>>> client = aiomqtt.Client(**address.client_options(), identifier="gs")  # doctest: +SKIP
"""

from __future__ import annotations

import logging
import os
import ssl
import stat
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlsplit

from twinlift.errors import ConfigError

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

log = logging.getLogger(__name__)

ENV_USERNAME = "TWINLIFT_MQTT_USERNAME"
ENV_PASSWORD = "TWINLIFT_MQTT_PASSWORD"
_DEFAULT_PORTS = {"mqtt": 1883, "mqtts": 8883}


@dataclass(frozen=True, slots=True)
class TlsSettings:
    """TLS towards the broker.

    Attributes
    ----------
    ca_file : str or None
        PEM file of the CA that signed the broker's certificate; ``None``: the
        system's trusted CAs.
    cert_file, key_file : str or None
        A client certificate and its key (both or neither).
    """

    ca_file: str | None = None
    cert_file: str | None = None
    key_file: str | None = None

    def context(
        self,
        key_prefix: str = "",
        source: str | None = None,
        error: type[ConfigError] = ConfigError,
    ) -> ssl.SSLContext:
        """A client context: TLS 1.2 or later, the broker's certificate and name verified.

        Raises
        ------
        ConfigError
            If a file cannot be loaded, naming its key (``ca_file``...) and the reason.
        """
        try:
            ctx = ssl.create_default_context(cafile=self.ca_file)
        except (OSError, ssl.SSLError) as exc:
            raise error(
                f"{key_prefix}ca_file", f"cannot load {self.ca_file}: {_why(exc)}", source
            ) from None
        ctx.minimum_version = ssl.TLSVersion.TLSv1_2
        if self.cert_file is not None:
            try:
                ctx.load_cert_chain(self.cert_file, self.key_file)
            except (OSError, ssl.SSLError) as exc:
                raise error(
                    f"{key_prefix}cert_file",
                    f"cannot load {self.cert_file} (key {self.key_file or 'in the same file'}): "
                    f"{_why(exc)}",
                    source,
                ) from None
        return ctx


@dataclass(frozen=True, slots=True)
class BrokerAddress:
    """Where the broker is and how to log in (the password is kept out of ``repr``).

    Attributes
    ----------
    host : str
    port : int
    username, password : str or None
    tls : TlsSettings or None
        ``None``: plain TCP (``mqtt://``).
    """

    host: str
    port: int = 1883
    username: str | None = None
    password: str | None = field(default=None, repr=False)
    tls: TlsSettings | None = None

    @property
    def url(self) -> str:
        """The URL without credentials (safe to log)."""
        return f"{'mqtts' if self.tls is not None else 'mqtt'}://{self.host}:{self.port}"

    def client_options(self, tls_context: ssl.SSLContext | None = None) -> dict[str, Any]:
        """Keyword arguments for ``aiomqtt.Client``: host, port, credentials, TLS context.

        ``tls_context`` reuses a context already made (:meth:`TlsSettings.context`);
        otherwise one is made here (:class:`ConfigError` if a file is bad).
        """
        if self.tls is not None and tls_context is None:
            tls_context = self.tls.context()
        return {
            "hostname": self.host,
            "port": self.port,
            "username": self.username,
            "password": self.password,
            "tls_context": tls_context if self.tls is not None else None,
        }


def parse_broker_url(
    url: str,
    key: str = "broker",
    source: str | None = None,
    *,
    allow_password: bool = True,
    error: type[ConfigError] = ConfigError,
) -> BrokerAddress:
    """Parse ``mqtt://[user[:password]@]host[:port]`` or ``mqtts://...`` (TLS, 8883).

    Parameters
    ----------
    url
        The URL.
    key, source
        The config key or option, and the file, for error messages.
    allow_password
        False for a URL from the command line: a password there is refused.

    Raises
    ------
    ConfigError
        If the scheme is not ``mqtt``/``mqtts``, the host is missing, the port is
        invalid, or a password is given where none is allowed.
    """
    try:
        address = _parse(url)
    except ValueError as exc:
        raise error(key, str(exc), source) from None
    if address.password is not None and not allow_password:
        raise error(
            key,
            "a password on the command line can be read by every user of this machine "
            "(ps, /proc) and stays in the shell's history: put it in a password file "
            f"(password_file, --password-file) or in ${ENV_PASSWORD}",
            source,
        )
    return address


def _parse(url: object) -> BrokerAddress:
    if not isinstance(url, str) or not url:
        raise ValueError(f"expected a URL like mqtt://127.0.0.1:1883, got {url!r}")
    parts = urlsplit(url)
    if parts.scheme not in _DEFAULT_PORTS:
        raise ValueError(f"scheme must be 'mqtt' or 'mqtts' (TLS), got {url!r}")
    if not parts.hostname:
        raise ValueError(f"missing host in {url!r}")
    try:
        port = parts.port or _DEFAULT_PORTS[parts.scheme]
    except ValueError:
        raise ValueError(f"invalid port in {url!r}") from None
    if parts.path not in ("", "/") or parts.query or parts.fragment:
        raise ValueError(f"unexpected path or query in {url!r}")
    return BrokerAddress(
        host=parts.hostname,
        port=port,
        username=unquote(parts.username) if parts.username else None,
        password=unquote(parts.password) if parts.password is not None else None,
        tls=TlsSettings() if parts.scheme == "mqtts" else None,
    )


def secret_file_warning(path: str | os.PathLike[str]) -> str | None:
    """A warning if other users may read the secret file at ``path``, else ``None``."""
    try:
        mode = stat.S_IMODE(os.stat(path).st_mode)
    except OSError:
        return None
    if mode & 0o077:
        return (
            f"{path} can be read by other users (mode {mode:04o}): "
            f"chmod 600 {path} (and chown it to the user that reads it)"
        )
    return None


def read_password_file(
    path: str | os.PathLike[str],
    key: str = "password_file",
    source: str | None = None,
    error: type[ConfigError] = ConfigError,
) -> str:
    """The password in the first line of ``path`` (warning if others may read the file).

    Raises
    ------
    ConfigError
        If the file cannot be read, or its first line is empty; naming ``key``.
    """
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise error(key, f"cannot read {path}: {_why(exc)}", source) from None
    if not lines or not lines[0]:
        raise error(key, f"{path} is empty: its first line is the password", source)
    warning = secret_file_warning(path)
    if warning:
        log.warning("%s", warning)
    return lines[0]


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
    error: type[ConfigError] = ConfigError,
) -> BrokerAddress:
    """The broker at ``url`` with credentials and TLS settings applied (see the module).

    Parameters
    ----------
    url
        ``mqtt://`` or ``mqtts://`` URL (may carry credentials if it comes from a file).
    username, password, password_file
        Credentials from the configuration.
    ca_file, cert_file, key_file
        TLS files (need an ``mqtts://`` URL).
    env
        Where ``$TWINLIFT_MQTT_USERNAME`` / ``$TWINLIFT_MQTT_PASSWORD`` are looked up
        (default ``os.environ``).
    key_prefix, source
        For error messages: ``"links."`` names keys as ``links.password_file``.

    Raises
    ------
    ConfigError
        Bad URL, unreadable password file, a key file without its certificate,
        TLS files with a plain ``mqtt://`` URL, or a TLS file that does not load.
    """
    env = os.environ if env is None else env
    address = parse_broker_url(url, key=f"{key_prefix}broker", source=source, error=error)
    tls = address.tls
    if any(f is not None for f in (ca_file, cert_file, key_file)):
        if tls is None:
            raise error(
                f"{key_prefix}ca_file",
                f"TLS files are set but the broker URL {address.url} is not mqtts://: "
                "use mqtts://HOST:8883 (or remove the TLS files)",
                source,
            )
        if key_file is not None and cert_file is None:
            raise error(f"{key_prefix}key_file", "a client key needs its cert_file as well", source)
        tls = TlsSettings(ca_file=ca_file, cert_file=cert_file, key_file=key_file)
        tls.context(key_prefix, source, error)  # fail now, naming the file, not at reconnects
    user = username or env.get(ENV_USERNAME) or address.username
    if password_file is not None:
        secret: str | None = read_password_file(
            password_file, key=f"{key_prefix}password_file", source=source, error=error
        )
    else:
        secret = env.get(ENV_PASSWORD) or password or address.password
    return BrokerAddress(address.host, address.port, user, secret, tls)


def _why(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    return str(exc) or type(exc).__name__
