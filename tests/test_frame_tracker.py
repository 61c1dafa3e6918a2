"""The frame camera and its OpenCV tracker on rendered frames: the box against the ground truth,
the 3-D estimate from the ring's known size, and what it refuses."""

import math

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
