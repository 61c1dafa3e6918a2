"""First-order motor lag with different time constants for spinning up and down."""

from __future__ import annotations

import math

import numpy as np

from evplanner.vehicle.params import DroneParams


class MotorLag:
    """Exact discretisation of tau * omega' = omega_cmd - omega, per rotor, over a fixed step.

    `omega_dot_rad_s2` is the derivative at the start of the step, which the energy model uses.
    """

    def __init__(self, drone: DroneParams, dt_s: float, omega0_rad_s: np.ndarray):
        self.drone = drone
        self.dt_s = dt_s
        self.tau_up = drone.motor_time_constant_up_s
        self.tau_down = drone.motor_time_constant_down_s
        self.alpha_up = 1.0 - math.exp(-dt_s / self.tau_up)
        self.alpha_down = 1.0 - math.exp(-dt_s / self.tau_down)
        self.omega_rad_s = np.array(omega0_rad_s, dtype=float)
        self.omega_dot_rad_s2 = np.zeros_like(self.omega_rad_s)

    def step(self, omega_cmd_rad_s: np.ndarray) -> np.ndarray:
        cmd = np.clip(omega_cmd_rad_s, self.drone.min_rotor_speed_rad_s, self.drone.max_rotor_speed_rad_s)
        err = cmd - self.omega_rad_s
        up = err > 0
        self.omega_dot_rad_s2 = np.where(up, err / self.tau_up, err / self.tau_down)
        self.omega_rad_s = self.omega_rad_s + np.where(up, self.alpha_up, self.alpha_down) * err
        return self.omega_rad_s
