"""The ray caster against PyBullet's TinyRenderer (the reference) and against exact geometry, on
hovers 2..6 m in front of the moving ring."""

import math
import time

import numpy as np
import pytest

from evplanner.bench.render import exact_ring_depth
from evplanner.errors import ConfigError
from evplanner.tracking.snn import iou
from evplanner.world import CameraParams, GateMotion, GateParams, World
from evplanner.world.raycast import RaycastShading
from evplanner.world.scene import BoundingBox

DEPTHS_M = (2.0, 3.0, 4.0, 5.0, 6.0)
FRAME_TIMES_S = (0.0, 0.15, 0.3)
GATE = GateParams(speed_m_s=0.8)


def ring_box(seg: np.ndarray, ring: int) -> BoundingBox:
    v, u = np.nonzero(seg == ring)
    return BoundingBox(float(u.min()), float(v.min()), float(u.max()), float(v.max()), True)


def render_hover(renderer: str, depth_m: float):
    """Frames (image, gate_box, eye, r_wc, ring centre) at FRAME_TIMES_S."""
    steps = [int(round(t * 240)) for t in FRAME_TIMES_S]
    frames = []
    with World(GateMotion(GATE, -0.5, 1), [GATE.plane_x_m + depth_m, 0.0, 1.5], math.pi, np.random.default_rng(0),
               camera=CameraParams(renderer=renderer)) as world:
        hover = world.motors.omega_rad_s.copy()
        for k in range(steps[-1] + 1):
            if k in steps:
                img = world.render(segmentation=True)
                s = world.state()
                eye, r_wc = world.camera.pose(s.pos, s.rot)
                frames.append({"img": img, "box": world.gate_box(), "eye": eye, "r_wc": r_wc,
                               "centre": world.gate_centre(), "ring": world.ring, "ids": (world.ground, world.wall), "K": world.camera.K})
            world.step(hover)
    return frames


@pytest.fixture(scope="module")
def hovers():
    return {d: {r: render_hover(r, d) for r in ("pybullet", "raycast")} for d in DEPTHS_M}


@pytest.mark.parametrize("depth_m", DEPTHS_M)
def test_ring_box_agrees_with_pybullet(hovers, depth_m):
    for pb_f, rc_f in zip(hovers[depth_m]["pybullet"], hovers[depth_m]["raycast"]):
        ring = pb_f["ring"]
        assert rc_f["ring"] == ring and rc_f["ids"] == pb_f["ids"]
        pb_box = ring_box(pb_f["img"].segmentation, ring)
        rc_box = ring_box(rc_f["img"].segmentation, ring)
        assert iou(rc_box, pb_box) >= 0.98
        for a, b in ((rc_box.u_min, pb_box.u_min), (rc_box.u_max, pb_box.u_max), (rc_box.v_min, pb_box.v_min), (rc_box.v_max, pb_box.v_max)):
            assert abs(a - b) <= 1.0


@pytest.mark.parametrize("depth_m", DEPTHS_M)
def test_ring_depth_is_the_exact_torus_depth(hovers, depth_m):
    for f in hovers[depth_m]["raycast"]:
        v, u = np.nonzero(f["img"].segmentation == f["ring"])
        assert u.size > 500
        truth = exact_ring_depth(f["eye"], f["r_wc"], f["K"], f["centre"], GATE, u.astype(float), v.astype(float))
        assert np.isfinite(truth).mean() > 0.995  # the quartic sees (almost) every ring pixel as a hit
        ok = np.isfinite(truth)
        rel = np.abs(f["img"].depth_m[v[ok], u[ok]] - truth[ok]) / truth[ok]
        assert rel.max() < 1e-3, rel.max()
        # Inside the ring's box, the other pixels see the backdrop well behind the ring plane.
        box = ring_box(f["img"].segmentation, f["ring"])
        window = np.s_[int(box.v_min): int(box.v_max) + 1, int(box.u_min): int(box.u_max) + 1]
        behind = f["img"].depth_m[window][f["img"].segmentation[window] != f["ring"]]
        assert behind.size > 0 and behind.min() > depth_m - 0.2 + 0.5


def _look_at(pos, target, roll):
    """Body-to-world rotation of a drone at `pos` whose nose points at `target`, rolled by `roll`."""
    fwd = (target - pos) / np.linalg.norm(target - pos)
    yaw, pitch = math.atan2(fwd[1], fwd[0]), -math.asin(fwd[2])
    cy, sy, cp, sp, cr, sr = (f(a) for a in (yaw, pitch, roll) for f in (math.cos, math.sin))
    return (np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]]) @ np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
            @ np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]]))


def test_ring_mask_is_the_exact_torus_from_oblique_views():
    """Every pixel whose ray meets the torus (quartic roots) before the backdrop is a ring pixel,
    and no other: including views from the side, close, and from above and below."""
    rng = np.random.default_rng(1)
    with World(GateMotion(GATE, 0.0, 1), [2.0, 0.0, 1.5], math.pi, np.random.default_rng(0), camera=CameraParams()) as world:
        c, k = world.gate_centre(0.0), world.camera.K
        v, u = (x.ravel().astype(float) for x in np.mgrid[0:k.height_px, 0:k.width_px])
        for _ in range(12):
            pos = c + np.array([rng.uniform(0.3, 6.0), rng.uniform(-3.0, 3.0), rng.uniform(-1.2, 1.5)])
            rot = _look_at(pos, c + rng.normal(0.0, 0.5, 3), rng.uniform(-0.5, 0.5))
            img = world.camera.render(0.0, pos, rot, segmentation=True)
            eye, r_wc = world.camera.pose(pos, rot)
            truth = exact_ring_depth(eye, r_wc, k, c, GATE, u, v)
            ring = img.segmentation.ravel() == world.ring
            exact = np.isfinite(truth) & (truth > world.camera.params.near_m) & ((truth <= img.depth_m.ravel() * 1.0001) | ring)
            assert ring.sum() > 300
            assert (ring != exact).sum() <= max(3, 0.002 * exact.sum())
            rel = np.abs(img.depth_m.ravel()[ring & exact] - truth[ring & exact]) / truth[ring & exact]
            assert rel.max() < 1e-3


@pytest.mark.parametrize("depth_m", DEPTHS_M)
def test_intensity_matches_pybullet(hovers, depth_m):
    for pb_f, rc_f in zip(hovers[depth_m]["pybullet"], hovers[depth_m]["raycast"]):
        a, b = pb_f["img"], rc_f["img"]
        # Both sample the pixel centres of the intrinsics: the same texels, the same 8-bit shading.
        for body in (*pb_f["ids"], pb_f["ring"]):
            both = (a.segmentation == body) & (b.segmentation == body)
            assert both.sum() > 300
            assert np.abs(b.intensity[both] - a.intensity[both]).mean() < 0.006, body
        assert abs(np.log(b.intensity + 1e-3).std() - np.log(a.intensity + 1e-3).std()) < 0.02


@pytest.mark.parametrize("depth_m", DEPTHS_M)
def test_ring_mask_matches_the_ground_truth_box(hovers, depth_m):
    for f in hovers[depth_m]["raycast"]:
        box, gt = ring_box(f["img"].segmentation, f["ring"]), f["box"]
        assert gt is not None  # clipped to the image where the ring leaves it (2 m, 0.3 s)
        assert iou(box, gt) >= 0.95
        for a, b in ((box.u_min, gt.u_min), (box.u_max, gt.u_max), (box.v_min, gt.v_min), (box.v_max, gt.v_max)):
            assert abs(a - b) <= 1.0


def test_event_rate_matches_pybullet():
    from evplanner.tracking.evaluate import hover_events

    for d in (2.0, 6.0):
        rates = {}
        for r in ("pybullet", "raycast"):
            rec = hover_events(d, 0.25, gate_y_m=-0.5, seed=0, camera=CameraParams(renderer=r))
            rates[r] = rec.events.size / ((rec.frame_t_us[-1] - rec.frame_t_us[0]) * 1e-6)
        assert rates["raycast"] == pytest.approx(rates["pybullet"], rel=0.25), (d, rates)


def test_the_same_seed_gives_the_same_scene_and_physics_in_both_renderers():
    out = {}
    for r in ("pybullet", "raycast"):
        with World(GateMotion(GATE, 0.0, 1), [GATE.plane_x_m + 3.0, 0.0, 1.5], math.pi, np.random.default_rng(7),
                   camera=CameraParams(renderer=r)) as world:
            for _ in range(48):
                world.step(world.motors.omega_rad_s * 1.01)
            out[r] = (world.state().pos, world.ring, world.ground, world.wall, world.body)
    assert np.array_equal(out["pybullet"][0], out["raycast"][0])
    assert out["pybullet"][1:] == out["raycast"][1:]


def test_raycast_is_fast():
    with World(GateMotion(GATE, 0.0, 1), [GATE.plane_x_m + 2.0, 0.0, 1.5], math.pi, np.random.default_rng(0), camera=CameraParams()) as world:
        world.render()
        times = []
        for _ in range(15):
            t0 = time.perf_counter()
            world.render()
            times.append(time.perf_counter() - t0)
    assert np.median(times) < 0.010  # ~3-4 ms here; generous for a loaded, shared machine


def test_edge_supersampling_grades_only_the_ring_silhouette():
    imgs = {}
    for n in (1, 2):
        with World(GateMotion(GATE, 0.0, 1), [GATE.plane_x_m + 4.0, 0.0, 1.5], math.pi, np.random.default_rng(0),
                   camera=CameraParams(ring_edge_supersampling=n)) as world:
            imgs[n] = world.render(segmentation=True)
            ring = world.ring
    changed = np.abs(imgs[2].intensity - imgs[1].intensity) > 1e-6
    assert np.array_equal(imgs[2].segmentation, imgs[1].segmentation) and np.array_equal(imgs[2].depth_m, imgs[1].depth_m)
    on = imgs[1].segmentation == ring
    edge = np.zeros_like(on)
    edge[:, 1:] |= on[:, 1:] != on[:, :-1]
    edge[:, :-1] |= on[:, 1:] != on[:, :-1]
    edge[1:] |= on[1:] != on[:-1]
    edge[:-1] |= on[1:] != on[:-1]
    assert changed.sum() > 200 and not (changed & ~edge).any()
    # Graded values lie between the ring's grey and the backdrop's.
    assert imgs[2].intensity[changed & on].mean() > imgs[1].intensity[changed & on].mean()


def test_bad_renderer_is_a_config_error():
    with pytest.raises(ConfigError):
        CameraParams(renderer="opengl")
    with pytest.raises(ConfigError):
        CameraParams(ring_edge_supersampling=0)
    with pytest.raises(ConfigError):
        RaycastShading(ambient=-0.1)
