"""The paper's BLDC actuation-power model and its integral over a flight.

Per motor, J w' = K_T i - T_f - D_f w - k_tau w^2 and e = R i + K_E w, so P = e i. Expanding gives
the paper's polynomial c0 + c1 w + ... + c4 w^4 + c5 w'^2 plus cross terms linear in w'; those
cross terms are exact time derivatives of functions of w, so they integrate to zero over any flight
that starts and ends at the same rotor speeds (hover to hover) and the paper drops them. We do too.
"""

from __future__ import annotations

import numpy as np

from evplanner.energy.params import DEFAULT_ENERGY, MotorEnergyParams
from evplanner.vehicle.params import BEBOP2, DroneParams


def power_coefficients(p: MotorEnergyParams) -> np.ndarray:
    """(c0, c1, c2, c3, c4, c5) of the paper's Eq. (constants), with c5 per `p.c5_form`."""
    r, tf, df, kt, ke, ktau = (
        p.resistance_ohm,
        p.friction_torque_nm,
        p.viscous_damping_nm_s,
        p.torque_constant,
        p.voltage_constant,
        p.drag_torque_coeff,
    )
    j = p.rotor_inertia_kg_m2
    c0 = r * tf**2 / kt**2
    c1 = (tf / kt) * (2 * r * df / kt + ke)
    c2 = (df / kt) * (r * df / kt + ke) + 2 * r * tf * ktau / kt**2
    c3 = (ktau / kt) * (2 * r * df / kt + ke)
    c4 = r * ktau**2 / kt**2
    c5 = r * j**2 / kt**2 if p.c5_form == "exact" else 2 * r * j * ktau / kt**2
    return np.array([c0, c1, c2, c3, c4, c5])


def motor_power_w(omega_rad_s, omega_dot_rad_s2, coeffs: np.ndarray) -> np.ndarray:
    """Electrical power of each motor (any array shape) from its speed and angular acceleration."""
    w = np.asarray(omega_rad_s, dtype=float)
    wd = np.asarray(omega_dot_rad_s2, dtype=float)
    c0, c1, c2, c3, c4, c5 = coeffs
    return c0 + w * (c1 + w * (c2 + w * (c3 + w * c4))) + c5 * wd * wd


def hover_power_w(drone: DroneParams = BEBOP2, energy: MotorEnergyParams = DEFAULT_ENERGY) -> float:
    """Total power of all motors holding the drone still in the air."""
    w = drone.hover_rotor_speed_rad_s
    return float(len(drone.rotors) * motor_power_w(w, 0.0, power_coefficients(energy)))


def energy_j(omega_rad_s: np.ndarray, omega_dot_rad_s2: np.ndarray, dt_s: float, coeffs: np.ndarray) -> float:
    """Energy of a sampled flight: (n, rotors) speeds and accelerations at fixed step `dt_s`."""
    return float(motor_power_w(omega_rad_s, omega_dot_rad_s2, coeffs).sum() * dt_s)


class EnergyMeter:
    """Integrates actuation energy step by step (rectangle rule at the physics step)."""

    def __init__(self, energy: MotorEnergyParams = DEFAULT_ENERGY):
        self.params = energy
        self.coeffs = power_coefficients(energy)
        self.energy_j = 0.0
        self.last_power_w = 0.0

    def add(self, omega_rad_s: np.ndarray, omega_dot_rad_s2: np.ndarray, dt_s: float) -> None:
        self.last_power_w = float(motor_power_w(omega_rad_s, omega_dot_rad_s2, self.coeffs).sum())
        self.energy_j += self.last_power_w * dt_s
