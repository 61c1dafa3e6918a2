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
