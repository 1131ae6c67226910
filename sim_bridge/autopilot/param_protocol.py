"""The MAVLink parameter protocol of one autopilot: PARAM_REQUEST_LIST / READ, PARAM_SET.

Values go out PX4-bytewise (:meth:`~.params.ParamTable.wire_value`); a set is
answered with the value in force, whether it was taken or refused (with a
STATUSTEXT saying why).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.autopilot.counters import AutopilotCounters
from sim_bridge.autopilot.messages import MessageWriter
from sim_bridge.autopilot.params import ParamTable, decode_param_value
from sim_bridge.errors import ParamError

__all__ = ["ParamProtocol"]


def _param_name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).rstrip("\x00")


class ParamProtocol:
    """Answers one vehicle's parameter messages.

    Parameters
    ----------
    params
        The table served.
    writer
        Sends PARAM_VALUE and STATUSTEXT.
    counters
        ``params_set`` and ``param_sets_refused`` are counted here.
    check
        Called with ``(name, value)`` before a set; raises ParamError to refuse it.
    """

    def __init__(
        self,
        params: ParamTable,
        writer: MessageWriter,
        counters: AutopilotCounters,
        check: Callable[[str, float], None],
    ) -> None:
        self._params = params
        self._writer = writer
        self._counters = counters
        self._check = check

    def _send(self, name: str) -> None:
        p = self._params
        value, mav_type = p.wire_value(name)
        self._writer.param_value(name, value, mav_type, len(p), p.index(name))

    def request_list(self) -> None:
        """PARAM_REQUEST_LIST: every parameter, in index order."""
        for name in self._params.names:
            self._send(name)

    def request_read(self, msg: Any) -> None:
        """PARAM_REQUEST_READ by index (>= 0) or by name."""
        try:
            if msg.param_index >= 0:
                name = self._params.name_at(msg.param_index)
            else:
                name = self._params.spec(_param_name(msg.param_id)).name
        except ParamError as e:
            self._writer.status_text(mavlink.MAV_SEVERITY_WARNING, f"param read: {e}")
            return
        self._send(name)

    def set(self, msg: Any) -> None:
        """PARAM_SET: checked, stored, answered with the value in force."""
        c = self._counters
        name = _param_name(msg.param_id)
        if name not in self._params:
            c.param_sets_refused += 1
            self._writer.status_text(mavlink.MAV_SEVERITY_WARNING, f"param set: unknown {name}")
            return
        try:
            value = decode_param_value(msg.param_value, msg.param_type)
            self._check(name, value)
            self._params.set(name, value)
            c.params_set += 1
        except ParamError as e:
            c.param_sets_refused += 1
            self._writer.status_text(mavlink.MAV_SEVERITY_WARNING, f"param set refused: {e}")
        # The answer is the value now in force, whether or not the set was taken.
        self._send(name)
