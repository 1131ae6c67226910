"""PX4's flight modes and their encoding in HEARTBEAT ``custom_mode``: the one definition.

PX4 packs its mode as ``custom_mode = main << 16 | sub << 24`` (PX4's
``px4_custom_mode.h``); ground stations (MAVSDK, QGroundControl, MAVProxy)
decode it only when the heartbeat says ``autopilot = MAV_AUTOPILOT_PX4`` and
``base_mode`` has ``MAV_MODE_FLAG_CUSTOM_MODE_ENABLED``. DO_SET_MODE carries the
same pair as ``param2 = main``, ``param3 = sub``.

:class:`FlightMode` names the modes as MAVSDK's telemetry does (``HOLD`` is
AUTO.LOITER, ``POSCTL`` position mode), so the ground station, the emulated
autopilot and the onboard router speak of one mode by one name.
"""

from __future__ import annotations

from enum import Enum, IntEnum

__all__ = [
    "MainMode",
    "AutoSubMode",
    "FlightMode",
    "OffboardLossAction",
    "encode_custom_mode",
    "decode_custom_mode",
    "describe_custom_mode",
    "is_offboard",
    "BASE_MODE_CUSTOM_ARMED",
]

#: DO_SET_MODE param1 as MAVSDK sends it: custom mode enabled | safety armed.
BASE_MODE_CUSTOM_ARMED = 129


class MainMode(IntEnum):
    """PX4 main modes (``PX4_CUSTOM_MAIN_MODE_*``)."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class AutoSubMode(IntEnum):
    """PX4 AUTO sub-modes (``PX4_CUSTOM_SUB_MODE_AUTO_*``)."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    RTGS = 7
    FOLLOW_TARGET = 8


def encode_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 ``custom_mode`` of a ``(main, sub)`` mode."""
    if not 0 <= main <= 255 or not 0 <= sub <= 255:
        raise ValueError(f"PX4 mode out of range: main={main}, sub={sub}")
    return (int(main) << 16) | (int(sub) << 24)


def decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    """``(main, sub)`` of a PX4 ``custom_mode``."""
    custom_mode = int(custom_mode)
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def is_offboard(custom_mode: int) -> bool:
    """Whether a PX4 ``custom_mode`` is OFFBOARD."""
    return decode_custom_mode(custom_mode)[0] == MainMode.OFFBOARD


def describe_custom_mode(custom_mode: int) -> str:
    """Readable name such as ``AUTO.LOITER`` or ``OFFBOARD`` (``MAIN9`` if unknown)."""
    main, sub = decode_custom_mode(custom_mode)
    try:
        name = MainMode(main).name
    except ValueError:
        return f"MAIN{main}"
    if main == MainMode.AUTO:
        try:
            name += "." + AutoSubMode(sub).name
        except ValueError:
            name += f".SUB{sub}"
    return name


class FlightMode(Enum):
    """A PX4 flight mode by MAVSDK's name, valued ``(main, sub)``.

    ``UNKNOWN`` (0, 0) stands for "not reported yet" or a mode PX4 has and TwinLift
    does not name.
    """

    UNKNOWN = (0, 0)
    MANUAL = (MainMode.MANUAL, 0)
    ALTCTL = (MainMode.ALTCTL, 0)
    POSCTL = (MainMode.POSCTL, 0)
    ACRO = (MainMode.ACRO, 0)
    STABILIZED = (MainMode.STABILIZED, 0)
    RATTITUDE = (MainMode.RATTITUDE, 0)
    OFFBOARD = (MainMode.OFFBOARD, 0)
    READY = (MainMode.AUTO, AutoSubMode.READY)
    TAKEOFF = (MainMode.AUTO, AutoSubMode.TAKEOFF)
    HOLD = (MainMode.AUTO, AutoSubMode.LOITER)
    MISSION = (MainMode.AUTO, AutoSubMode.MISSION)
    RETURN_TO_LAUNCH = (MainMode.AUTO, AutoSubMode.RTL)
    LAND = (MainMode.AUTO, AutoSubMode.LAND)
    FOLLOW_ME = (MainMode.AUTO, AutoSubMode.FOLLOW_TARGET)

    @property
    def main(self) -> int:
        return int(self.value[0])

    @property
    def sub(self) -> int:
        return int(self.value[1])

    @property
    def custom_mode(self) -> int:
        """The heartbeat's ``custom_mode`` of this mode."""
        return encode_custom_mode(self.main, self.sub)

    @classmethod
    def from_main_sub(cls, main: int, sub: int) -> FlightMode:
        """The mode a ``(main, sub)`` pair (DO_SET_MODE, a heartbeat) means.

        The sub-mode matters only for AUTO; AUTO with sub-mode 0 reads as LOITER
        (HOLD), which is what MAVSDK's ``hold()`` means. Unknown pairs: ``UNKNOWN``.
        """
        main, sub = int(main), int(sub)
        # The sub-mode only means something in AUTO.
        sub = (sub or AutoSubMode.LOITER) if main == MainMode.AUTO else 0
        for mode in cls:
            if mode.value == (main, sub) and mode is not cls.UNKNOWN:
                return mode
        return cls.UNKNOWN

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> FlightMode:
        """The mode of a heartbeat's ``custom_mode``."""
        return cls.from_main_sub(*decode_custom_mode(custom_mode))

    @classmethod
    def from_name(cls, name: str) -> FlightMode:
        """The mode called ``name`` (MAVSDK's enum names); ``UNKNOWN`` if there is none."""
        try:
            return cls[str(name).upper()]
        except KeyError:
            return cls.UNKNOWN


class OffboardLossAction(IntEnum):
    """``COM_OBL_RC_ACT`` values (PX4's encoding)."""

    POSITION = 0
    ALTITUDE = 1
    MANUAL = 2
    RTL = 3
    LAND = 4
    HOLD = 5
    TERMINATE = 6
    DISARM = 7
