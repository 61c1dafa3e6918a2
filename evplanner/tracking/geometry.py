"""From a box in the image to the gate's 3-D position: depth from the depth frame, pinhole back-projection.

The ring is hollow, so the box centre sees the background; its distance is read from the valid
depth pixels inside the box instead: the nearest cluster (within `band_m` of the 5th percentile)
is the ring's tube, and its median, plus the tube radius, is the distance of the ring's plane.
The centre pixel is then back-projected at that distance with the camera intrinsics and moved
into the world with the camera pose. This replaces the public code's fixed `y = cx * 4/640 - 2`.
"""

from __future__ import annotations

import numba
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


def ring_plane_x(ring_points_m: np.ndarray, cam_pos_m, tube_radius_m: float) -> float:
    """World X of the ring's plane (its tube's centreline) from the depth tracker's points of the
    ring (`DepthTracker.ring_points`): their median, moved back by the tube's radius, as the
    depth tracker places the ring (the visible face is the tube's near side)."""
    x = median(np.ascontiguousarray(np.asarray(ring_points_m, dtype=float)[:, 0]))
    return x - np.sign(float(cam_pos_m[0]) - x) * tube_radius_m


def on_plane_x(u_px, v_px, plane_x_m: float, k: Intrinsics, cam_pos_m, cam_quat_xyzw) -> np.ndarray:
    """World points (n, 3) where the pixels' rays meet the plane x = `plane_x_m`; rays that do
    not meet it ahead of the camera are left out."""
    rays = np.stack([(np.asarray(u_px, dtype=float) - k.cx) / k.fx, (np.asarray(v_px, dtype=float) - k.cy) / k.fy, np.ones(np.size(u_px))])
    d = quat_to_matrix(cam_quat_xyzw) @ rays
    cam = np.asarray(cam_pos_m, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (plane_x_m - cam[0]) / d[0]
    ok = np.isfinite(s) & (s > 0)
    return (cam[:, None] + s[ok] * d[:, ok]).T


def fit_ring_on_plane(u_px, v_px, plane_x_m: float, k: Intrinsics, cam_pos_m, cam_quat_xyzw, major_radius_m: float, max_rms_m: float,
                      min_arc_deg: float, max_points: int = 400) -> np.ndarray | None:
    """The ring's centre (world) from image points on its tube's edges (the EV tracker's kept
    events): each is carried along its ray to the ring's plane, and a circle of the ring's radius
    is fitted to them there (`fit_ring_centre`), which holds for the arc of a cut ring. None when
    the fit is worse than `max_rms_m` (the edges are r +- the tube's radius: 0.05 m is a clean
    ring), or when the points cover less of the circle than `min_arc_deg` (a short arc fits
    centres metres apart equally well: errors of 1.5-2 m were seen). At most `max_points`,
    evenly spaced in the input's order, are used."""
    u, v = np.asarray(u_px, dtype=float), np.asarray(v_px, dtype=float)
    if u.size > max_points:
        pick = np.linspace(0, u.size - 1, max_points).astype(np.int64)
        u, v = u[pick], v[pick]
    pts = on_plane_x(u, v, plane_x_m, k, cam_pos_m, cam_quat_xyzw)
    fit = fit_ring_centre(pts, major_radius_m) if len(pts) else None
    if fit is None or not fit[1] <= max_rms_m or arc_deg(pts[:, 1:3], fit[0]) < min_arc_deg:
        return None
    return np.array([plane_x_m, *fit[0]])


def arc_deg(points_yz: np.ndarray, centre_yz) -> float:
    """How much of the circle about `centre_yz` the points cover: 360 less the widest gap
    between their angles, in degrees."""
    d = np.asarray(points_yz, dtype=float) - np.asarray(centre_yz, dtype=float)
    a = np.sort(np.arctan2(d[:, 1], d[:, 0]))
    if a.size < 2:
        return 0.0
    gaps = np.diff(np.concatenate([a, a[:1] + 2 * np.pi]))
    return float(np.degrees(2 * np.pi - gaps.max()))


def ring_fit_rms_lower_bound(points_m: np.ndarray, major_radius_m: float, margin_m: float) -> float:
    """A lower bound on the RMS residual that a circle of radius R through `points_m` (across the
    gate's axis, as in `fit_ring_centre`) has for *any* centre: when it exceeds the acceptance
    threshold the fit cannot be accepted, whatever its iterations return, so the caller may skip
    it (a wall in view gives tens of thousands of points and nine least-squares solves; the bound
    is a few passes over them).

    With m the points' mean, P the largest |p - m| and Q = P + R + margin_m:
    a centre c with |c - m| > Q is at least Q - P from every point, so each residual is at least
    Q - P - R = margin_m; a centre within Q has |p - c| <= P + Q for every point, so
    (|p - c| - R)^2 = (|p - c|^2 - R^2)^2 / (|p - c| + R)^2 >= (|p - c|^2 - R^2)^2 / (P + Q + R)^2,
    and sum (|p - c|^2 - R^2)^2 is at least the least-squares residual S of |p - m|^2 on an
    affine function of p (|p - c|^2 - R^2 is one). So every centre has
    mean residual^2 >= min(margin_m^2, S / (N (P + Q + R)^2))."""
    pts = np.ascontiguousarray(points_m, dtype=np.float64)
    if pts.shape[0] < 3:
        return 0.0
    big_p, var_w, explained, scale = _bound_moments(pts)
    # Rounding: the moments are float64 sums of metre-scale values; shave 1e-6 of the largest
    # term off the residual and round P up, far beyond their error, so the bound stays a bound.
    s_per_point = var_w - explained - 1e-6 * scale - 1e-12
    big_p *= 1 + 1e-9
    if not s_per_point > 0:
        return 0.0
    q = big_p + major_radius_m + margin_m
    return float(np.sqrt(min(margin_m**2, s_per_point / (big_p + q + major_radius_m) ** 2)))


@numba.njit(cache=True)
def _bound_moments(pts):  # pragma: no cover - compiled
    """For `ring_fit_rms_lower_bound`, over the points' (y, z) less their mean, with w = |d|^2:
    max |d|, Var w, the part of it explained by an affine function of d, and E[w^2]."""
    n = pts.shape[0]
    my = mz = 0.0
    for i in range(n):
        my += pts[i, 1]
        mz += pts[i, 2]
    my /= n
    mz /= n
    mw = wmax = 0.0
    for i in range(n):
        w = (pts[i, 1] - my) ** 2 + (pts[i, 2] - mz) ** 2
        mw += w
        wmax = max(wmax, w)
    mw /= n
    cyy = czz = cyz = by = bz = vw = ew2 = 0.0
    for i in range(n):
        dy, dz = pts[i, 1] - my, pts[i, 2] - mz
        w = dy * dy + dz * dz
        wc = w - mw
        cyy += dy * dy
        czz += dz * dz
        cyz += dy * dz
        by += dy * wc
        bz += dz * wc
        vw += wc * wc
        ew2 += w * w
    cyy, czz, cyz, by, bz, vw, ew2 = cyy / n, czz / n, cyz / n, by / n, bz / n, vw / n, ew2 / n
    det = cyy * czz - cyz * cyz
    if not det > 1e-12 * max(cyy * czz, 1e-300):
        return np.sqrt(wmax), 0.0, 0.0, ew2  # degenerate (points on a line): no bound
    explained = (czz * by * by - 2.0 * cyz * by * bz + cyy * bz * bz) / det
    return np.sqrt(wmax), vw, explained, ew2


def quantile_linear(values: np.ndarray, qs) -> list[float]:
    """np.quantile(values, qs) (method "linear", numpy's `_lerp` included) of a 1-D array of
    finite numbers, to the last bit, from two order statistics per q found by bucketing
    (`order_statistics`) instead of numpy's partition over every value."""
    n = values.size
    lo, hi, gamma = [], [], []
    for q in qs:
        virtual = (n - 1) * q
        prev = n - 1 if virtual >= n - 1 else int(np.floor(virtual))
        lo.append(prev)
        hi.append(min(prev + 1, n - 1))
        gamma.append(virtual - prev)
    ks = np.array(lo + hi, dtype=np.int64)
    if values.dtype.kind in "iu" and n and 0 <= values.min() and values.max() < 1 << 16:
        # small non-negative integers (pixel coordinates): ranks off cumulative counts
        stats = np.searchsorted(np.cumsum(np.bincount(values)), ks, side="right").astype(np.float64)
    else:
        stats = order_statistics(np.ascontiguousarray(values, dtype=np.float64), ks)
    out = []
    for i, t in enumerate(gamma):
        a, b = stats[i], stats[len(gamma) + i]
        d = b - a
        out.append(float(b - d * (1 - t)) if t >= 0.5 else float(a + d * t))
    return out


def median(values: np.ndarray) -> float:
    """np.median of a 1-D array of finite numbers, to the last bit (the mean of the middle two)."""
    n = values.size
    a, b = order_statistics(np.ascontiguousarray(values, dtype=np.float64), np.array([(n - 1) // 2, n // 2], dtype=np.int64))
    return float(a) if n % 2 else float((a + b) / 2.0)


@numba.njit(cache=True)
def order_statistics(x, ks):  # pragma: no cover - compiled
    """The ks-th smallest (0-based) of the finite values x: values go into 1024 buckets by a
    monotone map of the value (so a lower bucket holds only smaller values), and only the buckets
    holding a wanted rank are sorted."""
    n = x.size
    out = np.empty(ks.size)
    lo, hi = x.min(), x.max()
    if lo == hi:
        out[:] = lo
        return out
    nb = 1024
    scale = nb / (hi - lo)
    bins = np.empty(n, np.int64)
    counts = np.zeros(nb, np.int64)
    for i in range(n):
        b = min(int((x[i] - lo) * scale), nb - 1)
        bins[i] = b
        counts[b] += 1
    start = np.zeros(nb + 1, np.int64)
    for b in range(nb):
        start[b + 1] = start[b] + counts[b]
    last_bin, cand = -1, np.empty(0)
    for j in range(ks.size):
        k = ks[j]
        b = np.searchsorted(start, k, side="right") - 1
        if b != last_bin:
            cand = np.empty(counts[b])
            m = 0
            for i in range(n):
                if bins[i] == b:
                    cand[m] = x[i]
                    m += 1
            cand.sort()
            last_bin = b
        out[j] = cand[k - start[b]]
    return out
