"""The depth-camera gate tracker: range gating, ground removal, and the ring's points in 3-D.

Every valid pixel (0 means no reading) is back-projected with the intrinsics and the camera pose.
Points on or near the ground (world z below `ground_clearance_m`), beyond `max_range_m`, or more
than `axial_band_m` behind the nearest points along the gate's axis (walls seen past the ring)
are gated out; what remains is the ring. The box is the trimmed extent of the
remaining pixels; the 3-D position is the centre of a circle of the ring's known radius fitted
to the remaining points across the gate's axis (`fit_ring_centre`), which also holds when the
ring is cut by the image border; the median of the points (right only for a ring fully in view)
is the fallback when the fit is poor (and the fit is not run at all when a lower bound on its
RMS shows it could not pass: a wall in view). The per-pixel work is compiled (numba) and the
quantiles come from order statistics, with numpy's values to the last bit. No learning and nothing slowed down: its latency is its compute time plus
the sensor's frame timing.
"""

from __future__ import annotations

import msgspec
import numba
import numpy as np

from evplanner.geometry import quat_to_matrix
from evplanner.tracking.geometry import arc_deg, fit_ring_centre, median, ring_plane_x, order_statistics, quantile_linear, ring_fit_rms_lower_bound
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
        _warm_kernels()

    def detect(self, depth_m: np.ndarray, cam_pos_m, cam_quat_xyzw) -> DepthDetection | None:
        if depth_m.shape != (self.k.height_px, self.k.width_px):
            raise ValueError(f"depth frame of shape {depth_m.shape}, camera is {self.k.height_px}x{self.k.width_px}")
        p = self.params
        cam = np.asarray(cam_pos_m)
        found = self.ring_points(depth_m, cam_pos_m, cam_quat_xyzw)
        if found is None:
            return None
        pts, uu, vv = found
        q = p.trim_fraction
        u0, u1 = quantile_linear(uu, [q, 1 - q])
        v0, v1 = quantile_linear(vv, [q, 1 - q])
        box = Box(float(u0), float(v0), float(u1), float(v1))
        # A wall in view leaves tens of thousands of points that no ring fits: when no centre
        # could pass the RMS test, the (then rejected) fit is not run.
        hopeless = ring_fit_rms_lower_bound(pts, self.gate.major_radius_m, 1.5 * p.max_fit_rms_m) > p.max_fit_rms_m
        fit = None if hopeless else fit_ring_centre(pts, self.gate.major_radius_m)
        x = median(pts[:, 0])  # np.median(pts, axis=0), a column at a time and only where used
        if fit is not None and fit[1] <= p.max_fit_rms_m and (p.min_arc_deg <= 0 or arc_deg(pts[:, 1:3], fit[0]) >= p.min_arc_deg):
            centre = np.array([ring_plane_x(pts, cam, self.gate.tube_radius_m), *fit[0]])  # the centreline, behind the visible face
        elif p.median_only_in_view and _touches_border(box, self.k):
            return None  # a cut ring's median is pulled to its visible part, and a wall's is no ring
        else:
            centre = np.array([x, median(pts[:, 1]), median(pts[:, 2])])
        return DepthDetection(box, box.centre_px, tuple(float(x) for x in centre), int(uu.size))


    def ring_points(self, depth_m: np.ndarray, cam_pos_m, cam_quat_xyzw) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The ring's world points and their pixels (u, v): what the range, ground and axial
        gates leave; None when fewer than `min_pixels` are left at any stage."""
        p = self.params
        cam = np.asarray(cam_pos_m)
        pts_cam, uu, vv = _backproject(depth_m, self._rays, p.max_range_m)
        if vv.size < p.min_pixels:
            return None
        pts = pts_cam @ quat_to_matrix(cam_quat_xyzw).T + cam
        # The ring is the nearest thing along the gate's axis (world X): drop what lies behind it (walls).
        above = _ahead_above_ground(pts, float(cam[0]), p.ground_clearance_m)
        if above.size < p.min_pixels:
            return None
        nearest = quantile_linear(above, [np.float64(1) / 100])[0]  # np.percentile(ahead_m[keep], 1)
        pts, uu, vv = _ring_points(pts, uu, vv, float(cam[0]), p.ground_clearance_m, nearest + p.axial_band_m)
        if uu.size < p.min_pixels:
            return None
        return pts, uu, vv


def _touches_border(box: Box, k: Intrinsics) -> bool:
    return box.u_min < 1 or box.v_min < 1 or box.u_max > k.width_px - 2 or box.v_max > k.height_px - 2


_warm = False


def _warm_kernels() -> None:
    """Compile (or load from numba's cache) the kernels once per process, in the constructor,
    not on the first frame (a cold compile is seconds, a cached load tens of ms)."""
    global _warm
    if not _warm:
        _backproject(np.ones((2, 2), np.float32), np.ones((2, 2, 3)), 9.0)
        pts, uu, vv = _backproject(np.ones((2, 2)), np.ones((2, 2, 3)), 9.0)  # the depth sensor's frames are float64
        _ahead_above_ground(pts, 0.0, 0.25)
        _ring_points(pts, uu, vv, 0.0, 0.25, 1.0)
        order_statistics(np.arange(3.0), np.zeros(1, np.int64))
        ring_fit_rms_lower_bound(np.random.default_rng(0).random((5, 3)), 0.7, 0.2)
        _warm = True


@numba.njit(cache=True)
def _backproject(depth_m, rays, max_range_m):  # pragma: no cover - compiled
    """Camera-frame points (ray times depth) and pixel coordinates of the valid pixels (finite,
    > 0, <= max_range_m), in row-major order: what the fancy-indexed numpy gave, in one pass."""
    h, w = depth_m.shape
    n = 0
    for v in range(h):
        for u in range(w):
            z = np.float64(depth_m[v, u])
            if np.isfinite(z) and z > 0 and z <= max_range_m:
                n += 1
    pts = np.empty((n, 3))
    uu = np.empty(n, np.int64)
    vv = np.empty(n, np.int64)
    i = 0
    for v in range(h):
        for u in range(w):
            z = np.float64(depth_m[v, u])
            if np.isfinite(z) and z > 0 and z <= max_range_m:
                for k in range(3):
                    pts[i, k] = rays[v, u, k] * z
                uu[i], vv[i] = u, v
                i += 1
    return pts, uu, vv


@numba.njit(cache=True)
def _ahead_above_ground(pts, cam_x, clearance_m):  # pragma: no cover - compiled
    """|cam_x - x| of the points above the ground clearance."""
    n = 0
    for i in range(pts.shape[0]):
        if pts[i, 2] > clearance_m:
            n += 1
    out = np.empty(n)
    j = 0
    for i in range(pts.shape[0]):
        if pts[i, 2] > clearance_m:
            out[j] = np.abs(cam_x - pts[i, 0])
            j += 1
    return out


@numba.njit(cache=True)
def _ring_points(pts, uu, vv, cam_x, clearance_m, max_ahead_m):  # pragma: no cover - compiled
    """The points (and pixels) above the ground clearance and within max_ahead_m along the axis."""
    n = 0
    for i in range(pts.shape[0]):
        if pts[i, 2] > clearance_m and np.abs(cam_x - pts[i, 0]) <= max_ahead_m:
            n += 1
    out, ou, ov = np.empty((n, 3)), np.empty(n, np.int64), np.empty(n, np.int64)
    j = 0
    for i in range(pts.shape[0]):
        if pts[i, 2] > clearance_m and np.abs(cam_x - pts[i, 0]) <= max_ahead_m:
            out[j, 0], out[j, 1], out[j, 2] = pts[i, 0], pts[i, 1], pts[i, 2]
            ou[j], ov[j] = uu[i], vv[i]
            j += 1
    return out, ou, ov
