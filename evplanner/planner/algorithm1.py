"""The paper's Algorithm 1: where will the gate be after `horizon_s`?

The gate slides along Y at constant speed and reverses at +-L (the only prior). Unfolding the
reflections makes its motion a straight line, so the prediction is the straight-line extrapolation
folded back into [-L, L]: correct for any number of bounces, a gate at y = 0, a gate reaching an
end exactly at the horizon (d1 = d2), a still gate, and readings slightly outside +-L (clamped) --
each a case where the paper's published code returns nothing or the wrong side.
"""

from __future__ import annotations

import math

from evplanner.errors import ConfigError
from evplanner.world.gate import fold_into_range


def estimate_velocity_m_s(y1_m: float, y2_m: float, delta_t_s: float) -> float:
    if not delta_t_s > 0:
        raise ConfigError(f"sensing interval must be > 0, got {delta_t_s}")
    return (y2_m - y1_m) / delta_t_s


def predict_gate_y(y1_m: float, y2_m: float, delta_t_s: float, horizon_s: float, half_range_m: float) -> float:
    """Gate Y position `horizon_s` after the reading `y2_m` (taken `delta_t_s` after `y1_m`)."""
    for name, val in (("y1", y1_m), ("y2", y2_m), ("horizon", horizon_s), ("L", half_range_m)):
        if not math.isfinite(val):
            raise ConfigError(f"{name} must be finite, got {val}")
    if half_range_m <= 0:
        raise ConfigError(f"half range L must be > 0, got {half_range_m}")
    if horizon_s < 0:
        raise ConfigError(f"prediction horizon must be >= 0, got {horizon_s}")
    v = estimate_velocity_m_s(y1_m, y2_m, delta_t_s)
    y2 = min(max(y2_m, -half_range_m), half_range_m)
    return float(fold_into_range(y2 + v * horizon_s, half_range_m))


def paper_algorithm1(y1_m: float, y2_m: float, delta_t_s: float, t_traj_s: float, half_range_m: float) -> float | None:
    """The algorithm exactly as printed (one bounce at most; None where no branch applies).

    Kept for comparison: it agrees with `predict_gate_y` where it is defined and `None` marks the
    cases the printed rules miss (y2 == 0, d1 == d2, a still gate).
    """
    big_l = half_range_m
    v = (y2_m - y1_m) / delta_t_s
    d1 = abs(v) * t_traj_s
    d2 = None
    if y2_m > y1_m:
        if y2_m > 0:
            d2 = big_l - y2_m
        if y2_m < 0:
            d2 = big_l + abs(y2_m)
        if d2 is None:
            return None
        if d1 > d2:
            return big_l - d1 + d2
        if d1 < d2:
            return y2_m + d1
    if y2_m < y1_m:
        if y2_m < 0:
            d2 = abs(-big_l - y2_m)
        if y2_m > 0:
            d2 = big_l + y2_m
        if d2 is None:
            return None
        if d1 > d2:
            return -big_l + d1 - d2
        if d1 < d2:
            return y2_m - d1
    return None
