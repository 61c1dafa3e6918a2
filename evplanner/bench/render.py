"""Render cost per frame of both camera renderers, timed in the same run on the same poses.

The drone hovers 4 m in front of the gate plane, then drifts towards it and sideways, while the
ring slides at its usual speed: the ring's footprint (what the ray caster's cost scales with)
grows from ~50 px to ~190 px across. Timing is pinned to one core where the OS allows it, so
that both renderers get the same single core.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from evplanner.stats import percentiles
from evplanner.world.camera import RENDERERS, CameraParams
from evplanner.world.gate import GateMotion, GateParams
from evplanner.world.scene import World

RESOLUTIONS_PX = ((320, 240), (640, 480))


def _pin_to_one_core() -> set[int] | None:
    """Pin this process to one of its cores; returns the previous set (None where unsupported)."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(before)})
    return before


def _frame_times_ms(renderer: str, width_px: int, height_px: int, frames: int) -> list[float]:
    gate = GateParams()
    cam = CameraParams(width_px=width_px, height_px=height_px, renderer=renderer)
    start = np.array([gate.plane_x_m + 4.0, 0.0, 1.5])
    world = World(GateMotion(gate, -0.5, 1), start, math.pi, np.random.default_rng(0), camera=cam)
    try:
        world.render()  # warm-up: numba's kernel load, PyBullet's first-frame set-up
        times = []
        for k in range(frames):
            # Same pose sequence for every renderer: drift 2 m closer and 0.5 m sideways.
            f = k / max(frames - 1, 1)
            pos = start + np.array([-2.0 * f, 0.5 * f, 0.0])
            world.step(world.motors.omega_rad_s)
            s = world.state()
            t0 = time.perf_counter()
            world.camera.render(s.t_s, pos, s.rot)  # the ring is where the last step put it
            times.append((time.perf_counter() - t0) * 1e3)
    finally:
        world.close()
    return times


def render_benchmark(frames: int = 40, pin: bool = True) -> dict:
    """ms per frame (p50, p90) of each renderer at 320x240 and 640x480, and the 320x240 speed-up."""
    before = _pin_to_one_core() if pin else None
    try:
        results = []
        for w, h in RESOLUTIONS_PX:
            for renderer in RENDERERS:
                p = percentiles(_frame_times_ms(renderer, w, h, frames), (50, 90))
                results.append({"renderer": renderer, "width": w, "height": h, "ms_p50": p["p50"], "ms_p90": p["p90"]})
    finally:
        if before is not None:
            os.sched_setaffinity(0, before)
    ms = {(r["renderer"], r["width"]): r["ms_p50"] for r in results}
    speedup = ms[("pybullet", 320)] / ms[("raycast", 320)]
    summary = "; ".join(
        f"{w}x{h}: raycast {ms[('raycast', w)]:.2f} ms/frame vs pybullet {ms[('pybullet', w)]:.1f} ms (p50)"
        for w, h in RESOLUTIONS_PX
    ) + f"; speed-up at 320x240 {speedup:.1f}x ({frames} frames each{', one core' if before is not None else ''})"
    return {"results": results, "speedup_320x240": speedup, "frames": frames, "summary": summary}


def exact_ring_depth(eye, r_wc, k, centre, gate: GateParams, u, v) -> np.ndarray:
    """z-depth of the first torus crossing along each pixel's ray, from the roots of the torus
    quartic (companion-matrix eigenvalues): an oracle independent of the ray caster's tracing."""
    d = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], -1) @ r_wc.T  # t = z-depth
    o = np.broadcast_to(eye - centre, d.shape)
    big, small = gate.major_radius_m, gate.tube_radius_m
    a = (d * d).sum(-1)
    b = 2 * (o * d).sum(-1)
    kk = (o * o).sum(-1) + big**2 - small**2
    c4, c3 = a * a, 2 * a * b
    c2 = b * b + 2 * a * kk - 4 * big**2 * (d[:, 1] ** 2 + d[:, 2] ** 2)
    c1 = 2 * b * kk - 8 * big**2 * (o[:, 1] * d[:, 1] + o[:, 2] * d[:, 2])
    c0 = kk * kk - 4 * big**2 * (o[:, 1] ** 2 + o[:, 2] ** 2)
    comp = np.zeros((u.size, 4, 4))
    comp[:, 0, :] = -np.stack([c3, c2, c1, c0], -1) / c4[:, None]
    comp[:, 1, 0] = comp[:, 2, 1] = comp[:, 3, 2] = 1.0
    roots = np.linalg.eigvals(comp)
    real = np.where((np.abs(roots.imag) < 1e-6 * np.abs(roots.real) + 1e-9) & (roots.real > 0), roots.real, np.inf)
    return real.min(-1)


def _ring_box(seg: np.ndarray, ring: int):
    from evplanner.world.camera import Box

    v, u = np.nonzero(seg == ring)
    return None if u.size == 0 else Box(float(u.min()), float(v.min()), float(u.max()), float(v.max()))


def _hover_frames(renderer: str, depth_m: float, seconds: float, rate_hz: int = 30) -> list[dict]:
    gate = GateParams(speed_m_s=0.8)
    out = []
    with World(GateMotion(gate, -0.5, 1), [gate.plane_x_m + depth_m, 0.0, 1.5], math.pi, np.random.default_rng(0),
               camera=CameraParams(renderer=renderer)) as world:
        hover = world.motors.omega_rad_s.copy()
        for k in range(int(seconds * 240) + 1):
            if k % (240 // rate_hz) == 0:
                img = world.render(segmentation=True)
                s = world.state()
                eye, r_wc = world.camera.pose(s.pos, s.rot)
                out.append({"img": img, "eye": eye, "r_wc": r_wc, "centre": world.gate_centre(), "ring": world.ring, "K": world.camera.K})
            world.step(hover)
    return out


def renderer_agreement(depths_m=(2.0, 3.0, 4.0, 5.0, 6.0), seconds: float = 1.5, seed: int = 0) -> dict:
    """The ray caster against PyBullet on the scenes the trackers see (hovers in front of the
    moving ring): per depth, the ring-pixel box IoU (min over frames at 30 Hz), the ray caster's
    worst relative depth error at the ring's pixels against the exact torus, the event rate of
    each renderer's hover, and the EV tracker's mean IoU on each."""
    from evplanner.tracking.evaluate import hover_events, score_ev_tracker
    from evplanner.tracking.snn import iou

    rows = {}
    for d in depths_m:
        frames = {r: _hover_frames(r, d, min(seconds, 0.5)) for r in RENDERERS}
        ious, depth_err = [], 0.0
        gate = GateParams(speed_m_s=0.8)
        for pb_f, rc_f in zip(frames["pybullet"], frames["raycast"]):
            a, b = _ring_box(pb_f["img"].segmentation, pb_f["ring"]), _ring_box(rc_f["img"].segmentation, rc_f["ring"])
            ious.append(iou(a, b) if a is not None and b is not None else 0.0)
            v, u = np.nonzero(rc_f["img"].segmentation == rc_f["ring"])
            truth = exact_ring_depth(rc_f["eye"], rc_f["r_wc"], rc_f["K"], rc_f["centre"], gate, u.astype(float), v.astype(float))
            ok = np.isfinite(truth)
            depth_err = max(depth_err, float((np.abs(rc_f["img"].depth_m[v[ok], u[ok]] - truth[ok]) / truth[ok]).max()))
        rate, ev_iou = {}, {}
        for r in RENDERERS:
            rec = hover_events(d, seconds, gate_y_m=-0.5, seed=seed, camera=CameraParams(renderer=r))
            rate[r] = rec.events.size / ((rec.frame_t_us[-1] - rec.frame_t_us[0]) * 1e-6)
            ev_iou[r] = score_ev_tracker(rec).mean_iou
        rows[f"{d:g}"] = {
            "box_iou_min": min(ious), "box_iou_mean": float(np.mean(ious)), "frames": len(ious), "ring_depth_rel_error_max": depth_err,
            "events_per_s": rate, "event_rate_ratio": rate["raycast"] / rate["pybullet"], "ev_mean_iou": ev_iou,
        }
    summary = "; ".join(
        f"{d} m: box IoU min {r['box_iou_min']:.3f}, depth error {100 * r['ring_depth_rel_error_max']:.3f} %, event rate x{r['event_rate_ratio']:.3f}, "
        f"EV IoU {r['ev_mean_iou']['raycast']:.3f} (pybullet {r['ev_mean_iou']['pybullet']:.3f})"
        for d, r in rows.items()
    )
    return {"depths": rows, "summary": summary}
