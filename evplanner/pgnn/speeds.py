"""Answering "what speed for this depth": the one function behind the `pgnn` service and the
in-process planner (so both give the same answer, and lockstep flights stay bit-identical)."""

from __future__ import annotations

import math

from evplanner.errors import ConfigError
from evplanner.messages import SpeedReply

from evplanner.config import LEARNED_MODELS as MODELS

_MODELS: dict[str, object] = {}


def model(name: str):
    if name not in MODELS:
        raise ConfigError(f"unknown velocity model {name!r} (choose from {', '.join(MODELS)})")
    if name not in _MODELS:
        from evplanner.pgnn import files
        from evplanner.pgnn.model import interpolation_baseline, load_model

        if name == "interp":
            from evplanner.pgnn.dataset import load

            _MODELS[name] = interpolation_baseline(load(files.DATASET))
        else:
            _MODELS[name] = load_model(files.PGNN if name == "pgnn" else files.ANN)
    return _MODELS[name]


def answer(depth_m, name: str = "pgnn") -> SpeedReply:
    """Never raises on bad input: the reply carries the error instead."""
    d = depth_m if isinstance(depth_m, (int, float)) and not isinstance(depth_m, bool) else float("nan")
    try:
        v, extrapolated = model(name).speed_m_s(float(d))
    except ConfigError as e:
        return SpeedReply(depth_m=float(d), model=name, error=str(e))
    if not (math.isfinite(v) and v > 0):
        return SpeedReply(depth_m=float(d), model=name, error=f"model gave a non-positive speed {v!r}")
    return SpeedReply(depth_m=float(d), model=name, speed_m_s=v, t_traj_s=float(d) / v, extrapolated=extrapolated)
