"""Ports picked for another program, and a router that would talk to itself.

``groundstation sim`` picks the ground routers' network ports before they exist, and
a port picked and released can be anybody's ephemeral port a moment later. When a
router shares a port with itself it takes its own datagrams as its peer's (CI saw
ground router gs-q1 "peer" with its own address and no command reach vehicle 1).
"""

from __future__ import annotations

import asyncio
import errno
import socket

import pytest
from pymavlink.dialects.v20 import all as mavlink

from onboard.config import RouterConfig, SigningConfig
from onboard.endpoints import UdpLink, is_own_address, parse_endpoint
from onboard.router import Router
from twinlift.procs import UdpPortReservation, free_udp_ports


def _reuse_socket(port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.bind(("127.0.0.1", port))
    return s


def test_free_ports_avoid_the_ports_they_are_told_to() -> None:
    first = free_udp_ports(4)
    again = free_udp_ports(4, avoid=first)
    assert len(set(again)) == 4
    assert not set(again) & set(first)


def test_a_reserved_port_is_nobody_elses_until_its_owner_binds_it() -> None:
    with UdpPortReservation(2) as reserved:
        held = set(reserved.ports)
        assert len(held) == 2
        # No bind to port 0 (an ephemeral port, another picker) is handed a held port.
        for _ in range(300):
            assert not set(free_udp_ports(3)) & held
        # Its owner binds it (SO_REUSEADDR, as udpin endpoints do) and gets the traffic.
        owner = _reuse_socket(reserved.ports[0])
        owner.settimeout(5)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            tx.sendto(b"to the owner", ("127.0.0.1", reserved.ports[0]))
        assert owner.recv(64) == b"to the owner"
        owner.close()
    # Released: the port can be bound without SO_REUSEADDR again.
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", reserved.ports[1]))


def test_a_udpin_on_port_0_shares_its_port_with_nobody() -> None:
    """Only a fixed port is bound SO_REUSEADDR (to take it back at once after a restart).

    With the flag on a port-0 bind, the kernel may hand out a port another SO_REUSEADDR
    socket holds (a ground router's network port), and a later bind of that port with the
    flag succeeds: two routers share one port and each gets the other's traffic.
    """

    async def run() -> None:
        link = UdpLink(parse_endpoint("udpin://127.0.0.1:0", side="fc"), _ignore, _ignore)
        await link.open()
        assert link.local_socket is not None
        port = link.local_socket[1]
        with pytest.raises(OSError) as refused:
            _reuse_socket(port).close()
        assert refused.value.errno == errno.EADDRINUSE
        link.close()
        (free,) = free_udp_ports(1)
        fixed = UdpLink(parse_endpoint(f"udpin://127.0.0.1:{free}", side="fc"), _ignore, _ignore)
        await fixed.open()
        _reuse_socket(free).close()  # a fixed port is reusable, as a restarted router needs
        fixed.close()

    asyncio.run(run())


def _ignore(*_: object) -> None:
    pass


def test_own_addresses_are_this_hosts_sockets_not_a_remote_with_the_same_port() -> None:
    own = {("127.0.0.1", 4000), ("0.0.0.0", 5000)}
    assert is_own_address(("127.0.0.1", 4000), own)
    assert is_own_address(("127.0.0.1", 5000), own)  # the wildcard socket, to itself
    # A remote router with the same port number (symmetric setups) is a genuine peer.
    assert not is_own_address(("10.0.0.7", 5000), own)
    assert not is_own_address(("10.0.0.7", 4000), own)
    assert not is_own_address(("127.0.0.1", 4001), own)


def test_a_router_whose_network_side_sends_to_its_own_port_does_not_talk_to_itself() -> None:
    """The collision, made on purpose: the network side sends to the local side's port.

    The flight controller's heartbeat goes out of the network side and straight back into
    the local side. Without the guard the local side would take its own network socket for
    the flight controller and send it everything from then on.
    """

    async def run() -> tuple[dict, str]:
        (port,) = free_udp_ports(1)
        cfg = RouterConfig(
            local=parse_endpoint(f"udpin://127.0.0.1:{port}", side="fc"),
            network=(parse_endpoint(f"udpout://127.0.0.1:{port}", side="gcs"),),
            signing=SigningConfig(insecure=True),
            status_interval_s=60,
        )
        async with Router(cfg) as router:
            fc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            fc.bind(("127.0.0.1", 0))
            fc.setblocking(False)
            mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
            heartbeat = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(mav)
            fc.sendto(heartbeat, ("127.0.0.1", port))
            # The heartbeat loops back into the local side as a datagram from the router's
            # own network socket: wait until that has been seen and refused.
            for _ in range(500):
                if router.status()["own_datagrams"]:
                    break
                await asyncio.sleep(0.01)
            status = router.status()
            host, fc_port = fc.getsockname()
            fc.close()
        return status, f"{host}:{fc_port}"

    status, fc_address = asyncio.run(run())
    assert status["own_datagrams"] >= 1
    # Still the flight controller, not the router's own network socket.
    assert status["local"]["peer"] == fc_address
