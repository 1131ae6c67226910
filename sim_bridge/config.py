"""The ``[emulator]`` table of a mission: links, telemetry rates, sensors, truth, failsafe.

Every key is optional; unknown keys are refused naming the dotted key.
All defaults spelled out::

    [emulator]
    origin_lat_deg = 47.397742     # local origin (HOME_POSITION, GLOBAL_POSITION_INT)
    origin_lon_deg = 8.545594
    origin_alt_m = 0.0             # AMSL of ENU z = 0: NAV_TAKEOFF's param7 (AMSL) is then z

    [emulator.vehicle1]            # and [emulator.vehicle2]
    sysid = 1                      # 2
    gcs_host = "127.0.0.1"         # where the vehicle sends, like PX4 SITL's -o
    gcs_port = 14540               # 14541
    bind_host = "127.0.0.1"        # where it listens; 0 = any free port
    bind_port = 0
    local_origin = [0.35, -0.25, 0.0]   # [-0.4, 0.3, 0.0]: where the vehicle's own local
    local_yaw_deg = 23.0           # -41.0  frame (VIO) sits in the world, as on real vehicles;
                                   # LOCAL_POSITION_NED, ODOMETRY, attitudes and setpoints are
                                   # in it. `groundstation sim` writes the matching [frames].

    [emulator.telemetry]           # Hz; 0 switches a stream off
    heartbeat_hz = 1.0
    sys_status_hz = 1.0
    extended_sys_state_hz = 5.0
    attitude_quaternion_hz = 100.0
    local_position_ned_hz = 100.0
    odometry_hz = 30.0
    attitude_hz = 10.0
    global_position_int_hz = 10.0

    [emulator.vio]                 # the position/velocity estimate (visual-inertial odometry)
    rate_hz = 100.0
    latency_s = 0.02
    position_noise_m = 0.005       # standard deviation per axis
    velocity_noise_mps = 0.01
    position_bias_m = [0.0, 0.0, 0.0]   # ENU
    velocity_bias_mps = [0.0, 0.0, 0.0]

    [emulator.imu]                 # the cargo IMU (WitMotion frames on a pseudo-terminal)
    enabled = true
    link = ""                      # optional symlink to the pty, e.g. "/tmp/twinlift-imu"
                                   # (only in /tmp, /run/twinlift or $XDG_RUNTIME_DIR)
    rate_hz = 100.0
    noise_deg = 0.1                # on the angle about the IMU's y axis (theta_s)
    bias_deg = 0.0
    mounting_offset_deg = 0.0
    rate_noise_dps = 0.2
    rate_bias_dps = 0.0
    accel_noise_mps2 = 0.02

    [emulator.truth]               # ground truth side channel, JSON over UDP
    enabled = true
    host = "127.0.0.1"
    port = 14650
    rate_hz = 100.0

    [emulator.failsafe]
    offboard_loss_timeout_s = 0.5  # COM_OF_LOSS_T
    offboard_loss_action = "hold"  # COM_OBL_RC_ACT: hold | position | land

    [emulator.params]              # initial values of any autopilot parameter
    # MPC_XY_P = 0.95
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any

from groundstation.core.local_frame import LocalFrame
from sim_bridge.errors import EmulatorConfigError
from twinlift.px4 import OffboardLossAction
from twinlift.tables import Table

__all__ = [
    "EmulatorConfig",
    "VehicleLinkConfig",
    "TelemetryConfig",
    "VioConfig",
    "ImuConfig",
    "TruthConfig",
    "FailsafeConfig",
    "OFFBOARD_LOSS_ACTIONS",
    "DEFAULT_LOCAL_FRAMES",
]

#: Each emulated vehicle's local frame by default: distinct, as two VIO cameras switched on
#: in different places would make them (every emulated flight exercises ``[frames]``).
DEFAULT_LOCAL_FRAMES = (
    LocalFrame((0.35, -0.25, 0.0), 23.0),
    LocalFrame((-0.4, 0.3, 0.0), -41.0),
)

#: ``offboard_loss_action`` -> PX4 ``COM_OBL_RC_ACT``: the actions the emulator flies.
OFFBOARD_LOSS_ACTIONS = {
    "position": OffboardLossAction.POSITION,
    "land": OffboardLossAction.LAND,
    "hold": OffboardLossAction.HOLD,
}

Vec3 = tuple[float, float, float]


def _vec3(t: Table, name: str, default: Vec3) -> Vec3:
    x = t.vector(name, 3, default)
    return x[0], x[1], x[2]


def _rate(t: Table, name: str, default: float, lo: float = 1.0) -> float:
    # At most one sample per 1 ms physics step.
    return t.number(name, default, lo=lo, hi=1000.0, hint=" Hz")


@dataclass(frozen=True)
class VehicleLinkConfig:
    """One vehicle's MAVLink UDP link (PX4 SITL: sends to ``gcs``, listens on ``bind``)."""

    sysid: int
    gcs_host: str = "127.0.0.1"
    gcs_port: int = 14540
    bind_host: str = "127.0.0.1"
    bind_port: int = 0
    #: Where the vehicle's local frame sits in the world (ENU, m) and its yaw (deg).
    local_origin: Vec3 = (0.0, 0.0, 0.0)
    local_yaw_deg: float = 0.0

    @property
    def frame(self) -> LocalFrame:
        """The vehicle's local frame in the world."""
        return LocalFrame(self.local_origin, self.local_yaw_deg)

    @classmethod
    def read(cls, t: Table, index: int) -> VehicleLinkConfig:
        """Vehicle ``index``'s link (sysid ``index + 1``, PX4 SITL's port by default)."""
        default = DEFAULT_LOCAL_FRAMES[index]
        out = cls(
            local_origin=_vec3(t, "local_origin", default.origin),
            local_yaw_deg=t.number(
                "local_yaw_deg", default.yaw_deg, lo=-360.0, hi=360.0, hint=" deg"
            ),
            sysid=t.integer("sysid", index + 1, lo=1, hi=254),
            gcs_host=t.host("gcs_host", cls.gcs_host),
            gcs_port=t.integer("gcs_port", 14540 + index, lo=1, hi=65535),
            bind_host=t.host("bind_host", cls.bind_host),
            bind_port=t.integer("bind_port", 0, lo=0, hi=65535),
        )
        t.done()
        return out


@dataclass(frozen=True)
class TelemetryConfig:
    """Stream rates in Hz (sim time); 0 switches a stream off. SET_MESSAGE_INTERVAL overrides."""

    heartbeat_hz: float = 1.0
    sys_status_hz: float = 1.0
    extended_sys_state_hz: float = 5.0
    attitude_quaternion_hz: float = 100.0
    local_position_ned_hz: float = 100.0
    odometry_hz: float = 30.0
    attitude_hz: float = 10.0
    global_position_int_hz: float = 10.0

    @classmethod
    def read(cls, t: Table) -> TelemetryConfig:
        """The stream rates of table ``t`` (defaults for those it leaves out)."""
        out = cls(**{f.name: _rate(t, f.name, getattr(cls, f.name), lo=0.0) for f in fields(cls)})
        t.done()
        return out


@dataclass(frozen=True)
class VioConfig:
    """Visual-inertial odometry: the position/velocity estimate the autopilot flies on."""

    rate_hz: float = 100.0
    latency_s: float = 0.02
    position_noise_m: float = 0.005
    velocity_noise_mps: float = 0.01
    position_bias_m: Vec3 = (0.0, 0.0, 0.0)
    velocity_bias_mps: Vec3 = (0.0, 0.0, 0.0)

    @classmethod
    def read(cls, t: Table) -> VioConfig:
        """The estimate's model of table ``t`` (defaults for what it leaves out)."""
        out = cls(
            rate_hz=_rate(t, "rate_hz", cls.rate_hz),
            latency_s=t.number("latency_s", cls.latency_s, lo=0.0, hi=1.0, hint=" s"),
            position_noise_m=t.number("position_noise_m", cls.position_noise_m, lo=0.0, hint=" m"),
            velocity_noise_mps=t.number(
                "velocity_noise_mps", cls.velocity_noise_mps, lo=0.0, hint=" m/s"
            ),
            position_bias_m=_vec3(t, "position_bias_m", cls.position_bias_m),
            velocity_bias_mps=_vec3(t, "velocity_bias_mps", cls.velocity_bias_mps),
        )
        t.done()
        return out


def run_directories() -> tuple[str, ...]:
    """Where a mission file may create the IMU's symlink: the temporary directory,
    ``/run/twinlift`` and ``$XDG_RUNTIME_DIR`` (resolved)."""
    roots = [tempfile.gettempdir(), "/run/twinlift", os.environ.get("XDG_RUNTIME_DIR", "")]
    return tuple(os.path.realpath(r) for r in roots if r)


def _imu_link(t: Table, name: str, default: str) -> str:
    """A symlink path inside one of :func:`run_directories` (a mission creates and
    deletes the link: it may not name a file anywhere else)."""
    link = t.string(name, default)
    if not link:
        return link
    if not os.path.isabs(link):
        raise t.error(name, f"must be an absolute path, got {link!r}")
    parent = os.path.realpath(os.path.dirname(link))
    target = os.path.join(parent, os.path.basename(link))
    roots = run_directories()
    if not os.path.basename(link) or not any(
        os.path.commonpath([target, r]) == r and target != r for r in roots
    ):
        raise t.error(
            name,
            f"{link!r} is outside the run directories ({', '.join(roots)}): a mission may "
            "not create or delete files elsewhere (sim-bridge run --imu-pty LINK can)",
        )
    return target


@dataclass(frozen=True)
class ImuConfig:
    """The cargo IMU: WitMotion frames on a pseudo-terminal."""

    enabled: bool = True
    link: str = ""
    rate_hz: float = 100.0
    noise_deg: float = 0.1
    bias_deg: float = 0.0
    mounting_offset_deg: float = 0.0
    rate_noise_dps: float = 0.2
    rate_bias_dps: float = 0.0
    accel_noise_mps2: float = 0.02

    @classmethod
    def read(cls, t: Table) -> ImuConfig:
        """The cargo IMU of table ``t`` (defaults for what it leaves out)."""
        out = cls(
            enabled=t.boolean("enabled", cls.enabled),
            link=_imu_link(t, "link", cls.link),
            rate_hz=_rate(t, "rate_hz", cls.rate_hz),
            noise_deg=t.number("noise_deg", cls.noise_deg, lo=0.0, hi=90.0, hint=" deg"),
            bias_deg=t.number("bias_deg", cls.bias_deg, lo=-90.0, hi=90.0, hint=" deg"),
            mounting_offset_deg=t.number(
                "mounting_offset_deg", cls.mounting_offset_deg, lo=-90.0, hi=90.0, hint=" deg"
            ),
            rate_noise_dps=t.number("rate_noise_dps", cls.rate_noise_dps, lo=0.0, hint=" deg/s"),
            rate_bias_dps=t.number("rate_bias_dps", cls.rate_bias_dps, hint=" deg/s"),
            accel_noise_mps2=t.number(
                "accel_noise_mps2", cls.accel_noise_mps2, lo=0.0, hint=" m/s^2"
            ),
        )
        t.done()
        return out


@dataclass(frozen=True)
class TruthConfig:
    """The ground-truth side channel (JSON datagrams, see :mod:`sim_bridge.truth`)."""

    enabled: bool = True
    host: str = "127.0.0.1"
    port: int = 14650
    rate_hz: float = 100.0

    @classmethod
    def read(cls, t: Table) -> TruthConfig:
        """The truth channel of table ``t`` (defaults for what it leaves out)."""
        out = cls(
            enabled=t.boolean("enabled", cls.enabled),
            host=t.host("host", cls.host),
            port=t.integer("port", cls.port, lo=1, hi=65535),
            rate_hz=_rate(t, "rate_hz", cls.rate_hz),
        )
        t.done()
        return out


@dataclass(frozen=True)
class FailsafeConfig:
    """Defaults of the offboard-loss parameters (``COM_OF_LOSS_T``, ``COM_OBL_RC_ACT``)."""

    offboard_loss_timeout_s: float = 0.5
    offboard_loss_action: str = "hold"

    @property
    def action_code(self) -> int:
        """PX4 ``COM_OBL_RC_ACT`` value of the action."""
        return int(OFFBOARD_LOSS_ACTIONS[self.offboard_loss_action])

    @classmethod
    def read(cls, t: Table) -> FailsafeConfig:
        """The failsafe of table ``t`` (defaults for what it leaves out)."""
        out = cls(
            offboard_loss_timeout_s=t.number(
                "offboard_loss_timeout_s", cls.offboard_loss_timeout_s, lo=0.01, hi=60.0, hint=" s"
            ),
            offboard_loss_action=t.choice(
                "offboard_loss_action", cls.offboard_loss_action, list(OFFBOARD_LOSS_ACTIONS)
            ),
        )
        t.done()
        return out


def _default_vehicles() -> tuple[VehicleLinkConfig, VehicleLinkConfig]:
    f1, f2 = DEFAULT_LOCAL_FRAMES
    return (
        VehicleLinkConfig(
            sysid=1, gcs_port=14540, local_origin=f1.origin, local_yaw_deg=f1.yaw_deg
        ),
        VehicleLinkConfig(
            sysid=2, gcs_port=14541, local_origin=f2.origin, local_yaw_deg=f2.yaw_deg
        ),
    )


@dataclass(frozen=True)
class EmulatorConfig:
    """The whole ``[emulator]`` table; ``EmulatorConfig()`` is all defaults."""

    vehicles: tuple[VehicleLinkConfig, VehicleLinkConfig] = field(default_factory=_default_vehicles)
    telemetry: TelemetryConfig = field(default_factory=TelemetryConfig)
    vio: VioConfig = field(default_factory=VioConfig)
    imu: ImuConfig = field(default_factory=ImuConfig)
    truth: TruthConfig = field(default_factory=TruthConfig)
    failsafe: FailsafeConfig = field(default_factory=FailsafeConfig)
    params: Mapping[str, float] = field(default_factory=dict)
    origin_lat_deg: float = 47.397742
    origin_lon_deg: float = 8.545594
    origin_alt_m: float = 0.0

    @classmethod
    def from_dict(
        cls, d: Any, where: str = "emulator", *, source: str | None = None
    ) -> EmulatorConfig:
        """Validate a parsed ``[emulator]`` table (``None`` or ``{}``: all defaults).

        Raises
        ------
        EmulatorConfigError
            Naming the dotted key at fault, e.g. ``emulator.imu.noise_deg``.
        """
        t = Table(d, where, source, error=EmulatorConfigError)
        v1 = VehicleLinkConfig.read(t.table("vehicle1"), 0)
        v2 = VehicleLinkConfig.read(t.table("vehicle2"), 1)
        if v1.sysid == v2.sysid:
            raise t.error("vehicle2.sysid", "both vehicles have the same sysid")
        # Names and ranges are the autopilot's (ParamTable checks them); here only numbers,
        # kept as written (an integer parameter stays an int).
        pt = t.table("params")
        params: dict[str, float] = {}
        for name in pt.data:
            pt.number(name)
            params[name] = pt.get(name)
        out = cls(
            vehicles=(v1, v2),
            telemetry=TelemetryConfig.read(t.table("telemetry")),
            vio=VioConfig.read(t.table("vio")),
            imu=ImuConfig.read(t.table("imu")),
            truth=TruthConfig.read(t.table("truth")),
            failsafe=FailsafeConfig.read(t.table("failsafe")),
            params=params,
            origin_lat_deg=t.number(
                "origin_lat_deg", cls.origin_lat_deg, lo=-90, hi=90, hint=" deg"
            ),
            origin_lon_deg=t.number(
                "origin_lon_deg", cls.origin_lon_deg, lo=-180, hi=180, hint=" deg"
            ),
            origin_alt_m=t.number("origin_alt_m", cls.origin_alt_m, lo=-1000, hi=9000, hint=" m"),
        )
        t.done()
        return out

    def with_overrides(
        self,
        *,
        gcs_host: str | None = None,
        gcs_ports: tuple[int, int] | None = None,
        bind_ports: tuple[int, int] | None = None,
        imu_link: str | None = None,
        imu_enabled: bool | None = None,
        truth: tuple[str, int] | None = None,
        truth_enabled: bool | None = None,
    ) -> EmulatorConfig:
        """A copy with the command line's main settings applied (``None`` keeps a value)."""
        vehicles = list(self.vehicles)
        for i, v in enumerate(vehicles):
            changes: dict[str, Any] = {}
            if gcs_host is not None:
                changes["gcs_host"] = gcs_host
            if gcs_ports is not None:
                changes["gcs_port"] = gcs_ports[i]
            if bind_ports is not None:
                changes["bind_port"] = bind_ports[i]
            vehicles[i] = replace(v, **changes)
        imu = self.imu
        if imu_link is not None:
            imu = replace(imu, link=imu_link)
        if imu_enabled is not None:
            imu = replace(imu, enabled=imu_enabled)
        tr = self.truth
        if truth is not None:
            tr = replace(tr, host=truth[0], port=truth[1])
        if truth_enabled is not None:
            tr = replace(tr, enabled=truth_enabled)
        return replace(self, vehicles=(vehicles[0], vehicles[1]), imu=imu, truth=tr)
