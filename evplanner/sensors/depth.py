"""A depth camera: frame rate, readout delay, range limits and range-dependent noise.

Noise follows the usual stereo/structured-light model: the standard deviation of a depth reading
grows with the square of the range, sigma(z) = sigma_0 + k z^2 (defaults: 1 mm + 0.0025 z^2, about
4 cm at 4 m, in line with published figures for RealSense-class sensors). Pixels outside
[min_range_m, max_range_m] (or that see nothing) are invalid and read 0.0, the convention of
ROS depth images and of most SDKs: consumers must treat 0 as "no reading", never as a distance.
"""

from __future__ import annotations

import msgspec
import numpy as np

from evplanner.errors import ConfigError

INVALID_DEPTH_M = 0.0


class DepthSensorParams(msgspec.Struct, frozen=True):
    rate_hz: int = 30
    readout_delay_s: float = 0.033
    """From exposure to the frame being available downstream."""
    min_range_m: float = 0.2
    max_range_m: float = 10.0
    noise_sigma0_m: float = 0.001
    noise_k_per_m: float = 0.0025

    def __post_init__(self):
        if self.rate_hz <= 0:
            raise ConfigError("depth sensor rate must be > 0 Hz")
        if not 0 <= self.min_range_m < self.max_range_m:
            raise ConfigError("depth range must satisfy 0 <= min < max")
        if self.readout_delay_s < 0 or self.noise_sigma0_m < 0 or self.noise_k_per_m < 0:
            raise ConfigError("delay and noise parameters must be >= 0")

    def sigma_m(self, z_m):
        return self.noise_sigma0_m + self.noise_k_per_m * np.square(z_m)


class DepthSensor:
    def __init__(self, params: DepthSensorParams, shape: tuple[int, int], rng: np.random.Generator):
        self.params = params
        self.shape = tuple(shape)
        self.rng = rng

    def measure(self, true_depth_m: np.ndarray) -> np.ndarray:
        """A noisy float32 depth image; out-of-range pixels read INVALID_DEPTH_M."""
        if true_depth_m.shape != self.shape:
            raise ConfigError(f"depth frame of shape {true_depth_m.shape}, sensor is {self.shape}")
        p = self.params
        z = true_depth_m.astype(np.float64)
        noisy = z + self.rng.standard_normal(z.shape) * p.sigma_m(z)
        valid = np.isfinite(z) & (noisy >= p.min_range_m) & (noisy <= p.max_range_m)  # every reading 0 or in range
        return np.where(valid, noisy, INVALID_DEPTH_M).astype(np.float32)

    def is_capture_tick(self, t_s: float, camera_rate_hz: int) -> bool:
        """Whether the camera frame at `t_s` (rendered at `camera_rate_hz`) is one the sensor captures."""
        if camera_rate_hz % self.params.rate_hz:
            raise ConfigError(f"depth rate {self.params.rate_hz} Hz must divide the camera rate {camera_rate_hz} Hz")
        return round(t_s * camera_rate_hz) % (camera_rate_hz // self.params.rate_hz) == 0

    def available_at_s(self, capture_t_s: float) -> float:
        return capture_t_s + self.params.readout_delay_s
