"""Every random source of a run, from the run's one seed: one sub-stream each, listed here so
that no two sources ever share a stream (two generators on one stream draw the same numbers).
A sensor's noise and a tracker's latency draws take the sub-stream their rows name
(`evplanner.trackers`), so a new camera brings its own."""

from __future__ import annotations

import numpy as np

from evplanner.trackers import SENSOR_ROWS, TRACKER_ROWS


def noise_source(kind: str) -> str:
    """The source name of a sensor's noise (`Sensor.kind`)."""
    return f"{kind}_noise"


def latency_source(mode: str) -> str:
    """The source name of a tracker's `calibrated` latency draws (`Tracker.mode`)."""
    return f"latency_{mode}"


STREAMS: dict[str, int | None] = {
    "world_textures": None,
    **{noise_source(s.kind): s.noise_stream for s in SENSOR_ROWS},
    **{latency_source(t.mode): t.latency_stream for t in TRACKER_ROWS},
    "run_variation": 5,
    "odometry_noise": 8,
}
"""`np.random.default_rng([seed, stream])`; the textures draw from `default_rng(seed)` itself (they
came first and stay as they were)."""
_numbers = [n for n in STREAMS.values() if n is not None]
if len(set(_numbers)) != len(_numbers) or len(STREAMS) != len(SENSOR_ROWS) + len(TRACKER_ROWS) + 3:
    raise ImportError(f"two random sources share a sub-stream or a name: {STREAMS}")


def rng(seed: int, source: str) -> np.random.Generator:
    stream = STREAMS[source]
    return np.random.default_rng(seed if stream is None else [seed, stream])
