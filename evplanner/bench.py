"""Benchmarks: real-time factors and render cost, with a baseline measured in the same run.

This machine is shared and noisy, so every figure is a median with its spread (min..max over
repeats), and speed is also given as a ratio to a baseline timed in the same process.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from evplanner.flight import FlightConfig, fly
from evplanner.scenario import Scenario
from evplanner.world._pybullet import pb
from evplanner.world.camera import CameraParams
from evplanner.world.gate import GateMotion, GateParams
from evplanner.world.scene import World


def _stats(xs: list[float]) -> dict:
    return {"median": statistics.median(xs), "min": min(xs), "max": max(xs), "n": len(xs)}


def bare_pybullet_rtf(steps: int = 2400) -> float:
    """Baseline: PyBullet stepping one free body with four external forces, no control."""
    client = pb.connect(pb.DIRECT)
    try:
        pb.setGravity(0, 0, -9.81, physicsClientId=client)
        pb.setPhysicsEngineParameter(fixedTimeStep=1 / 240, physicsClientId=client)
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[0.1, 0.1, 0.03], physicsClientId=client)
        body = pb.createMultiBody(0.503, col, -1, [0, 0, 1.5], physicsClientId=client)
        t0 = time.perf_counter()
        for _ in range(steps):
            for x, y in ((0.1, 0.1), (-0.1, 0.1), (0.1, -0.1), (-0.1, -0.1)):
                pb.applyExternalForce(body, -1, [0, 0, 1.2336], [x, y, 0], pb.LINK_FRAME, physicsClientId=client)
            pb.stepSimulation(physicsClientId=client)
        wall = time.perf_counter() - t0
    finally:
        pb.disconnect(client)
    return steps / 240 / wall


def physics_benchmark(repeats: int = 5) -> dict:
    """Closed-loop oracle flights (physics, control, planning, outcome checks; no rendering)."""
    scenarios = [Scenario(depth_m=d, drone_y_m=0.0, gate_y_m=2.0) for d in (2.0, 4.0, 6.0)]
    rtf, base = [], []
    for _ in range(repeats):
        base.append(bare_pybullet_rtf())
        sim = wall = 0.0
        for sc in scenarios:
            r, _ = fly(FlightConfig(scenario=sc))
            sim += r.sim_time_s
            wall += r.wall_time_s
        rtf.append(sim / wall)
    out = {
        "closed_loop_rtf": _stats(rtf),
        "bare_pybullet_rtf": _stats(base),
        "ratio_to_bare": statistics.median(rtf) / statistics.median(base),
        "target_rtf": 20.0,
    }
    out["summary"] = (
        f"physics-only closed loop: RTF median {out['closed_loop_rtf']['median']:.1f}x "
        f"(min {out['closed_loop_rtf']['min']:.1f}, max {out['closed_loop_rtf']['max']:.1f}, n={repeats}); "
        f"bare PyBullet stepping {out['bare_pybullet_rtf']['median']:.0f}x; ratio {out['ratio_to_bare']:.3f}"
    )
    return out


def render_benchmark(frames: int = 40) -> dict:
    out: dict = {"ms_per_frame": {}}
    for w, h in ((320, 240), (640, 480)):
        cam = CameraParams(width_px=w, height_px=h)
        world = World(GateMotion(GateParams(), 0.0, 1), [2.0, 0.0, 1.5], np.pi, np.random.default_rng(0), camera=cam)
        try:
            world.render()
            times = []
            for _ in range(frames):
                world.step(world.motors.omega_rad_s)
                t0 = time.perf_counter()
                world.render()
                times.append((time.perf_counter() - t0) * 1e3)
        finally:
            world.close()
        out["ms_per_frame"][f"{w}x{h}"] = _stats(times)
    r, _ = fly(FlightConfig(render_rate_hz=60))
    r0, _ = fly(FlightConfig())
    out["flight_60hz_320x240_rtf"] = r.sim_time_s / r.wall_time_s
    out["flight_no_render_rtf"] = r0.sim_time_s / r0.wall_time_s
    m = out["ms_per_frame"]
    out["summary"] = (
        f"render 320x240: {m['320x240']['median']:.1f} ms/frame ({m['320x240']['min']:.1f}..{m['320x240']['max']:.1f}); "
        f"640x480: {m['640x480']['median']:.1f} ms/frame ({m['640x480']['min']:.1f}..{m['640x480']['max']:.1f}); "
        f"flight rendering 320x240 at 60 Hz: RTF {out['flight_60hz_320x240_rtf']:.2f}x "
        f"(same flight without rendering {out['flight_no_render_rtf']:.1f}x)"
    )
    return out
