"""Missions: the TOML file that says what to fly, validated, with the paper's experiments built in.

``load_mission("indoor")`` loads a built-in mission, any other argument a TOML file.
This package reads the tables of the control core (``[mission] [system] [start]
[target] [control] [setpoint] [reference]``); every other table is kept raw in
``Mission.raw`` and validated by its owner: ``[links] [limits] [policy] [flight]``
by the flight app (:mod:`groundstation.flight.config`), ``[world]`` and
``[emulator]`` by the emulator (:mod:`sim_bridge`), ``[router]`` by :mod:`onboard`,
``[swing_sensor]`` by :mod:`swing_sensor`.
"""

from groundstation.missions.mission import (
    Mission,
    MissionError,
    builtin_names,
    builtin_text,
    load_mission,
    load_mission_text,
)
from groundstation.missions.reference import (
    ReferenceSettings,
    mission_envelope,
    mission_reference,
)

__all__ = [
    "Mission",
    "MissionError",
    "builtin_names",
    "builtin_text",
    "load_mission",
    "load_mission_text",
    "mission_envelope",
    "mission_reference",
    "ReferenceSettings",
]
