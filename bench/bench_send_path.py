"""The ways to send one SET_ATTITUDE_TARGET per tick, by CPU per setpoint (this process).

A PX4-like peer (a child process: heartbeats, telemetry at 100 Hz, counts what it receives)
stands in for the vehicle; this process connects MAVSDK 4 to it and sends ``--n`` setpoints
at ``--rate`` Hz per way, measuring process CPU (all of MAVSDK's threads included) per
setpoint and the call's own wall time:

* ``direct-json``: ``MavlinkDirect.send_message`` with the fields as ``json.dumps`` (today);
* ``direct-fstring``: the same call, the JSON written by a format string;
* ``offboard``: ``Offboard.set_attitude`` -- for reference only: MAVSDK re-sends the last
  setpoint every 50 ms on its own thread, so a frozen loop keeps the vehicle flying
  (breaks "no tick, no setpoint");
* ``pymavlink``: packed by pymavlink and sent from our own UDP socket, bypassing MAVSDK
  (a second MAVLink peer beside MAVSDK: its own sequence numbers and source port);
* ``own-socket``: what the flight app does since: packed by
  :mod:`groundstation.flight.setpoint_wire` (one ``struct.pack``, the X.25 checksum) and
  sent from its own socket (to the ground router, which signs it).

Usage::

    .venv/bin/python bench/bench_send_path.py --n 2000
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import textwrap
import time

import numpy as np

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent.parent))

PEER = textwrap.dedent(
    """
    import socket, sys, time
    from pymavlink.dialects.v20 import common as mav
    port = int(sys.argv[1])
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.005)
    dst = ("127.0.0.1", port)
    class Out:
        def write(self, b):
            sock.sendto(b, dst)
    m = mav.MAVLink(Out(), srcSystem=1, srcComponent=1)
    print(sock.getsockname()[1], flush=True)
    t0 = time.monotonic(); next_hb = next_tel = 0.0; got = 0; last = 0.0
    while True:
        now = time.monotonic()
        if now >= next_hb:
            next_hb = now + 0.5
            m.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4,
                             mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6 << 16, mav.MAV_STATE_ACTIVE)
        if now >= next_tel:
            next_tel = now + 0.01
            ms = int((now - t0) * 1000)
            m.local_position_ned_send(ms, 0, 0, -1, 0, 0, 0)
            m.attitude_quaternion_send(ms, 1, 0, 0, 0, 0, 0, 0)
        if now - last > 0.5:
            last = now
            print(f"got {got}", flush=True)
        try:
            data, _ = sock.recvfrom(65536)
        except (TimeoutError, OSError):
            continue
        got += sum(1 for x in (m.parse_buffer(data) or []) if x.get_type() == "SET_ATTITUDE_TARGET")
    """
)


def _json_fields(q: list[float], thrust: float) -> str:
    return json.dumps(
        {
            "time_boot_ms": 0,
            "target_system": 1,
            "target_component": 1,
            "type_mask": 7,
            "q": q,
            "body_roll_rate": 0.0,
            "body_pitch_rate": 0.0,
            "body_yaw_rate": 0.0,
            "thrust": thrust,
            "thrust_body": [0.0, 0.0, 0.0],
        }
    )


_FMT = (
    '{{"time_boot_ms":0,"target_system":1,"target_component":1,"type_mask":7,'
    '"q":[{:.9g},{:.9g},{:.9g},{:.9g}],"body_roll_rate":0,"body_pitch_rate":0,'
    '"body_yaw_rate":0,"thrust":{:.9g},"thrust_body":[0,0,0]}}'
)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--n", type=int, default=2000)
    p.add_argument("--rate", type=float, default=200.0)
    args = p.parse_args(argv)

    import mavsdk
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage
    from mavsdk.plugins.offboard import Attitude, Offboard
    from pymavlink.dialects.v20 import common as mav

    port_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    port_sock.bind(("127.0.0.1", 0))
    port = port_sock.getsockname()[1]
    port_sock.close()
    peer = subprocess.Popen(
        [sys.executable, "-c", PEER, str(port)], stdout=subprocess.PIPE, text=True
    )
    assert peer.stdout is not None
    peer_port = int(peer.stdout.readline())
    mavsdk.log_subscribe(lambda *_a: True)
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    m.add_any_connection_with_handle(f"udpin://127.0.0.1:{port}")
    deadline = time.monotonic() + 15
    system = None
    while system is None and time.monotonic() < deadline:
        for s in m.get_systems():
            if s.is_connected():
                system = s
        time.sleep(0.05)
    if system is None:
        raise SystemExit("no system")
    direct = MavlinkDirect(system)
    offboard = Offboard(system)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    link = mav.MAVLink(None, srcSystem=245, srcComponent=190)
    q = [0.99, 0.01, 0.02, 0.03]

    def direct_json() -> None:
        direct.send_message(MavlinkMessage("SET_ATTITUDE_TARGET", 0, 0, 1, 1, _json_fields(q, 0.5)))

    def direct_fstring() -> None:
        direct.send_message(MavlinkMessage("SET_ATTITUDE_TARGET", 0, 0, 1, 1, _FMT.format(*q, 0.5)))

    def offboard_set() -> None:
        offboard.set_attitude(Attitude(1.0, 2.0, 3.0, 0.5))

    from groundstation.flight.setpoint_wire import SetpointSocket

    own = SetpointSocket(lambda: ("127.0.0.1", peer_port), 245, 1)

    def own_socket() -> None:
        own.send(q, 0.5)

    def pymav() -> None:
        msg = link.set_attitude_target_encode(0, 1, 1, 7, q, 0.0, 0.0, 0.0, 0.5)
        sock.sendto(msg.pack(link), ("127.0.0.1", peer_port))

    ways = [
        ("direct-json", direct_json),
        ("direct-fstring", direct_fstring),
        ("pymavlink", pymav),
        ("own-socket", own_socket),
        ("offboard", offboard_set),
    ]
    print(f"load average {os.getloadavg()}; {args.n} setpoints at {args.rate:g} Hz per way")
    period = 1.0 / args.rate
    rows = []
    for name, fn in ways:
        # Idle CPU of the same length first (MAVSDK's own telemetry work), then sending.
        c0, t0 = time.process_time(), time.monotonic()
        time.sleep(args.n * period)
        idle = (time.process_time() - c0) / (time.monotonic() - t0)
        walls = []
        c0, t0 = time.process_time(), time.monotonic()
        nxt = t0
        for _ in range(args.n):
            nxt += period
            w = time.perf_counter()
            fn()
            walls.append(time.perf_counter() - w)
            time.sleep(max(0.0, nxt - time.monotonic()))
        wall = time.monotonic() - t0
        cpu = time.process_time() - c0 - idle * wall
        rows.append(
            (
                name,
                1e6 * cpu / args.n,
                1e6 * np.percentile(walls, 50),
                1e6 * np.percentile(walls, 99),
            )
        )
        if name == "offboard":
            time.sleep(0.3)  # its resend timer keeps going: that is the point
    for name, cpu, p50, p99 in rows:
        print(f"{name:<16} CPU {cpu:7.1f} us/setpoint   call p50 {p50:6.1f} us  p99 {p99:7.1f} us")
    peer.kill()
    m.destroy()
    return 0


if __name__ == "__main__":
    sys.exit(main())
