"""Benchmarks: real-time factors and render cost, with a baseline measured in the same run.

This machine is shared and noisy, so every figure is a median with its spread (min..max over
repeats), and speed is also given as a ratio to a baseline timed in the same process.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from evplanner.stats import percentiles
from evplanner.dataflow.flight import FlightConfig, fly_in_process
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
    """Closed-loop oracle flights (physics, control, planning, outcome checks; no rendering).

    Two real-time factors: `closed_loop_rtf` over the flights' own clock (`wall_time_s` starts
    once the world is built, so set-up is excluded), and `closed_loop_rtf_with_setup` over the
    whole `fly_in_process()` call (world and URDF build and teardown added), which is what a sweep pays."""
    scenarios = [Scenario(depth_m=d, drone_y_m=0.0, gate_y_m=2.0) for d in (2.0, 4.0, 6.0)]
    rtf, rtf_setup, base = [], [], []
    for _ in range(repeats):
        base.append(bare_pybullet_rtf())
        sim = wall = total = 0.0
        for sc in scenarios:
            t0 = time.perf_counter()
            r, _ = fly_in_process(FlightConfig(scenario=sc))
            total += time.perf_counter() - t0
            sim += r.sim_time_s
            wall += r.wall_time_s
        rtf.append(sim / wall)
        rtf_setup.append(sim / total)
    out = {
        "closed_loop_rtf": _stats(rtf),
        "closed_loop_rtf_with_setup": _stats(rtf_setup),
        "bare_pybullet_rtf": _stats(base),
        "ratio_to_bare": statistics.median(rtf) / statistics.median(base),
        "target_rtf": 20.0,
    }
    a, b = out["closed_loop_rtf"], out["closed_loop_rtf_with_setup"]
    out["summary"] = (
        f"physics-only closed loop: RTF median {a['median']:.1f}x (min {a['min']:.1f}, max {a['max']:.1f}, n={repeats}) "
        f"without world set-up, {b['median']:.1f}x (min {b['min']:.1f}, max {b['max']:.1f}) with it; "
        f"bare PyBullet stepping {out['bare_pybullet_rtf']['median']:.0f}x; ratio {out['ratio_to_bare']:.3f}"
    )
    return out


def tracking_benchmark(frames: int = 60, realtime_flights: int = 2) -> dict:
    """Emulator cost per frame against the render cost of the same frame; spiking tracker cost per
    time step and per second of events; both at 320x240 and 640x480 (drone hovering 4 m away)."""
    from evplanner.events.emulator import EventCameraParams, EventEmulator
    from evplanner.geometry import matrix_to_quat
    from evplanner.sensors.depth import DepthSensor, DepthSensorParams
    from evplanner.tracking.depth import DepthTracker
    from evplanner.tracking.snn import SnnTrackerParams, SparseSpikingTracker, SpikingTracker

    out: dict = {}
    for w, h in ((320, 240), (640, 480)):
        cam = CameraParams(width_px=w, height_px=h)
        world = World(GateMotion(GateParams(), -0.5, 1), [2.0, 0.0, 1.5], np.pi, np.random.default_rng(0), camera=cam)
        emu = EventEmulator(w, h, EventCameraParams(), np.random.default_rng(1))
        depth_sensor = DepthSensor(DepthSensorParams(), (h, w), np.random.default_rng(2))
        depth_tracker = DepthTracker(world.camera.K)
        render_ms, emu_ms, depth_ms, chunks = [], [], [], []
        try:
            for _ in range(frames):
                t0 = time.perf_counter()
                img = world.render()
                render_ms.append((time.perf_counter() - t0) * 1e3)
                t0 = time.perf_counter()
                chunks.append(emu.step(img.intensity, int(round(world.t_s * 1e6))))
                emu_ms.append((time.perf_counter() - t0) * 1e3)
                s = world.state()
                eye, r_wc = world.camera.pose(s.pos, s.rot)
                frame = depth_sensor.measure(img.depth_m)
                t0 = time.perf_counter()
                depth_tracker.detect(frame, eye, matrix_to_quat(r_wc))
                depth_ms.append((time.perf_counter() - t0) * 1e3)
                world.step(world.motors.omega_rad_s)
                world.step(world.motors.omega_rad_s)
        finally:
            world.close()
        ev = np.concatenate(chunks)
        params = SnnTrackerParams()
        t = ev["t"]
        times: dict[str, list[float]] = {}
        for name, cls in (("reference", SpikingTracker), ("sparse", SparseSpikingTracker)):
            tr, times[name], b0 = cls(w, h, params), [], 0
            while b0 < t.max():
                lo, hi = np.searchsorted(t, [b0, b0 + params.bin_us], side="right")
                t1 = time.perf_counter()
                tr.step(ev[lo:hi])
                times[name].append((time.perf_counter() - t1) * 1e3)
                b0 += params.bin_us
        step_ms = times["sparse"]
        span_s = (t.max() - t.min()) * 1e-6
        out[f"{w}x{h}"] = {
            "render_ms": _stats(render_ms),
            "emulator_ms": _stats(emu_ms),
            "emulator_to_render": statistics.median(emu_ms) / statistics.median(render_ms),
            "events_per_s": ev.size / span_s,
            **percentiles(step_ms, key="snn_step_ms_p{q}"),
            **percentiles(times["reference"], key="snn_reference_step_ms_p{q}"),
            "snn_ms_per_s_of_events": sum(step_ms) / span_s,
            **percentiles(depth_ms, key="depth_tracker_ms_p{q}"),
        }
    out["snn_step_ms_p50"] = out["320x240"]["snn_step_ms_p50"]
    out["snn_reference_step_ms_p50"] = out["320x240"]["snn_reference_step_ms_p50"]
    out["depth_step_ms_p50"] = out["320x240"]["depth_tracker_ms_p50"]
    summary = "; ".join(
        f"{k}: emulator {v['emulator_ms']['median']:.1f} ms vs render {v['render_ms']['median']:.1f} ms per frame "
        f"({100 * v['emulator_to_render']:.1f} %), SNN step p50 {v['snn_step_ms_p50']:.2f} ms p99 {v['snn_step_ms_p99']:.2f} ms (snntorch reference p50 {v['snn_reference_step_ms_p50']:.2f} ms), "
        f"{v['snn_ms_per_s_of_events']:.0f} ms per s of events ({v['events_per_s']:.0f} ev/s), "
        f"depth tracker p50 {v['depth_tracker_ms_p50']:.2f} ms p99 {v['depth_tracker_ms_p99']:.2f} ms"
        for k, v in out.items() if k in ("320x240", "640x480")
    )
    if realtime_flights:
        from evplanner.bench.latency import latency_benchmark

        out["realtime"] = latency_benchmark(realtime_flights)
        summary += "; " + out["realtime"]["summary"]
    out["summary"] = summary
    return out


def pgnn_benchmark(count: int = 1000) -> dict:
    """Query round trip to the pgnn service (its own process, loopback router) against the same
    answer computed in this process: p50/p99 in ms."""
    from evplanner.bus.node import Node
    from evplanner.messages import SpeedRequest
    from evplanner.pgnn.speeds import answer
    from evplanner.runtime.pipeline import Pipeline

    depths = np.random.default_rng(0).uniform(1.0, 10.0, count)
    local_ms = []
    for d in depths:
        t0 = time.perf_counter()
        answer(float(d))
        local_ms.append((time.perf_counter() - t0) * 1e3)
    query_ms, failures = [], 0
    with Pipeline(run_id="bench-pgnn", procs=True, pgnn=True) as p:
        with Node("bench", p.run_id, connect=[p.endpoint]) as client:
            for _ in range(20):
                client.query("pgnn/speed", SpeedRequest(depth_m=4.0), 1.0)
            for d in depths:
                t0 = time.perf_counter()
                r = client.query("pgnn/speed", SpeedRequest(depth_m=float(d)), 1.0)
                query_ms.append((time.perf_counter() - t0) * 1e3)
                failures += r is None or r.error is not None
    out = {
        "count": count, "failures": failures, **percentiles(query_ms, key="query_ms_p{q}"), "query_ms_max": max(query_ms),
        **percentiles(local_ms, key="local_ms_p{q}"),
    }
    out["summary"] = (
        f"pgnn service round trip p50 {out['query_ms_p50']:.2f} ms p99 {out['query_ms_p99']:.2f} ms (max {out['query_ms_max']:.1f}, "
        f"{failures} failures of {count}); the same answer in-process p50 {out['local_ms_p50']:.2f} ms p99 {out['local_ms_p99']:.2f} ms"
    )
    return out
