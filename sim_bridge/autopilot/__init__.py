"""The emulated PX4 autopilot: one per vehicle, on MAVLink, in sim time.

:class:`Autopilot` (:mod:`.autopilot`) is the interface the bridge and the tests
use; the parts behind it each do one job: modes and arming (:mod:`.modes`),
commands (:mod:`.commands`), parameters (:mod:`.params`, :mod:`.px4_params`,
:mod:`.param_protocol`, :mod:`.gains`), offboard input and its failsafe
(:mod:`.offboard`, :mod:`.setpoints`), the autopilot's own flying
(:mod:`.flight`, :mod:`.position_control`), the telemetry schedule
(:mod:`.streams`), the messages out (:mod:`.messages`) and the estimate
(:mod:`.nav`). The world is ENU/FLU; only :mod:`.messages` and
:mod:`.setpoints` meet MAVLink's NED/FRD, through :mod:`groundstation.core.frames`.
"""

from sim_bridge.autopilot.autopilot import Autopilot, AutopilotWorld
from sim_bridge.autopilot.commands import FORCE_MAGIC
from sim_bridge.autopilot.counters import AutopilotCounters
from sim_bridge.autopilot.px4_params import default_param_specs, vehicle_param_specs
from sim_bridge.autopilot.streams import DEFERRABLE_S, STREAMS

__all__ = [
    "DEFERRABLE_S",
    "FORCE_MAGIC",
    "STREAMS",
    "Autopilot",
    "AutopilotCounters",
    "AutopilotWorld",
    "default_param_specs",
    "vehicle_param_specs",
]
