"""The autopilot's parameters and their MAVLink encoding (PX4 conventions).

PX4 sends integer parameters *bytewise*: the int32's four bytes reinterpreted
as the float ``param_value`` (it says so with
``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE`` in AUTOPILOT_VERSION).
MAVSDK's param plugin decodes it that way for PX4; pymavlink users read
floats directly and need :func:`decode_param_value` for the integers.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.errors import ParamError

__all__ = [
    "ParamSpec",
    "ParamTable",
    "encode_param_value",
    "decode_param_value",
    "PARAM_TYPE_FLOAT",
    "PARAM_TYPE_INT32",
]

PARAM_TYPE_FLOAT: int = mavlink.MAV_PARAM_TYPE_REAL32
PARAM_TYPE_INT32: int = mavlink.MAV_PARAM_TYPE_INT32
_INT_TYPES = {
    mavlink.MAV_PARAM_TYPE_UINT8,
    mavlink.MAV_PARAM_TYPE_INT8,
    mavlink.MAV_PARAM_TYPE_UINT16,
    mavlink.MAV_PARAM_TYPE_INT16,
    mavlink.MAV_PARAM_TYPE_UINT32,
    mavlink.MAV_PARAM_TYPE_INT32,
}


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name (<= 16 characters), type, default and admissible values.

    Parameters
    ----------
    name
        PX4 name, e.g. ``"COM_OF_LOSS_T"``.
    default
        Initial value.
    minimum, maximum
        Inclusive range; a set outside it is refused.
    integer
        True for an INT32 parameter.
    allowed
        For enumerations: the values this emulator implements.
    read_only
        Refuse every set (e.g. ``MAV_SYS_ID``, fixed by the process).
    description
        One line for ``sim-bridge params``.
    """

    name: str
    default: float
    minimum: float = -math.inf
    maximum: float = math.inf
    integer: bool = False
    allowed: tuple[int, ...] | None = None
    read_only: bool = False
    description: str = ""

    def __post_init__(self) -> None:
        if not 0 < len(self.name) <= 16:
            raise ValueError(f"parameter name {self.name!r} must be 1..16 characters")
        self.check(self.default)

    @property
    def mav_type(self) -> int:
        """MAVLink ``MAV_PARAM_TYPE`` of the parameter."""
        return PARAM_TYPE_INT32 if self.integer else PARAM_TYPE_FLOAT

    def check(self, value: float) -> float | int:
        """Return ``value`` converted to the parameter's type, or raise :class:`ParamError`."""
        if not math.isfinite(value):
            raise ParamError(f"{self.name}: value {value!r} is not finite")
        if self.integer:
            if value != int(value):
                raise ParamError(f"{self.name}: integer parameter, got {value!r}")
            value = int(value)
        else:
            # The wire carries float32: store what a client will read back.
            value = float(struct.unpack("<f", struct.pack("<f", float(value)))[0])
        if not self.minimum <= value <= self.maximum:
            raise ParamError(f"{self.name}: {value!r} outside [{self.minimum:g}, {self.maximum:g}]")
        if self.allowed is not None and value not in self.allowed:
            raise ParamError(f"{self.name}: {value!r} not one of {list(self.allowed)}")
        return value


def encode_param_value(value: float | int, mav_type: int) -> float:
    """``param_value`` on the wire: integers bytewise (PX4), floats as they are."""
    if mav_type in _INT_TYPES:
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
    return float(value)


def decode_param_value(param_value: float, mav_type: int) -> float | int:
    """Inverse of :func:`encode_param_value`."""
    if mav_type in _INT_TYPES:
        return int(struct.unpack("<i", struct.pack("<f", float(param_value)))[0])
    return float(param_value)


class ParamTable:
    """The parameters of one autopilot, in a fixed order (their MAVLink index).

    Parameters
    ----------
    specs
        The parameters, in index order.
    overrides
        Initial values replacing the defaults (from the mission's
        ``[emulator.params]``); unknown names raise :class:`ParamError`.
    """

    def __init__(self, specs: Iterable[ParamSpec], overrides: Mapping[str, float] | None = None):
        self._specs: dict[str, ParamSpec] = {}
        for spec in specs:
            if spec.name in self._specs:
                raise ValueError(f"duplicate parameter {spec.name}")
            self._specs[spec.name] = spec
        self._order = list(self._specs)
        self._values: dict[str, float | int] = {n: s.default for n, s in self._specs.items()}
        self._listeners: list[Callable[[str, float | int], None]] = []
        for name, value in (overrides or {}).items():
            self._values[self.spec(name).name] = self.spec(name).check(value)

    def __len__(self) -> int:
        return len(self._order)

    def __contains__(self, name: object) -> bool:
        return name in self._specs

    def __getitem__(self, name: str) -> float | int:
        try:
            return self._values[name]
        except KeyError:
            raise ParamError(f"unknown parameter {name!r}") from None

    @property
    def names(self) -> list[str]:
        """Parameter names in index order."""
        return list(self._order)

    def spec(self, name: str) -> ParamSpec:
        """The spec of ``name``; raise :class:`ParamError` if there is none."""
        try:
            return self._specs[name]
        except KeyError:
            raise ParamError(f"unknown parameter {name!r}") from None

    def index(self, name: str) -> int:
        """MAVLink index of ``name``."""
        return self._order.index(self.spec(name).name)

    def name_at(self, index: int) -> str:
        """Name of the parameter at MAVLink index ``index``."""
        if not 0 <= index < len(self._order):
            raise ParamError(f"parameter index {index} outside 0..{len(self._order) - 1}")
        return self._order[index]

    def set(self, name: str, value: float) -> float | int:
        """Set ``name`` (checked against its spec) and notify listeners; return the stored value."""
        spec = self.spec(name)
        if spec.read_only:
            raise ParamError(f"{name}: read-only")
        stored = spec.check(value)
        self._values[name] = stored
        for listener in self._listeners:
            listener(name, stored)
        return stored

    def subscribe(self, listener: Callable[[str, float | int], None]) -> None:
        """Call ``listener(name, value)`` after every successful :meth:`set`."""
        self._listeners.append(listener)

    def wire_value(self, name: str) -> tuple[float, int]:
        """``(param_value, param_type)`` of ``name`` as PARAM_VALUE carries it."""
        spec = self.spec(name)
        return encode_param_value(self._values[name], spec.mav_type), spec.mav_type
