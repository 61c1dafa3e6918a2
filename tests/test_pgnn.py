"""The PgNN: the energy fits' maths, the shipped dataset and models, training, the service."""

import math
import time

import msgspec
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from evplanner.pgnn.dataset import DepthFit, Sample, coeffs_at, fit_depth, minimise


@given(st.floats(1.5, 14.0), st.floats(1.0, 50.0), st.floats(50.0, 500.0))
def test_minimise_finds_the_vertex_of_an_interior_minimum(v0, a, c):
    coeffs = [c + a * v0**2, -2 * a * v0, a, 0, 0, 0]  # a (v - v0)^2 + c
    v, interior = minimise(coeffs, 1.0, 16.0)
    assert interior and v == pytest.approx(v0, abs=1e-6)


@given(st.floats(1.0, 100.0), st.floats(1.1, 16.0))
def test_minimise_reports_a_boundary_minimum_of_a_falling_curve(slope, v_hi):
    v, interior = minimise([1000.0, -slope, 0, 0, 0, 0], 1.0, v_hi)
    assert not interior and v == v_hi


def _fit(depth, c0):
    return DepthFit(depth, [c0, -1.0, 0.1, 0, 0, 0], 1.0, 5.0, 5.0, 0.0, True, 0.0)


@given(st.floats(1.0, 3.0))
def test_coefficients_between_depths_interpolate_linearly_and_hit_the_fits(d):
    fits = [_fit(1.0, 100.0), _fit(3.0, 300.0)]
    c = coeffs_at(fits, d)
    assert c[0] == pytest.approx(100.0 * d) and c[1] == -1.0
    np.testing.assert_array_equal(coeffs_at(fits, 1.0), fits[0].coeffs)
    np.testing.assert_array_equal(coeffs_at(fits, 0.2), fits[0].coeffs)  # clamped outside


def test_a_fit_uses_only_trackable_flights_and_reports_its_error():
    v = np.arange(1.0, 6.01, 0.5)
    e = 400 / v + 20 * v**2  # minimum at v = (10)^(1/3) = 2.15
    samples = [Sample(4.0, float(x), 4.0 / x, float(y), float(y), 0.01, 0.0, True) for x, y in zip(v, e)]
    samples.append(Sample(4.0, 8.0, 0.5, 1.0, 500.0, 3.0, 0.6, False))  # untrackable and absurd: ignored
    f = fit_depth(samples)
    assert f.interior and f.v_star_m_s == pytest.approx(10 ** (1 / 3), abs=0.05)
    assert f.v_max_m_s == 6.0 and f.rms_rel_error < 0.01
