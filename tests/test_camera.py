import math

import numpy as np
import pytest

from evplanner.world import CameraParams, GateMotion, GateParams, World
from evplanner.world.gate import signed_distance


def ray_traced_ring_depth(world: World, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """True z-depth of the ring surface along each pixel's ray (sphere tracing the exact torus); nan on a miss."""
    s = world.state()
    eye, r_wc = world.camera.pose(s.pos, s.rot)
    k = world.camera.K
    d_cam = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u, dtype=float)], axis=-1)
    d_world = d_cam @ r_wc.T
    norm = np.linalg.norm(d_world, axis=-1)
    unit = d_world / norm[:, None]
    centre = world.gate_centre()
    t = np.full(u.shape, world.camera.params.near_m)
    for _ in range(300):
        sdf = signed_distance(eye + t[:, None] * unit - centre, world.gate)
        t = t + np.maximum(sdf, 0.0)
    hit = np.abs(signed_distance(eye + t[:, None] * unit - centre, world.gate)) < 1e-4
    z = t / norm
    return np.where(hit, z, np.nan)


POSES = [  # (depth m, drone y m, gate y m)
    (2.0, 0.0, 0.0),
    (3.0, 0.5, -0.5),
    (4.0, 0.0, 1.0),
    (6.0, -1.0, 0.0),
]


@pytest.fixture(params=[(320, 240, "raycast"), (640, 480, "raycast"), (320, 240, "pybullet"), (640, 480, "pybullet")],
                ids=["320x240", "640x480", "320x240-pybullet", "640x480-pybullet"])
def camera(request):
    w, h, renderer = request.param
    return CameraParams(width_px=w, height_px=h, renderer=renderer)


@pytest.mark.parametrize("depth,drone_y,gate_y", POSES)
def test_rendered_depth_is_metric_at_the_ring(camera, depth, drone_y, gate_y):
    gate = GateParams()
    with World(GateMotion(gate, gate_y, 1), [gate.plane_x_m + depth, drone_y, 1.5], math.pi, np.random.default_rng(0), camera=camera) as world:
        img = world.render(segmentation=True)
        ring = img.segmentation == world.ring
        v, u = np.nonzero(ring)
        assert u.size > 200
        truth = ray_traced_ring_depth(world, u.astype(float), v.astype(float))
        both = ~np.isnan(truth)
        # Only silhouette-edge pixels may disagree on coverage (many, for a thin far ring).
        assert both.sum() > 150 and both.mean() > 0.75
        rel = np.abs(img.depth_m[v[both], u[both]] - truth[both]) / truth[both]
        assert rel.max() < 0.02, (np.percentile(rel, [50, 99]), rel.max())


@pytest.mark.parametrize("depth,drone_y,gate_y", POSES)
def test_ground_truth_box_contains_the_ring_pixels(camera, depth, drone_y, gate_y):
    gate = GateParams()
    with World(GateMotion(gate, gate_y, 1), [gate.plane_x_m + depth, drone_y, 1.5], math.pi, np.random.default_rng(0), camera=camera) as world:
        img = world.render(segmentation=True)
        v, u = np.nonzero(img.segmentation == world.ring)
        box = world.gate_box()
        assert box is not None and box.fully_in_view
        tol = 1.0
        assert u.min() >= box.u_min - tol and u.max() <= box.u_max + tol
        assert v.min() >= box.v_min - tol and v.max() <= box.v_max + tol
        # ... and is tight: the ring's pixels reach each edge of the box.
        assert u.min() <= box.u_min + 2 and u.max() >= box.u_max - 2
        assert v.min() <= box.v_min + 2 and v.max() >= box.v_max - 2


def test_intrinsics_match_the_projection(camera):
    gate = GateParams()
    with World(GateMotion(gate, 0.0, 1), [gate.plane_x_m + 4.0, 0.0, 1.5], math.pi, np.random.default_rng(0), camera=camera) as world:
        k = world.camera.K
        assert k.fx == pytest.approx(k.fy)
        assert k.fx == pytest.approx(camera.width_px / 2 / math.tan(math.radians(camera.horizontal_fov_deg) / 2))
        img = world.render(segmentation=True)
        v, u = np.nonzero(img.segmentation == world.ring)
        # The ring is centred on the optical axis: its pixels are symmetric about (cx, cy).
        assert (u.min() + u.max()) / 2 == pytest.approx(k.cx, abs=1.0)
        assert (v.min() + v.max()) / 2 == pytest.approx(k.cy, abs=1.0)
        # The outer diameter (2 m), whose silhouette lies in the gate plane, seen from the optical centre.
        eye, _ = world.camera.pose(world.state().pos, world.state().rot)
        plane_m = eye[0] - gate.plane_x_m
        assert u.max() - u.min() + 1 == pytest.approx(2 * k.fx * 1.0 / plane_m, abs=2.0)


@pytest.mark.parametrize("renderer", ["raycast", "pybullet"])
def test_scene_has_texture_everywhere_for_an_event_camera(renderer):
    gate = GateParams()
    with World(GateMotion(gate, 0.0, 1), [gate.plane_x_m + 4.0, 0.0, 1.5], math.pi, np.random.default_rng(0), camera=CameraParams(renderer=renderer)) as world:
        img = world.render()
        assert img.intensity.dtype == np.float32
        assert 0.0 <= img.intensity.min() and img.intensity.max() <= 1.0
        # Every 40x40 tile of the image holds a strong edge (no flat, event-less regions).
        log_i = np.log(1e-3 + img.intensity)
        edge = np.zeros_like(log_i)
        edge[:, 1:] = np.abs(np.diff(log_i, axis=1))
        h, w = edge.shape
        tiles = edge[: h // 40 * 40, : w // 40 * 40].reshape(h // 40, 40, w // 40, 40)
        assert tiles.max(axis=(1, 3)).min() > 0.2  # a typical event threshold
        assert np.all(img.depth_m > 0)


def test_box_is_none_or_partial_when_the_ring_leaves_the_view():
    gate = GateParams()
    with World(GateMotion(gate, 2.0, 1), [gate.plane_x_m + 2.0, -2.0, 1.5], math.pi, np.random.default_rng(0), camera=CameraParams()) as world:
        box = world.gate_box()
        assert box is None or not box.fully_in_view
