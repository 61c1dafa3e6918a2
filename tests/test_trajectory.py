import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from evplanner.trajectory import QuinticSegment, jerk_cost, minimum_jerk_path, rest_to_rest
from evplanner.trajectory.flatness import flat_outputs, flat_rates_single

vec3 = hnp.arrays(np.float64, 3, elements=st.floats(-10, 10))
durations = st.floats(0.2, 10.0)


@given(durations, vec3, vec3, vec3, vec3, vec3, vec3)
def test_quintic_boundary_conditions(T, p0, v0, a0, p1, v1, a1):
    seg = QuinticSegment(T, np.stack([p0, v0, a0]), np.stack([p1, v1, a1]))
    for order, (start, end) in enumerate([(p0, p1), (v0, v1), (a0, a1)]):
        got = seg.sample([0.0, T], order)
        scale = max(1.0, np.abs(got).max())
        assert np.abs(got[0] - start).max() < 1e-9 * scale
        assert np.abs(got[1] - end).max() < 1e-9 * scale


@given(st.floats(0.1, 20.0), st.floats(0.2, 10.0))
def test_rest_to_rest_peak_speed(distance, T):
    seg = rest_to_rest([distance], T)
    v_mid = seg.sample([T / 2], 1)[0, 0]
    assert v_mid == pytest.approx(1.875 * distance / T, rel=1e-9)
    v = seg.sample(np.linspace(0, T, 2001), 1)[:, 0]
    assert v.max() <= v_mid * (1 + 1e-12)


def test_derivatives_are_consistent():
    seg = QuinticSegment(1.3, np.array([[0, 1, 2], [0.5, 0, -1], [0, 0.2, 0]]), np.array([[3, -1, 2], [0, 0, 0], [0, 0, 0]]))
    t = np.linspace(0.01, 1.29, 50)
    h = 1e-6
    for order in range(4):
        num = (seg.sample(t + h, order) - seg.sample(t - h, order)) / (2 * h)
        np.testing.assert_allclose(seg.sample(t, order + 1), num, atol=1e-4)


waypoints = hnp.arrays(np.float64, (3, 3), elements=st.floats(-5, 5))


@given(waypoints, st.floats(0.3, 4.0), st.floats(0.3, 4.0))
def test_two_segment_path_hits_waypoints_and_is_c2(wp, t1, t2):
    path = minimum_jerk_path(wp, [t1, t2], t0_s=1.0)
    np.testing.assert_allclose(path.sample([1.0, 1.0 + t1, 1.0 + t1 + t2]), wp, atol=1e-9)
    knot = 1.0 + t1
    left, right = path.segments[0], path.segments[1]
    for order in (1, 2, 3, 4):
        a = left.sample([t1], order)[0]
        b = right.sample([0.0], order)[0]
        scale = max(1.0, np.abs(a).max())
        # Optimality makes the free knot C4, not just C2.
        assert np.abs(a - b).max() < 1e-6 * scale, order
    np.testing.assert_allclose(path.sample([1.0, path.t_end_s], 1), 0.0, atol=1e-9)
    assert path.at(knot).p == pytest.approx(wp[1], abs=1e-9)


def test_free_knot_is_the_minimum_jerk_choice():
    wp = np.array([[4.0, 0, 1.5], [-2.0, 1.0, 1.5], [-3.0, 1.0, 1.5]])
    best = minimum_jerk_path(wp, [1.5, 0.6])
    vel = best.segments[0].sample([1.5], 1)[0]
    rng = np.random.default_rng(0)
    for _ in range(20):
        other = minimum_jerk_path(wp, [1.5, 0.6], knot_velocities={1: vel + rng.normal(scale=0.3, size=3)})
        assert jerk_cost(other) > jerk_cost(best)


def test_fixed_knot_velocity_is_honoured():
    wp = np.array([[0.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0]])
    path = minimum_jerk_path(wp, [1.0, 1.0], knot_velocities={1: np.array([1.5, 0.2, 0])})
    np.testing.assert_allclose(path.sample([1.0], 1)[0], [1.5, 0.2, 0], atol=1e-9)


def test_path_holds_its_end_state():
    path = minimum_jerk_path(np.array([[0.0, 0, 0], [1.0, 2.0, 3.0]]), [2.0])
    s = path.at(5.0)
    np.testing.assert_allclose(s.p, [1, 2, 3], atol=1e-12)
    assert np.all(s.v == 0) and np.all(s.a == 0)


def test_bad_paths_are_rejected():
    with pytest.raises(ValueError):
        minimum_jerk_path(np.zeros((3, 3)), [1.0])
    with pytest.raises(ValueError):
        minimum_jerk_path(np.zeros((2, 3)), [0.0])


def test_flatness_matches_numerical_attitude_derivative():
    seg = QuinticSegment(1.5, np.array([[2, 0, 1.5], [0, 0, 0], [0, 0, 0]]), np.array([[-2, 1, 1.8], [0, 0, 0], [0, 0, 0]]))
    t = np.linspace(0.05, 1.45, 15)
    h = 1e-6
    f0 = flat_outputs(seg.sample(t, 2), seg.sample(t, 3), seg.sample(t, 4), np.pi, 0.503, 9.81)
    f1 = flat_outputs(seg.sample(t + h, 2), seg.sample(t + h, 3), seg.sample(t + h, 4), np.pi, 0.503, 9.81)
    for k in range(t.size):
        w_hat = f0.rotation[k].T @ (f1.rotation[k] - f0.rotation[k]) / h
        np.testing.assert_allclose([w_hat[2, 1], w_hat[0, 2], w_hat[1, 0]], f0.omega_rad_s[k], atol=1e-4)
    np.testing.assert_allclose((f1.omega_rad_s - f0.omega_rad_s) / h, f0.alpha_rad_s2, atol=1e-3)


@given(vec3, vec3, vec3, st.floats(-3.2, 3.2))
def test_scalar_flatness_equals_vectorised(a, j, s, yaw):
    f = flat_outputs(a, j, s, yaw, 0.503, 9.81)
    w, al = flat_rates_single(a, j, s, yaw, 0.503, 9.81)
    np.testing.assert_allclose(w, f.omega_rad_s[0], atol=1e-9)
    np.testing.assert_allclose(al, f.alpha_rad_s2[0], atol=1e-9)
