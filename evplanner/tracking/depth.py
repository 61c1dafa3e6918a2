"""The depth-camera gate tracker: range gating, ground removal, and the ring's points in 3-D.

Every valid pixel (0 means no reading) is back-projected with the intrinsics and the camera pose.
Points on or near the ground (world z below `ground_clearance_m`), beyond `max_range_m`, or more
than `axial_band_m` behind the nearest points along the gate's axis (walls seen past the ring)
are gated out; what remains is the ring. The box is the trimmed extent of the
remaining pixels; the 3-D position is the centre of a circle of the ring's known radius fitted
to the remaining points across the gate's axis (`fit_ring_centre`), which also holds when the
ring is cut by the image border; the median of the points (right only for a ring fully in view)
is the fallback when the fit is poor. No learning and nothing slowed down: its latency is its compute time plus
the sensor's frame timing.
"""

from __future__ import annotations

import msgspec
import numpy as np

from evplanner.geometry import quat_to_matrix
from evplanner.tracking.geometry import fit_ring_centre
from evplanner.tracking.params import DepthTrackerParams
from evplanner.world.gate import GateParams
from evplanner.world.camera import Box, Intrinsics


class DepthDetection(msgspec.Struct, frozen=True):
    box: Box
    centre_px: tuple[int, int]
    position_m: tuple[float, float, float]
    pixels: int


class DepthTracker:
    def __init__(self, k: Intrinsics, params: DepthTrackerParams = DepthTrackerParams(), gate: GateParams = GateParams()):
        self.k = k
        self.params = params
        self.gate = gate
        u, v = np.meshgrid(np.arange(k.width_px, dtype=np.float64), np.arange(k.height_px, dtype=np.float64))
        self._rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], axis=-1)  # z = 1

    def detect(self, depth_m: np.ndarray, cam_pos_m, cam_quat_xyzw) -> DepthDetection | None:
        if depth_m.shape != (self.k.height_px, self.k.width_px):
            raise ValueError(f"depth frame of shape {depth_m.shape}, camera is {self.k.height_px}x{self.k.width_px}")
        p = self.params
        z = depth_m.astype(np.float64)
        valid = np.isfinite(z) & (z > 0) & (z <= p.max_range_m)
        vv, uu = np.nonzero(valid)
        if vv.size < p.min_pixels:
            return None
        pts_cam = self._rays[vv, uu] * z[vv, uu, None]
        pts = pts_cam @ quat_to_matrix(cam_quat_xyzw).T + np.asarray(cam_pos_m)
        keep = pts[:, 2] > p.ground_clearance_m
        if keep.sum() < p.min_pixels:
            return None
        # The ring is the nearest thing along the gate's axis (world X): drop what lies behind it (walls).
        ahead_m = np.abs(np.asarray(cam_pos_m)[0] - pts[:, 0])
        nearest = np.percentile(ahead_m[keep], 1)
        keep &= ahead_m <= nearest + p.axial_band_m
        if keep.sum() < p.min_pixels:
            return None
        uu, vv, pts = uu[keep], vv[keep], pts[keep]
        q = p.trim_fraction
        u0, u1 = np.quantile(uu, [q, 1 - q])
        v0, v1 = np.quantile(vv, [q, 1 - q])
        box = Box(float(u0), float(v0), float(u1), float(v1))
        centre = np.median(pts, axis=0)
        fit = fit_ring_centre(pts, self.gate.major_radius_m)
        if fit is not None and fit[1] <= p.max_fit_rms_m:
            away = np.sign(np.asarray(cam_pos_m)[0] - centre[0])  # the tube's centreline lies behind its visible face
            centre = np.array([centre[0] - away * self.gate.tube_radius_m, *fit[0]])
        return DepthDetection(box, box.centre_px, tuple(float(x) for x in centre), int(keep.sum()))
