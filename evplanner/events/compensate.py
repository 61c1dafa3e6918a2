"""Ego-motion compensation of events, in the manner of FAST-Dynamic-Vision (He et al. 2021) and
Falanga et al. (2020): each event is moved to where its static-scene point appears at a reference
time, using the camera's own rotation (from the gyro: independent of depth) and translation (from
the odometry's velocity, scaled by the static scene's depth from the latest depth frame). Events
of the static scene then pile up on its edges, still; the ring's own motion is what is left.

The camera is taken to turn at a constant body rate and move at a constant world velocity over
a batch (10 ms): a point P seen at time t is at exp(-[w] dt) P - v dt at t + dt, in the camera
frame at t + dt, where w is the camera-frame rate and v the velocity in that frame.
"""

from __future__ import annotations

import math

import numpy as np


def rotation_exp(w_rad: np.ndarray) -> np.ndarray:
    """exp([w]x) for rotation vectors `w_rad` (n, 3): (n, 3, 3), by Rodrigues' formula."""
    w = np.atleast_2d(np.asarray(w_rad, dtype=float))
    theta = np.linalg.norm(w, axis=1)
    k = np.divide(w, theta[:, None], out=np.zeros_like(w), where=theta[:, None] > 1e-12)
    kx = np.zeros((w.shape[0], 3, 3))
    kx[:, 0, 1], kx[:, 0, 2], kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    kx[:, 1, 0], kx[:, 2, 0], kx[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s, c = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None]
    return np.eye(3)[None] + s * kx + (1 - c) * (kx @ kx)


def warp_events(x_px, y_px, t_s, t_ref_s: float, K: np.ndarray, omega_cam_rad_s, velocity_cam_m_s, depth_m) -> tuple[np.ndarray, np.ndarray]:
    """Where each event (x, y at time t, static-scene depth `depth_m` there) would be at `t_ref_s`:
    float pixel coordinates. `omega_cam_rad_s` is the camera-frame angular rate, and
    `velocity_cam_m_s` the camera's velocity in its frame at `t_ref_s`. A depth that is not
    finite and positive (no depth reading) moves the event by the rotation alone."""
    x, y, t = (np.asarray(a, dtype=float) for a in (x_px, y_px, t_s))
    z = np.asarray(depth_m, dtype=float) * np.ones_like(x)
    bearing = np.linalg.solve(K, np.stack([x, y, np.ones_like(x)]))  # (3, n), z = 1
    dt = t_ref_s - t
    rotated = np.einsum("nij,jn->in", rotation_exp(-np.outer(dt, omega_cam_rad_s)), bearing)
    known = np.isfinite(z) & (z > 0)
    points = rotated * np.where(known, z, 1.0)
    points = points - np.where(known, 1.0, 0.0) * np.outer(np.asarray(velocity_cam_m_s, dtype=float), dt)
    pix = K @ (points / points[2])
    return pix[0], pix[1]


def camera_motion(gyro_body_rad_s, velocity_world_m_s, cam_quat_xyzw, mount_offset_m) -> tuple[np.ndarray, np.ndarray]:
    """The camera's angular rate and velocity in its own frame, from the drone's odometry (body
    rates, centre-of-mass velocity), its attitude (the camera's world orientation) and where the
    camera sits on the body: the lever arm turns a pitch rate of 5 rad/s into 1 m/s at 0.2 m."""
    from evplanner.geometry import quat_to_matrix
    from evplanner.world.camera import BODY_FROM_CAMERA

    r_wc = quat_to_matrix(cam_quat_xyzw)
    r_wb = r_wc @ BODY_FROM_CAMERA.T
    w_world = r_wb @ np.asarray(gyro_body_rad_s, dtype=float)
    v_world = np.asarray(velocity_world_m_s, dtype=float) + np.cross(w_world, r_wb @ np.asarray(mount_offset_m, dtype=float))
    return r_wc.T @ w_world, r_wc.T @ v_world


class ForegroundGate:
    """What is not the static scene, at the events' pose: the pixels of the newest depth frame
    available that the depth tracker's gates keep (within its range, above the ground, and not
    behind the nearest thing along the gate's axis: the ring, as nothing else stands there),
    carried to the events' camera pose by re-projecting their 3-D points, and widened by how far
    the ring may have moved since (`EgoMotionParams`). Events elsewhere are the static scene's,
    seen moving only because the drone does; a frame in which the gates leave nothing says the
    whole view is static (no ring in view: the tracker finds no gate)."""

    def __init__(self, depth_tracker, params, keep: int = 8):
        self.tracker = depth_tracker
        self.params = params
        self.k = depth_tracker.k
        self.keep = keep
        self.frames: list[tuple[float, float, np.ndarray]] = []
        """(available at, captured at, the ring's world points), oldest first."""

    def see(self, depth_m: np.ndarray, cam_pos_m, cam_quat_xyzw, captured_s: float, available_s: float) -> None:
        found = self.tracker.ring_points(depth_m, cam_pos_m, cam_quat_xyzw)
        pts = np.zeros((0, 3)) if found is None else found[0]
        self.frames = [*self.frames[-(self.keep - 1):], (available_s, captured_s, pts)]

    def newest(self, t_s: float) -> tuple[float, np.ndarray] | None:
        """(capture time, the ring's world points) of the newest frame available at `t_s`."""
        usable = [f for f in self.frames if f[0] <= t_s + 1e-9]
        return usable[-1][1:] if usable else None

    def mask(self, cam_pos_m, cam_quat_xyzw, t_s: float, ring_moved_y_m: float = 0.0, known_until_s: float | None = None) -> np.ndarray | None:
        """HxW bool, True off the static scene; None before any depth frame is available at `t_s`
        (nothing is known to be static yet). The ring's points are moved along the gate's line
        (world Y) by `ring_moved_y_m`, how far the tracker has followed it since the capture up to
        `known_until_s`; the widening covers what it may have moved after that (from the capture
        when nothing is known)."""
        from evplanner.geometry import quat_to_matrix

        newest = self.newest(t_s)
        if newest is None:
            return None
        captured_s, pts = newest
        k, p = self.k, self.params
        out = np.zeros((k.height_px, k.width_px), np.uint8)
        pc = (pts + np.array([0.0, ring_moved_y_m, 0.0]) - np.asarray(cam_pos_m, dtype=float)) @ quat_to_matrix(cam_quat_xyzw)
        pc = pc[pc[:, 2] > 0.05]
        if not pc.size:
            return out.astype(bool)
        u = np.rint(k.fx * pc[:, 0] / pc[:, 2] + k.cx).astype(np.int64)
        v = np.rint(k.fy * pc[:, 1] / pc[:, 2] + k.cy).astype(np.int64)
        inside = (u >= 0) & (u < k.width_px) & (v >= 0) & (v < k.height_px)
        out[v[inside], u[inside]] = 1
        z = float(np.median(pc[:, 2]))
        unknown_s = max(t_s - (captured_s if known_until_s is None else max(known_until_s, captured_s)), 0.0)
        r = int(min(p.margin_px + math.ceil(k.fx * p.max_gate_speed_m_s * unknown_s / z), p.max_widening_px))
        if r > 0:
            import cv2

            out = cv2.dilate(out, np.ones((2 * r + 1, 2 * r + 1), np.uint8))
        return out.astype(bool)


def warped_coords(windows: list[np.ndarray], t_ref_s: float, K: np.ndarray, omega_cam_rad_s, velocity_cam_m_s,
                  depth_m: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """The window's events (the spiking tracker's kept events of its last steps), each warped to
    `t_ref_s` (`warp_events`; depth from `depth_m` at its pixel, rotation alone without it):
    float pixel coordinates. Under a turn of 5 rad/s the 36 ms window would otherwise smear the
    ring over 30 px."""
    ev = np.concatenate(windows) if windows else np.zeros(0, dtype=[("x", "<i2"), ("y", "<i2"), ("t", "<i8")])
    if ev.size == 0:
        return np.zeros(0), np.zeros(0)
    z = depth_m[ev["y"], ev["x"]] if depth_m is not None else np.full(ev.size, np.nan)
    return warp_events(ev["x"], ev["y"], ev["t"] * 1e-6, t_ref_s, K, omega_cam_rad_s, velocity_cam_m_s, z)


def trimmed_box(x_px: np.ndarray, y_px: np.ndarray, trim_fraction: float, shape: tuple[int, int]):
    """The spiking tracker's box of float coordinates: their extent less `trim_fraction` each
    side, inside the image; None when empty or flat."""
    from evplanner.world.camera import Box

    if x_px.size == 0:
        return None
    q = trim_fraction
    h, w = shape
    u0, u1 = np.clip(np.quantile(x_px, [q, 1 - q]), 0, w - 1)
    v0, v1 = np.clip(np.quantile(y_px, [q, 1 - q]), 0, h - 1)
    if u1 <= u0 or v1 <= v0:
        return None
    return Box(float(u0), float(v0), float(u1), float(v1))
