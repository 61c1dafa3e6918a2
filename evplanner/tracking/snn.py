"""The EV-Planner spiking tracker (after DOTIE): a fixed 3x3 convolution feeding LIF neurons.

Events are binned into time steps of `bin_us`; each step's input is the per-pixel event count
times `input_gain`. One 3x3 convolution with fixed weights (centre 0.15, the eight others sharing
0.85 so the kernel sums to 1, bias 0) feeds snntorch LIF neurons (beta 0.1, threshold 1.75, reset
by subtraction, membrane carried across steps): the paper's parameters. A neuron crosses
threshold only where many events arrive close together in space and time, i.e. on a fast-moving
edge, not on isolated noise events.

Why the gain: with binary event frames (what the public code fed), W X <= 1 everywhere, so with
beta 0.1 the membrane's fixed point is at most 1/0.9 = 1.11 < 1.75 and no neuron can ever spike.
We count events per pixel and 12 ms bin and multiply by `input_gain` = 2: the ring's edge moving
at 0.8 m/s gives its pixels several events per bin (W X well above 1.75), while 1 Hz/pixel shot
noise plus leak gives a 3x3 neighbourhood about 0.1 events per bin (W X <= 0.3 for one event).
Chosen on rendered flights at 2..6 m (a grid over bin 8/12 ms, gain 1.5..2.5, radius 6/10: mean
IoU 0.92-0.94 at every depth, no detection on a static scene with noise); tests keep both sides.

Events near output spikes are recovered DOTIE-style (dilate the spike map, keep input events
under it: a logical AND, not the public code's inverted mask); the box is taken over the recovered
events of the last `window_bins` steps with the extremes trimmed (`trim_fraction` each side), so a
few stray events do not stretch it; the centre is the paper's Eq. (center).
"""

from __future__ import annotations

import numba
import numpy as np
import torch
import snntorch as snn

from evplanner.events.emulator import EVENT_DTYPE
from evplanner.world.camera import Box
from evplanner.tracking.params import SnnTrackerParams


class SpikingTracker:
    def __init__(self, width_px: int, height_px: int, params: SnnTrackerParams = SnnTrackerParams()):
        self.w, self.h = width_px, height_px
        self.params = params
        k = torch.full((1, 1, 3, 3), (1.0 - params.centre_weight) / 8.0)
        k[0, 0, 1, 1] = params.centre_weight
        self.conv = torch.nn.Conv2d(1, 1, 3, padding=1, bias=False)
        with torch.no_grad():
            self.conv.weight.copy_(k)
        self.conv.weight.requires_grad_(False)
        self.w3 = k[0, 0].numpy().astype(np.float32)
        self.lif = snn.Leaky(beta=params.beta, threshold=params.threshold, reset_mechanism="subtract")
        self.mem = self.lif.init_leaky()
        self.recent: list[np.ndarray] = []
        self.rejected_events = 0
        r = params.recovery_radius_px
        # A square dilation as two 1-D max pools (13 + 13 comparisons a pixel instead of 169).
        self.pool = torch.nn.Sequential(
            torch.nn.MaxPool2d((1, 2 * r + 1), stride=1, padding=(0, r)), torch.nn.MaxPool2d((2 * r + 1, 1), stride=1, padding=(r, 0))
        )

    def reset(self) -> None:
        self.mem = self.lif.init_leaky()
        self.recent.clear()

    @torch.no_grad()
    def step(self, events: np.ndarray) -> tuple[Box | None, int]:
        """One time step of events; returns the box (or None) and the number of output spikes.

        Events outside the sensor are dropped and counted in `rejected_events`."""
        inside = (events["x"] >= 0) & (events["x"] < self.w) & (events["y"] >= 0) & (events["y"] < self.h)
        if not inside.all():
            self.rejected_events += int((~inside).sum())
            events = events[inside]
        flat = events["y"].astype(np.intp) * self.w + events["x"].astype(np.intp)
        counts = np.bincount(flat, minlength=self.w * self.h).astype(np.float32).reshape(self.h, self.w)
        padded = np.pad(counts * np.float32(self.params.input_gain), 1)
        spk, self.mem = self.lif(torch.from_numpy(conv3x3(padded, self.w3))[None, None], self.mem)
        n_spikes = int(spk.sum())
        if n_spikes and events.size:
            mask = self.pool(spk)[0, 0].numpy() > 0
            kept = events[mask[events["y"], events["x"]]]
        else:
            kept = events[:0]
        return self._keep(events, kept), n_spikes

    def _keep(self, events: np.ndarray, kept: np.ndarray) -> Box | None:
        self.recent.append(kept)
        if len(self.recent) > self.params.window_bins:
            self.recent.pop(0)
        return self._box()

    def _box(self) -> Box | None:
        ev = np.concatenate(self.recent) if self.recent else None
        if ev is None or ev.size < self.params.min_events:
            return None
        q = self.params.trim_fraction
        u0, u1 = np.quantile(ev["x"], [q, 1 - q])
        v0, v1 = np.quantile(ev["y"], [q, 1 - q])
        if u1 <= u0 or v1 <= v0:
            return None
        return Box(float(u0), float(v0), float(u1), float(v1))


class SparseSpikingTracker(SpikingTracker):
    """The same layer in one compiled pass a step (`SpikingTracker` with snntorch's `Leaky` stays
    the reference; tests compare their spikes and boxes step by step).

    Noise events keep the whole frame's membrane alive, so skipping inactive regions saves
    little; instead one numba kernel (`_lif_step`) bins the events, runs the 3x3 convolution, the
    LIF update (beta * mem + input - reset * threshold, snntorch's subtract reset) and the spike
    test over the frame in float32 with `conv3x3`'s order of operations (the nine products added
    in a fixed order, then the same three LIF operations), so every membrane is bit for bit the
    reference's. The events near spikes are found with a box count over an integral image of the
    spikes (`_near_spikes`), and the box's trimmed extent from per-step histograms of the kept
    events' coordinates (`_hist_quantile`: coordinates are small integers, so the order statistics
    np.quantile interpolates between are read off cumulative counts, no sort)."""

    def __init__(self, width_px: int, height_px: int, params: SnnTrackerParams = SnnTrackerParams()):
        super().__init__(width_px, height_px, params)
        self.beta = np.float32(self.lif.beta.clamp(0, 1).item())
        self.thr = np.float32(float(self.lif.threshold))
        self.gain = np.float32(params.input_gain)
        self.mem_np = np.zeros((height_px, width_px), np.float32)
        self._counts = np.zeros((height_px + 2, width_px + 2), np.float32)
        self._spk = np.zeros((height_px, width_px), np.uint8)
        self._sat = np.zeros((height_px + 1, width_px + 1), np.int32)
        self._hists: list[tuple[np.ndarray, np.ndarray]] = []
        # Compile (or load from numba's cache) now, not on the first detection.
        self.step(np.zeros(1, dtype=EVENT_DTYPE))
        self.reset()

    def reset(self) -> None:
        super().reset()
        self.mem_np[:] = 0.0
        self._hists.clear()

    def step(self, events: np.ndarray) -> tuple[Box | None, int]:
        inside = (events["x"] >= 0) & (events["x"] < self.w) & (events["y"] >= 0) & (events["y"] < self.h)
        if not inside.all():
            self.rejected_events += int((~inside).sum())
            events = events[inside]
        xs, ys = events["x"].astype(np.intp), events["y"].astype(np.intp)
        keep = np.zeros(xs.size, np.bool_)
        hx, hy = np.zeros(self.w, np.int64), np.zeros(self.h, np.int64)
        n_spikes = _lif_step(
            xs, ys, self._counts, self.mem_np, self.w3, self.gain, self.beta, self.thr, self._spk, self._sat,
            self.params.recovery_radius_px, keep, hx, hy,
        )
        self.recent.append(events[keep] if n_spikes else events[:0])
        self._hists.append((hx, hy))
        if len(self.recent) > self.params.window_bins:
            self.recent.pop(0)
            self._hists.pop(0)
        return self._fast_box(), n_spikes

    def _fast_box(self) -> Box | None:
        """`_box` from the histograms: the same np.quantile (linear) values."""
        n = sum(r.size for r in self.recent)
        if n == 0 or n < self.params.min_events:
            return None
        hx = self._hists[0][0].copy()
        hy = self._hists[0][1].copy()
        for a, b in self._hists[1:]:
            hx += a
            hy += b
        q = self.params.trim_fraction
        u0, u1 = _hist_quantile(hx, n, q), _hist_quantile(hx, n, 1 - q)
        v0, v1 = _hist_quantile(hy, n, q), _hist_quantile(hy, n, 1 - q)
        if u1 <= u0 or v1 <= v0:
            return None
        return Box(u0, v0, u1, v1)


def _hist_quantile(hist: np.ndarray, n: int, q: float) -> float:
    """np.quantile(values, q) (method "linear", numpy's `_lerp` included) of `n` small
    non-negative integers given as a histogram (hist[v] = how many equal v)."""
    virtual = (n - 1) * q
    if virtual >= n - 1:
        lo = hi = n - 1
    else:
        lo = int(np.floor(virtual))
        hi = lo + 1
    gamma = virtual - lo if virtual < n - 1 else virtual - (n - 1)
    cum = np.cumsum(hist)
    a = int(np.searchsorted(cum, lo, side="right"))
    b = int(np.searchsorted(cum, hi, side="right"))
    d = float(b - a)
    return float(b - d * (1 - gamma)) if gamma >= 0.5 else float(a + d * gamma)


@numba.njit(cache=True)
def _lif_step(xs, ys, counts, mem, w3, gain, beta, thr, spk, sat, r, keep, hx, hy):  # pragma: no cover - compiled
    """One step of the layer over the whole frame; marks in `keep` the events with a spike within
    `r` pixels (Chebyshev) and histograms their coordinates into `hx`, `hy`; returns the spike
    count. `counts` (zero padded by one pixel) is zero on entry and on return."""
    h, w = mem.shape
    for i in range(xs.size):
        counts[ys[i] + 1, xs[i] + 1] += np.float32(1.0)
    zero = np.float32(0.0)
    one = np.float32(1.0)
    n_spk = 0
    y_lo, y_hi, x_lo, x_hi = h, -1, w, -1
    for y in range(h):
        for x in range(w):
            cur = zero
            for i in range(3):
                for j in range(3):
                    cur = cur + w3[i, j] * (counts[y + i, x + j] * gain)
            m = mem[y, x]
            reset = one if m - thr > zero else zero
            m = beta * m + cur - reset * thr
            mem[y, x] = m
            if m - thr > zero:
                spk[y, x] = 1
                n_spk += 1
                y_lo, y_hi = min(y_lo, y), max(y_hi, y)
                x_lo, x_hi = min(x_lo, x), max(x_hi, x)
            else:
                spk[y, x] = 0
    for i in range(xs.size):
        counts[ys[i] + 1, xs[i] + 1] = zero
    if n_spk == 0 or xs.size == 0:
        return n_spk
    # Integral image of the spikes over their extent plus the radius (nothing outside is near a spike).
    a0, b0 = max(y_lo - r, 0), max(x_lo - r, 0)
    a1, b1 = min(y_hi + r + 1, h), min(x_hi + r + 1, w)
    sh, sw = a1 - a0, b1 - b0
    for x in range(sw + 1):
        sat[0, x] = 0
    for y in range(sh):
        sat[y + 1, 0] = 0
        row = 0
        for x in range(sw):
            row += spk[a0 + y, b0 + x]
            sat[y + 1, x + 1] = sat[y, x + 1] + row
    for i in range(xs.size):
        ly, lx = min(max(ys[i] - r - a0, 0), sh), min(max(xs[i] - r - b0, 0), sw)
        hy_, hx_ = min(max(ys[i] + r + 1 - a0, 0), sh), min(max(xs[i] + r + 1 - b0, 0), sw)
        if sat[hy_, hx_] - sat[ly, hx_] - sat[hy_, lx] + sat[ly, lx] > 0:
            keep[i] = True
            hx[xs[i]] += 1
            hy[ys[i]] += 1
    return n_spk


def conv3x3(padded: np.ndarray, w3: np.ndarray) -> np.ndarray:
    """The layer's 3x3 convolution (a correlation, as torch's) of the interior of `padded` (one zero
    pixel around), float32, the nine products added in one fixed order: element by element, so a
    crop gives bit for bit the full frame's values there (torch's kernel sums in an order that
    depends on the tensor's size)."""
    h, w = padded.shape[0] - 2, padded.shape[1] - 2
    out = np.zeros((h, w), np.float32)
    for i in range(3):
        for j in range(3):
            out += w3[i, j] * padded[i:i + h, j:j + w]
    return out


def iou(a, b) -> float:
    """Intersection over union of two boxes with inclusive pixel extremes."""
    iw = min(a.u_max, b.u_max) - max(a.u_min, b.u_min) + 1
    ih = min(a.v_max, b.v_max) - max(a.v_min, b.v_min) + 1
    if iw <= 0 or ih <= 0:
        return 0.0
    inter = iw * ih
    area = lambda x: (x.u_max - x.u_min + 1) * (x.v_max - x.v_min + 1)  # noqa: E731
    return float(inter / (area(a) + area(b) - inter))
