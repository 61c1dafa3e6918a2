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
from evplanner.jit import njit

INVALID_DEPTH_M = 0.0


class DepthSensorParams(msgspec.Struct, frozen=True):
    rate_hz: int = 30
    readout_delay_s: float = 1 / 30
    """From the start of a frame's capture to the frame being available downstream (stamped
    `capture + readout_delay_s`). Source: the frame rate itself. A frame camera delivers a frame
    only once it has exposed and read it out, and a 30 fps sensor exposes and reads one frame
    per 33.3 ms interval, so one frame interval is the floor a 30 fps depth camera allows. It is a
    lower bound, not one sensor's measured figure (the paper gives none): a RealSense-class stereo
    camera also computes the depth on board and sends it over USB before the host has it, which
    only adds. (A bare 33 ms would be below one frame interval.)"""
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
        _noisy_depth(np.ones((1, 1), np.float32), np.zeros((1, 1)), 0.0, 0.0, 0.0, 1.0, 0.0)  # compile/load now

    def measure(self, true_depth_m: np.ndarray) -> np.ndarray:
        """A noisy float32 depth image; out-of-range pixels read INVALID_DEPTH_M."""
        if true_depth_m.shape != self.shape:
            raise ConfigError(f"depth frame of shape {true_depth_m.shape}, sensor is {self.shape}")
        p = self.params
        normal = self.rng.standard_normal(true_depth_m.shape)
        # every reading 0 or in range; one compiled pass instead of six array temporaries
        return _noisy_depth(true_depth_m, normal, p.noise_sigma0_m, p.noise_k_per_m, p.min_range_m, p.max_range_m, INVALID_DEPTH_M)

    def is_capture_tick(self, t_s: float, camera_rate_hz: int) -> bool:
        """Whether the camera frame at `t_s` (rendered at `camera_rate_hz`) is one the sensor captures."""
        if camera_rate_hz % self.params.rate_hz:
            raise ConfigError(f"depth rate {self.params.rate_hz} Hz must divide the camera rate {camera_rate_hz} Hz")
        return round(t_s * camera_rate_hz) % (camera_rate_hz // self.params.rate_hz) == 0

    def available_at_s(self, capture_t_s: float) -> float:
        return capture_t_s + self.params.readout_delay_s


@njit(cache=True)
def _noisy_depth(true_depth_m, normal, sigma0_m, k_per_m, min_m, max_m, invalid):  # pragma: no cover - compiled
    """z + N(0, 1) (sigma0 + k z^2) in float64 (the draw made by the caller), kept where z is
    finite and the reading within [min_m, max_m], else `invalid`; as float32."""
    out = np.empty(true_depth_m.shape, np.float32)
    zf, nf, of = true_depth_m.reshape(-1), normal.reshape(-1), out.reshape(-1)
    for i in range(zf.size):
        z = np.float64(zf[i])
        noisy = z + nf[i] * (sigma0_m + k_per_m * (z * z))
        of[i] = np.float32(noisy) if np.isfinite(z) and noisy >= min_m and noisy <= max_m else np.float32(invalid)
    return out
