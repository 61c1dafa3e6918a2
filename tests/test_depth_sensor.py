import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from evplanner.errors import ConfigError
from evplanner.sensors import DepthSensor, DepthSensorParams
from evplanner.sensors.depth import INVALID_DEPTH_M


def test_out_of_range_pixels_are_invalid_zero():
    s = DepthSensor(DepthSensorParams(), (2, 3), np.random.default_rng(0))
    z = np.array([[0.1, 0.5, 4.0], [9.9, 10.5, np.inf]], dtype=np.float32)
    m = s.measure(z)
    assert m.dtype == np.float32
    assert m[0, 0] == INVALID_DEPTH_M and m[1, 1] == INVALID_DEPTH_M and m[1, 2] == INVALID_DEPTH_M
    assert np.all(m[[0, 0, 1], [1, 2, 0]] > 0)


@pytest.mark.parametrize("z", [1.0, 3.0, 6.0])
def test_noise_grows_with_the_square_of_range(z):
    p = DepthSensorParams()
    s = DepthSensor(p, (200, 200), np.random.default_rng(1))
    m = s.measure(np.full((200, 200), z, dtype=np.float32))
    assert m.mean() == pytest.approx(z, abs=4 * p.sigma_m(z) / 200)
    assert m.std() == pytest.approx(p.sigma_m(z), rel=0.03)


@given(st.integers(0, 2**31))
def test_same_seed_same_frame(seed):
    z = np.linspace(0.3, 8, 12, dtype=np.float32).reshape(3, 4)
    a = DepthSensor(DepthSensorParams(), (3, 4), np.random.default_rng(seed)).measure(z)
    b = DepthSensor(DepthSensorParams(), (3, 4), np.random.default_rng(seed)).measure(z)
    np.testing.assert_array_equal(a, b)


def test_rate_delay_and_bad_input():
    s = DepthSensor(DepthSensorParams(rate_hz=30, readout_delay_s=0.02), (2, 2), np.random.default_rng(0))
    ticks = [k for k in range(240) if s.is_capture_tick(k / 240, 240)]
    assert len(ticks) == 30 and ticks[:3] == [0, 8, 16]
    assert s.available_at_s(1.0) == pytest.approx(1.02)
    with pytest.raises(ConfigError):
        s.measure(np.zeros((3, 2)))
    with pytest.raises(ConfigError):
        s.is_capture_tick(0.0, 100)
    with pytest.raises(ConfigError):
        DepthSensorParams(min_range_m=5, max_range_m=1)


def _reference_measure(sensor, true_depth_m):
    """DepthSensor.measure as plain NumPy, kept verbatim: the reference the compiled pass must equal."""
    p = sensor.params
    z = true_depth_m.astype(np.float64)
    with np.errstate(invalid="ignore"):  # inf depths
        noisy = z + sensor.rng.standard_normal(z.shape) * p.sigma_m(z)
    valid = np.isfinite(z) & (noisy >= p.min_range_m) & (noisy <= p.max_range_m)
    return np.where(valid, noisy, INVALID_DEPTH_M).astype(np.float32)


@given(st.integers(0, 2**31), st.sampled_from([np.float32, np.float64]))
def test_the_compiled_measure_is_the_reference_with_the_same_draws(seed, dtype):
    rng = np.random.default_rng(seed)
    z = rng.uniform(-1, 12, (24, 32)).astype(dtype)  # below, inside and above the range
    z[rng.random(z.shape) < 0.05] = np.inf
    z[rng.random(z.shape) < 0.05] = np.nan
    z[rng.random(z.shape) < 0.05] = 0.0
    params = DepthSensorParams(noise_k_per_m=float(rng.uniform(0, 0.05)))
    a, b = DepthSensor(params, z.shape, np.random.default_rng(seed)), DepthSensor(params, z.shape, np.random.default_rng(seed))
    for _ in range(3):
        got, ref = a.measure(z), _reference_measure(b, z)
        assert got.dtype == ref.dtype == np.float32
        np.testing.assert_array_equal(got, ref)
        assert (got > 0).sum() > 100
    assert a.rng.random() == b.rng.random()
