"""The pure control core: the paper's model, the controllers, setpoints, frames, metrics.

Nothing here does I/O, reads a clock or uses asyncio (a test enforces it), so every
piece can be tested and replayed: the same inputs give the same outputs.

- :mod:`~groundstation.core.model` -- the dual-lift model, derived (``derivation``);
- :mod:`~groundstation.core.controllers` -- the controllers behind one interface;
- :mod:`~groundstation.core.references` -- what the formation is asked to follow;
- :mod:`~groundstation.core.setpoint` -- thrust vector -> attitude + thrust setpoint;
- :mod:`~groundstation.core.frames` -- ENU/FLU <-> NED/FRD, used only at MAVLink edges;
- :mod:`~groundstation.core.metrics` -- Table I and the other flight metrics.
"""
