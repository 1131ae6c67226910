"""Endpoint syntax and the thin I/O adapters behind it.

Syntax (the same on the command line and in the config file, and the URLs the other
TwinLift commands and MAVSDK write; the older ``udpin:HOST:PORT`` forms without ``//``
are still accepted)
-------------------------------------------------------------------------------------------
``udpin://HOST:PORT``
    Listen on HOST:PORT (PORT 0: any free port, reported in the ready line);
    send to whoever sent the last datagram (like PX4 SITL or a
    mavlink-router server endpoint). Nothing is sent before the first
    datagram arrives. On a signed side, only a datagram with a verified frame
    moves the peer (:attr:`Link.peer_needs_proof`): one forged datagram must
    not divert the vehicle's link to an attacker.
``udpout://HOST:PORT``
    Send to HOST:PORT from an ephemeral port; accept replies on it.
``udp://HOST:PORT``
    ``udpin`` for ``--fc`` (the flight controller or emulator sends to the
    router), ``udpout`` for ``--gcs`` (the router sends to a ground station
    listening there, such as MAVSDK's ``udpin://0.0.0.0:14540``).
``serial:DEVICE[:BAUD]``
    A serial port (default 921600 baud), 8N1, no flow control. Reopened every
    ``serial_reopen_s`` while it is missing.
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import logging
import os
import socket
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, Protocol, cast

from onboard.errors import EndpointError

if TYPE_CHECKING:
    import serial

log = logging.getLogger(__name__)

Kind = Literal["udpin", "udpout", "serial"]
DEFAULT_BAUD = 921600

DataCallback = Callable[["Link", bytes], None]
StateCallback = Callable[["Link", bool, str], None]


@dataclass(frozen=True, slots=True)
class EndpointSpec:
    """A parsed endpoint; ``str()`` gives back the canonical syntax (``udpin://H:P``...)."""

    kind: Kind
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = DEFAULT_BAUD

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial:{self.device}:{self.baud}"
        return f"{self.kind}://{self.host}:{self.port}"


def parse_endpoint(text: str, *, side: Literal["fc", "gcs"], key: str = "") -> EndpointSpec:
    """Parse an endpoint specification.

    Parameters
    ----------
    text
        ``udpin://HOST:PORT``, ``udpout://HOST:PORT``, ``udp://HOST:PORT`` or
        ``serial:DEVICE[:BAUD]``, as the other commands write addresses; the older
        forms without ``//`` (``udpin:HOST:PORT``) and ``serial:///dev/ttyX:BAUD`` too.
    side
        ``"fc"`` or ``"gcs"``: decides what ``udp://`` means.
    key
        Where the text came from, for the error message.

    Raises
    ------
    EndpointError
        Naming ``key`` and what is wrong.
    """
    key = key or f"--{side}"
    scheme, sep, rest = text.partition(":")
    if sep and rest.startswith("//"):
        # The URL form the other TwinLift commands (and MAVSDK) use: udpin://HOST:PORT,
        # udpout://HOST:PORT, udp://HOST:PORT, serial:///dev/ttyX:BAUD; the same endpoint.
        rest = rest[2:]
    if not sep or not rest:
        raise EndpointError(
            key,
            "expected udpin://HOST:PORT, udpout://HOST:PORT, udp://HOST:PORT or "
            f"serial:DEVICE[:BAUD], got {text!r}",
        )
    if scheme == "serial":
        device, baud = rest, DEFAULT_BAUD
        head, sep2, tail = rest.rpartition(":")
        if sep2 and tail.isdigit():
            device, baud = head, int(tail)
        if not device:
            raise EndpointError(key, f"missing serial device in {text!r}")
        if not 50 <= baud <= 20_000_000:
            raise EndpointError(key, f"baud rate out of range in {text!r}")
        return EndpointSpec("serial", device=device, baud=baud)
    if scheme not in ("udp", "udpin", "udpout"):
        raise EndpointError(
            key, f"unknown endpoint type {scheme!r} in {text!r} (udpin, udpout, udp, serial)"
        )
    host, sep2, port_text = rest.rpartition(":")
    if not sep2 or not host or not port_text.isdigit():
        raise EndpointError(key, f"expected {scheme}://HOST:PORT, got {text!r}")
    try:
        ipaddress.IPv4Address(host)
    except ValueError:
        raise EndpointError(
            key, f"HOST must be an IPv4 address, got {host!r} in {text!r}"
        ) from None
    port = int(port_text)
    kind: Kind
    if scheme == "udp":
        kind = "udpin" if side == "fc" else "udpout"
    else:
        kind = "udpin" if scheme == "udpin" else "udpout"
    if not 0 <= port <= 65535 or (kind == "udpout" and port == 0):
        raise EndpointError(key, f"port out of range in {text!r}")
    return EndpointSpec(kind, host=host, port=port)


class Link:
    """Base of the adapters: bytes in through ``on_data``, out through :meth:`send`.

    Parameters
    ----------
    spec
        The endpoint.
    on_data
        Called (in the event loop) with every datagram or serial read.
    on_state
        Called with ``(link, up, detail)`` when a link goes down or comes back.
    """

    datagram = True

    def __init__(self, spec: EndpointSpec, on_data: DataCallback, on_state: StateCallback) -> None:
        self.spec = spec
        self._on_data = on_data
        self._on_state = on_state
        self.internal_errors = 0
        #: Learn the peer only from datagrams the router vouches for
        #: (:meth:`accept_sender`), not from any datagram (a ``udpin`` on a signed side).
        self.peer_needs_proof = False
        #: Send errors that ``send`` could not report by returning ``False``:
        #: short serial writes, ICMP errors reported later (the caller counts
        #: the ``False`` returns).
        self.send_errors = 0
        #: The addresses of every socket of this process's router (shared, filled once
        #: all its links are open): a datagram from one of them is the router talking
        #: to itself through a port another of its sockets holds, never a peer.
        self.own_addresses: set[tuple[str, int]] = set()
        #: Datagrams dropped because they came from :attr:`own_addresses`.
        self.own_datagrams = 0

    def deliver(self, data: bytes) -> None:
        """Hand received bytes to ``on_data`` (the adapters call it for every read).

        A bug triggered by one datagram must not stop the router: an exception
        is logged and counted in :attr:`internal_errors`.
        """
        try:
            self._on_data(self, data)
        except Exception:
            self.internal_errors += 1
            if self.internal_errors <= 10 or self.internal_errors % 1000 == 0:
                log.exception(
                    "%s: error handling %d bytes (%d so far)",
                    self.address,
                    len(data),
                    self.internal_errors,
                )

    @property
    def address(self) -> str:
        """The endpoint as actually opened (real port for ``udpin://...:0``)."""
        return str(self.spec)

    def accept_sender(self) -> None:
        """The datagram being delivered was genuine: its sender may become the peer."""

    async def open(self) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def send(self, data: bytes) -> bool:  # pragma: no cover - interface
        """Send ``data``; ``False`` if it could not go out (no peer, link down)."""
        raise NotImplementedError

    def close(self) -> None:  # pragma: no cover - interface
        raise NotImplementedError


class _DatagramSender(Protocol):
    """What :class:`UdpLink` uses of asyncio's datagram transport.

    The selector event loop's transport has ``get_write_buffer_size`` although
    ``asyncio.DatagramTransport`` does not declare it.
    """

    def sendto(self, data: bytes, addr: tuple[str, int]) -> None: ...

    def get_write_buffer_size(self) -> int: ...

    def close(self) -> None: ...


class UdpProtocol(asyncio.DatagramProtocol):
    """The asyncio protocol of a :class:`UdpLink`: hands it the transport and the datagrams."""

    def __init__(self, link: UdpLink) -> None:
        self.link = link

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.link.attach(cast(_DatagramSender, transport))

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.link._received(data, addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while the peer is not (yet) listening: normal,
        # but a datagram was lost, so it is counted.
        self.link.send_errors += 1
        log.debug("%s: %s", self.link.address, exc)


class UdpLink(Link):
    """``udpin`` / ``udpout`` endpoint on a non-blocking UDP socket.

    When the socket would block, asyncio queues datagrams without limit; beyond
    ``max_buffer`` queued bytes the link drops new datagrams and counts them
    (late telemetry and setpoints are worthless, memory is not).
    """

    max_buffer = 64 * 1024

    def __init__(self, spec: EndpointSpec, on_data: DataCallback, on_state: StateCallback) -> None:
        super().__init__(spec, on_data, on_state)
        self._transport: _DatagramSender | None = None
        self._peer: tuple[str, int] | None = (
            (spec.host, spec.port) if spec.kind == "udpout" else None
        )
        self._local: tuple[str, int] | None = None
        self._sender: tuple[str, int] | None = None

    @property
    def address(self) -> str:
        if self.spec.kind == "udpin" and self._local:
            return f"udpin://{self._local[0]}:{self._local[1]}"
        return str(self.spec)

    @property
    def peer(self) -> tuple[str, int] | None:
        """Where :meth:`send` goes (``None`` for a ``udpin`` nobody talked to yet)."""
        return self._peer

    @property
    def local_socket(self) -> tuple[str, int] | None:
        """The address the socket is bound to (an ``udpout``'s ephemeral port too)."""
        return self._local

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            if self.spec.kind == "udpin":
                if self.spec.port:
                    # A router restarted on its fixed port binds it again at once.
                    # Never on port 0: the kernel may then hand out a port another
                    # SO_REUSEADDR socket holds, and the two share it silently.
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                sock.bind((self.spec.host, self.spec.port))
            else:
                local = (
                    "127.0.0.1" if ipaddress.IPv4Address(self.spec.host).is_loopback else "0.0.0.0"
                )
                sock.bind((local, 0))
        except OSError as exc:
            sock.close()
            raise EndpointError(str(self.spec), f"cannot bind: {exc.strerror or exc}") from None
        self._local = sock.getsockname()
        await loop.create_datagram_endpoint(lambda: UdpProtocol(self), sock=sock)

    def attach(self, transport: _DatagramSender) -> None:
        """Send through ``transport`` from now on (asyncio calls it via :class:`UdpProtocol`)."""
        self._transport = transport

    def _received(self, data: bytes, addr: tuple[str, int]) -> None:
        if self.own_addresses and is_own_address(addr, self.own_addresses):
            # A port collision (two programs handed the same free port): taking this
            # sender as the peer would make the router talk to itself.
            self.own_datagrams += 1
            if self.own_datagrams == 1 or self.own_datagrams % 1000 == 0:
                log.warning(
                    "%s: %d datagram(s) from this router's own socket %s:%d dropped: "
                    "another endpoint of this router is bound to that port (a port collision)",
                    self.address,
                    self.own_datagrams,
                    addr[0],
                    addr[1],
                )
            return
        if self.spec.kind == "udpin":
            if self.peer_needs_proof:
                self._sender = addr  # the router calls accept_sender() if it is genuine
            else:
                self._peer = addr
        self.deliver(data)

    def accept_sender(self) -> None:
        if self.spec.kind == "udpin" and self._sender is not None:
            self._peer = self._sender

    def send(self, data: bytes) -> bool:
        transport = self._transport
        if transport is None or self._peer is None:
            return False
        if transport.get_write_buffer_size() + len(data) > self.max_buffer:
            return False
        transport.sendto(data, self._peer)
        return True

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None


class SerialLink(Link):
    """Serial port read through the event loop's selector; reopened when it vanishes.

    Parameters
    ----------
    reopen_s
        Delay between attempts to reopen a missing port.
    """

    datagram = False

    def __init__(
        self,
        spec: EndpointSpec,
        on_data: DataCallback,
        on_state: StateCallback,
        reopen_s: float = 0.5,
    ) -> None:
        super().__init__(spec, on_data, on_state)
        self.reopen_s = reopen_s
        self._serial: serial.Serial | None = None
        self._fd: int | None = None
        self._task: asyncio.Task[None] | None = None
        self._closed = False
        self.up = False
        # Rest of a frame the UART took only in part: finished before anything else
        # so the FC never sees half a frame followed by another.
        self._pending = b""

    async def open(self) -> None:
        # A missing port at start is not fatal: the daemon waits for it.
        if not self._try_open():
            self._on_state(self, False, f"{self.spec.device} not available, retrying")
            self._schedule_reopen()

    def _try_open(self) -> bool:
        import serial  # pyserial; imported here so UDP-only use does not need it

        try:
            ser = serial.Serial(
                self.spec.device,
                self.spec.baud,
                timeout=0,
                write_timeout=0,  # never block the event loop
                rtscts=False,
                xonxoff=False,
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            log.debug("open %s failed: %s", self.spec.device, exc)
            return False
        self._serial = ser
        self._fd = ser.fileno()
        os.set_blocking(self._fd, False)  # send() relies on it (pyserial sets it too)
        asyncio.get_running_loop().add_reader(self._fd, self._readable)
        self.up = True
        return True

    def _schedule_reopen(self) -> None:
        if self._closed or (self._task is not None and not self._task.done()):
            return
        self._task = asyncio.get_running_loop().create_task(self._reopen_loop())

    async def _reopen_loop(self) -> None:
        while not self._closed:
            await asyncio.sleep(self.reopen_s)
            if self._try_open():
                self._on_state(self, True, f"{self.spec.device} open")
                return

    def _readable(self) -> None:
        import serial

        ser = self._serial
        if ser is None:
            return
        try:
            data = ser.read(max(ser.in_waiting, 1))
        except (serial.SerialException, OSError) as exc:
            self._lost(str(exc))
            return
        if data:
            self.deliver(data)

    def _lost(self, detail: str) -> None:
        self._drop_port()
        self._on_state(self, False, f"{self.spec.device} lost ({detail}), reopening")
        self._schedule_reopen()

    def _drop_port(self) -> None:
        if self._fd is not None:
            with contextlib.suppress(RuntimeError, ValueError):
                loop = asyncio.get_running_loop()
                loop.remove_reader(self._fd)
                loop.remove_writer(self._fd)
            self._fd = None
        self._pending = b""  # a reopened port starts on a frame boundary
        if self._serial is not None:
            with contextlib.suppress(OSError):
                self._serial.close()
            self._serial = None
        self.up = False

    def send(self, data: bytes) -> bool:
        """Write ``data`` without blocking, whole or not at all.

        ``data`` is one or more whole frames. If the driver's buffer is full, or
        the rest of an earlier short write is still waiting, it is dropped
        (``False``). If the driver takes only part of it, the rest is written
        as soon as the port is writable, and the short write is counted in
        :attr:`send_errors`.
        """
        if self._fd is None:
            return False
        if self._pending:
            return False
        try:
            n = os.write(self._fd, data)
        except BlockingIOError:
            return False
        except OSError as exc:
            self._lost(str(exc))
            return False
        if n < len(data):
            self.send_errors += 1
            self._pending = data[n:]
            asyncio.get_running_loop().add_writer(self._fd, self._writable)
        return True

    def _writable(self) -> None:
        if self._fd is None:
            return
        try:
            n = os.write(self._fd, self._pending)
        except BlockingIOError:
            return
        except OSError as exc:
            self._lost(str(exc))
            return
        self._pending = self._pending[n:]
        if not self._pending:
            asyncio.get_running_loop().remove_writer(self._fd)

    def close(self) -> None:
        self._closed = True
        if self._task is not None:
            self._task.cancel()
        self._drop_port()


def is_own_address(addr: tuple[str, int], own: set[tuple[str, int]]) -> bool:
    """Whether a datagram's source ``addr`` is one of the sockets in ``own``.

    A socket bound to the wildcard address sends to itself from a loopback address.
    A remote sender may well use the same port number (symmetric ``14550`` setups):
    from another host it is never this socket.
    """
    host, port = addr[0], addr[1]
    for h, p in own:
        if p != port:
            continue
        if h == host or (h == "0.0.0.0" and host.startswith("127.")):
            return True
    return False


def make_link(
    spec: EndpointSpec, on_data: DataCallback, on_state: StateCallback, *, reopen_s: float = 0.5
) -> Link:
    """The adapter for ``spec``."""
    if spec.kind == "serial":
        return SerialLink(spec, on_data, on_state, reopen_s=reopen_s)
    return UdpLink(spec, on_data, on_state)
