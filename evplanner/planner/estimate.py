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

import enum
import math

import msgspec
import numpy as np

from evplanner.errors import ConfigError, parse_mode
from evplanner.world.gate import fold_into_range


class CommitRule(enum.StrEnum):
    """When the estimator lets the planner commit (`EstimatorParams.commit_rule`)."""

    SPAN = "span"
    UNCERTAINTY = "uncertainty"


COMMIT_RULES = tuple(CommitRule)


class EstimatorParams(msgspec.Struct, frozen=True):
    window_s: float = 0.6
    min_span_s: float = 0.25
    min_points: int = 6
    max_residual_m: float = 0.03
    max_velocity_se_m_s: float = 0.03
    recent_points: int = 4
    bounce_margin_m: float = 0.2
    """An extreme reading this close to +-L with readings on both sides is taken as a bounce."""
    commit_rule: CommitRule = CommitRule.UNCERTAINTY
    """`uncertainty` (the default): commit as soon as the predicted gate position at the planned
    crossing is known to within the ring's clearance at the confidence of `confidence_z` standard
    normal deviations, as Student's t with the fit's n - 2 degrees of freedom
    (`ready(crossing_t_s, margin_m)`); `span`: commit once the window spans `min_span_s` with a
    tight fit (`experiments/commit-rule.toml` flies both: `uncertainty` keeps the success for
    less energy)."""
    confidence_z: float = 3.0
    min_sigma_m: float = 0.005
    """Floor of the residual sigma in the prediction's standard error: three exact points do not
    make a certain line."""

    def __post_init__(self):
        msgspec.structs.force_setattr(self, "commit_rule", parse_mode(CommitRule, self.commit_rule, "commit rule"))
        if not (self.confidence_z > 0 and self.min_sigma_m > 0):
            raise ConfigError("confidence_z and min_sigma_m must be > 0")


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
    t_mean_s: float = 0.0
    sxx_s2: float = 0.0
    """Mean and sum of squared deviations of the readings' times: the prediction's standard error."""


def student_t_quantile(p: float, dof: int) -> float:
    """The `p` quantile (p > 0.5) of Student's t with integer `dof`, from the exact finite sums
    for P(|T| <= t) (Abramowitz and Stegun 26.7.3-4) and bisection on the angle: no scipy."""

    def two_sided(theta: float) -> float:
        c2, s = math.cos(theta) ** 2, math.sin(theta)
        if dof % 2 == 0:
            term, total = 1.0, 1.0
            for k in range(1, dof // 2):
                term *= c2 * (2 * k - 1) / (2 * k)
                total += term
            return s * total
        total = theta
        if dof > 1:
            term, acc = 1.0, 1.0
            for k in range(1, (dof - 1) // 2):
                term *= c2 * (2 * k) / (2 * k + 1)
                acc += term
            total += s * math.cos(theta) * acc
        return 2 * total / math.pi

    target = 2 * p - 1
    lo, hi = 0.0, math.pi / 2
    for _ in range(80):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if two_sided(mid) < target else (lo, mid)
    return math.sqrt(dof) * math.tan((lo + hi) / 2)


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
        self.max_points: int | None = None
        """Not None: the window also holds at most this many of the newest readings (in flight,
        `ReplanParams.window_points`)."""

    def observe(self, data_t_s: float, gate_y_m: float) -> None:
        if not (math.isfinite(data_t_s) and math.isfinite(gate_y_m)):
            return
        if self.t and data_t_s <= self.t[-1]:
            return  # stale or repeated data
        self.t.append(data_t_s)
        self.y.append(min(max(gate_y_m, -self.half_range_m), self.half_range_m))
        horizon = data_t_s - self.params.window_s
        while self.t and (self.t[0] < horizon or (self.max_points is not None and len(self.t) > self.max_points)):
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
        return MotionFit(y0, v, sigma, se, int(t.size), float(t[-1] - t[0]), recent, float(t.mean()), sxx)

    def prediction_se_m(self, t_abs_s: float) -> float:
        """Standard error of the fitted line's position at `t_abs_s` (the mean response of a
        straight-line fit: sigma sqrt(1/n + (t - t_mean)^2 / Sxx), sigma floored)."""
        f = self.fit
        if f is None or f.sxx_s2 <= 0:
            return math.inf
        sigma = max(f.residual_sigma_m, self.params.min_sigma_m)
        return sigma * math.sqrt(1.0 / f.points + (t_abs_s - f.t_mean_s) ** 2 / f.sxx_s2)

    def ready(self, crossing_t_s: float | None = None, margin_m: float | None = None) -> bool:
        """Whether to commit now. The `uncertainty` rule needs the planned crossing time and the
        clearance (ring's free radius minus the drone's half-width); without them, or under the
        `span` rule, the span, point count and tightness thresholds decide."""
        f, p = self.fit, self.params
        if f is not None and max(abs(y) for y in self.y[-p.recent_points :]) > self.half_range_m - p.bounce_margin_m:
            return False  # at an end: the gate is bouncing; wait for the new leg
        if p.commit_rule is CommitRule.UNCERTAINTY and crossing_t_s is not None and margin_m is not None:
            if f is None or f.points < 3 or f.recent_residual_m > 3.5 * max(f.residual_sigma_m, 0.003):
                return False
            # sigma is estimated from the same few points: Student's t at the level z stands for
            confidence = 0.5 * (1 + math.erf(p.confidence_z / math.sqrt(2)))
            return student_t_quantile(confidence, f.points - 2) * self.prediction_se_m(crossing_t_s) <= margin_m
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
