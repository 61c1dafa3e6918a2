"""The `oracle` gate estimator: Algorithm 1 on ground-truth gate readings.

Perfect perception, so it is the upper bound for ablations. Readings come every `delta_t_s`; a
plan is committed once two consecutive velocity estimates agree (a window that straddles a bounce
gives a wrong velocity, so the oracle waits one more interval instead of trusting it).
"""

from __future__ import annotations

from evplanner.planner.algorithm1 import estimate_velocity_m_s, predict_gate_y
from evplanner.planner.params import PlannerParams


class OracleEstimator:
    def __init__(self, params: PlannerParams, half_range_m: float):
        self.params = params
        self.half_range_m = half_range_m
        self.readings: list[tuple[float, float]] = []

    def next_reading_s(self) -> float:
        return 0.0 if not self.readings else self.readings[-1][0] + self.params.delta_t_s

    def observe(self, t_s: float, gate_y_m: float) -> None:
        self.readings.append((t_s, gate_y_m))

    def ready(self, *_horizon) -> bool:
        if len(self.readings) < 3:
            return False
        (t1, y1), (t2, y2), (t3, y3) = self.readings[-3:]
        v12 = estimate_velocity_m_s(y1, y2, t2 - t1)
        v23 = estimate_velocity_m_s(y2, y3, t3 - t2)
        return abs(v12 - v23) <= self.params.velocity_agreement_m_s

    def predict(self, t_abs_s: float) -> float:
        (_, _), (t2, y2), (t3, y3) = self.readings[-3:]
        return predict_gate_y(y2, y3, t3 - t2, t_abs_s - t3, self.half_range_m)


class TruthEstimator:
    """The gate's motion known exactly from t = 0 (the centre-crossing baseline's planner): ready at the
    first reading, predicting with the ground-truth motion itself."""

    def __init__(self, motion):
        self.motion = motion
        self.readings: list[tuple[float, float]] = []

    def next_reading_s(self) -> float:
        return 0.0

    def observe(self, t_s: float, gate_y_m: float) -> None:
        self.readings.append((t_s, gate_y_m))

    def ready(self, *_horizon) -> bool:
        return bool(self.readings)

    def predict(self, t_abs_s: float) -> float:
        return float(self.motion.y_m(t_abs_s))
