"""Lee, Leok & McClamroch (2010) geometric tracking controller on SE(3), with flatness feedforward.

Gains follow RotorS's Bebop 2 set and its conventions: position/velocity gains act on the error as
forces (N/m, N s/m), and attitude/rate gains act as torques (RotorS pre-multiplies them by J^-1
and then multiplies the angular acceleration by J again in its allocation, so torque = -k e).
"""

from __future__ import annotations

import math

import numpy as np
import msgspec

from evplanner.geometry import cross, vee
from evplanner.trajectory.flatness import flat_rates_single
from evplanner.trajectory.path import TrajectorySample
from evplanner.vehicle.allocation import Mixer
from evplanner.vehicle.params import DroneParams

E3 = np.array([0.0, 0.0, 1.0])


class LeeGains(msgspec.Struct, frozen=True):
    """Defaults: RotorS's Bebop 2 position and velocity gains; attitude and rate gains retuned.

    RotorS's attitude gains (0.15, 0.15, 0.15) / rates (0.03, 0.03, 0.05) give a roll/pitch loop of
    about 9 rad/s, tuned there for set-point flight. A minimum-jerk path has a jump in jerk at each
    end (so the body rate must jump), and with that loop the drone lags 0.27-0.31 m behind a 4 m,
    1.5 s segment. Roll/pitch 1.0 N m/rad with rate 0.05 N m s/rad (about 23 rad/s, damping 0.6,
    still well below the motors' 80 rad/s) cut that to about 0.02 m. `ROTORS_BEBOP2_GAINS` keeps
    the original set for comparison.
    """

    position: tuple[float, float, float] = (3.0, 3.0, 2.0)
    velocity: tuple[float, float, float] = (2.0, 2.0, 2.0)
    attitude: tuple[float, float, float] = (1.0, 1.0, 0.3)
    angular_rate: tuple[float, float, float] = (0.05, 0.05, 0.05)
    feedforward: bool = True
    """Use the reference's jerk and snap for desired body rates and angular accelerations."""
    drag_compensation: bool = True
    """Add the rotor drag expected at the reference velocity to the desired force (Faessler 2018)."""


ROTORS_BEBOP2_GAINS = LeeGains(attitude=(0.15, 0.15, 0.15), angular_rate=(0.03, 0.03, 0.05))
DEFAULT_GAINS = LeeGains()


class ControlOutput(msgspec.Struct, frozen=True):
    omega_cmd_rad_s: np.ndarray
    thrust_n: float
    torque_nm: np.ndarray
    saturated: bool


class LeeController:
    def __init__(self, drone: DroneParams, gains: LeeGains = DEFAULT_GAINS, yaw_rad: float = 0.0):
        self.drone = drone
        self.gains = gains
        self.mixer = Mixer(drone)
        self.inertia_diag = np.asarray(drone.inertia_kg_m2, dtype=float)
        self.kx = np.asarray(gains.position)
        self.kv = np.asarray(gains.velocity)
        self.kr = np.asarray(gains.attitude)
        self.kw = np.asarray(gains.angular_rate)
        self.yaw_rad = yaw_rad
        self.b1c = np.array([np.cos(yaw_rad), np.sin(yaw_rad), 0.0])

    def update(
        self, pos: np.ndarray, vel: np.ndarray, rot: np.ndarray, omega_body: np.ndarray, ref: TrajectorySample
    ) -> ControlOutput:
        m, g = self.drone.mass_kg, self.drone.gravity_m_s2
        f_des = -self.kx * (pos - ref.p) - self.kv * (vel - ref.v) + m * ref.a
        f_des[2] += m * g
        b3 = rot[:, 2]
        if self.gains.drag_compensation and self.drone.rotor_drag_coeff > 0:
            # Sum of rotor speeds scales with sqrt(thrust); the drag acts on the in-plane velocity.
            omega_sum = len(self.drone.rotors) * self.drone.hover_rotor_speed_rad_s * math.sqrt(max(float(f_des @ b3), 0.0) / (m * g))
            v_perp = ref.v - float(ref.v @ b3) * b3
            f_des = f_des + self.drone.rotor_drag_coeff * omega_sum * v_perp
        thrust = float(f_des @ b3)
        b3d = f_des / math.sqrt(float(f_des @ f_des))
        b2d = cross(b3d, self.b1c)
        b2d /= math.sqrt(float(b2d @ b2d))
        rd = np.column_stack([cross(b2d, b3d), b2d, b3d])
        rtrd = rot.T @ rd
        e_r = 0.5 * vee(rtrd.T - rtrd)
        if self.gains.feedforward:
            w_d, a_d = flat_rates_single(ref.a, ref.j, ref.s, self.yaw_rad, m, g)
            w_d_body = rtrd @ w_d
            ff = cross(omega_body, w_d_body) - rtrd @ a_d
        else:
            w_d_body = ff = np.zeros(3)
        e_w = omega_body - w_d_body
        torque = -self.kr * e_r - self.kw * e_w + cross(omega_body, self.inertia_diag * omega_body) - self.inertia_diag * ff
        wrench = np.array([thrust, torque[0], torque[1], torque[2]])
        thrusts, saturated = self.mixer.saturated_thrusts(wrench)
        return ControlOutput(self.mixer.speeds_from_thrusts(thrusts), thrust, torque, saturated)
