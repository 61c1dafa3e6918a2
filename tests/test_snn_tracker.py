"""The spiking tracker on events emulated from rendered hover flights (real PyBullet frames)."""

import numpy as np
import pytest
import torch

from evplanner.events import EVENT_DTYPE
from evplanner.tracking.evaluate import hover_events, score_depth_tracker, score_ev_tracker
from evplanner.messages import Box
from evplanner.tracking.snn import SnnTrackerParams, SpikingTracker, iou

THRESHOLDS = {2.0: 0.7, 3.0: 0.8, 4.0: 0.8, 5.0: 0.7, 6.0: 0.7}


@pytest.fixture(scope="module", params=sorted(THRESHOLDS), ids=lambda d: f"{d:g}m")
def moving(request):
    return request.param, hover_events(request.param, seconds=1.0, gate_y_m=-0.5, seed=1)


def test_ev_tracker_iou_on_the_moving_ring(moving):
    depth, rec = moving
    score = score_ev_tracker(rec)
    assert score.frames > 50
    assert score.mean_iou >= THRESHOLDS[depth], score
    if depth == 4.0:
        assert score.lateral_error_m <= 0.10, score  # box centre + depth fusion + back-projection


def test_depth_tracker_on_the_same_flights(moving):
    """The depth tracker has no accuracy target of its own: its figures are reported, and it must
    detect every frame, box the ring (IoU 0.8) and pay its readout."""
    depth, rec = moving
    score = score_depth_tracker(rec)
    assert score.frames >= 20 and score.detection_rate == 1.0
    assert score.mean_iou >= 0.8, score
    assert score.lateral_error_m <= 0.10, score
    # the 33 ms readout plus the measured compute, for which the lockstep model charges 1.59 ms
    # (its quiet median here): a tenth of that at least, and generous room above for a busy machine
    assert 33.0 + 1.59 / 10 < score.latency_ms_p50 <= score.latency_ms_p99
    assert score.latency_ms_p50 < 33.0 + 50.0


def test_depth_tracker_rejects_a_frame_of_the_wrong_shape():
    from evplanner.tracking.depth import DepthTracker
    from evplanner.world.camera import CameraParams, intrinsics

    tr = DepthTracker(intrinsics(CameraParams()))
    with pytest.raises(ValueError):
        tr.detect(np.zeros((10, 10), dtype=np.float32), (0, 0, 0), (0, 0, 0, 1))
    assert tr.detect(np.zeros((240, 320), dtype=np.float32), (0, 0, 1.5), (0, 0, 0, 1)) is None  # all invalid


def test_no_detections_on_a_static_scene_with_noise():
    rec = hover_events(4.0, seconds=2.0, gate_speed_m_s=0.0, gate_y_m=0.0, seed=2)
    assert rec.events.size > 100_000  # the noise is there
    assert score_ev_tracker(rec, skip_s=0.0).detection_rate <= 0.01


def test_binary_event_frames_can_never_spike_with_the_papers_parameters():
    """The public code's input: W X <= 1 and the LIF fixed point 1/0.9 stays below 1.75."""
    tr = SpikingTracker(16, 16, SnnTrackerParams(input_gain=1.0))
    ev = np.zeros(256, dtype=EVENT_DTYPE)
    ev["x"], ev["y"] = np.meshgrid(np.arange(16), np.arange(16))[0].ravel(), np.meshgrid(np.arange(16), np.arange(16))[1].ravel()
    spikes = [tr.step(ev)[1] for _ in range(50)]  # every pixel, one event per bin, forever
    assert sum(spikes) == 0


def test_layer_is_the_papers():
    tr = SpikingTracker(8, 8)
    w = tr.conv.weight
    assert w.shape == (1, 1, 3, 3) and not w.requires_grad and tr.conv.bias is None
    assert float(w[0, 0, 1, 1]) == pytest.approx(0.15)
    assert float(w.sum()) == pytest.approx(1.0)
    assert float(tr.lif.beta) == pytest.approx(0.1) and float(tr.lif.threshold) == pytest.approx(1.75)
    assert tr.lif.reset_mechanism == "subtract"
    assert isinstance(tr.lif, torch.nn.Module)


def test_box_centre_and_iou():
    b = Box(10, 20, 31, 41)
    assert b.centre_px == (20, 30)
    assert iou(b, b) == pytest.approx(1.0)
    assert iou(b, Box(100, 100, 110, 110)) == 0.0
    assert iou(Box(0, 0, 9, 9), Box(5, 0, 14, 9)) == pytest.approx(50 / 150)


def test_events_outside_the_sensor_are_dropped_and_counted():
    tr = SpikingTracker(16, 12)
    ev = np.zeros(4, dtype=EVENT_DTYPE)
    ev["x"] = [1, 16, -1, 3]
    ev["y"] = [1, 1, 2, 12]
    box, spikes = tr.step(ev)
    assert tr.rejected_events == 3 and spikes == 0 and box is None
    assert tr.step(np.zeros(0, dtype=EVENT_DTYPE)) == (None, 0)


def test_ring_distance_ignores_the_background_through_the_hole():
    from evplanner.tracking.geometry import ring_distance_m

    depth = np.full((50, 50), 12.0, dtype=np.float32)  # background seen through the ring
    depth[10:40, 10:13] = 3.95  # the tube's front face on one side
    depth[10:40, 37:40] = 3.96
    depth[0, 0] = 0.0  # invalid
    b = Box(5, 5, 45, 45)
    assert ring_distance_m(depth, b) == pytest.approx(3.955 + 0.05, abs=0.01)
    assert ring_distance_m(np.zeros((50, 50), dtype=np.float32), b) is None


def test_the_sparse_path_gives_the_snntorch_paths_spikes_and_boxes(moving):
    """The fast path against the reference (a torch convolution feeding snntorch's Leaky),
    step by step on the recorded hover events at every depth."""
    from evplanner.tracking.snn import SparseSpikingTracker

    _, rec = moving
    ref, fast = SpikingTracker(rec.width_px, rec.height_px), SparseSpikingTracker(rec.width_px, rec.height_px)
    ev, bin_us = rec.events, ref.params.bin_us
    edges = np.arange(int(ev["t"].min()), int(ev["t"].max()) + bin_us, bin_us)
    steps = spiking = 0
    for b0, b1 in zip(edges[:-1], edges[1:]):
        chunk = ev[(ev["t"] > b0) & (ev["t"] <= b1)]
        a, b = ref.step(chunk), fast.step(chunk)
        assert a == b, (b0, a, b)
        steps, spiking = steps + 1, spiking + (a[1] > 0)
    assert steps > 50 and spiking > 10  # the comparison saw the ring spike


def test_the_sparse_path_matches_on_bursts_at_the_border_and_across_a_reset():
    from evplanner.tracking.snn import SparseSpikingTracker

    rng = np.random.default_rng(3)
    ref, fast = SpikingTracker(64, 48), SparseSpikingTracker(64, 48)
    spiking = 0
    for k in range(300):
        n = int(rng.integers(0, 400))
        ev = np.zeros(n, dtype=EVENT_DTYPE)
        cx, cy = rng.integers(-2, 66), rng.integers(-2, 50)  # bursts centred anywhere, the border and outside included
        ev["x"], ev["y"] = np.clip(cx + rng.integers(-4, 5, n), -3, 66), np.clip(cy + rng.integers(-4, 5, n), -3, 50)
        if k == 150:
            ref.reset(), fast.reset()
        a, b = ref.step(ev), fast.step(ev)
        assert a == b, (k, a, b)
        spiking += a[1] > 0
    assert spiking > 30 and ref.rejected_events == fast.rejected_events > 0


def _moving_camera_events(frames: int = 40, seed: int = 4) -> np.ndarray:
    """Events of a textured scene panning 3 px a frame at 120 Hz (ego-motion: events everywhere)."""
    from evplanner.events import EventCameraParams, EventEmulator

    rng = np.random.default_rng(seed)
    tex = np.kron(rng.random((60, 110)), np.ones((4, 4)))  # 4-px checks, wider than the frame
    emu = EventEmulator(320, 240, EventCameraParams(), np.random.default_rng(seed + 1))
    evs = [emu.step(tex[:240, 3 * i : 3 * i + 320], 1000 + 8333 * i) for i in range(frames)]
    return np.concatenate(evs)


def test_the_sparse_path_matches_under_ego_motion():
    """A moving camera fills the frame with events and spikes: every step's spikes and box equal
    the snntorch path's."""
    from evplanner.tracking.snn import SparseSpikingTracker

    ev = _moving_camera_events()
    ref, fast = SpikingTracker(320, 240), SparseSpikingTracker(320, 240)
    bin_us = ref.params.bin_us
    edges = np.arange(int(ev["t"].min()) - 1, int(ev["t"].max()) + bin_us, bin_us)
    spikes = boxes = 0
    for b0, b1 in zip(edges[:-1], edges[1:]):
        chunk = ev[(ev["t"] > b0) & (ev["t"] <= b1)]
        a, b = ref.step(chunk), fast.step(chunk)
        assert a == b, (b0, a, b)
        assert [r.size for r in ref.recent] == [r.size for r in fast.recent]
        spikes, boxes = spikes + a[1], boxes + (a[0] is not None)
    assert ev.size / len(edges) > 10_000 and spikes > 10_000 and boxes > 20  # a heavy load that spiked


def test_histogram_quantiles_are_np_quantiles():
    from evplanner.tracking.snn import _hist_quantile

    rng = np.random.default_rng(5)
    for n in list(range(1, 30)) + [99, 100, 101, 1000, 12345]:
        v = rng.integers(0, int(rng.integers(1, 320)), n).astype(np.int16)
        hist = np.bincount(v, minlength=320)
        for q in (0.0, 0.01, 0.25, 0.5, 0.99, 1.0, 1 - 0.01, 0.005, 1 - 0.005, float(rng.random())):
            assert _hist_quantile(hist, n, q) == float(np.quantile(v, q)), (n, q)
