"""An ESIM-style event camera (Rebecq et al., CoRL 2018) on rendered intensity frames.

Per pixel: log intensity L = log(eps + I); a reference level (the level of the last event); ON/OFF
contrast thresholds C+/C- with a per-pixel mismatch drawn once. Between two frames L is
interpolated linearly in time, and every crossing of reference + k C gets its own interpolated
timestamp (ESIM), so a fast edge gives many events spread over the interval. A refractory
period suppresses events closer than `refractory_us` at one pixel (the reference still follows
the signal, as in v2e). Noise events are added at configurable rates and do not move the
reference: shot noise (both polarities, per pixel), leak events (ON, per pixel) and hot pixels
(a fixed random subset firing ON at a high rate). The crossings and the refractory period are
one compiled loop over pixels (numba: a moving camera gives tens of thousands of events a frame,
which a vectorised formulation paid for in sorts and temporaries); the noise is numpy; all
randomness comes from the generator passed in.

Events are tonic's layout: structured (x int16, y int16, t int64 microseconds, p bool), sorted
by time.
"""

from __future__ import annotations

import msgspec
import numpy as np

from evplanner.errors import ConfigError
from evplanner.jit import njit

EVENT_DTYPE = np.dtype([("x", "<i2"), ("y", "<i2"), ("t", "<i8"), ("p", "?")])


def empty_events() -> np.ndarray:
    return np.zeros(0, dtype=EVENT_DTYPE)


class EventCameraParams(msgspec.Struct, frozen=True):
    """Defaults follow ESIM/v2e conventions (facts file): thresholds 0.2..0.5 with 0.02..0.03 spread."""

    contrast_on: float = 0.25
    contrast_off: float = 0.25
    contrast_sigma: float = 0.03
    contrast_min: float = 0.05
    log_eps: float = 1e-3
    refractory_us: int = 100
    shot_noise_hz: float = 1.0
    """Per pixel, both polarities together."""
    leak_hz: float = 0.1
    """Per pixel, ON events."""
    hot_pixel_fraction: float = 1e-4
    hot_pixel_hz: float = 50.0
    noise: bool = True

    def __post_init__(self):
        for name in ("contrast_on", "contrast_off", "contrast_min"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be > 0")
        for name in ("contrast_sigma", "shot_noise_hz", "leak_hz", "hot_pixel_hz", "refractory_us"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be >= 0")
        if not 0 <= self.hot_pixel_fraction <= 1:
            raise ConfigError("hot_pixel_fraction must be in [0, 1]")



class EventEmulator:
    def __init__(self, width_px: int, height_px: int, params: EventCameraParams, rng: np.random.Generator):
        if width_px <= 0 or height_px <= 0 or width_px > 32767 or height_px > 32767:
            raise ConfigError(f"bad sensor size {width_px}x{height_px}")
        self.width, self.height = width_px, height_px
        self.params = params
        self.rng = rng
        n = width_px * height_px
        p = params
        self.c_on = np.maximum(rng.normal(p.contrast_on, p.contrast_sigma, n), p.contrast_min)
        self.c_off = np.maximum(rng.normal(p.contrast_off, p.contrast_sigma, n), p.contrast_min)
        n_hot = int(round(p.hot_pixel_fraction * n))
        self.hot_pixels = rng.choice(n, size=n_hot, replace=False) if n_hot else np.zeros(0, dtype=np.int64)
        self.ref: np.ndarray | None = None
        self.last_log: np.ndarray | None = None
        self.last_t_us: int | None = None
        self.last_event_us = np.full(n, np.iinfo(np.int64).min // 2, dtype=np.int64)
        _warm_kernels()

    @property
    def n_pixels(self) -> int:
        return self.width * self.height

    def log_intensity(self, frame: np.ndarray) -> np.ndarray:
        if frame.shape != (self.height, self.width):
            raise ConfigError(f"frame of shape {frame.shape}, sensor is {self.height}x{self.width}")
        return np.log(self.params.log_eps + np.clip(frame.astype(np.float64), 0.0, None)).reshape(-1)

    def reset(self, frame: np.ndarray, t_us: int) -> None:
        """Start from `frame`: every reference level set to its log intensity, no events."""
        self.ref = self.log_intensity(frame)
        self.last_log = self.ref.copy()
        self.last_t_us = int(t_us)

    def step(self, frame: np.ndarray, t_us: int) -> np.ndarray:
        """Events in (previous frame time, t_us], time-sorted. The first call only initialises."""
        t_us = int(t_us)
        if self.ref is None:
            self.reset(frame, t_us)
            return empty_events()
        if t_us <= self.last_t_us:
            raise ConfigError(f"frame time {t_us} us is not after the previous one ({self.last_t_us} us)")
        l1 = self.log_intensity(frame)
        t0 = self.last_t_us
        x, y, t, on = _signal_events(self.last_log, l1, self.ref, self.c_on, self.c_off, self.last_event_us, t0, t_us, int(self.params.refractory_us), self.width)
        if self.params.noise:
            noise = self._noise(t0, t_us)
            x, y = np.concatenate([x, noise["x"]]), np.concatenate([y, noise["y"]])
            t, on = np.concatenate([t, noise["t"]]), np.concatenate([on, noise["p"]])
        self.last_log, self.last_t_us = l1, t_us
        order = _stable_time_order(t, t0, t_us)
        ev = np.empty(t.size, dtype=EVENT_DTYPE)
        ev["x"], ev["y"], ev["t"], ev["p"] = x[order], y[order], t[order], on[order]
        return ev

    def _noise(self, t0: int, t1: int) -> np.ndarray:
        p = self.params
        dt = (t1 - t0) * 1e-6
        n = self.n_pixels
        rng = self.rng
        n_shot = rng.poisson(p.shot_noise_hz * n * dt)
        n_leak = rng.poisson(p.leak_hz * n * dt)
        n_hot = rng.poisson(p.hot_pixel_hz * self.hot_pixels.size * dt) if self.hot_pixels.size else 0
        pix = np.concatenate(
            [rng.integers(0, n, n_shot), rng.integers(0, n, n_leak), self.hot_pixels[rng.integers(0, max(1, self.hot_pixels.size), n_hot)] if n_hot else np.zeros(0, np.int64)]
        )
        pol = np.concatenate([rng.random(n_shot) < 0.5, np.ones(n_leak, bool), np.ones(n_hot, bool)])
        ev = np.empty(pix.size, dtype=EVENT_DTYPE)
        ev["x"] = (pix % self.width).astype(np.int16)
        ev["y"] = (pix // self.width).astype(np.int16)
        ev["t"] = rng.integers(t0 + 1, t1 + 1, pix.size)
        ev["p"] = pol
        return ev

    def expected_noise_rate_hz(self) -> float:
        p = self.params
        if not p.noise:
            return 0.0
        return self.n_pixels * (p.shot_noise_hz + p.leak_hz) + self.hot_pixels.size * p.hot_pixel_hz


@njit(cache=True)
def _signal_events(l0, l1, ref, c_on, c_off, last_event_us, t0, t1, refractory_us, width):  # pragma: no cover - compiled
    """ESIM crossings with interpolated timestamps and the refractory period, per pixel.

    Every crossing k = 1..n of reference + k C between the two frames' log intensities gets the
    time where the linear interpolation reaches it (rounded up to whole microseconds, within the
    interval). With a refractory period the kept crossings are the first allowed one and then
    every m-th (crossings within an interval are evenly spaced; m from the spacing, + 1 us for the
    rounding). The arithmetic is the vectorised formulation's, operation for operation (the tests
    hold the two to identical events), pixels in index order, crossings in k order."""
    npx = l1.size
    n = np.zeros(npx, np.int64)
    total = 0
    for i in range(npx):
        c = c_on[i] if l1[i] > ref[i] else c_off[i]
        k = np.int64(np.floor(np.abs(l1[i] - ref[i]) / c))
        n[i] = k
        total += k
    xs = np.empty(total, np.int16)
    ys = np.empty(total, np.int16)
    ts = np.empty(total, np.int64)
    ps = np.empty(total, np.bool_)
    te = np.empty(max(1, int(n.max())) if npx else 1, np.float64)
    tt = np.empty(te.size, np.int64)
    r = refractory_us
    m = 0
    for i in range(npx):
        cnt = n[i]
        if cnt == 0:
            continue
        up = l1[i] > ref[i]
        c = c_on[i] if up else c_off[i]
        sign = 1.0 if up else -1.0
        ref[i] = ref[i] + sign * cnt * c
        base = ref[i] - sign * cnt * c
        span = l1[i] - l0[i]
        for j in range(cnt):
            level = base + sign * (j + 1) * c
            frac = (level - l0[i]) / span if span != 0 else 1.0
            frac = min(max(frac, 0.0), 1.0)
            te[j] = t0 + frac * (t1 - t0)
            tt[j] = min(max(np.int64(np.ceil(te[j])), t0 + 1), t1)
        old = last_event_us[i]
        if r <= 0:
            first, step = 0, 1
            last_event_us[i] = max(old, tt[cnt - 1])
        else:
            first = -1
            for j in range(cnt):
                if tt[j] >= old + r:
                    first = j
                    break
            spacing = te[1] - te[0] if cnt > 1 else float(r + 1)
            step = np.int64(max(1.0, np.ceil((r + 1) / max(spacing, 1e-9))))
        if first < 0:
            continue
        x, y = np.int16(i % width), np.int16(i // width)
        latest = old
        for j in range(first, cnt, step):
            xs[m], ys[m], ts[m], ps[m] = x, y, tt[j], up
            latest = max(latest, tt[j])
            m += 1
        if r > 0:
            last_event_us[i] = latest
    return xs[:m], ys[:m], ts[:m], ps[:m]


_warm = False


def _warm_kernels() -> None:
    """Compile (or load from numba's cache) the kernels once per process, in the constructor,
    not on the second frame."""
    global _warm
    if not _warm:
        one = np.zeros(1)
        _signal_events(one, one + 1.0, one.copy(), one + 0.2, one + 0.2, np.zeros(1, np.int64), 0, 10, 1, 1)
        _counting_order(np.ones(1, np.int64), 0, 1)
        _warm = True


def _stable_time_order(t: np.ndarray, t0: int, t1: int) -> np.ndarray:
    """np.argsort(t, kind="stable") for times in (t0, t1]: a counting sort over the interval's
    microseconds when that is short next to the events (it is at camera frame rates)."""
    if t.size < 256 or t1 - t0 > 16 * t.size + 65536:
        return np.argsort(t, kind="stable")
    return _counting_order(t, t0, t1)


@njit(cache=True)
def _counting_order(t, t0, t1):  # pragma: no cover - compiled
    counts = np.zeros(t1 - t0 + 1, np.int64)
    for i in range(t.size):
        counts[t[i] - t0] += 1
    start = 0
    for b in range(counts.size):
        c = counts[b]
        counts[b] = start
        start += c
    order = np.empty(t.size, np.intp)
    for i in range(t.size):
        b = t[i] - t0
        order[counts[b]] = i
        counts[b] += 1
    return order


def batches(events: np.ndarray, t_start_us: int, t_end_us: int, batch_us: int) -> list[tuple[int, int, np.ndarray]]:
    """Split time-sorted events of (t_start, t_end] into consecutive windows (a, b] of `batch_us`."""
    if batch_us <= 0:
        raise ConfigError("batch length must be > 0")
    edges = list(range(t_start_us, t_end_us, batch_us)) + [t_end_us]
    cuts = np.searchsorted(events["t"], edges, side="right")
    return [(edges[i], edges[i + 1], events[cuts[i] : cuts[i + 1]]) for i in range(len(edges) - 1)]
