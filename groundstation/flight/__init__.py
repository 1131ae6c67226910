"""The flight application: ``groundstation fly`` and everything it runs.

==================  ==========================================================================
module              job
==================  ==========================================================================
``config``          the mission's ``[links] [limits] [policy] [flight]`` tables; policy enums
``frames_config``   the mission's ``[frames]``: each vehicle's local frame in the world
``phases``          phases, mission-event kinds, outcomes; the state a flight's parts share
``vehicle_link``    MAVSDK to both vehicles: the ground station's one MAVLink (and NED) edge
``swing_link``      the swing sensor's MQTT samples, validated, with reconnects
``truth``           the emulator's ground-truth side channel
``schedule``        the deadline grid of the ticks, aligned to the inputs (pure), and sleeping
``judgement``       input ages, flight envelope, mission policy (pure)
``tick_messages``   the log messages of one tick (pure)
``loop``            the control loop: one tick per deadline, one setpoint per vehicle
``logpump``         every message of a flight into its log, never raising
``thrust_models``   the mission's thrust model or the autopilot's (pure)
``preflight``       the checks before arming, as a checklist with measured values
``sequencer``       the phases from ``arm`` to ``disarm``, and ending a flight safely
``runner``          one flight wired together: log, truth, links, parts
``view``            the live terminal view
``realtime``        SCHED_FIFO for a flight
``fly_cli``         ``groundstation fly`` (``--preflight-only``: the checklist, never arms)
``align``           ``groundstation align``: measure the local frames on the ground
==================  ==========================================================================
"""
