"""The drone's estimate of its own motion: a gyro's body rates and visual-inertial odometry's
velocity, each the sim's truth plus seeded noise and a bias drawn once per flight.

What the event camera's ego-motion compensation may know (`events/compensate.py`): the drone's
motion as its own sensors measure it, never the gate's. The figures are those of a MEMS IMU of
the Bebop 2's class and of a visual-inertial odometry at drone speeds.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np

from evplanner.errors import ConfigError


class OdometryParams(msgspec.Struct, frozen=True):
    gyro_noise_rad_s: float = 0.004
    """White noise per reading and axis (the sim reads it at every camera frame, 120 Hz): a noise
    density of 0.014 deg/s/sqrt(Hz) (Bosch BMI088's datasheet) over a 240 Hz bandwidth, a little
    more than the 0.0027 rad/s of a 120 Hz one."""
    gyro_bias_rad_s: float = 0.005
    """Standard deviation of the bias per axis, drawn once per flight: about 0.3 deg/s, what is
    left of a MEMS gyro's bias after the start-up calibration at rest."""
    velocity_noise_m_s: float = 0.03
    """White noise per reading and axis of the odometry's velocity (VIO at a few m/s)."""
    velocity_bias_m_s: float = 0.02
    """Standard deviation of its bias per axis, drawn once per flight (VIO's slow drift)."""

    def __post_init__(self):
        for name in self.__struct_fields__:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"odometry {name} must be a finite number >= 0, got {v!r}")


class Odometry:
    """Readings of one flight; `rng` is the run's `odometry_noise` stream (`seeds.rng`)."""

    def __init__(self, params: OdometryParams, rng: np.random.Generator):
        self.params = params
        self.rng = rng
        self.gyro_bias_rad_s = rng.normal(0.0, params.gyro_bias_rad_s, 3)
        self.velocity_bias_m_s = rng.normal(0.0, params.velocity_bias_m_s, 3)

    def read(self, omega_body_rad_s, velocity_world_m_s) -> tuple[np.ndarray, np.ndarray]:
        """One reading, (body rates, world velocity): one draw of white noise on top of the
        flight's biases (the sim puts it in a `messages.OdometryReading`)."""
        p, noise = self.params, self.rng.standard_normal(6)
        gyro = np.asarray(omega_body_rad_s, dtype=float) + self.gyro_bias_rad_s + p.gyro_noise_rad_s * noise[:3]
        vel = np.asarray(velocity_world_m_s, dtype=float) + self.velocity_bias_m_s + p.velocity_noise_m_s * noise[3:]
        return gyro, vel
