"""A conventional frame camera and its gate tracker (OpenCV): the comparison event-camera papers
make, event vs frame vs depth. The `frame` rows of `evplanner.trackers` run them in the dataflow
(`frame_camera_model`, `frame_tracker_model`: what the image cores of `dataflow.perception` call).

The camera: the rendered intensity at `rate_hz`, with the sensor's read noise, available
`exposure_s + readout_s` after the capture starts (a global-shutter machine-vision camera: it
integrates, then reads out, before the host has a pixel). The render is instantaneous, so motion
blur within the exposure is not modelled: at 4 m/s and 4 m, 5 ms moves the ring 0.9 px.

The tracker: the ring is painted black, darker than every texel of the backdrop (world/bodies.py),
so a smoothed threshold isolates it; its outer contour (OpenCV `findContours`) is the image of a
circle of the ring's known outer radius, and an ellipse fitted to it (`fitEllipse`, on the points
not on the image border, so a ring cut by the border is still fitted) gives the centre's ray and,
from its semi-major axis, the range: z = f R / r. The same 3-D estimate as the depth tracker's,
from one intensity image and the ring's size alone.
"""

from __future__ import annotations

import cv2
import msgspec
import numpy as np

from evplanner.errors import BadMessage
from evplanner.tracking.geometry import backproject_world
from evplanner.tracking.params import FrameCameraParams, FrameTrackerParams
from evplanner.world.camera import Box, Intrinsics, intrinsics
from evplanner.world.gate import GateParams


class FrameDetection(msgspec.Struct, frozen=True):
    box: Box
    centre_px: tuple[float, float]
    position_m: tuple[float, float, float]
    radius_px: float
    fit_points: int


def _arc_deg(pts: np.ndarray, cu: float, cv: float) -> float:
    """How much of the way round the fitted centre the edge points go (360 less the largest gap)."""
    a = np.sort(np.arctan2(pts[:, 1] - cv, pts[:, 0] - cu))
    gaps = np.diff(np.concatenate([a, [a[0] + 2 * np.pi]]))
    return float(np.degrees(2 * np.pi - gaps.max()))


class FrameCamera:
    """The sensor: an 8-bit image with read noise from a rendered intensity (I in 0..1 or uint8)."""

    def __init__(self, params: FrameCameraParams, rng: np.random.Generator):
        self.params = params
        self.rng = rng

    def capture(self, intensity: np.ndarray) -> np.ndarray:
        i = intensity.astype(np.float32) / 255.0 if intensity.dtype == np.uint8 else intensity.astype(np.float32)
        noisy = i + self.params.noise_sigma * self.rng.standard_normal(i.shape, dtype=np.float32)
        return np.clip(np.rint(noisy * 255.0), 0, 255).astype(np.uint8)


class FrameTracker:
    def __init__(self, k: Intrinsics, params: FrameTrackerParams = FrameTrackerParams(), gate: GateParams = GateParams()):
        self.k, self.params, self.gate = k, params, gate
        self._close = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))

    def detect(self, image_u8: np.ndarray, cam_pos_m, cam_quat_xyzw) -> FrameDetection | None:
        k, p = self.k, self.params
        if image_u8.shape != (k.height_px, k.width_px) or image_u8.dtype != np.uint8:
            raise ValueError(f"frame of shape {image_u8.shape} ({image_u8.dtype}), camera is {k.height_px}x{k.width_px} uint8")
        smooth = cv2.GaussianBlur(image_u8, (p.blur_px, p.blur_px), 0)
        _, mask = cv2.threshold(smooth, p.ring_max_intensity * 255.0, 255, cv2.THRESH_BINARY_INV)
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, self._close)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        if not contours:
            return None
        outer = max(contours, key=lambda c: cv2.arcLength(c, True))
        # The convex hull keeps the ring's outer edge and drops the tube's inner edge, which a ring
        # cut by the border brings into its outer contour (an ellipse through both is far off).
        hull = cv2.convexHull(outer).reshape(-1, 2)
        inside = (hull[:, 0] > 0) & (hull[:, 0] < k.width_px - 1) & (hull[:, 1] > 0) & (hull[:, 1] < k.height_px - 1)
        pts = hull[inside].astype(np.float32)
        if len(pts) < p.min_contour_points:
            return None
        (cu, cv), axes, _ = cv2.fitEllipse(pts)
        if _arc_deg(pts, cu, cv) < p.min_arc_deg:
            return None
        # Contour points are the centres of the ring's boundary pixels: its edge is half a pixel out.
        radius_px = max(axes) / 2.0 + 0.5
        if not (np.isfinite(radius_px) and radius_px >= p.min_radius_px and np.isfinite(cu) and np.isfinite(cv)):
            return None
        z_m = self.gate.outer_diameter_m / 2 * k.fx / radius_px
        pos = backproject_world(float(cu), float(cv), z_m, k, cam_pos_m, cam_quat_xyzw)
        u0, v0 = hull.min(axis=0)
        u1, v1 = hull.max(axis=0)
        return FrameDetection(Box(float(u0), float(v0), float(u1), float(v1)), (float(cu), float(cv)), tuple(float(x) for x in pos),
                              float(radius_px), int(len(pts)))


class _FrameCameraModel:
    """The frame camera for the image-sensor core: the sim's intensity with read noise, at the
    host `exposure + readout` after the exposure starts."""

    source, image_field = "intensity", "image_u8"

    def __init__(self, config, rng: np.random.Generator):
        self.camera = FrameCamera(config.perception.frame, rng)
        self.rate_hz = config.perception.frame.rate_hz

    def measure(self, intensity: np.ndarray) -> np.ndarray:
        if intensity.dtype.kind == "f" and not np.isfinite(intensity).all():
            raise BadMessage("intensity image with non-finite values")
        return self.camera.capture(intensity)

    def available_at_s(self, capture_s: float) -> float:
        return capture_s + self.camera.params.latency_s


def frame_camera_model(config, rng: np.random.Generator) -> _FrameCameraModel:
    return _FrameCameraModel(config, rng)


class _FrameTrackerModel:
    """The frame tracker for the image-tracker core; confidence grows with the fitted edge points."""

    image_field, what, dtype, dtype_about = "image_u8", "intensity", np.dtype(np.uint8), "uint8 intensity"

    def __init__(self, config):
        p = config.perception.frame_tracker
        self.tracker = FrameTracker(intrinsics(config.camera), p, config.scenario.gate)
        self.min_points = p.min_contour_points

    def to_image(self, image_u8: np.ndarray) -> np.ndarray:
        return image_u8

    def detect(self, image_u8: np.ndarray, cam_pos_m, cam_quat_xyzw) -> FrameDetection | None:
        return self.tracker.detect(image_u8, cam_pos_m, cam_quat_xyzw)

    def confidence(self, det: FrameDetection) -> float:
        return det.fit_points / (det.fit_points + self.min_points)


def frame_tracker_model(config) -> _FrameTrackerModel:
    return _FrameTrackerModel(config)
