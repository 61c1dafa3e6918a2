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
