"""Starting routers from another program: their command line and their ready line.

``groundstation fly``/``sim`` start one ground-role router per vehicle (and, in
``sim``, a vehicle-role router per emulated vehicle) as child processes. These
two helpers are all they need from :mod:`onboard`: :func:`router_argv` builds the
arguments after ``onboard router``, :func:`parse_ready_line` reads the one line
the router prints once its links are open (the ports the kernel chose, the role,
whether it signs). Nothing here starts a process.
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["READY", "ReadyLine", "parse_ready_line", "router_argv"]

READY = "onboard: ready"
_READY_LINE = re.compile(rf"^{re.escape(READY)} (?P<fields>.*)$")


@dataclass(frozen=True, slots=True)
class ReadyLine:
    """What a router's ready line says.

    ``local`` / ``network`` are the endpoints as opened (``udpin://127.0.0.1:41234``);
    ``role`` is ``vehicle`` or ``ground``; ``signing`` whether it signs.
    """

    role: str
    local: str
    network: tuple[str, ...]
    signing: bool
    #: ground role: where its local socket is bound (frames sent there are signed, sent on)
    local_socket: tuple[str, int] | None = None

    @property
    def local_port(self) -> int:
        """The port of the local endpoint (``serial``: 0)."""
        return _port(self.local)

    @property
    def network_ports(self) -> list[int]:
        """The ports of the network endpoints."""
        return [_port(n) for n in self.network]


def _port(endpoint: str) -> int:
    tail = endpoint.rsplit(":", 1)[-1]
    return int(tail) if endpoint.startswith("udp") and tail.isdigit() else 0


def parse_ready_line(line: str) -> ReadyLine | None:
    """The ready line's fields, or ``None`` if ``line`` is not one.

    Both forms: ``fc=... gcs=...`` (vehicle role) and ``local=... network=...``.
    """
    m = _READY_LINE.match(line.strip())
    if m is None:
        return None
    fields = dict(part.split("=", 1) for part in m["fields"].split() if "=" in part)
    local = fields.get("fc") or fields.get("local")
    network = fields.get("gcs") or fields.get("network")
    if local is None or network is None:
        return None
    bound = fields.get("local_socket", "")
    host, _, port = bound.rpartition(":")
    return ReadyLine(
        role=fields.get("role", "vehicle"),
        local=local,
        network=tuple(network.split(",")),
        signing=fields.get("signing") == "on",
        local_socket=(host, int(port)) if host and port.isdigit() else None,
    )


def router_argv(
    *,
    role: str,
    local: str,
    network: Sequence[str],
    key: str | os.PathLike[str] | None,
    name: str | None = None,
    sysid: int | None = None,
    status_file: str | os.PathLike[str] | None = None,
    status_interval_s: float | None = None,
    extra: Sequence[str] = (),
) -> list[str]:
    """The arguments after ``onboard router`` (``key=None``: ``--insecure``, said loudly).

    Parameters
    ----------
    role
        ``vehicle`` or ``ground``.
    local, network
        Endpoints (``udpin://127.0.0.1:0`` lets the kernel choose; the ready line says).
    key
        The key file, or ``None`` to run without signing.
    name, sysid, status_file, status_interval_s
        As the options of the same names.
    extra
        More options, verbatim.
    """
    argv = ["--role", role, "--local", local]
    for n in network:
        argv += ["--network", n]
    argv += ["--key", os.fspath(key)] if key is not None else ["--insecure"]
    if name:
        argv += ["--name", name]
    if sysid:
        argv += ["--sysid", str(sysid)]
    if status_file is not None:
        argv += ["--status-file", os.fspath(status_file)]
    if status_interval_s is not None:
        argv += ["--status-interval", f"{status_interval_s:g}"]
    return [*argv, *extra]
