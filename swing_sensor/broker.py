"""How every part of TwinLift gets an MQTT broker on loopback.

:class:`Broker` starts mosquitto (the real broker) as a child process with a
config written to a temporary directory, on a free loopback port, optionally
with a password file and an ACL. Where mosquitto is not installed, or with
``kind="amqtt"``, it starts the embedded pure-Python broker amqtt (MQTT 3.1.1,
anonymous only) as a child process instead: ``python -m swing_sensor.broker
--port N``. Either way it waits until the broker answers an MQTT CONNECT.

With ``tls=True`` mosquitto listens with TLS only, with a throwaway CA and
server certificate made in its directory (:mod:`swing_sensor.pki`, the
``openssl`` command); :attr:`Broker.ca_file` is the CA clients need and
:meth:`Broker.address` the address to give them. ``users`` and ``acl`` (for
instance :func:`swing_sensor.acl.render_acl`) make it the ground station's
broker on loopback: the same authentication and ACL as ``deploy/groundstation/``.

The broker runs as a :class:`twinlift.procs.ChildProcess` (its own process
group, output kept, SIGTERM then SIGKILL on stop, SIGTERM if this process dies),
like every daemon TwinLift starts.

Example
-------
>>> with Broker() as broker:                      # doctest: +SKIP
...     print(broker.url, broker.kind)
mqtt://127.0.0.1:40123 mosquitto
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import contextlib
import hashlib
import logging
import os
import secrets
import shutil
import socket
import ssl
import sys
import tempfile
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Literal

from swing_sensor.errors import BrokerError
from swing_sensor.mqtt_address import BrokerAddress, TlsSettings
from swing_sensor.pki import make_throwaway_pki
from twinlift.procs import ChildProcess, ChildProcessError, free_tcp_port

__all__ = [
    "Broker",
    "BrokerKind",
    "ServerTls",
    "find_mosquitto",
    "free_port",
    "mosquitto_password_hash",
    "probe",
]

log = logging.getLogger(__name__)

BrokerKind = Literal["auto", "mosquitto", "amqtt"]
_MOSQUITTO_PLACES = (
    "/usr/sbin/mosquitto",
    "/usr/local/sbin/mosquitto",
    "/opt/homebrew/sbin/mosquitto",
)


def find_mosquitto() -> str | None:
    """Path of the mosquitto executable, or ``None``.

    ``$TWINLIFT_MOSQUITTO`` wins (set it to an empty string to pretend that
    mosquitto is missing); then ``PATH``; then the usual sbin directories,
    which are often not on a normal user's ``PATH``.
    """
    override = os.environ.get("TWINLIFT_MOSQUITTO")
    if override is not None:
        return override if override and os.access(override, os.X_OK) else None
    found = shutil.which("mosquitto")
    if found:
        return found
    return next((p for p in _MOSQUITTO_PLACES if os.access(p, os.X_OK)), None)


#: A TCP port that was free a moment ago: :func:`twinlift.procs.free_tcp_port`, kept under
#: its old name for callers outside the swing sensor (tests/test_gs_swing_link.py).
free_port = free_tcp_port


def mosquitto_password_hash(password: str, iterations: int = 101) -> str:
    """A mosquitto 2 password-file hash (``$7$``: PBKDF2-SHA512), as ``mosquitto_passwd`` writes."""
    salt = secrets.token_bytes(12)
    digest = hashlib.pbkdf2_hmac("sha512", password.encode(), salt, iterations, 64)
    return f"$7${iterations}${base64.b64encode(salt).decode()}${base64.b64encode(digest).decode()}"


def _connect_packet(client_id: str) -> bytes:
    # MQTT 3.1.1 CONNECT, clean session, keepalive 5 s, no credentials.
    cid = client_id.encode()
    body = b"\x00\x04MQTT\x04\x02\x00\x05" + len(cid).to_bytes(2, "big") + cid
    return bytes((0x10, len(body))) + body


def probe(host: str, port: int, timeout: float = 0.5, tls: ssl.SSLContext | None = None) -> bool:
    """Whether an MQTT broker answers a CONNECT with a CONNACK at ``host:port``.

    A refusal (bad credentials) still counts: the broker is up. With ``tls``
    the connection is made through that context (a TLS-only listener).
    """
    try:
        with socket.create_connection((host, port), timeout=timeout) as raw:
            s = raw if tls is None else tls.wrap_socket(raw, server_hostname=host)
            s.settimeout(timeout)
            s.sendall(_connect_packet(f"twinlift-probe-{os.getpid()}-{secrets.token_hex(3)}"))
            reply = s.recv(4)
            if len(reply) >= 2 and reply[0] == 0x20:
                with contextlib.suppress(OSError):
                    s.sendall(b"\xe0\x00")  # DISCONNECT
                return True
            return False
    except OSError:  # ssl.SSLError is one
        return False


@dataclass(frozen=True, slots=True)
class ServerTls:
    """The broker's TLS files (PEM).

    Attributes
    ----------
    ca_file : Path
        The CA that signed ``cert_file`` (given to clients; also checks client certificates).
    cert_file, key_file : Path
        The broker's certificate and key.
    require_client_certificate : bool
        Refuse clients without a certificate signed by ``ca_file``.
    """

    ca_file: Path
    cert_file: Path
    key_file: Path
    require_client_certificate: bool = False


class Broker:
    """A broker child process on a loopback port: a (sync or async) context manager.

    Parameters
    ----------
    kind : {"auto", "mosquitto", "amqtt"}
        ``"auto"`` uses mosquitto if :func:`find_mosquitto` finds it, else amqtt.
    port : int
        0 picks a free port (and retries another if it was taken meanwhile).
    users : mapping of str to str, optional
        Username -> password; mosquitto only. Implies ``allow_anonymous=False``
        unless told otherwise.
    acl : str, optional
        mosquitto ACL file text (``user NAME`` / ``topic read|write|readwrite T``
        lines); mosquitto only.
    allow_anonymous : bool, optional
        Default: ``True`` without ``users``, ``False`` with.
    tls : bool or ServerTls
        ``True``: TLS only, with throwaway certificates made in the broker's
        directory (``openssl``); a :class:`ServerTls`: with those files.
        mosquitto only.
    start_timeout : float
        How long to wait for the broker to accept connections.

    Attributes
    ----------
    kind : str
        The broker actually used (``"mosquitto"`` or ``"amqtt"``).
    host, port : str, int
    url : str
        ``mqtt://127.0.0.1:PORT`` (``mqtts://`` with TLS).
    """

    host = "127.0.0.1"

    def __init__(
        self,
        kind: BrokerKind = "auto",
        *,
        port: int = 0,
        users: Mapping[str, str] | None = None,
        acl: str | None = None,
        allow_anonymous: bool | None = None,
        tls: bool | ServerTls = False,
        start_timeout: float = 10.0,
    ) -> None:
        if kind not in ("auto", "mosquitto", "amqtt"):
            raise BrokerError(f"broker kind must be auto, mosquitto or amqtt, got {kind!r}")
        self._mosquitto = find_mosquitto() if kind in ("auto", "mosquitto") else None
        if kind == "mosquitto" and self._mosquitto is None:
            raise BrokerError("mosquitto is not installed (apt install mosquitto)")
        self.kind: str = "mosquitto" if self._mosquitto else "amqtt"
        if self.kind == "amqtt" and (users or acl or allow_anonymous is False or tls):
            raise BrokerError(
                "the embedded amqtt broker supports anonymous plain MQTT only: users, an ACL "
                "and TLS need mosquitto (apt install mosquitto)"
            )
        self._tls_request = tls
        self.tls: ServerTls | None = tls if isinstance(tls, ServerTls) else None
        self._users = dict(users or {})
        self._acl = acl
        self._allow_anonymous = (not self._users) if allow_anonymous is None else allow_anonymous
        self._requested_port = port
        self.port = port
        self._start_timeout = start_timeout
        self._child: ChildProcess | None = None  # the running one, or the last one
        self._dir: tempfile.TemporaryDirectory[str] | None = None

    @property
    def url(self) -> str:
        """``mqtt://127.0.0.1:PORT``, or ``mqtts://`` with TLS."""
        return f"{'mqtts' if self._tls_request else 'mqtt'}://{self.host}:{self.port}"

    @property
    def ca_file(self) -> Path | None:
        """The CA clients verify the broker with (TLS; known once started), else ``None``."""
        return None if self.tls is None else self.tls.ca_file

    def address(self, username: str | None = None, password: str | None = None) -> BrokerAddress:
        """This broker for a client: host, port, TLS with :attr:`ca_file`, the credentials."""
        tls = None
        if self._tls_request:
            if self.tls is None:
                raise BrokerError("start the broker first: its certificates are made on start")
            tls = TlsSettings(ca_file=str(self.tls.ca_file))
        return BrokerAddress(self.host, self.port, username, password, tls)

    @property
    def running(self) -> bool:
        """Whether the broker process is alive."""
        return self._child is not None and self._child.running

    @property
    def pid(self) -> int | None:
        """The broker's process id while it runs."""
        return self._child.pid if self._child is not None and self._child.running else None

    def start(self) -> Broker:
        """Start the broker and wait until it accepts MQTT connections.

        Raises
        ------
        BrokerError
            If it exits or does not answer within ``start_timeout``; the
            message carries the end of its log.
        """
        if self.running:
            return self
        if self._dir is None:
            self._dir = tempfile.TemporaryDirectory(prefix="twinlift-broker-")
        if self._tls_request is True and self.tls is None:
            pki = make_throwaway_pki(Path(self._dir.name) / "pki")
            self.tls = ServerTls(pki.ca_file, pki.server_cert, pki.server_key)
        # A port picked by us may be taken before the broker binds it: pick
        # another. A restart keeps its port (clients reconnect to it).
        auto_port = self.port == 0
        attempts = 3 if auto_port else 1
        for attempt in range(attempts):
            if auto_port:
                self.port = free_tcp_port(self.host)
            try:
                child = self._spawn()
                self._wait_ready(child)
                log.info("%s broker on %s (pid %s)", self.kind, self.url, child.pid)
                return self
            except BrokerError:
                self._terminate()
                if attempt == attempts - 1:
                    raise
                log.debug("broker did not come up on port %d, trying another", self.port)
        raise AssertionError("unreachable")

    def stop(self) -> None:
        """Stop the broker process (the port and config are kept for :meth:`restart`)."""
        self._terminate()

    def restart(self) -> None:
        """Stop and start again on the same port (tests: a broker restart)."""
        self.stop()
        self.start()

    def close(self) -> None:
        """Stop the broker and delete its temporary directory."""
        self._terminate()
        if self._dir is not None:
            self._dir.cleanup()
            self._dir = None

    def log_text(self) -> str:
        """What the broker (the running one, else the last one) has printed so far."""
        return "" if self._child is None else "\n".join(self._child.output())

    def __enter__(self) -> Broker:
        try:
            return self.start()
        except BaseException:
            self.close()
            raise

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    async def __aenter__(self) -> Broker:
        try:
            return await asyncio.to_thread(self.start)
        except BaseException:
            self.close()
            raise

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await asyncio.to_thread(self.close)

    # -- internals -------------------------------------------------------------------

    def _spawn(self) -> ChildProcess:
        assert self._dir is not None
        workdir = Path(self._dir.name)
        if self._mosquitto:
            conf = self._write_mosquitto_config(workdir)
            argv = [self._mosquitto, "-c", str(conf)]
        else:
            argv = [sys.executable, "-m", "swing_sensor.broker", "--port", str(self.port)]
        # Its own process group: a Ctrl-C in a terminal goes to us, not the broker.
        self._child = ChildProcess(f"{self.kind} broker", argv, cwd=workdir)
        try:
            return self._child.start()
        except ChildProcessError as exc:
            raise BrokerError(str(exc)) from None

    def _write_mosquitto_config(self, workdir: Path) -> Path:
        lines = [
            f"listener {self.port} {self.host}",
            f"allow_anonymous {'true' if self._allow_anonymous else 'false'}",
            "persistence false",
            # Small messages at 100 Hz: no Nagle delay behind unacknowledged data.
            "set_tcp_nodelay true",
            "log_dest stdout",
            "log_type error",
            "log_type warning",
            "log_type notice",
            "log_timestamp_format %Y-%m-%dT%H:%M:%S",
        ]
        if os.geteuid() == 0:
            # Run as root mosquitto drops to user 'mosquitto', which cannot read
            # our temporary files; stay root (loopback-only test broker).
            lines.append("user root")
        if self._users:
            passwd = workdir / "passwd"
            passwd.write_text(
                "".join(f"{u}:{mosquitto_password_hash(p)}\n" for u, p in self._users.items())
            )
            passwd.chmod(0o600)
            lines.append(f"password_file {passwd}")
        if self._acl is not None:
            acl = workdir / "acl"
            acl.write_text(self._acl if self._acl.endswith("\n") else self._acl + "\n")
            acl.chmod(0o600)
            lines.append(f"acl_file {acl}")
        if self.tls is not None:
            # Listener options: they follow the listener line above.
            lines += [
                f"cafile {self.tls.ca_file}",
                f"certfile {self.tls.cert_file}",
                f"keyfile {self.tls.key_file}",
                "tls_version tlsv1.2",
            ]
            if self.tls.require_client_certificate:
                lines.append("require_certificate true")
        conf = workdir / "mosquitto.conf"
        conf.write_text("\n".join(lines) + "\n")
        return conf

    def _probe_context(self) -> ssl.SSLContext | None:
        if self.tls is None:
            return None
        return ssl.create_default_context(cafile=str(self.tls.ca_file))

    def _ready(self, tls: ssl.SSLContext | None) -> bool:
        if self.tls is not None and self.tls.require_client_certificate:
            # The probe has no client certificate to complete a handshake with:
            # a listening socket is all it can check.
            try:
                with socket.create_connection((self.host, self.port), timeout=0.5):
                    return True
            except OSError:
                return False
        return probe(self.host, self.port, tls=tls)

    def _wait_ready(self, child: ChildProcess) -> None:
        deadline = time.monotonic() + self._start_timeout
        delay = 0.01
        tls = self._probe_context()
        while time.monotonic() < deadline:
            if child.returncode is not None:
                child.wait(1.0)  # let the reader take in its last words
                raise BrokerError(
                    f"{self.kind} exited with code {child.returncode} on port {self.port}:\n"
                    + self.log_text()[-2000:]
                )
            if self._ready(tls):
                return
            time.sleep(delay)  # polling with a deadline, not waiting blindly
            delay = min(delay * 2, 0.1)
        raise BrokerError(
            f"{self.kind} did not accept connections on {self.url} within "
            f"{self._start_timeout:g} s:\n" + self.log_text()[-2000:]
        )

    def _terminate(self) -> None:
        if self._child is not None:
            self._child.stop(5.0)


# -- the embedded broker process ------------------------------------------------------


async def _serve_amqtt(port: int, host: str) -> None:
    from amqtt.broker import Broker as AmqttBroker

    config = {
        "listeners": {"default": {"type": "tcp", "bind": f"{host}:{port}"}},
        "plugins": {"amqtt.plugins.authentication.AnonymousAuthPlugin": {"allow_anonymous": True}},
    }
    broker = AmqttBroker(config)
    await broker.start()
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    import signal

    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    await stop.wait()
    await broker.shutdown()


def main(argv: list[str] | None = None) -> int:
    """``python -m swing_sensor.broker --port N``: run the embedded amqtt broker."""
    parser = argparse.ArgumentParser(
        prog="python -m swing_sensor.broker",
        description="Embedded MQTT 3.1.1 broker (amqtt), anonymous, for when mosquitto is missing",
    )
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--host", default="127.0.0.1")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(levelname)s %(message)s")
    asyncio.run(_serve_amqtt(args.port, args.host))
    return 0


if __name__ == "__main__":
    sys.exit(main())
