"""TwinLift's companion-computer daemon.

``onboard router`` forwards MAVLink between the flight controller (serial or
UDP) and one or more ground stations (UDP), validating and counting every
frame, signs the WiFi hop with MAVLink 2 message signing (verifying and
dropping what comes unsigned, badly signed or replayed), and runs the offboard
setpoint watchdog that commands hold (or land) when the ground station's
setpoint stream stops or freezes. With ``--role ground`` the same router is the
signing end on the ground-station laptop, between MAVSDK and one vehicle.
``onboard keygen`` writes key files. See ``onboard/README.md``.
"""
