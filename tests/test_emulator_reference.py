"""The compiled emulator against a vectorised NumPy formulation (kept here, verbatim, as the
reference): identical events, in the same order, with the same draws from the generator."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from evplanner.events import EVENT_DTYPE, EventCameraParams, EventEmulator
from evplanner.events.emulator import empty_events


class ReferenceEmulator(EventEmulator):
    """The emulator as vectorised NumPy, kept verbatim: the reference the numba kernels must equal."""

    def step(self, frame, t_us):
        t_us = int(t_us)
        if self.ref is None:
            self.reset(frame, t_us)
            return empty_events()
        l1 = self.log_intensity(frame)
        t0 = self.last_t_us
        signal = self._crossings(self.last_log, l1, t0, t_us)
        parts = [signal]
        if self.params.noise:
            parts.append(self._noise(t0, t_us))
        self.last_log, self.last_t_us = l1, t_us
        ev = np.concatenate(parts) if len(parts) > 1 else signal
        return ev[np.argsort(ev["t"], kind="stable")]

    def _crossings(self, l0, l1, t0, t1):
        ref = self.ref
        up = l1 > ref
        c = np.where(up, self.c_on, self.c_off)
        n = np.floor(np.abs(l1 - ref) / c).astype(np.int64)
        pix = np.nonzero(n)[0]
        if pix.size == 0:
            return empty_events()
        counts = n[pix]
        sign = np.where(up[pix], 1.0, -1.0)
        self.ref[pix] = ref[pix] + sign * counts * c[pix]
        rows = np.repeat(np.arange(pix.size), counts)
        k = np.arange(rows.size) - np.repeat(np.cumsum(counts) - counts, counts) + 1
        p = pix[rows]
        level = (self.ref[p] - sign[rows] * counts[rows] * c[p]) + sign[rows] * k * c[p]
        span = l1[p] - l0[p]
        frac = np.where(span != 0, (level - l0[p]) / np.where(span != 0, span, 1.0), 1.0)
        frac = np.clip(frac, 0.0, 1.0)
        t_exact = t0 + frac * (t1 - t0)
        t = np.clip(np.ceil(t_exact).astype(np.int64), t0 + 1, t1)
        on = sign[rows] > 0
        keep = self._refractory(p, t, t_exact, k)
        ev = np.empty(int(keep.sum()), dtype=EVENT_DTYPE)
        ev["x"] = (p[keep] % self.width).astype(np.int16)
        ev["y"] = (p[keep] // self.width).astype(np.int16)
        ev["t"] = t[keep]
        ev["p"] = on[keep]
        return ev

    def _refractory(self, p, t, t_exact, k):
        r = self.params.refractory_us
        if r <= 0:
            self.last_event_us[p] = np.maximum(self.last_event_us[p], t)
            return np.ones(p.size, dtype=bool)
        allowed = t >= self.last_event_us[p] + r
        keep = np.zeros(p.size, dtype=bool)
        order = np.lexsort((k, p))
        p_s, a_s = p[order], allowed[order]
        starts = np.r_[0, np.nonzero(np.diff(p_s))[0] + 1]
        lengths = np.diff(np.r_[starts, p_s.size])
        group = np.repeat(np.arange(starts.size), lengths)
        first_allowed = np.full(starts.size, -1)
        idx_allowed = np.nonzero(a_s)[0]
        if idx_allowed.size:
            g = group[idx_allowed]
            firsts = np.r_[0, np.nonzero(np.diff(g))[0] + 1]
            first_allowed[g[firsts]] = idx_allowed[firsts]
        te = t_exact[order]
        spacing = np.where(lengths > 1, te[np.minimum(starts + 1, p_s.size - 1)] - te[starts], r + 1)
        step = np.maximum(1, np.ceil((r + 1) / np.maximum(spacing, 1e-9))).astype(np.int64)
        pos = np.arange(p_s.size)
        f = first_allowed[group]
        sel = (f >= 0) & (pos >= f) & ((pos - f) % step[group] == 0)
        keep[order[sel]] = True
        kept = order[sel]
        if kept.size:
            np.maximum.at(self.last_event_us, p[kept], t[kept])
        return keep


def _same(params, imgs, times, seed):
    w, h = imgs.shape[2], imgs.shape[1]
    a, b = EventEmulator(w, h, params, np.random.default_rng(seed)), ReferenceEmulator(w, h, params, np.random.default_rng(seed))
    total = 0
    for img, t in zip(imgs, times):
        ea, eb = a.step(img, t), b.step(img, t)
        assert ea.dtype == eb.dtype == EVENT_DTYPE
        np.testing.assert_array_equal(ea, eb)
        total += ea.size
    np.testing.assert_array_equal(a.ref, b.ref)
    np.testing.assert_array_equal(a.last_event_us, b.last_event_us)
    assert a.rng.random() == b.rng.random()  # the same number of draws
    return total


sequences = st.integers(2, 7).flatmap(
    lambda n: st.tuples(
        # intensities spanning several decades: many crossings per pixel and interval
        hnp.arrays(np.float64, (n, 3, 5), elements=st.sampled_from([0.0, 1e-3, 0.01, 0.05, 0.2, 0.5, 1.0]) | st.floats(0.0, 1.0)),
        st.lists(st.integers(1, 20000), min_size=n, max_size=n),
    )
)


@settings(max_examples=150, deadline=None)
@given(sequences, st.sampled_from([0, 1, 50, 100, 500, 3000]), st.booleans(), st.integers(0, 2**31))
def test_the_compiled_emulator_gives_the_reference_events(data, refractory_us, noise, seed):
    imgs, dts = data
    params = EventCameraParams(refractory_us=refractory_us, noise=noise, shot_noise_hz=2000.0, hot_pixel_fraction=0.2, hot_pixel_hz=5000.0)
    _same(params, imgs, np.cumsum(dts), seed)


def test_the_compiled_emulator_gives_the_reference_events_under_ego_motion():
    """A textured scene panning 3 px a frame at 120 Hz, 320x240: events everywhere, many per pixel."""
    rng = np.random.default_rng(7)
    tex = np.kron(rng.random((60, 110)), np.ones((4, 4)))
    imgs = np.stack([tex[:240, 3 * i : 3 * i + 320] for i in range(8)])
    assert _same(EventCameraParams(), imgs, 1000 + 8333 * np.arange(8), 3) > 100_000
    assert _same(EventCameraParams(refractory_us=0, noise=False), imgs, 1000 + 8333 * np.arange(8), 4) > 100_000
