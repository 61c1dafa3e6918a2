"""From a box in the image to the gate's 3-D position: depth from the depth frame, pinhole back-projection.

The ring is hollow, so the box centre sees the background; its distance is read from the valid
depth pixels inside the box instead: the nearest cluster (within `band_m` of the 5th percentile)
is the ring's tube, and its median, plus the tube radius, is the distance of the ring's plane.
The centre pixel is then back-projected at that distance with the camera intrinsics and moved
into the world with the camera pose. This replaces the public code's fixed `y = cx * 4/640 - 2`.
"""

from __future__ import annotations

import numpy as np

from evplanner.geometry import quat_to_matrix
from evplanner.world.camera import Intrinsics


def ring_distance_m(depth_m: np.ndarray, box, tube_radius_m: float = 0.05, band_m: float = 0.3, min_pixels: int = 10) -> float | None:
    """Optical-axis distance of the ring's plane from the depth pixels inside `box` (None if too few)."""
    h, w = depth_m.shape
    u0, u1 = max(0, int(np.floor(box.u_min))), min(w - 1, int(np.ceil(box.u_max)))
    v0, v1 = max(0, int(np.floor(box.v_min))), min(h - 1, int(np.ceil(box.v_max)))
    patch = depth_m[v0 : v1 + 1, u0 : u1 + 1]
    z = patch[np.isfinite(patch) & (patch > 0)]
    if z.size < min_pixels:
        return None
    near = z[z <= np.percentile(z, 5) + band_m]
    if near.size < min_pixels:
        return None
    return float(np.median(near)) + tube_radius_m


def backproject_world(u_px: float, v_px: float, distance_m: float, k: Intrinsics, cam_pos_m, cam_quat_xyzw) -> np.ndarray:
    """World point at z-depth `distance_m` along pixel (u, v) of a camera at the given pose."""
    p_cam = k.backproject(u_px, v_px, distance_m)
    return np.asarray(cam_pos_m) + quat_to_matrix(cam_quat_xyzw) @ p_cam
