"""The drone's own-motion estimate (a gyro and odometry: truth plus seeded noise and a per-flight
bias) and the event warp that compensates it: events of static points seen by a camera that turns
and moves land where those points are at the reference time."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from evplanner.errors import ConfigError
from evplanner.events.compensate import camera_motion, rotation_exp, warp_events
from evplanner.seeds import rng as seeded
from evplanner.sensors.odometry import Odometry, OdometryParams
from evplanner.world.camera import CameraParams, intrinsics

K = intrinsics(CameraParams()).matrix()
vectors = lambda bound: arrays(float, 3, elements=st.floats(-bound, bound))  # noqa: E731


def test_odometry_is_the_truth_plus_its_bias_and_noise_and_a_seed_gives_the_same_readings():
    p = OdometryParams()
    omega, vel = np.array([0.1, -0.2, 0.3]), np.array([3.0, -1.0, 0.2])
    odo = Odometry(p, seeded(7, "odometry_noise"))
    readings = [odo.read(omega, vel) for _ in range(20000)]
    gyro = np.array([r[0] for r in readings]) - omega
    v = np.array([r[1] for r in readings]) - vel
    assert gyro.mean(axis=0) == pytest.approx(odo.gyro_bias_rad_s, abs=4 * p.gyro_noise_rad_s / np.sqrt(20000))
    assert gyro.std(axis=0) == pytest.approx([p.gyro_noise_rad_s] * 3, rel=0.03)
    assert v.mean(axis=0) == pytest.approx(odo.velocity_bias_m_s, abs=4 * p.velocity_noise_m_s / np.sqrt(20000))
    assert v.std(axis=0) == pytest.approx([p.velocity_noise_m_s] * 3, rel=0.03)
    again = Odometry(p, seeded(7, "odometry_noise"))
    assert np.array_equal(again.read(omega, vel)[0], readings[0][0])
    biases = np.array([Odometry(p, seeded(s, "odometry_noise")).gyro_bias_rad_s for s in range(2000)])
    assert biases.std() == pytest.approx(p.gyro_bias_rad_s, rel=0.05)  # one draw per flight, across flights
    exact = Odometry(OdometryParams(0.0, 0.0, 0.0, 0.0), seeded(1, "odometry_noise")).read(omega, vel)
    assert np.array_equal(exact[0], omega) and np.array_equal(exact[1], vel)


@pytest.mark.parametrize("field", ["gyro_noise_rad_s", "gyro_bias_rad_s", "velocity_noise_m_s", "velocity_bias_m_s"])
def test_odometry_figures_out_of_bounds_are_refused(field):
    for bad in (-1e-3, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match=f"odometry {field} must be a finite number >= 0"):
            OdometryParams(**{field: bad})


@given(vectors(4.0))
@settings(max_examples=100, deadline=None)
def test_the_rotation_exponential_is_a_rotation_about_its_vector(w):
    r = rotation_exp(w)[0]
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-12) and np.linalg.det(r) == pytest.approx(1.0)
    assert np.allclose(r @ w, w, atol=1e-9)  # its axis stays put
    assert np.allclose(rotation_exp(w)[0] @ rotation_exp(-w)[0], np.eye(3), atol=1e-12)


@given(vectors(3.0), vectors(5.0), st.integers(0, 2**31 - 1))
@settings(max_examples=100, deadline=None)
def test_warped_events_of_static_points_land_where_the_points_are_at_the_reference_time(omega, velocity, seed):
    """The camera at the reference time (identity pose) turns at `omega` (its frame) and moves at
    `velocity` (that frame): at dt before it, its pose was exp(-[w] dt) and position -v dt."""
    rng = np.random.default_rng(seed)
    n = 50
    points = np.stack([rng.uniform(-2, 2, n), rng.uniform(-1.5, 1.5, n), rng.uniform(2.0, 10.0, n)])  # at t_ref, camera frame
    t_ref = 1.0
    t = t_ref - rng.uniform(0.0, 0.01, n)
    dt = t_ref - t
    seen = np.einsum("nij,jn->in", rotation_exp(np.outer(dt, omega)), points + np.outer(velocity, dt))  # in the camera at t
    pix = K @ (seen / seen[2])
    x, y = warp_events(pix[0], pix[1], t, t_ref, K, omega, velocity, seen[2])
    want = K @ (points / points[2])
    assert np.allclose(x, want[0], atol=1e-6) and np.allclose(y, want[1], atol=1e-6)
    # Without a depth reading only the rotation is undone: exact for a camera that only turns.
    turned = np.einsum("nij,jn->in", rotation_exp(np.outer(dt, omega)), points)
    turned_pix = K @ (turned / turned[2])
    xr, yr = warp_events(turned_pix[0], turned_pix[1], t, t_ref, K, omega, np.zeros(3), np.full(n, np.nan))
    assert np.allclose(xr, want[0], atol=1e-6) and np.allclose(yr, want[1], atol=1e-6)


def test_an_event_at_the_reference_time_does_not_move():
    x, y = warp_events([10.0, 200.0], [5.0, 100.0], [1.0, 1.0], 1.0, K, [1.0, -2.0, 0.5], [3.0, 0.0, 1.0], [4.0, 7.0])
    assert np.allclose(x, [10.0, 200.0]) and np.allclose(y, [5.0, 100.0])


@given(st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1), vectors(5.0), vectors(5.0))
@settings(max_examples=100, deadline=None)
def test_the_camera_moves_as_its_mount_on_the_turning_body_does(q, omega_body, velocity):
    """`camera_motion` against a finite difference of the camera's pose on a body that turns at
    `omega_body` and moves at `velocity`: the lever arm is in it."""
    from evplanner.geometry import matrix_to_quat, quat_to_matrix
    from evplanner.world.camera import BODY_FROM_CAMERA

    mount = np.array(CameraParams().mount_offset_m)
    r_wb = quat_to_matrix(np.asarray(q) / np.linalg.norm(q))
    r_wc = r_wb @ BODY_FROM_CAMERA
    w_cam, v_cam = camera_motion(omega_body, velocity, matrix_to_quat(r_wc), mount)
    h = 1e-6
    r_wb2 = r_wb @ rotation_exp(np.asarray(omega_body) * h)[0]
    eye1, eye2 = r_wb @ mount, velocity * h + r_wb2 @ mount
    assert np.allclose(v_cam, r_wc.T @ (eye2 - eye1) / h, atol=1e-4)
    assert np.allclose(rotation_exp(w_cam * h)[0], r_wc.T @ (r_wb2 @ BODY_FROM_CAMERA), atol=1e-9)


def _scene_depth(ring_z_m: float, ring_px: tuple[int, int, int]) -> np.ndarray:
    """A wall 12 m ahead with a disc (centre u, v and radius in px) at `ring_z_m`: float32 z-depth."""
    h, w = CameraParams().height_px, CameraParams().width_px
    depth = np.full((h, w), 12.0, np.float32)
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    cu, cv, r = ring_px
    depth[(u - cu) ** 2 + (v - cv) ** 2 <= r * r] = ring_z_m
    return depth


def _gate(**params):
    from evplanner.events.compensate import ForegroundGate
    from evplanner.tracking.depth import DepthTracker
    from evplanner.tracking.params import EgoMotionParams

    return ForegroundGate(DepthTracker(intrinsics(CameraParams())), EgoMotionParams(**params))


LEVEL = (0.5, -0.5, 0.5, -0.5)
"""A camera looking along world +X, level (x right = world -Y, y down = world -Z)."""


def test_the_foreground_is_the_near_object_carried_to_the_events_pose_and_widened_by_the_rings_possible_motion():
    gate = _gate(max_gate_speed_m_s=4.0, margin_px=2, max_widening_px=24)
    assert gate.mask((0, 0, 2.0), LEVEL, 1.0) is None  # no depth frame yet: nothing is known to be static
    gate.see(_scene_depth(4.0, (160, 120, 20)), (0, 0, 2.0), LEVEL, captured_s=1.0, available_s=1.03)
    assert gate.mask((0, 0, 2.0), LEVEL, 1.02) is None  # captured, not yet available
    now = gate.mask((0, 0, 2.0), LEVEL, 1.03, ring_moved_y_m=0.0, known_until_s=1.03)
    ys, xs = np.nonzero(now)
    assert now[120, 160] and not now[120, 160 + 20 + 4] and not now[10, 10]  # the disc, 2 px wider; the wall is static
    assert xs.max() - xs.min() == pytest.approx(2 * (20 + 2), abs=1)
    # Carried to a camera 1 m closer and 0.5 m to the right (world -Y): the disc grows and moves left.
    closer = gate.mask((1.0, -0.5, 2.0), LEVEL, 1.03, ring_moved_y_m=0.0, known_until_s=1.03)
    ys, xs = np.nonzero(closer)
    f = intrinsics(CameraParams()).fx
    assert xs.mean() == pytest.approx(159.5 - 0.5 * f / 3.0, abs=1.5)
    assert xs.max() - xs.min() == pytest.approx(2 * (20 * 4 / 3 + 2), abs=2)
    # The ring followed 0.3 m along +Y since the capture (it moves left in this view).
    moved = gate.mask((0, 0, 2.0), LEVEL, 1.03, ring_moved_y_m=0.3, known_until_s=1.03)
    assert np.nonzero(moved)[1].mean() == pytest.approx(159.5 - 0.3 * f / 4.0, abs=1.5)
    # Nothing known since the capture: widened by 4 m/s over 30 ms at 4 m (5.7 px, rounded up), at most 24 px.
    unknown = gate.mask((0, 0, 2.0), LEVEL, 1.03)
    assert np.nonzero(unknown)[1].max() - np.nonzero(unknown)[1].min() == pytest.approx(2 * (20 + 2 + 6), abs=1)
    late = gate.mask((0, 0, 2.0), LEVEL, 2.0)
    assert np.nonzero(late)[1].max() - np.nonzero(late)[1].min() == pytest.approx(2 * (20 + 24), abs=1)


def test_a_depth_frame_with_nothing_near_says_the_whole_view_is_static():
    gate = _gate()
    gate.see(_scene_depth(12.0, (160, 120, 0)), (0, 0, 2.0), LEVEL, captured_s=0.0, available_s=0.0)
    mask = gate.mask((0, 0, 2.0), LEVEL, 0.01)
    assert mask is not None and not mask.any()


def test_the_box_is_taken_over_the_window_warped_to_its_end():
    """Events of one vertical edge seen by a camera pitching at 5 rad/s over 36 ms: unwarped they
    span 34 px, warped to the window's end they are one column."""
    from evplanner.events.compensate import trimmed_box, warped_coords
    from evplanner.events.emulator import EVENT_DTYPE

    omega = np.array([5.0, 0.0, 0.0])  # about the camera's x: the image moves vertically
    t = np.linspace(0.964, 1.0, 400)
    dt = 1.0 - t
    pts = np.stack([np.full(400, 0.5), np.linspace(-0.2, 0.2, 400), np.full(400, 4.0)])
    seen = np.einsum("nij,jn->in", rotation_exp(np.outer(dt, omega)), pts)
    pix = K @ (seen / seen[2])
    ev = np.zeros(400, EVENT_DTYPE)
    ev["x"], ev["y"], ev["t"] = np.rint(pix[0]), np.rint(pix[1]), np.rint(t * 1e6)
    assert np.ptp(ev["y"]) > 50
    box = trimmed_box(*warped_coords([ev[:200], ev[200:]], 1.0, K, omega, np.zeros(3), None), 0.0, (240, 320))
    want = K @ (pts / pts[2])
    assert box.u_max - box.u_min < 1.5 and box.v_min == pytest.approx(want[1].min(), abs=1.0) and box.v_max == pytest.approx(want[1].max(), abs=1.0)


def _ring_edge_pixels(cam_pos, r_wc, centre, radius_m, k, n=720):
    """Pixels of the ring's circle (world YZ plane at the centre's X) seen from a camera."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    pts = np.stack([np.full(n, centre[0]), centre[1] + radius_m * np.cos(a), centre[2] + radius_m * np.sin(a)], axis=1)
    pc = (pts - cam_pos) @ r_wc
    uv = k.project(pc)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < k.width_px) & (uv[:, 1] >= 0) & (uv[:, 1] < k.height_px) & (pc[:, 2] > 0)
    return uv[inside, 0], uv[inside, 1], a[inside]


@given(st.floats(0.0, 35.0), st.floats(1.8, 6.0), st.floats(-0.8, 0.8))
@example(0.0, 4.0, 0.0)  # level, all of the ring in view
@example(35.0, 1.8, 0.0)  # pitched 35 degrees at 1.8 m: a short arc at the top of the image, no fit
@settings(max_examples=60, deadline=None)
def test_a_cut_ring_seen_by_a_pitched_camera_is_placed_by_the_circle_on_its_plane(pitch_deg, distance_m, offset_m):
    """The drone flies along -X pitched forward; the ring's top leaves the view. Its edge points,
    carried to its plane, place its centre within a millimetre when enough of the circle shows,
    and not at all on a short arc."""
    from evplanner.tracking.geometry import arc_deg, fit_ring_on_plane, on_plane_x
    from evplanner.world.camera import BODY_FROM_CAMERA

    k = intrinsics(CameraParams())
    th = np.radians(pitch_deg)  # nose down, flying along -X (yaw pi)
    yaw = np.array([[-1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0]])
    pitch = np.array([[np.cos(th), 0, np.sin(th)], [0, 1, 0], [-np.sin(th), 0, np.cos(th)]])
    r_wc = yaw @ pitch @ BODY_FROM_CAMERA
    cam = np.array([distance_m, offset_m, 1.5])
    centre = np.array([0.0, 0.0, 1.5])
    u, v, _ = _ring_edge_pixels(cam, r_wc, centre, 0.9, k)
    from evplanner.geometry import matrix_to_quat

    q = matrix_to_quat(r_wc)
    on = on_plane_x(u, v, 0.0, k, cam, q)
    assert np.allclose(on[:, 0], 0.0, atol=1e-9)
    shown = arc_deg(on[:, 1:3], centre[1:])
    got = fit_ring_on_plane(u, v, 0.0, k, cam, q, 0.9, 0.01, 60.0)
    if shown >= 60.0:
        assert got is not None and np.allclose(got, centre, atol=1e-3)
    else:
        assert got is None


def test_the_arc_is_the_circle_less_its_widest_gap():
    from evplanner.tracking.geometry import arc_deg

    a = np.radians(np.arange(0, 91, 1.0))
    assert arc_deg(np.stack([np.cos(a), np.sin(a)], 1), (0, 0)) == pytest.approx(90.0)
    b = np.radians(np.concatenate([np.arange(-30, 31), np.arange(150, 211)]))  # two opposite 60-degree arcs
    assert arc_deg(np.stack([np.cos(b), np.sin(b)], 1), (0, 0)) == pytest.approx(240.0)
    assert arc_deg(np.zeros((1, 2)), (1, 1)) == 0.0


def test_in_flight_the_depth_tracker_takes_no_wall_for_the_ring_and_no_corner_of_it():
    """Whole-flight perception's depth tracker: with the ring out of view the nearest thing above
    the ground is the wall, and its median is no ring; a 30-degree corner of the ring fits
    anywhere. The hover's tracker (the paper's) keeps both."""
    import msgspec

    from evplanner.tracking.depth import DepthTracker
    from evplanner.tracking.params import DepthTrackerParams, PerceptionParams, PerceptionSpan

    k = intrinsics(CameraParams())
    wall = np.full((k.height_px, k.width_px), 6.0, np.float32)  # a wall 6 m ahead fills the view
    hover, flight = DepthTracker(k), DepthTracker(k, PerceptionSpan.WHOLE_FLIGHT.params(PerceptionParams()).depth_tracker)
    assert flight.params.median_only_in_view and flight.params.min_arc_deg == 60.0
    assert hover.detect(wall, (0, 0, 2.0), LEVEL) is not None and flight.detect(wall, (0, 0, 2.0), LEVEL) is None
    # A ring 3 m ahead whose centre is 2.75 m above the camera's line of sight: only its bottom
    # 44 degrees show, cut by the image's top (1.87 m up at 3 m).
    u, v = np.meshgrid(np.arange(k.width_px), np.arange(k.height_px))
    rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u, dtype=float)], -1)
    depth = np.zeros((k.height_px, k.width_px), np.float32)  # no reading elsewhere
    z = 3.0
    y_up = -(rays[..., 1] * z)  # camera y is down: height above the camera
    x_side = -(rays[..., 0] * z)
    r = np.hypot(x_side, y_up - 2.75)
    depth[(r > 0.9) & (r < 1.0)] = z
    arcs = DepthTrackerParams(min_arc_deg=60.0, median_only_in_view=True)
    assert DepthTracker(k, msgspec.structs.replace(arcs, min_arc_deg=0.0)).detect(depth, (0, 0, 2.0), LEVEL) is not None
    assert DepthTracker(k, arcs).detect(depth, (0, 0, 2.0), LEVEL) is None
