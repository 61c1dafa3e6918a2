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


def ring_centre_px(
    box, k: Intrinsics, distance_m: float, outer_radius_m: float, border_px: float = 4.0, narrow_fraction: float = 0.9, near_fraction: float = 0.35
) -> tuple[float, float]:
    """The ring centre's pixel, also when the ring is cut by the image border.

    The ring's plane faces the camera, so it images as a circle of radius R = r f / z pixels. The
    paper's centre (Eq. center) is the box's middle, which, once the ring is cut by the border,
    moves at half the ring's image speed and lags behind it: a velocity fitted to it is wrong by
    up to half. On a cut axis the centre is taken from the visible edge instead (that edge minus
    R). On the other axis the visible part is symmetric about the centre (a chord of the circle,
    or all of it), so the box's middle stays right there. An axis counts as cut when its box
    comes within `border_px` of a border, or when it is narrower than `narrow_fraction` of the
    diameter with its nearer edge within `near_fraction` R of a border (the spiking tracker's
    trimmed box stops short of the border as the visible arc thins); when both axes qualify only
    the one nearer its border is taken, unless both touch it (a ring in a corner)."""
    axes = []
    for lo, hi, size, f in ((box.u_min, box.u_max, k.width_px, k.fx), (box.v_min, box.v_max, k.height_px, k.fy)):
        r_px = outer_radius_m * f / distance_m
        near = min(lo, size - 1 - hi)
        touching = near <= border_px
        candidate = touching or (hi - lo < narrow_fraction * 2 * r_px and near <= near_fraction * r_px)
        axes.append((lo, hi, size, r_px, near, touching, candidate))
    (u, v) = axes
    if u[6] and v[6] and not (u[5] and v[5]):
        keep_u = u[4] <= v[4]
        axes = [u[:6] + (keep_u,), v[:6] + (not keep_u,)]
    out = []
    for lo, hi, size, r_px, _, _, cut in axes:
        if not cut or (lo <= border_px and hi >= size - 1 - border_px):
            out.append(lo + (hi - lo) // 2)  # in view on this axis, or wider than the image
        elif lo < size - 1 - hi:
            out.append(hi - r_px)
        else:
            out.append(lo + r_px)
    return out[0], out[1]


def fit_ring_centre(points_m: np.ndarray, major_radius_m: float, iterations: int = 8) -> tuple[np.ndarray, float] | None:
    """Centre (y, z) and RMS residual of a circle of known radius through points on the ring,
    in the plane perpendicular to the gate's axis (world X). Works on the visible arc of a ring
    cut by the image border, where a median of the points would be pulled toward the visible part.

    Algebraic (Kasa) fit for the start, then Gauss-Newton on sum (|p - c| - R)^2."""
    yz = np.asarray(points_m, dtype=float)[:, 1:3]
    if yz.shape[0] < 10:
        return None
    a = np.column_stack([2 * yz, np.ones(len(yz))])
    sol, *_ = np.linalg.lstsq(a, np.sum(yz**2, axis=1), rcond=None)
    c = sol[:2]
    for _ in range(iterations):
        d = yz - c
        r = np.linalg.norm(d, axis=1)
        ok = r > 1e-9
        res = r[ok] - major_radius_m
        jac = -d[ok] / r[ok, None]
        step, *_ = np.linalg.lstsq(jac, -res, rcond=None)
        c = c + step
        if np.linalg.norm(step) < 1e-6:
            break
    rms = float(np.sqrt(np.mean((np.linalg.norm(yz - c, axis=1) - major_radius_m) ** 2)))
    return c, rms


def fuse_depth(box, depth_m: np.ndarray, k: Intrinsics, cam_pos_m, cam_quat_xyzw, outer_radius_m: float):
    """The EV box fused with a depth frame: (centre pixel, world position), or None without a
    usable depth reading in the box. The one place the EV tracker and its evaluation do this."""
    z = ring_distance_m(depth_m, box)
    if z is None:
        return None
    centre = ring_centre_px(box, k, z, outer_radius_m)
    return centre, backproject_world(*centre, z, k, cam_pos_m, cam_quat_xyzw)
