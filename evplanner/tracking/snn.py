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

import numpy as np
import torch
import snntorch as snn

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
    """The same layer doing only the work the events require (`SpikingTracker` with snntorch's
    `Leaky` stays the reference; tests compare their spikes and boxes step by step).

    The convolution runs only over the active rows and columns (where this step has events, plus
    a pixel) in numpy float32; the LIF update (beta * mem + input - reset * threshold, snntorch's
    subtract reset, in the same float32 operations) only where the membrane or the input is not
    zero; the dilation that recovers events is a box count over an integral image of the
    spikes, evaluated at the events only. Outside the active region the input and the membrane are
    exactly zero, so nothing is skipped that could change a spike.

    The EV tracker node runs this one; `SpikingTracker` is the reference the tests hold it to.
    Both paths share `conv3x3` (torch's own kernel sums in a size-dependent order, so a crop of it
    could land a membrane 1 ulp either side of the threshold), which makes the spikes equal by
    construction, not by luck."""

    def __init__(self, width_px: int, height_px: int, params: SnnTrackerParams = SnnTrackerParams()):
        super().__init__(width_px, height_px, params)
        self.beta = np.float32(self.lif.beta.clamp(0, 1).item())
        self.thr = np.float32(float(self.lif.threshold))
        self.gain = params.input_gain
        self.mem_np = np.zeros((height_px, width_px), np.float32)
        self.live: tuple[int, int, int, int] | None = None
        """Rows y0:y1 and columns x0:x1 outside which the membrane is exactly zero."""

    def reset(self) -> None:
        super().reset()
        self.mem_np[:] = 0.0
        self.live = None

    def step(self, events: np.ndarray) -> tuple[Box | None, int]:
        inside = (events["x"] >= 0) & (events["x"] < self.w) & (events["y"] >= 0) & (events["y"] < self.h)
        if not inside.all():
            self.rejected_events += int((~inside).sum())
            events = events[inside]
        region = self.live
        if events.size:
            ys, xs = events["y"].astype(np.intp), events["x"].astype(np.intp)
            box = (max(int(ys.min()) - 1, 0), min(int(ys.max()) + 2, self.h), max(int(xs.min()) - 1, 0), min(int(xs.max()) + 2, self.w))
            region = box if region is None else (min(region[0], box[0]), max(region[1], box[1]), min(region[2], box[2]), max(region[3], box[3]))
        if region is None:
            return self._keep(events, events[:0]), 0
        y0, y1, x0, x1 = region
        cur = np.zeros((y1 - y0, x1 - x0), np.float32)
        if events.size:
            hp, wp = y1 - y0 + 2, x1 - x0 + 2
            counts = np.bincount((ys - y0 + 1) * wp + (xs - x0 + 1), minlength=hp * wp).astype(np.float32).reshape(hp, wp)
            cur = conv3x3(counts * np.float32(self.gain), self.w3)
        mem = self.mem_np[y0:y1, x0:x1]
        reset = (mem - self.thr > 0).astype(np.float32)
        mem = self.beta * mem + cur - reset * self.thr
        self.mem_np[y0:y1, x0:x1] = mem
        spk = mem - self.thr > 0
        n_spikes = int(spk.sum())
        rows, cols = np.flatnonzero(mem.any(1)), np.flatnonzero(mem.any(0))
        self.live = None if not rows.size else (y0 + int(rows[0]), y0 + int(rows[-1]) + 1, x0 + int(cols[0]), x0 + int(cols[-1]) + 1)
        kept = events[:0]
        if n_spikes and events.size:
            kept = events[self._near_spikes(spk, ys - y0, xs - x0)]
        return self._keep(events, kept), n_spikes

    def _near_spikes(self, spk: np.ndarray, ys: np.ndarray, xs: np.ndarray) -> np.ndarray:
        """Which events (region coordinates) have a spike within the recovery radius (Chebyshev):
        a box count over an integral image of the spikes, built only over their extent plus the
        radius (an event outside it has no spike near it)."""
        r = self.params.recovery_radius_px
        rows, cols = np.flatnonzero(spk.any(1)), np.flatnonzero(spk.any(0))
        a0, b0 = max(int(rows[0]) - r, 0), max(int(cols[0]) - r, 0)
        sub = spk[a0:int(rows[-1]) + r + 1, b0:int(cols[-1]) + r + 1]
        h, w = sub.shape
        sat = np.zeros((h + 1, w + 1), np.int32)
        sat[1:, 1:] = sub.cumsum(0, dtype=np.int32).cumsum(1, dtype=np.int32)
        ly, lx = np.clip(ys - r - a0, 0, h), np.clip(xs - r - b0, 0, w)
        hy, hx = np.clip(ys + r + 1 - a0, 0, h), np.clip(xs + r + 1 - b0, 0, w)
        return (sat[hy, hx] - sat[ly, hx] - sat[hy, lx] + sat[ly, lx]) > 0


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
