import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from evplanner.planner.estimate import EstimatorParams, GateMotionEstimator, student_t_quantile, theil_sen
from evplanner.world.gate import GateMotion, GateParams

L = 2.0


def feed(est, motion, rate_hz, noise_m, rng, t0=0.0, t1=3.0, outliers=0.0):
    """Detections of `motion` at `rate_hz` with Gaussian noise; returns the commit time (or None)."""
    for t in np.arange(t0, t1, 1.0 / rate_hz):
        y = motion.y_m(float(t)) + rng.normal(0, noise_m)
        if outliers and rng.random() < outliers:
            y += rng.choice([-1, 1]) * 0.5
        est.observe(float(t), y)
        if est.ready():
            return float(t)
    return None


@settings(max_examples=40, deadline=None)
@given(st.floats(-1.9, 1.9), st.sampled_from([-1, 1]), st.integers(0, 2**31), st.floats(0.5, 2.5))
def test_commits_and_predicts_through_bounces(y0, direction, seed, horizon):
    rng = np.random.default_rng(seed)
    motion = GateMotion(GateParams(), y0, direction)
    est = GateMotionEstimator(L)
    t_commit = feed(est, motion, 80.0, 0.01, rng)
    assert t_commit is not None and t_commit < 2.0
    # The error stays within 4 sigma of the fit's own uncertainty at that horizon, and far inside
    # the 0.66 m the opening leaves around the drone. Sigma is estimated from ~20 points, so the tail
    # is Student-t, not normal: over 1500 random cases 0.13 % passed 4 sigma (at most 5.0 sigma); the
    # CI profile runs the same examples every time (tests/conftest.py).
    f = est.fit
    t_mean = float(np.mean(est.t))
    sigma_pred = f.velocity_se_m_s * (t_commit + horizon - t_mean) + f.residual_sigma_m / np.sqrt(f.points)
    err = abs(est.predict(t_commit + horizon) - motion.y_m(t_commit + horizon))
    assert err <= 4 * sigma_pred + 0.01
    assert err < 0.25


def test_sparse_noisy_perception_commits_later():
    motion = GateMotion(GateParams(), -1.0, 1)
    fast = feed(GateMotionEstimator(L), motion, 80.0, 0.01, np.random.default_rng(1))
    slow = feed(GateMotionEstimator(L), motion, 30.0, 0.02, np.random.default_rng(1))
    assert fast is not None and slow is not None and slow > fast


def test_outliers_do_not_move_the_fit():
    motion = GateMotion(GateParams(), -1.0, 1)
    est = GateMotionEstimator(L, EstimatorParams(max_residual_m=0.05))
    t = feed(est, motion, 80.0, 0.005, np.random.default_rng(2), outliers=0.05)
    assert t is not None
    assert est.fit.v_m_s == pytest.approx(0.8, abs=0.03)


def test_bad_and_stale_detections_are_ignored():
    est = GateMotionEstimator(L)
    est.observe(1.0, 0.5)
    est.observe(float("nan"), 0.3)
    est.observe(0.5, 0.1)  # older than the newest
    est.observe(1.0, 0.2)  # repeated stamp
    assert est.t == [1.0] and est.y == [0.5]
    with pytest.raises(ValueError):
        GateMotionEstimator(L).predict(1.0)


def test_theil_sen_is_exact_on_a_line():
    t = np.linspace(0, 1, 9)
    assert theil_sen(t, 0.3 + 0.8 * t) == pytest.approx((0.3, 0.8))


UNCERTAIN = EstimatorParams(commit_rule="uncertainty")
MARGIN_M = 0.70  # the ring's free radius (0.90 m) less the Bebop 2's half-width (0.20 m)


def feed_until_sure(est, motion, rate_hz, noise_m, rng, horizon_s=1.3, margin_m=MARGIN_M, t1=3.0):
    """Like `feed`, asking the uncertainty rule about a crossing `horizon_s` ahead."""
    for t in np.arange(0.0, t1, 1.0 / rate_hz):
        est.observe(float(t), motion.y_m(float(t)) + rng.normal(0, noise_m))
        if est.ready(float(t) + horizon_s, margin_m):
            return float(t)
    return None


@settings(max_examples=30, deadline=None)
@given(st.floats(-1.5, 1.5), st.sampled_from([-1, 1]), st.integers(0, 2**31))
def test_the_uncertainty_rule_commits_once_the_crossing_is_known_well_enough(y0, direction, seed):
    """It commits when 3 standard errors of the predicted position at the crossing fit in the
    clearance, and the prediction then is that good (or better)."""
    rng = np.random.default_rng(seed)
    motion = GateMotion(GateParams(), y0, direction)
    est = GateMotionEstimator(L, UNCERTAIN)
    t = feed_until_sure(est, motion, 80.0, 0.01, rng)
    assert t is not None
    se = est.prediction_se_m(t + 1.3)
    assert student_t_quantile(0.99865, est.fit.points - 2) * se <= MARGIN_M
    err = abs(est.predict(t + 1.3) - motion.y_m(t + 1.3))
    assert err < MARGIN_M


def test_faster_sharper_detections_commit_sooner_under_the_uncertainty_rule_and_sooner_than_the_span_rule():
    motion = GateMotion(GateParams(), -1.0, 1)
    ev = feed_until_sure(GateMotionEstimator(L, UNCERTAIN), motion, 83.0, 0.01, np.random.default_rng(1))
    depth = feed_until_sure(GateMotionEstimator(L, UNCERTAIN), motion, 30.0, 0.02, np.random.default_rng(1))
    span = feed(GateMotionEstimator(L), motion, 83.0, 0.01, np.random.default_rng(1))
    assert ev is not None and depth is not None and span is not None
    assert ev < depth and ev < span
    # a tight clearance takes longer, an impossible one never commits
    tight = feed_until_sure(GateMotionEstimator(L, UNCERTAIN), motion, 83.0, 0.01, np.random.default_rng(1), margin_m=0.05)
    assert tight is not None and tight > ev
    assert feed_until_sure(GateMotionEstimator(L, UNCERTAIN), motion, 83.0, 0.01, np.random.default_rng(1), margin_m=1e-4, t1=1.0) is None


def test_the_uncertainty_rule_still_waits_out_a_bounce_and_needs_its_horizon():
    est = GateMotionEstimator(L, UNCERTAIN)
    for k, t in enumerate(np.arange(0.0, 0.2, 0.012)):
        est.observe(float(t), 1.95 - 0.0 * k)  # readings at the end of the range
    assert not est.ready(0.2 + 1.3, MARGIN_M)
    est = GateMotionEstimator(L, UNCERTAIN)
    for t in np.arange(0.0, 0.1, 0.012):
        est.observe(float(t), -1.0 + 0.8 * float(t))
    assert est.ready(0.1 + 1.3, MARGIN_M) and not est.ready()  # without a horizon: the span rule
    with pytest.raises(Exception, match="commit rule"):
        EstimatorParams(commit_rule="soon")


@pytest.mark.parametrize("p, dof, expected", [(0.975, 1, 12.706), (0.975, 2, 4.303), (0.975, 3, 3.182), (0.975, 10, 2.228), (0.995, 5, 4.032), (0.95, 30, 1.697)])
def test_student_t_quantiles_match_the_tables(p, dof, expected):
    assert student_t_quantile(p, dof) == pytest.approx(expected, abs=1e-3)
