"""The depth tracker's fast path against a plain NumPy implementation (kept here verbatim as
the reference): the same box, centre and pixel count to the last bit, on rendered flight-like
frames (the ring at 4-6 m, close and pitched with the ground filling the view, past the ring
with the wall in view) and on synthetic frames."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from evplanner.geometry import matrix_to_quat, quat_to_matrix
from evplanner.sensors.depth import DepthSensor, DepthSensorParams
from evplanner.tracking.depth import DepthDetection, DepthTracker
from evplanner.tracking.geometry import fit_ring_centre, median, quantile_linear, ring_fit_rms_lower_bound
from evplanner.world.camera import Box, CameraParams, intrinsics


def reference_detect(tr: DepthTracker, depth_m, cam_pos_m, cam_quat_xyzw):
    """DepthTracker.detect as plain NumPy, kept verbatim: the reference the compiled path must equal."""
    p = tr.params
    z = depth_m.astype(np.float64)
    valid = np.isfinite(z) & (z > 0) & (z <= p.max_range_m)
    vv, uu = np.nonzero(valid)
    if vv.size < p.min_pixels:
        return None
    pts_cam = tr._rays[vv, uu] * z[vv, uu, None]
    pts = pts_cam @ quat_to_matrix(cam_quat_xyzw).T + np.asarray(cam_pos_m)
    keep = pts[:, 2] > p.ground_clearance_m
    if keep.sum() < p.min_pixels:
        return None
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
    fit = fit_ring_centre(pts, tr.gate.major_radius_m)
    if fit is not None and fit[1] <= p.max_fit_rms_m:
        away = np.sign(np.asarray(cam_pos_m)[0] - centre[0])
        centre = np.array([centre[0] - away * tr.gate.tube_radius_m, *fit[0]])
    return DepthDetection(box, box.centre_px, tuple(float(x) for x in centre), int(keep.sum()))


def _rot(yaw, pitch=0.0):
    cz, sz, cy, sy = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    return np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]]) @ np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])


@pytest.fixture(scope="module")
def flight_frames():
    """(kind, true depth, camera position, camera quaternion) rendered from the world."""
    import pybullet as pb

    from evplanner.world.gate import GateMotion, GateParams
    from evplanner.world.scene import World

    gate = GateParams()
    world = World(GateMotion(gate, -0.5, 1), [gate.plane_x_m + 5.0, 0.0, 1.5], math.pi, np.random.default_rng(0), camera=CameraParams())
    pb.resetBasePositionAndOrientation(world.body, [100, 100, 100], [0, 0, 0, 1], physicsClientId=world.client)
    out = []
    try:
        poses = [("ring", [gate.plane_x_m + d, y, 1.5], _rot(math.pi + yaw)) for d, y, yaw in [(4.0, 0.0, 0.0), (5.0, 0.4, 0.1), (6.0, -0.3, -0.1)]]
        poses += [("pitched", [gate.plane_x_m + d, y, 1.2], _rot(math.pi + yaw, pitch)) for d, y, yaw, pitch in [(2.5, 0.0, 0.0, 0.35), (2.0, 0.3, 0.2, 0.45), (1.5, -0.2, -0.1, 0.3)]]
        poses += [("wall", [gate.plane_x_m - d, y, 1.5], _rot(math.pi + yaw)) for d, y, yaw in [(0.5, 0.0, 0.0), (2.0, 0.4, 0.2), (3.5, -0.3, -0.1)]]
        for kind, pos, r in poses:
            img = world.camera.render(0.0, np.array(pos), r)
            eye, r_wc = world.camera.pose(np.array(pos), r)
            out.append((kind, img.depth_m, eye, matrix_to_quat(r_wc)))
    finally:
        world.close()
    return out


def test_the_fast_detect_is_the_reference_on_flight_like_frames(flight_frames):
    tr = DepthTracker(intrinsics(CameraParams()))
    sensor = DepthSensor(DepthSensorParams(), (240, 320), np.random.default_rng(4))
    hopeless = {}
    for kind, depth, eye, quat in flight_frames:
        for _ in range(3):  # a few noise draws each
            frame = sensor.measure(depth)
            a, b = reference_detect(tr, frame, eye, quat), tr.detect(frame, eye, quat)
            assert a is not None and b is not None, kind
            assert repr(a) == repr(b), (kind, a, b)  # repr: every float to the last bit
            pts = _ring_points_of(tr, frame, eye, quat)
            hopeless.setdefault(kind, []).append(ring_fit_rms_lower_bound(pts, tr.gate.major_radius_m, 0.225) > 0.15)
    assert not any(hopeless["ring"]) and all(hopeless["wall"])  # the skip is exercised, and only where it must be


def _ring_points_of(tr, frame, eye, quat):
    z = frame.astype(np.float64)
    vv, uu = np.nonzero(np.isfinite(z) & (z > 0) & (z <= tr.params.max_range_m))
    pts = tr._rays[vv, uu] * z[vv, uu, None] @ quat_to_matrix(quat).T + np.asarray(eye)
    keep = pts[:, 2] > tr.params.ground_clearance_m
    ahead = np.abs(eye[0] - pts[:, 0])
    return pts[keep & (ahead <= np.percentile(ahead[keep], 1) + tr.params.axial_band_m)]


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31), st.sampled_from(["planes", "sparse", "ring"]))
def test_the_fast_detect_is_the_reference_on_synthetic_frames(seed, kind):
    rng = np.random.default_rng(seed)
    tr = DepthTracker(intrinsics(CameraParams()))
    if kind == "planes":  # a few fronto-parallel slabs, some pixels invalid, NaN or inf
        frame = np.full((240, 320), rng.uniform(1, 12), np.float32)
        for _ in range(int(rng.integers(1, 5))):
            v0, u0 = rng.integers(0, 240), rng.integers(0, 320)
            frame[v0 : v0 + rng.integers(5, 120), u0 : u0 + rng.integers(5, 160)] = rng.uniform(0.5, 10)
        frame[rng.random((240, 320)) < rng.uniform(0, 0.3)] = 0.0
        frame[rng.random((240, 320)) < 0.01] = np.nan
        frame[rng.random((240, 320)) < 0.01] = np.inf
    elif kind == "sparse":  # few valid pixels, near the minimum count
        frame = np.zeros((240, 320), np.float32)
        idx = rng.choice(240 * 320, int(rng.integers(0, 200)), replace=False)
        frame.flat[idx] = rng.uniform(0.3, 9.5, idx.size)
    else:  # a ring's worth of pixels at one distance on a far background
        frame = np.full((240, 320), 30.0, np.float32)
        v, u = np.mgrid[0:240, 0:320]
        cu, cv, r = rng.uniform(-40, 360), rng.uniform(-40, 280), rng.uniform(20, 100)
        frame[np.abs(np.hypot(u - cu, v - cv) - r) < 4] = rng.uniform(2, 8)
        frame += rng.normal(0, 0.02, frame.shape).astype(np.float32)
    pos = np.array([rng.uniform(-1, 4), rng.uniform(-1, 1), rng.uniform(0.5, 2.5)])
    quat = matrix_to_quat(_rot(math.pi + rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.5)) @ np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]]))
    a, b = reference_detect(tr, frame, pos, quat), tr.detect(frame, pos, quat)
    assert repr(a) == repr(b)


def test_quantiles_and_medians_are_numpys_to_the_last_bit():
    rng = np.random.default_rng(2)
    for it in range(600):
        n = int(rng.integers(1, 2000))
        x = [rng.normal(0, 10, n), rng.integers(0, 320, n), np.round(rng.normal(0, 3, n), 1), rng.exponential(1, n) + 5, rng.integers(0, 3, n).astype(np.int16)][it % 5]
        qs = [0.0, 0.01, 0.005, 0.995, 1 - 0.01, 0.5, 1.0, float(rng.random())]
        assert quantile_linear(x, qs) == [float(v) for v in np.quantile(x, qs)], it
        assert quantile_linear(x, [np.float64(1) / 100]) == [float(np.percentile(x, 1))]
        assert median(x) == float(np.median(x))


def test_the_fit_bound_is_below_every_centres_rms():
    """The skipped fit could never have passed: the bound is below the RMS of the best centre on
    a grid and of the Gauss-Newton fit, on clouds, arcs and walls."""
    rng = np.random.default_rng(0)
    r_major = 0.7
    tight = 0.0
    for k in range(150):
        n = int(rng.integers(10, 300))
        if k % 3 == 0:
            pts = rng.normal(0, rng.uniform(0.01, 3), (n, 3))
        elif k % 3 == 1:
            th = rng.uniform(0, rng.uniform(0.3, 6.3), n)
            rr = r_major + rng.normal(0, rng.uniform(0, 0.5), n)
            pts = np.column_stack([np.zeros(n), rr * np.cos(th) + 1, rr * np.sin(th) + 2])
        else:
            pts = np.column_stack([np.zeros(n), rng.uniform(-4, 4, n), rng.uniform(0, 6, n)])
        bound = ring_fit_rms_lower_bound(pts, r_major, 0.225)
        m = pts[:, 1:].mean(0)
        s = np.abs(pts[:, 1:] - m).max() + 2
        g = np.linspace(-s, s, 121)
        c = np.stack([a.ravel() for a in np.meshgrid(g + m[0], g + m[1])], 1)
        rms = np.sqrt(np.mean((np.hypot(pts[None, :, 1] - c[:, :1], pts[None, :, 2] - c[:, 1:]) - r_major) ** 2, axis=1))
        best = min(rms.min(), fit_ring_centre(pts, r_major)[1])
        assert bound <= best, (k, bound, best)
        tight = max(tight, bound / best)
    assert tight > 0.3  # and not vacuous
