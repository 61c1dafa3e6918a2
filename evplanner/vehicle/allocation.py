"""Allocation ("mixer") between rotor thrusts and the body wrench, computed from the rotor layout.

The wrench is (collective thrust N, torque x, torque y, torque z N m) in the body frame. Each rotor
pushes along +z_body with thrust T_i at r_i (relative to the centre of mass), so its torque is r_i x (0, 0, T_i) = (y_i T_i, -x_i T_i, 0),
plus the propeller's reaction torque -spin_i * k_m * T_i about z.
"""

from __future__ import annotations

import numpy as np

from evplanner.vehicle.params import DroneParams


def allocation_matrix(drone: DroneParams) -> np.ndarray:
    """4 x n matrix A with wrench = A @ rotor_thrusts."""
    cols = []
    for r, (x, y, _) in zip(drone.rotors, drone.rotor_positions_m()):
        cols.append([1.0, y, -x, -r.spin * drone.moment_constant_m])
    return np.array(cols, dtype=float).T


class Mixer:
    """Wrench <-> rotor thrusts and speeds, with saturation that keeps roll/pitch first.

    When the request does not fit the rotors' thrust range, yaw torque is given up first, then
    collective thrust is shifted, and only then roll/pitch torque is scaled down; so the vehicle
    keeps its attitude (and thus its ability to recover) as long as physics allows.
    """

    def __init__(self, drone: DroneParams):
        self.drone = drone
        self.matrix = allocation_matrix(drone)
        self.inverse = np.linalg.inv(self.matrix)
        self.kf = drone.thrust_coeff_n_per_rad2_s2
        self.t_min_n = self.kf * drone.min_rotor_speed_rad_s**2
        self.t_max_n = self.kf * drone.max_rotor_speed_rad_s**2

    def wrench(self, thrusts_n: np.ndarray) -> np.ndarray:
        return self.matrix @ thrusts_n

    def thrusts(self, wrench: np.ndarray) -> np.ndarray:
        """Unsaturated inverse allocation."""
        return self.inverse @ wrench

    def _fits(self, t: np.ndarray) -> bool:
        lo, hi = min(t), max(t)
        return lo >= self.t_min_n - 1e-12 and hi <= self.t_max_n + 1e-12

    def saturated_thrusts(self, wrench: np.ndarray) -> tuple[np.ndarray, bool]:
        """Rotor thrusts within limits closest in priority to `wrench`; and whether it saturated."""
        t = self.inverse @ wrench
        if self._fits(t):
            return t, False
        w = np.array(wrench, dtype=float)
        w[3] = 0.0
        t = self.inverse @ w
        if not self._fits(t):
            dt = t - self.inverse[:, 0] * w[0]  # torque-only part of each rotor's thrust
            per_rotor = self.inverse[:, 0]  # collective thrust shares (all equal for a symmetric quad)
            lo = np.max((self.t_min_n - dt) / per_rotor)
            hi = np.min((self.t_max_n - dt) / per_rotor)
            if lo <= hi:
                w[0] = float(np.clip(w[0], lo, hi))
                t = self.inverse @ w
            else:
                span = dt.max() - dt.min()
                scale = (self.t_max_n - self.t_min_n) / span if span > 0 else 0.0
                dt = dt * scale
                w[0] = float(np.clip(w[0], np.max((self.t_min_n - dt) / per_rotor), np.min((self.t_max_n - dt) / per_rotor)))
                t = dt + per_rotor * w[0]
        return np.clip(t, self.t_min_n, self.t_max_n), True

    def speeds_from_thrusts(self, thrusts_n: np.ndarray) -> np.ndarray:
        return np.sqrt(np.maximum(thrusts_n, 0.0) * (1.0 / self.kf))
