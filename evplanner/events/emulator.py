"""An ESIM-style event camera (Rebecq et al., CoRL 2018) on rendered intensity frames.

Per pixel: log intensity L = log(eps + I); a reference level (the level of the last event); ON/OFF
contrast thresholds C+/C- with a per-pixel mismatch drawn once. Between two frames L is
interpolated linearly in time, and every crossing of reference + k C gets its own interpolated
timestamp (ESIM), so a fast edge gives many events spread over the interval. A refractory
period suppresses events closer than `refractory_us` at one pixel (the reference still follows
the signal, as in v2e). Noise events are added at configurable rates and do not move the
reference: shot noise (both polarities, per pixel), leak events (ON, per pixel) and hot pixels
(a fixed random subset firing ON at a high rate). Everything is vectorised over pixels and
events; all randomness comes from the generator passed in.

Events are tonic's layout: structured (x int16, y int16, t int64 microseconds, p bool), sorted
by time.
"""

from __future__ import annotations

import msgspec
import numpy as np

from evplanner.errors import ConfigError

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
        signal = self._crossings(self.last_log, l1, t0, t_us)
        parts = [signal]
        if self.params.noise:
            parts.append(self._noise(t0, t_us))
        self.last_log, self.last_t_us = l1, t_us
        ev = np.concatenate(parts) if len(parts) > 1 else signal
        return ev[np.argsort(ev["t"], kind="stable")]

    def _crossings(self, l0: np.ndarray, l1: np.ndarray, t0: int, t1: int) -> np.ndarray:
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
        # One row per crossing: pixel index and crossing number k = 1..n.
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

    def _refractory(self, p: np.ndarray, t: np.ndarray, t_exact: np.ndarray, k: np.ndarray) -> np.ndarray:
        """Keep an event only if `refractory_us` has passed since the last kept event at its pixel.

        Within an interval a pixel's crossings are evenly spaced in time (linear interpolation),
        so the kept ones are every m-th from the first allowed one; this is exact and vectorised.
        """
        r = self.params.refractory_us
        if r <= 0:
            self.last_event_us[p] = np.maximum(self.last_event_us[p], t)
            return np.ones(p.size, dtype=bool)
        allowed = t >= self.last_event_us[p] + r
        keep = np.zeros(p.size, dtype=bool)
        # Per pixel: the first allowed crossing, then every m-th after it.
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
        # +1 us: rounding each time up to whole microseconds may shorten a gap by up to 1 us.
        step = np.maximum(1, np.ceil((r + 1) / np.maximum(spacing, 1e-9))).astype(np.int64)
        pos = np.arange(p_s.size)
        f = first_allowed[group]
        sel = (f >= 0) & (pos >= f) & ((pos - f) % step[group] == 0)
        keep[order[sel]] = True
        kept = order[sel]
        if kept.size:
            np.maximum.at(self.last_event_us, p[kept], t[kept])
        return keep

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


def batches(events: np.ndarray, t_start_us: int, t_end_us: int, batch_us: int) -> list[tuple[int, int, np.ndarray]]:
    """Split time-sorted events of (t_start, t_end] into consecutive windows (a, b] of `batch_us`."""
    if batch_us <= 0:
        raise ConfigError("batch length must be > 0")
    edges = list(range(t_start_us, t_end_us, batch_us)) + [t_end_us]
    cuts = np.searchsorted(events["t"], edges, side="right")
    return [(edges[i], edges[i + 1], events[cuts[i] : cuts[i + 1]]) for i in range(len(edges) - 1)]
