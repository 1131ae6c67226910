"""One quadrotor's actuation and attitude: inner loop, motors, rigid-body rotation, airframe drag.

The world integrates the translation of all three bodies together (the cables
couple them); a :class:`Quadrotor` gives it the force its rotors and the air
put on the vehicle over one step, and advances its own attitude meanwhile:

* the PX4-like inner loop (:class:`~sim_bridge.physics.vehicle.InnerLoop`)
  turns the attitude setpoint into a torque command;
* the motors follow thrust and torque commands with a first-order lag
  (exact discretisation), and the mixer's torque authority vanishes at zero
  and at full collective thrust;
* Euler's equations, semi-implicit, then an exact quaternion exponential;
* rotor drag (linear in the body-frame air velocity, growing with rotor speed)
  and parasitic drag (quadratic), as :mod:`.config` describes.

Scalar floats only: the world calls :meth:`Quadrotor.forces` twice per 1 ms step.
"""

from __future__ import annotations

import math

from sim_bridge.physics.attitude import level, rotate
from sim_bridge.physics.config import DragConfig, InnerLoopConfig, MotorConfig, VehicleConfig
from sim_bridge.physics.state import Quat, Vec3
from sim_bridge.physics.vehicle import InnerLoop, thrust_from_command

__all__ = ["Quadrotor"]


class Quadrotor:
    """The rotational and actuator state of one vehicle.

    Parameters
    ----------
    vehicle
        Mass, inertia, thrust curve and torque limits.
    inner_loop
        The attitude/rate controller's gains.
    motors
        The motors' time constant.
    drag
        Rotor and parasitic drag coefficients.
    g
        Gravity (m/s^2).
    dt
        The world's step (s), for the motor lag's discretisation.
    hover_thrust
        The thrust (N) at which the rotor-drag coefficients hold: the vehicle's hover
        thrust in the formation (the world passes its weight and half the cargo's);
        ``None``: its own weight.

    Attributes
    ----------
    attitude
        Quaternion ``(w, x, y, z)`` body to world.
    body_rates
        rad/s, body FLU.
    thrust
        Collective thrust the motors produce (N).
    command_attitude, command_thrust
        The setpoint held until changed (normalised thrust 0..1).
    external_force
        A test hook: world-frame force (N) applied instead of the motors, or ``None``.
    """

    __slots__ = (
        "attitude",
        "body_rates",
        "thrust",
        "command_attitude",
        "command_thrust",
        "external_force",
        "inner_loop",
        "_command_force",
        "_torque",
        "_max_thrust",
        "_curve",
        "_inertia",
        "_max_torque",
        "_hover_thrust",
        "_motor_alpha",
        "_drag_on",
        "_rotor_drag",
        "_half_rho_cda",
    )

    def __init__(
        self,
        vehicle: VehicleConfig,
        inner_loop: InnerLoopConfig,
        motors: MotorConfig,
        drag: DragConfig,
        g: float,
        dt: float,
        hover_thrust: float | None = None,
    ) -> None:
        self.inner_loop = InnerLoop(inner_loop, vehicle)
        self._max_thrust = vehicle.max_thrust
        self._curve = vehicle.thrust_curve
        self._inertia = vehicle.inertia
        self._max_torque = vehicle.max_torque
        # Rotor drag is given at hover rotor speed (config: the vehicle's hover thrust in the
        # formation, its weight and half the cargo's); without one, its own weight.
        self._hover_thrust = vehicle.mass * g if hover_thrust is None else hover_thrust
        self._motor_alpha = 1.0 - math.exp(-dt / motors.time_constant)
        self._drag_on = drag.enabled
        self._rotor_drag = drag.rotor_drag
        self._half_rho_cda = tuple(0.5 * drag.air_density * c for c in drag.vehicle_cd_area)
        self.reset((1.0, 0.0, 0.0, 0.0), 0.0)

    def reset(self, attitude: Quat, command_thrust: float) -> None:
        """At rest in ``attitude``, commanding it, motors settled at ``command_thrust``."""
        self.attitude = attitude
        self.body_rates = [0.0, 0.0, 0.0]
        self._torque = [0.0, 0.0, 0.0]
        self.external_force: Vec3 | None = None
        self.inner_loop.reset()
        self.command(attitude, command_thrust)
        self.thrust = self._command_force

    def command(self, attitude: Quat, thrust: float) -> None:
        """Hold attitude setpoint ``attitude`` and normalised thrust ``thrust`` (0..1, checked)."""
        self.command_attitude = attitude
        self.command_thrust = thrust
        # The motors' steady-state thrust, once per command rather than once per step.
        self._command_force = thrust_from_command(thrust, self._max_thrust, self._curve)

    @property
    def produced_thrust(self) -> float:
        """Collective thrust (N): the motors', or the size of the external force."""
        ext = self.external_force
        return math.sqrt(sum(x * x for x in ext)) if ext is not None else self.thrust

    def forces(
        self,
        vx: float,
        vy: float,
        vz: float,
        wx: float,
        wy: float,
        wz: float,
        landed: bool,
        dt: float,
    ) -> Vec3:
        """Advance inner loop, motors and attitude by ``dt``; return thrust + drag (N, world).

        Parameters
        ----------
        vx, vy, vz
            The vehicle's velocity (m/s, ENU) at the start of the step.
        wx, wy, wz
            The wind (m/s, ENU) over the step.
        landed
            Resting on its gear: held level and still, integrators frozen (as PX4 does).
        dt
            Step (s).
        """
        ext = self.external_force
        q = self.attitude
        if ext is not None:
            fx, fy, fz = ext
            thrust = 0.0
            zx = 2.0 * (q[1] * q[3] + q[0] * q[2])
            zy = 2.0 * (q[2] * q[3] - q[0] * q[1])
            zz = 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2])
        else:
            rates = self.body_rates
            tau_cmd = self.inner_loop.torque(
                q, (rates[0], rates[1], rates[2]), self.command_attitude, dt, integrate=not landed
            )
            a = self._motor_alpha
            thrust = self.thrust + a * (self._command_force - self.thrust)
            self.thrust = thrust
            tau = self._torque
            tau[0] += a * (tau_cmd[0] - tau[0])
            tau[1] += a * (tau_cmd[1] - tau[1])
            tau[2] += a * (tau_cmd[2] - tau[2])
            zx0 = 2.0 * (q[1] * q[3] + q[0] * q[2])
            zy0 = 2.0 * (q[2] * q[3] - q[0] * q[1])
            zz0 = 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2])
            if landed:
                # The gear holds it level and still; PX4 freezes the integrators.
                q = level(q)
                rates[0] = rates[1] = rates[2] = 0.0
                self.inner_loop.reset()
            else:
                ix, iy, iz = self._inertia
                wbx, wby, wbz = rates
                # Mixer limits: with rotor thrusts in [0, T_max / 4] the torque available
                # falls to zero at zero and at full collective thrust (no air mode).
                tmax = self._max_thrust
                authority = 2.0 * min(thrust, tmax - thrust) / tmax
                mt = self._max_torque
                lim = mt[0] * authority
                t0 = tau[0]
                tx = 0.0 if lim <= 0.0 else (lim if t0 > lim else (-lim if t0 < -lim else t0))
                lim = mt[1] * authority
                t0 = tau[1]
                ty = 0.0 if lim <= 0.0 else (lim if t0 > lim else (-lim if t0 < -lim else t0))
                lim = mt[2] * authority
                t0 = tau[2]
                tz = 0.0 if lim <= 0.0 else (lim if t0 > lim else (-lim if t0 < -lim else t0))
                # Euler's equations, semi-implicit: new rates then rotate with them.
                wbx += dt * (tx - (iz - iy) * wby * wbz) / ix
                wby += dt * (ty - (ix - iz) * wbz * wbx) / iy
                wbz += dt * (tz - (iy - ix) * wbx * wby) / iz
                rates[0], rates[1], rates[2] = wbx, wby, wbz
                q = rotate(q, wbx, wby, wbz, dt)
            self.attitude = q
            zx = 2.0 * (q[1] * q[3] + q[0] * q[2])
            zy = 2.0 * (q[2] * q[3] - q[0] * q[1])
            zz = 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2])
            # Thrust direction averaged over the step (second order in the attitude motion).
            fx = 0.5 * thrust * (zx + zx0)
            fy = 0.5 * thrust * (zy + zy0)
            fz = 0.5 * thrust * (zz + zz0)
        if self._drag_on:
            ax, ay, az = vx - wx, vy - wy, vz - wz
            # Rotor drag acts in the rotor plane, grows with rotor speed ~ sqrt(thrust).
            if thrust > 0.0:
                q0, q1, q2, q3 = q
                xx = 1.0 - 2.0 * (q2 * q2 + q3 * q3)
                xy = 2.0 * (q1 * q2 + q0 * q3)
                xz = 2.0 * (q1 * q3 - q0 * q2)
                yx = 2.0 * (q1 * q2 - q0 * q3)
                yy = 1.0 - 2.0 * (q1 * q1 + q3 * q3)
                yz = 2.0 * (q2 * q3 + q0 * q1)
                bx = xx * ax + xy * ay + xz * az
                by = yx * ax + yy * ay + yz * az
                bz = zx * ax + zy * ay + zz * az
                s = math.sqrt(thrust / self._hover_thrust)
                kr = self._rotor_drag
                bx *= -kr[0] * s
                by *= -kr[1] * s
                bz *= -kr[2] * s
                fx += xx * bx + yx * by + zx * bz
                fy += xy * bx + yy * by + zy * bz
                fz += xz * bx + yz * by + zz * bz
            sp = math.sqrt(ax * ax + ay * ay + az * az)
            c = self._half_rho_cda
            fx -= c[0] * sp * ax
            fy -= c[1] * sp * ay
            fz -= c[2] * sp * az
        return fx, fy, fz
