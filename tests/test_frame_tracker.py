"""The frame camera and its OpenCV tracker on rendered frames: the box against the ground truth,
the 3-D estimate from the ring's known size, and what it refuses."""

import math
from pathlib import Path

import msgspec

import numpy as np
import pytest

from evplanner.errors import ConfigError
from evplanner.geometry import matrix_to_quat
from evplanner.tracking.frame import FrameCamera, FrameCameraParams, FrameTracker, FrameTrackerParams
from evplanner.world import CameraParams, GateMotion, GateParams, World

GATE = GateParams()


def _iou(a, b) -> float:
    iw = max(0.0, min(a.u_max, b.u_max) - max(a.u_min, b.u_min))
    ih = max(0.0, min(a.v_max, b.v_max) - max(a.v_min, b.v_min))
    union = (a.u_max - a.u_min) * (a.v_max - a.v_min) + (b.u_max - b.u_min) * (b.v_max - b.v_min) - iw * ih
    return iw * ih / union


def _seen(depth_m: float, drone_y_m: float, gate_y_m: float, seed: int = 0):
    with World(GateMotion(GATE, gate_y_m, 1), [GATE.plane_x_m + depth_m, drone_y_m, 1.5], math.pi, np.random.default_rng(0),
               camera=CameraParams()) as w:
        img = w.render()
        s = w.state()
        eye, r_wc = w.camera.pose(s.pos, s.rot)
        image = FrameCamera(FrameCameraParams(), np.random.default_rng(seed)).capture(img.intensity)
        det = FrameTracker(w.camera.K, gate=GATE).detect(image, eye, matrix_to_quat(r_wc))
        return det, w.gate_box(), w.gate_centre()


@pytest.mark.parametrize("depth_m", [2.0, 3.0, 4.0, 5.0, 6.0])
@pytest.mark.parametrize("drone_y_m, gate_y_m", [(0.0, 0.5), (0.5, -1.0), (-0.5, 1.5)])
def test_the_ring_is_found_where_it_is_from_one_noisy_frame(depth_m, drone_y_m, gate_y_m):
    det, truth_box, centre = _seen(depth_m, drone_y_m, gate_y_m)
    assert det is not None
    # Measured: IoU 0.83-0.98 (0.83 with the ring cut by the border at 2 m), lateral error <= 8 cm,
    # range error <= 3.2 % in full view and 6 % cut by the border (the range comes from the ring's
    # apparent size alone, fitted to the visible arc).
    assert _iou(det.box, truth_box) > (0.9 if truth_box.fully_in_view else 0.8)
    err = np.asarray(det.position_m) - centre
    assert np.hypot(err[1], err[2]) < 0.1
    assert abs(err[0]) < (0.04 if truth_box.fully_in_view else 0.07) * depth_m


def test_read_noise_is_seeded_and_changes_the_image_not_the_finding():
    a, _, _ = _seen(4.0, 0.0, 0.5, seed=1)
    b, _, _ = _seen(4.0, 0.0, 0.5, seed=1)
    c, _, _ = _seen(4.0, 0.0, 0.5, seed=2)
    assert a == b and a != c
    assert np.linalg.norm(np.subtract(a.position_m, c.position_m)) < 0.05


def test_nothing_dark_in_view_is_no_detection_and_a_wrong_frame_is_an_error():
    k = World(GateMotion(GATE, 0.0, 1), [2.0, 0.0, 1.5], math.pi, np.random.default_rng(0), camera=CameraParams())
    try:
        tracker = FrameTracker(k.camera.K)
        h, w = k.camera.K.height_px, k.camera.K.width_px
    finally:
        k.close()
    assert tracker.detect(np.full((h, w), 200, np.uint8), (0.0, 0.0, 1.5), (0.0, 0.0, 1.0, 0.0)) is None
    with pytest.raises(ValueError, match="frame of shape"):
        tracker.detect(np.zeros((h, w + 1), np.uint8), (0.0, 0.0, 1.5), (0.0, 0.0, 1.0, 0.0))
    with pytest.raises(ConfigError, match="odd"):
        FrameTracker(k.camera.K, FrameTrackerParams(blur_px=4))
    with pytest.raises(ConfigError, match="one frame interval"):
        FrameCameraParams(exposure_s=0.03, readout_s=0.01)
    assert FrameCameraParams().latency_s == pytest.approx(0.015)
    with pytest.raises(ConfigError, match="ellipse fit needs 5"):
        FrameTrackerParams(min_contour_points=4)
    from evplanner.tracking.params import PerceptionParams

    with pytest.raises(ConfigError, match="frame camera rate 50 Hz must divide the camera rate 120 Hz"):
        PerceptionParams(frame=FrameCameraParams(rate_hz=50))


def _flight_frames(seed: int = 5, n: int = 24):
    from evplanner.config import FlightConfig
    from helpers import hover_camera_frames

    cfg = FlightConfig(tracker="frame", seed=seed)
    return cfg, hover_camera_frames(cfg, n)


def test_the_frame_camera_captures_at_its_rate_and_delivers_after_exposure_and_readout():
    from evplanner.dataflow.perception import ImageSensorCore
    from evplanner.messages import IntensityFrame
    from evplanner.trackers import SENSOR

    cfg, frames = _flight_frames()
    params = cfg.perception.frame
    out = [m for f in frames for _, m in ImageSensorCore(cfg, SENSOR["frame"]).handle(f)]
    assert cfg.frame_rate_hz == 120 and params.rate_hz == 30 and len(out) == len(frames) // 4
    capture_s = [m.header.source_stamp_s for m in out]
    assert np.diff(capture_s) == pytest.approx([1 / 30] * (len(out) - 1), abs=1e-9)
    clean = {f.header.stamp_s: f.intensity.numpy() for f in frames}
    for m in out:
        assert isinstance(m, IntensityFrame)
        assert m.header.stamp_s - m.header.source_stamp_s == pytest.approx(0.015, abs=1e-12) == m.stages.sensor_s
        img = m.image_u8.numpy()
        assert img.dtype == np.uint8 and img.shape == (cfg.camera.height_px, cfg.camera.width_px)
        noise = img.astype(float) - clean[m.header.source_stamp_s]
        assert 1.5 < noise.std() < 2.6  # 2 DN of read noise (0.008 x 255), rounded to whole DN
    again = [m for f in frames for _, m in ImageSensorCore(cfg, SENSOR["frame"]).handle(f)]
    other_cfg = msgspec.structs.replace(cfg, seed=6)
    other = [m for f in frames for _, m in ImageSensorCore(other_cfg, SENSOR["frame"]).handle(f)]
    assert all(np.array_equal(a.image_u8.numpy(), b.image_u8.numpy()) for a, b in zip(out, again))
    assert not np.array_equal(out[0].image_u8.numpy(), other[0].image_u8.numpy())


def test_the_frame_tracker_core_finds_the_ring_in_each_image_and_refuses_what_is_not_one():
    from evplanner.dataflow.perception import ImageSensorCore, ImageTrackerCore
    from evplanner.errors import BadMessage
    from evplanner.messages import Array
    from evplanner.trackers import SENSOR, TRACKER

    cfg, frames = _flight_frames()
    images = [m for f in frames for _, m in ImageSensorCore(cfg, SENSOR["frame"]).handle(f)]
    tracker = ImageTrackerCore(cfg, "lockstep", TRACKER["frame"])
    dets = [d for m in images for _, d in tracker.handle(m)]
    truth = {f.header.stamp_s: f.gate_box for f in frames}
    assert len(dets) == len(images)
    latency = cfg.perception.latency
    for d in dets:
        assert d.tracker == "frame" and d.latency_mode == "model"  # the shipped calibration has no frame rows
        assert d.header.stamp_s - d.header.source_stamp_s == pytest.approx(0.015 + latency.tracker_s("frame_tracker_ms"), abs=1e-12)
        assert _iou(d.box, truth[d.header.source_stamp_s]) > 0.85 and 0.5 < d.confidence < 1
    with pytest.raises(BadMessage, match="uint8 intensity"):
        tracker.handle(msgspec.structs.replace(images[0], image_u8=Array.of(images[0].image_u8.numpy().astype(np.float32))))
    with pytest.raises(BadMessage, match=r"shape \(10, 20\)"):
        tracker.handle(msgspec.structs.replace(images[0], image_u8=Array.of(np.zeros((10, 20), np.uint8))))
    sensor = ImageSensorCore(cfg, SENSOR["frame"])
    nan = np.full((cfg.camera.height_px, cfg.camera.width_px), np.nan, np.float32)
    with pytest.raises(BadMessage, match="non-finite"):
        sensor.handle(msgspec.structs.replace(frames[0], intensity=Array.of(nan)))


def test_fly_with_the_frame_camera_goes_through_the_ring_and_reports_what_the_others_do():
    import json
    import subprocess
    import sys

    reports = {}
    for tracker in ("frame", "depth"):
        p = subprocess.run([sys.executable, "-m", "evplanner", "fly", "--tracker", tracker, "--json"], capture_output=True, text=True, timeout=120)
        assert p.returncode == 0, p.stderr
        reports[tracker] = json.loads(p.stdout)
    frame = reports["frame"]
    assert set(frame) == set(reports["depth"])
    assert frame["tracker"] == "frame" and frame["success"] and frame["crossed_inside"] and frame["detections_used"] >= 5
    assert frame["latency_mode"] == "model" and frame["latency_calibration"] is None
    assert frame["detection_latency_ms"]["p50"] == pytest.approx(16.34, abs=0.01)  # exposure 5 + readout 10 + tracker 0.10 + 2 hops of 0.62


@pytest.mark.slow
def test_compare_on_a_new_recording_gives_a_row_for_each_of_the_three_cameras(tmp_path):
    """Every tracker runs on every perceiving flight, so one recorded flight compares all three."""
    from evplanner.config import Clock, FlightConfig
    from evplanner.experiments.compare import compare
    from evplanner.runtime.pipeline import Pipeline
    from evplanner.scenario import Scenario

    path = tmp_path / "three.mcap"
    with Pipeline(run_id="threecam", perception=True, record_path=str(path)) as p:
        outcome = p.fly(FlightConfig(scenario=Scenario(depth_m=4.0, gate_y_m=0.5), tracker="frame", seed=2), Clock.LOCKSTEP, timeout_s=120.0)
        assert outcome.result is not None and outcome.result.success
    rep = compare([path], tmp_path / "cmp")
    rows = {r["tracker"]: r for r in rep["rows"]}
    assert list(rows) == ["ev", "depth", "frame"]
    assert Path(rep["table"]).read_text().startswith("# EV vs Depth vs Frame")
    frame = rows["frame"]
    assert {r["flown"] for r in rows.values()} == {"frame"}
    assert frame["hover_time_s"] == outcome.result.hover_time_s and rows["ev"]["hover_time_s"] is None
    assert frame["detections"] >= 5 and 0.85 < frame["mean_iou"] <= 1.0
    assert frame["age_ms"]["p50"] == pytest.approx(16.34, abs=0.01)  # exposure + readout + the model's tracker and hops
    assert rows["ev"]["rate_hz"] > 2 * frame["rate_hz"] and frame["rate_hz"] == pytest.approx(30.0)


@pytest.mark.parametrize("depth_m, drone_y_m, gate_y_m", [
    (2.0, -1.0, 1.5), (2.0, -1.0, 1.25), (2.0, 1.0, -1.25), (3.0, -2.0, 1.25), (4.0, -2.0, 1.75), (2.0, -1.0, 1.0), (3.0, -1.0, 1.75)])
def test_a_ring_cut_by_the_border_is_placed_within_0_2_m_or_not_at_all(depth_m, drone_y_m, gate_y_m):
    """A cut ring's outer contour runs along the tube's inner edge too, and an ellipse through
    both edges is metres off (12 m at 2 m with the drone 1 m to the side); too little of the
    edge in view gives no detection, not a wrong one."""
    det, truth_box, centre = _seen(depth_m, drone_y_m, gate_y_m)
    assert truth_box is not None and not truth_box.fully_in_view
    if det is not None:
        assert np.linalg.norm(np.asarray(det.position_m) - centre) < 0.2


def test_some_cut_rings_are_still_found():
    det, truth_box, centre = _seen(2.0, -1.0, 1.0)
    assert det is not None and not truth_box.fully_in_view
    assert np.linalg.norm(np.asarray(det.position_m) - centre) < 0.06
