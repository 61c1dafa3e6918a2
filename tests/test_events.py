"""ESIM's own checks on the emulator, as properties over random frame sequences."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from evplanner.errors import ConfigError
from evplanner.events import EVENT_DTYPE, EventCameraParams, EventEmulator
from evplanner.events.emulator import batches

NO_NOISE = EventCameraParams(noise=False, refractory_us=0)

frames = st.integers(2, 6).flatmap(
    lambda n: st.tuples(
        hnp.arrays(np.float64, (n, 3, 4), elements=st.floats(0.0, 1.0)),
        st.lists(st.integers(1, 20000), min_size=n - 1, max_size=n - 1),
    )
)


def run(emu, imgs, dts, t0=1000):
    t = t0
    emu.step(imgs[0], t)
    out, intervals = [], []
    for img, dt in zip(imgs[1:], dts):
        ev = emu.step(img, t + dt)
        out.append(ev)
        intervals.append((t, t + dt))
        t += dt
    return out, intervals


@settings(max_examples=80, deadline=None)
@given(frames, st.integers(0, 2**31))
def test_polarity_sum_follows_log_intensity_within_one_threshold(data, seed):
    imgs, dts = data
    emu = EventEmulator(4, 3, NO_NOISE, np.random.default_rng(seed))
    evs, intervals = run(emu, imgs, dts)
    ev = np.concatenate(evs)
    pix = ev["y"].astype(int) * 4 + ev["x"]
    step = np.where(ev["p"], emu.c_on[pix], -emu.c_off[pix])
    total = np.bincount(pix, weights=step, minlength=12)
    change = emu.log_intensity(imgs[-1]) - emu.log_intensity(imgs[0])
    bound = np.maximum(emu.c_on, emu.c_off)
    assert np.all(np.abs(total - change) < bound + 1e-9)
    for e, (a, b) in zip(evs, intervals):
        assert np.all(np.diff(e["t"]) >= 0)
        assert np.all((e["t"] > a) & (e["t"] <= b))
        assert e.dtype == EVENT_DTYPE


@settings(max_examples=40, deadline=None)
@given(st.floats(0.0, 1.0), st.floats(0.0, 1.0), st.integers(100, 20000), st.integers(0, 2**31))
def test_crossings_get_their_own_interpolated_timestamps(i0, i1, dt, seed):
    emu = EventEmulator(1, 1, NO_NOISE, np.random.default_rng(seed))
    emu.step(np.array([[i0]]), 0)
    ev = emu.step(np.array([[i1]]), dt)
    l0, l1 = emu.log_intensity(np.array([[i0]]))[0], emu.log_intensity(np.array([[i1]]))[0]
    c = emu.c_on[0] if l1 > l0 else emu.c_off[0]
    assert ev.size == int(np.floor(abs(l1 - l0) / c))
    if ev.size:
        assert np.all(ev["p"] == (l1 > l0))
        k = np.arange(1, ev.size + 1)
        expected = np.ceil(k * c / abs(l1 - l0) * dt)
        np.testing.assert_allclose(ev["t"], np.clip(expected, 1, dt), atol=1)


def test_static_scene_without_noise_gives_no_events():
    rng = np.random.default_rng(0)
    img = rng.random((24, 32))
    emu = EventEmulator(32, 24, EventCameraParams(noise=False), np.random.default_rng(1))
    total = sum(emu.step(img, t).size for t in range(0, 1_000_001, 4167))
    assert total == 0


def test_noise_rate_matches_the_configured_rate_over_ten_seconds():
    params = EventCameraParams(shot_noise_hz=2.0, leak_hz=0.5, hot_pixel_fraction=0.002, hot_pixel_hz=40.0)
    emu = EventEmulator(64, 48, params, np.random.default_rng(3))
    img = np.random.default_rng(4).random((48, 64))
    n = 0
    t = 0
    emu.step(img, t)
    for _ in range(2400):  # 10 s at 240 Hz
        t += 4167
        n += emu.step(img, t).size
    rate = n / (t * 1e-6)
    expected = emu.expected_noise_rate_hz()
    assert expected == pytest.approx(64 * 48 * 2.5 + round(0.002 * 64 * 48) * 40.0)
    assert rate == pytest.approx(expected, rel=0.10)


def test_refractory_period_is_respected_per_pixel():
    params = EventCameraParams(noise=False, refractory_us=500, contrast_sigma=0.0)
    emu = EventEmulator(2, 1, params, np.random.default_rng(0))
    emu.step(np.array([[0.01, 0.01]]), 0)
    ev = np.concatenate([emu.step(np.array([[v, 0.01]]), 1000 * (i + 1)) for i, v in enumerate([1.0, 0.01, 1.0])])
    assert ev.size > 0
    for x in np.unique(ev["x"]):
        t = np.sort(ev["t"][ev["x"] == x])
        assert np.all(np.diff(t) >= 500)


def test_same_seed_same_events_and_mismatch_is_per_pixel():
    imgs = np.random.default_rng(9).random((4, 12, 16))
    a = EventEmulator(16, 12, EventCameraParams(), np.random.default_rng(5))
    b = EventEmulator(16, 12, EventCameraParams(), np.random.default_rng(5))
    for i, img in enumerate(imgs):
        ea, eb = a.step(img, 4167 * i), b.step(img, 4167 * i)
        np.testing.assert_array_equal(ea, eb)
    assert a.c_on.std() > 0.01 and a.c_on.min() >= EventCameraParams().contrast_min


def test_bad_frames_and_times_are_rejected():
    emu = EventEmulator(4, 3, NO_NOISE, np.random.default_rng(0))
    emu.step(np.zeros((3, 4)), 10)
    with pytest.raises(ConfigError):
        emu.step(np.zeros((4, 3)), 20)
    with pytest.raises(ConfigError):
        emu.step(np.zeros((3, 4)), 10)


def test_batches_partition_the_interval():
    ev = np.zeros(5, dtype=EVENT_DTYPE)
    ev["t"] = [1, 5, 5, 6, 10]
    parts = batches(ev, 0, 10, 5)
    assert [(a, b, len(e)) for a, b, e in parts] == [(0, 5, 3), (5, 10, 2)]


@settings(max_examples=40, deadline=None)
@given(frames, st.integers(1, 3000), st.integers(0, 2**31))
def test_refractory_gap_holds_for_any_signal(data, refractory_us, seed):
    imgs, dts = data
    emu = EventEmulator(4, 3, EventCameraParams(noise=False, refractory_us=refractory_us), np.random.default_rng(seed))
    ev = np.concatenate(run(emu, imgs, dts)[0])
    pix = ev["y"].astype(int) * 4 + ev["x"]
    for q in np.unique(pix):
        t = np.sort(ev["t"][pix == q])
        assert np.all(np.diff(t) >= refractory_us)
