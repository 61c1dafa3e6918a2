"""Every random source of a run, from the run's one seed: one sub-stream each, listed here so
that no two sources ever share a stream (two generators on one stream draw the same numbers)."""

from __future__ import annotations

import numpy as np

STREAMS = {
    "world_textures": None,
    "event_noise": 1,
    "depth_noise": 2,
    "latency_ev": 3,
    "latency_depth": 4,
    "run_variation": 5,
}
"""`np.random.default_rng([seed, stream])`; the textures draw from `default_rng(seed)` itself (they
came first and stay as they were)."""


def rng(seed: int, source: str) -> np.random.Generator:
    stream = STREAMS[source]
    return np.random.default_rng(seed if stream is None else [seed, stream])
