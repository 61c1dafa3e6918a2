"""Parrot Bebop 2 airframe, rotor and motor parameters: the one place they live.

Values are the RotorS Bebop 2 model's (see shared/reference/facts.md).
"""

from __future__ import annotations

import math

import msgspec


class Rotor(msgspec.Struct, frozen=True):
    """One rotor: hub position in the body frame and spin direction.

    `spin` is +1 when the propeller's angular velocity points along +z_body (counter-clockwise seen
    from above); its reaction (drag) torque on the body is then along -z_body.
    """

    name: str
    x_m: float
    y_m: float
    z_m: float
    spin: int


class DroneParams(msgspec.Struct, frozen=True):
    """Rigid body, rotors and motors of a quadrotor; every entry carries its unit."""

    name: str = "bebop2"
    mass_kg: float = 0.503
    inertia_kg_m2: tuple[float, float, float] = (1.805e-3, 1.764e-3, 3.328e-3)
    rotors: tuple[Rotor, ...] = (
        Rotor("front_right", 0.08456, -0.11435, -0.005, +1),
        Rotor("back_left", -0.09035, 0.11452, -0.005, +1),
        Rotor("front_left", 0.08456, 0.11463, -0.005, -1),
        Rotor("back_right", -0.09035, -0.11423, -0.005, -1),
    )
    thrust_coeff_n_per_rad2_s2: float = 8.54858e-6
    moment_constant_m: float = 0.016
    motor_time_constant_up_s: float = 0.0125
    motor_time_constant_down_s: float = 0.025
    max_rotor_speed_rad_s: float = 838.0
    min_rotor_speed_rad_s: float = 0.0
    rotor_drag_coeff: float = 8.06428e-5
    rolling_moment_coeff: float = 1e-6
    propeller_radius_m: float = 0.1
    rotor_mass_kg: float = 0.001
    body_half_extents_m: tuple[float, float, float] = (0.08, 0.05, 0.03)
    gravity_m_s2: float = 9.81

    @property
    def rest_height_m(self) -> float:
        """The base link's height when the drone stands level on the ground: the body box is its
        lowest collision shape (the propeller discs sit above it)."""
        return self.body_half_extents_m[2]

    @property
    def centre_of_mass_m(self) -> tuple[float, float, float]:
        """Centre of mass in the base-link frame: at the rotors' centroid in x and y.

        RotorS's rotor positions are not symmetric about the link origin (front arms 84.6 mm, back
        90.4 mm); with the mass there, the front rotors would have to spin 3.4 % faster than the back
        ones to hover. A real airframe is trimmed so that it hovers on equal rotors, so we put the
        centre of mass at the rotors' centroid (2.9 mm behind the link origin).
        """
        n = len(self.rotors)
        return (sum(r.x_m for r in self.rotors) / n, sum(r.y_m for r in self.rotors) / n, 0.0)

    def rotor_positions_m(self) -> list[tuple[float, float, float]]:
        """Rotor hub positions relative to the centre of mass, body axes."""
        cx, cy, cz = self.centre_of_mass_m
        return [(r.x_m - cx, r.y_m - cy, r.z_m - cz) for r in self.rotors]

    @property
    def weight_n(self) -> float:
        return self.mass_kg * self.gravity_m_s2

    @property
    def hover_rotor_speed_rad_s(self) -> float:
        """Rotor speed at which four rotors carry the weight exactly."""
        return math.sqrt(self.weight_n / (len(self.rotors) * self.thrust_coeff_n_per_rad2_s2))

    @property
    def max_rotor_thrust_n(self) -> float:
        return self.thrust_coeff_n_per_rad2_s2 * self.max_rotor_speed_rad_s**2

    @property
    def thrust_to_weight(self) -> float:
        return len(self.rotors) * self.max_rotor_thrust_n / self.weight_n


BEBOP2 = DroneParams()
