"""What the gain parameters drive: the position controller and the world's inner loop.

``MPC_*`` and ``THR_MDL_FAC`` set :class:`~.position_control.PositionGains`
(:data:`~.px4_params.POSITION_PARAMS`); ``MC_*`` go to the world's inner loop
through ``world.set_inner_loop_gain`` (:data:`~.px4_params.INNER_LOOP_PARAMS`),
from the start (so ``[emulator.params]`` overrides are flown) and on every set.
The world validates an inner-loop gain before the table stores it, so a set it
refuses leaves both untouched.
"""

from __future__ import annotations

from collections.abc import Callable

from sim_bridge.autopilot.params import ParamTable
from sim_bridge.autopilot.position_control import PositionGains
from sim_bridge.autopilot.px4_params import INNER_LOOP_PARAMS, POSITION_PARAMS
from sim_bridge.errors import ParamError

__all__ = ["GainBinding", "InnerLoopSetter"]

#: ``world.set_inner_loop_gain(i, name, axis, value)``; raises ``ValueError`` to refuse.
InnerLoopSetter = Callable[[int, str, int, float], None]


class GainBinding:
    """Keeps one vehicle's gains equal to its parameters.

    Parameters
    ----------
    index
        The vehicle in the world.
    params
        The parameter table (subscribed to).
    gains
        The position controller's gains, updated in place.
    inner_loop
        The world's inner-loop setter; ``None`` makes the ``MC_*`` parameters read-only.

    Raises
    ------
    ParamError
        An initial ``MC_*`` value the world refuses.
    """

    def __init__(
        self,
        index: int,
        params: ParamTable,
        gains: PositionGains,
        inner_loop: InnerLoopSetter | None,
    ) -> None:
        self._index = index
        self._params = params
        self.gains = gains
        self._inner_loop = inner_loop
        self._sync_position_gains()
        if inner_loop is not None:
            for name, (field, axis) in INNER_LOOP_PARAMS.items():
                try:
                    inner_loop(index, field, axis, float(params[name]))
                except ValueError as e:  # the world's WorldStateError
                    raise ParamError(f"{name} = {params[name]!r}: {e}") from e
        params.subscribe(self._on_change)

    def _sync_position_gains(self) -> None:
        for name, (field, *_) in POSITION_PARAMS.items():
            setattr(self.gains, field, self._params[name])

    def _on_change(self, name: str, value: float) -> None:
        if name in INNER_LOOP_PARAMS and self._inner_loop is not None:
            field, axis = INNER_LOOP_PARAMS[name]
            self._inner_loop(self._index, field, axis, float(value))
        self._sync_position_gains()

    def check(self, name: str, value: float) -> None:
        """Refuse (ParamError) a value of ``name`` the world would not fly; before a set."""
        if name not in INNER_LOOP_PARAMS:
            return
        if self._inner_loop is None:
            raise ParamError(f"{name}: read-only in this world")
        stored = self._params.spec(name).check(value)
        field, axis = INNER_LOOP_PARAMS[name]
        try:
            self._inner_loop(self._index, field, axis, float(stored))
        except ValueError as e:  # the world's WorldStateError
            # Short: STATUSTEXT carries 50 characters ("MC_ROLL_P: must be > 0, got 0.0").
            reason = str(e).rsplit("): ", 1)[-1].removeprefix("value ")
            raise ParamError(f"{name}: {reason}") from e
