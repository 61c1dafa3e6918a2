"""The drone's own-motion estimate (a gyro and odometry: truth plus seeded noise and a per-flight
bias) and the event warp that compensates it: events of static points seen by a camera that turns
and moves land where those points are at the reference time."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from evplanner.errors import ConfigError
from evplanner.events.compensate import rotation_exp, warp_events
from evplanner.seeds import rng as seeded
from evplanner.sensors.odometry import Odometry, OdometryParams
from evplanner.world.camera import CameraParams, intrinsics

K = intrinsics(CameraParams()).matrix()
vectors = lambda bound: arrays(float, 3, elements=st.floats(-bound, bound))  # noqa: E731


def test_odometry_is_the_truth_plus_its_bias_and_noise_and_a_seed_gives_the_same_readings():
    p = OdometryParams()
    omega, vel = np.array([0.1, -0.2, 0.3]), np.array([3.0, -1.0, 0.2])
    odo = Odometry(p, seeded(7, "odometry_noise"))
    readings = [odo.read(k / 240, omega, vel) for k in range(20000)]
    gyro = np.array([r.gyro_body_rad_s for r in readings]) - omega
    v = np.array([r.velocity_world_m_s for r in readings]) - vel
    assert gyro.mean(axis=0) == pytest.approx(odo.gyro_bias_rad_s, abs=4 * p.gyro_noise_rad_s / np.sqrt(20000))
    assert gyro.std(axis=0) == pytest.approx([p.gyro_noise_rad_s] * 3, rel=0.03)
    assert v.mean(axis=0) == pytest.approx(odo.velocity_bias_m_s, abs=4 * p.velocity_noise_m_s / np.sqrt(20000))
    assert v.std(axis=0) == pytest.approx([p.velocity_noise_m_s] * 3, rel=0.03)
    again = Odometry(p, seeded(7, "odometry_noise"))
    assert np.array_equal(again.read(0.0, omega, vel).gyro_body_rad_s, readings[0].gyro_body_rad_s)
    biases = np.array([Odometry(p, seeded(s, "odometry_noise")).gyro_bias_rad_s for s in range(2000)])
    assert biases.std() == pytest.approx(p.gyro_bias_rad_s, rel=0.05)  # one draw per flight, across flights
    exact = Odometry(OdometryParams(0.0, 0.0, 0.0, 0.0), seeded(1, "odometry_noise")).read(0.5, omega, vel)
    assert np.array_equal(exact.gyro_body_rad_s, omega) and np.array_equal(exact.velocity_world_m_s, vel)


@pytest.mark.parametrize("field", ["gyro_noise_rad_s", "gyro_bias_rad_s", "velocity_noise_m_s", "velocity_bias_m_s"])
def test_odometry_figures_out_of_bounds_are_refused(field):
    for bad in (-1e-3, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match=f"odometry {field} must be a finite number >= 0"):
            OdometryParams(**{field: bad})


@given(vectors(4.0))
@settings(max_examples=100, deadline=None)
def test_the_rotation_exponential_is_a_rotation_about_its_vector(w):
    r = rotation_exp(w)[0]
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-12) and np.linalg.det(r) == pytest.approx(1.0)
    assert np.allclose(r @ w, w, atol=1e-9)  # its axis stays put
    assert np.allclose(rotation_exp(w)[0] @ rotation_exp(-w)[0], np.eye(3), atol=1e-12)


@given(vectors(3.0), vectors(5.0), st.integers(0, 2**31 - 1))
@settings(max_examples=100, deadline=None)
def test_warped_events_of_static_points_land_where_the_points_are_at_the_reference_time(omega, velocity, seed):
    """The camera at the reference time (identity pose) turns at `omega` (its frame) and moves at
    `velocity` (that frame): at dt before it, its pose was exp(-[w] dt) and position -v dt."""
    rng = np.random.default_rng(seed)
    n = 50
    points = np.stack([rng.uniform(-2, 2, n), rng.uniform(-1.5, 1.5, n), rng.uniform(2.0, 10.0, n)])  # at t_ref, camera frame
    t_ref = 1.0
    t = t_ref - rng.uniform(0.0, 0.01, n)
    dt = t_ref - t
    seen = np.einsum("nij,jn->in", rotation_exp(np.outer(dt, omega)), points + np.outer(velocity, dt))  # in the camera at t
    pix = K @ (seen / seen[2])
    x, y = warp_events(pix[0], pix[1], t, t_ref, K, omega, velocity, seen[2])
    want = K @ (points / points[2])
    assert np.allclose(x, want[0], atol=1e-6) and np.allclose(y, want[1], atol=1e-6)
    # Without a depth reading only the rotation is undone: exact for a camera that only turns.
    turned = np.einsum("nij,jn->in", rotation_exp(np.outer(dt, omega)), points)
    turned_pix = K @ (turned / turned[2])
    xr, yr = warp_events(turned_pix[0], turned_pix[1], t, t_ref, K, omega, np.zeros(3), np.full(n, np.nan))
    assert np.allclose(xr, want[0], atol=1e-6) and np.allclose(yr, want[1], atol=1e-6)


def test_an_event_at_the_reference_time_does_not_move():
    x, y = warp_events([10.0, 200.0], [5.0, 100.0], [1.0, 1.0], 1.0, K, [1.0, -2.0, 0.5], [3.0, 0.0, 1.0], [4.0, 7.0])
    assert np.allclose(x, [10.0, 200.0]) and np.allclose(y, [5.0, 100.0])
