"""The flight application: ``groundstation fly`` and everything it runs.

The control loop (:mod:`~groundstation.flight.loop`), the links to the vehicles
(:mod:`~groundstation.flight.vehicle_link`, the one MAVLink edge of the ground
station) and to the swing sensor (:mod:`~groundstation.flight.swing_link`), the
mission runner and its phases, the live view, and the flight tables of a mission
(:mod:`~groundstation.flight.config`).
"""
