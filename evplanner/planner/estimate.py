"""Estimating the gate's motion from perceived positions (the planner's `ev` and `depth` modes).

Detections arrive stamped with the time of the sensor data they came from. Over a sliding window
the estimator fits y(t) = y0 + v t robustly (Theil-Sen: the median of pairwise slopes, then the
median intercept), so a few outliers do not move the fit. A window that straddles a bounce at
+-L is unfolded (the readings before the bounce reflected about that end) so that the whole
window still fits one line. It commits once the window spans `min_span_s`, holds
`min_points` detections, and the fit is tight (residual MAD-sigma <= `max_residual_m` and the
slope's standard error <= `max_velocity_se_m_s`): slow or sparse perception reaches that later,
which is where it costs hover time and energy. Predictions fold the fitted line into [-L, L]
(Algorithm 1 for any number of bounces).
"""

from __future__ import annotations

import math

import msgspec
import numpy as np

from evplanner.world.gate import fold_into_range


class EstimatorParams(msgspec.Struct, frozen=True):
    window_s: float = 0.6
    min_span_s: float = 0.25
    min_points: int = 6
    max_residual_m: float = 0.03
    max_velocity_se_m_s: float = 0.03
    recent_points: int = 4
    bounce_margin_m: float = 0.2
    """An extreme reading this close to +-L with readings on both sides is taken as a bounce."""


class MotionFit(msgspec.Struct, frozen=True):
    y0_m: float
    """Position at t = 0 of the unfolded line (use `at`)."""
    v_m_s: float
    residual_sigma_m: float
    velocity_se_m_s: float
    points: int
    span_s: float
    recent_residual_m: float
    """Largest residual of the newest readings: a robust fit shrugs off the first readings after a
    bounce as outliers, so the commit also requires the newest data to agree."""


def theil_sen(t: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    i, j = np.triu_indices(t.size, k=1)
    dt = t[j] - t[i]
    ok = dt > 1e-9
    slope = float(np.median((y[j] - y[i])[ok] / dt[ok])) if ok.any() else 0.0
    return float(np.median(y - slope * t)), slope


class GateMotionEstimator:
    def __init__(self, half_range_m: float, params: EstimatorParams = EstimatorParams()):
        self.half_range_m = half_range_m
        self.params = params
        self.t: list[float] = []
        self.y: list[float] = []
        self.fit: MotionFit | None = None

    def observe(self, data_t_s: float, gate_y_m: float) -> None:
        if not (math.isfinite(data_t_s) and math.isfinite(gate_y_m)):
            return
        if self.t and data_t_s <= self.t[-1]:
            return  # stale or repeated data
        self.t.append(data_t_s)
        self.y.append(min(max(gate_y_m, -self.half_range_m), self.half_range_m))
        horizon = data_t_s - self.params.window_s
        while self.t and self.t[0] < horizon:
            self.t.pop(0)
            self.y.pop(0)
        self.fit = self._fit()

    def _fit(self) -> MotionFit | None:
        """Fit the unfolded line. If the window holds a bounce (an extreme near +-L with data on
        both sides), the points before it are also tried reflected about that end, which unfolds
        the triangle wave exactly; the candidate with the tighter fit wins."""
        t, y = np.array(self.t), np.array(self.y)
        if t.size < 3:
            return None
        candidates = [y]
        k = int(np.argmax(np.abs(y)))
        if 0 < k < t.size - 1 and abs(y[k]) > self.half_range_m - self.params.bounce_margin_m:
            unfolded = y.copy()
            unfolded[:k] = np.sign(y[k]) * 2 * self.half_range_m - y[:k]
            candidates.append(unfolded)
        best = None
        for cand in candidates:
            y0, v = theil_sen(t, cand)
            res = cand - (y0 + v * t)
            mad_sigma = 1.4826 * float(np.median(np.abs(res - np.median(res))))
            inliers = res[np.abs(res) <= 3 * max(mad_sigma, 1e-4)]
            # RMS of the inliers (n - 2 degrees of freedom): robust to outliers, not optimistic.
            sigma = float(np.sqrt(np.sum(inliers**2) / max(inliers.size - 2, 1)))
            if best is None or sigma < best[2]:
                best = (y0, v, sigma)
        y0, v, sigma = best
        sxx = float(np.sum((t - t.mean()) ** 2))
        se = sigma / math.sqrt(sxx) if sxx > 0 else math.inf
        n = self.params.recent_points
        recent = float(np.max(np.abs(y[-n:] - fold_into_range(y0 + v * t[-n:], self.half_range_m))))
        return MotionFit(y0, v, sigma, se, int(t.size), float(t[-1] - t[0]), recent)

    def ready(self) -> bool:
        f, p = self.fit, self.params
        if f is not None and max(abs(y) for y in self.y[-p.recent_points :]) > self.half_range_m - p.bounce_margin_m:
            return False  # at an end: the gate is bouncing; wait for the new leg
        return (
            f is not None and f.points >= p.min_points and f.span_s >= p.min_span_s
            and f.residual_sigma_m <= p.max_residual_m and f.velocity_se_m_s <= p.max_velocity_se_m_s
            and f.recent_residual_m <= 3.5 * max(f.residual_sigma_m, 0.003)
        )

    def predict(self, t_abs_s: float) -> float:
        f = self.fit
        if f is None:
            raise ValueError("no estimate yet")
        return float(fold_into_range(f.y0_m + f.v_m_s * t_abs_s, self.half_range_m))
