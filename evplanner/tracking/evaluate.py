"""Tracking data and scores: hover the drone in front of the moving ring, render, emulate events,
run a tracker, compare its boxes with the sim's ground-truth projected box."""

from __future__ import annotations

import math
import time

import msgspec
import numpy as np

from evplanner.stats import percentiles
from evplanner.geometry import matrix_to_quat
from evplanner.events.emulator import EventCameraParams, EventEmulator
from evplanner.sensors.depth import DepthSensor, DepthSensorParams
from evplanner.tracking.depth import DepthTracker, DepthTrackerParams
from evplanner.tracking.geometry import fuse_depth
from evplanner.tracking.snn import SnnTrackerParams, SpikingTracker, iou
from evplanner.world.camera import CameraParams, Intrinsics
from evplanner.world.gate import GateMotion, GateParams
from evplanner.world.scene import BoundingBox, World


TRACKING_HOVER_S = 1.5
"""The hover a tracking score covers (`eval tracking`, `experiments/tracking.toml`): 180 frames,
of which the first 0.1 s are the trackers' warm-up."""


class HoverRecording(msgspec.Struct):
    """Events of a hover (tonic layout), the ground-truth box and gate Y at every rendered frame,
    and the depth sensor's frames (at its rate, stamped with their capture time)."""

    events: np.ndarray
    frame_t_us: np.ndarray
    boxes: list[BoundingBox | None]
    gate_y_m: np.ndarray
    width_px: int
    height_px: int
    depth_t_us: np.ndarray
    depth_frames: list[np.ndarray]
    intrinsics: Intrinsics
    camera_pos_m: tuple[float, float, float]
    camera_quat_xyzw: tuple[float, float, float, float]


def hover_events(
    depth_m: float,
    seconds: float,
    gate_speed_m_s: float = 0.8,
    gate_y_m: float = -1.0,
    camera: CameraParams = CameraParams(),
    camera_rate_hz: int = 120,
    events: EventCameraParams = EventCameraParams(),
    seed: int = 0,
    physics_rate_hz: int = 240,
    depth_params: DepthSensorParams = DepthSensorParams(),
) -> HoverRecording:
    """The drone holds still `depth_m` in front of the gate plane while the ring slides."""
    gate = GateParams(speed_m_s=gate_speed_m_s)
    rng = np.random.default_rng(seed)
    world = World(GateMotion(gate, gate_y_m, 1), [gate.plane_x_m + depth_m, 0.0, 1.5], math.pi, rng, camera=camera, physics_rate_hz=physics_rate_hz)
    emu = EventEmulator(camera.width_px, camera.height_px, events, np.random.default_rng(rng.integers(2**63)))
    depth = DepthSensor(depth_params, (camera.height_px, camera.width_px), np.random.default_rng(rng.integers(2**63)))
    steps = physics_rate_hz // camera_rate_hz
    evs, times, boxes, gate_y, d_t, d_frames = [], [], [], [], [], []
    try:
        hover = np.array(world.motors.omega_rad_s)
        s = world.state()
        cam_pos, r_wc = world.camera.pose(s.pos, s.rot)
        for _ in range(int(round(seconds * camera_rate_hz)) + 1):
            t_us = int(round(world.t_s * 1e6))
            img = world.render()
            evs.append(emu.step(img.intensity, t_us))
            times.append(t_us)
            boxes.append(world.gate_box())
            gate_y.append(world.gate_motion.y_m(world.t_s))
            if depth.is_capture_tick(world.t_s, camera_rate_hz):
                d_t.append(t_us)
                d_frames.append(depth.measure(img.depth_m))
            for _ in range(steps):
                world.step(hover)
    finally:
        world.close()
    return HoverRecording(
        np.concatenate(evs), np.array(times), boxes, np.array(gate_y), camera.width_px, camera.height_px,
        np.array(d_t), d_frames, world.camera.K, tuple(float(x) for x in cam_pos), matrix_to_quat(r_wc),
    )


class TrackScore(msgspec.Struct, frozen=True):
    mean_iou: float
    peak_iou: float
    frames: int
    """Time steps with the ring fully in view (every one counts; a missed detection scores 0)."""
    detection_rate: float
    lateral_error_m: float
    """Mean absolute error of the gate's Y from box centre + depth fusion, over scored steps with a detection."""
    latency_ms_p50: float
    latency_ms_p99: float
    """Age of the newest sensor data behind a detection when it is out: compute time, plus the
    readout delay for the depth camera (events are available as they happen)."""


def score_ev_tracker(rec: HoverRecording, params: SnnTrackerParams = SnnTrackerParams(), skip_s: float = 0.1) -> TrackScore:
    """Run the spiking tracker step by step; IoU against the ground truth nearest each step's end.

    The first `skip_s` are the tracker's warm-up (the first frame only initialises the emulator)."""
    tr = SpikingTracker(rec.width_px, rec.height_px, params)
    t = rec.events["t"]
    ious, lateral, latency_ms, detections, steps = [], [], [], 0, 0
    b0 = int(rec.frame_t_us[0])
    end = int(rec.frame_t_us[-1])
    while b0 < end:
        b1 = b0 + params.bin_us
        lo, hi = np.searchsorted(t, [b0, b1], side="right")
        c0 = time.perf_counter()
        box, _ = tr.step(rec.events[lo:hi])
        latency_ms.append((time.perf_counter() - c0) * 1e3)  # the step's newest events are at its end
        steps += 1
        detections += box is not None
        gt = rec.boxes[int(np.argmin(np.abs(rec.frame_t_us - b1)))]
        if gt is not None and gt.fully_in_view and b1 >= skip_s * 1e6 + rec.frame_t_us[0]:
            ious.append(iou(box, gt) if box is not None else 0.0)
            y = _gate_y(rec, box, b1) if box is not None else None
            if y is not None:
                lateral.append(abs(y - float(np.interp(b1, rec.frame_t_us, rec.gate_y_m))))
        b0 = b1
    return _score(ious, lateral, latency_ms, detections / max(steps, 1))


def _score(ious: list[float], lateral: list[float], latency_ms: list[float], detection_rate: float) -> TrackScore:
    return TrackScore(
        float(np.mean(ious)) if ious else 0.0, float(np.max(ious)) if ious else 0.0, len(ious), detection_rate,
        float(np.mean(lateral)) if lateral else float("nan"),
        *percentiles(latency_ms, empty=float("nan")).values(),
    )


def _gate_y(rec: HoverRecording, box, t_us: int, readout_delay_s: float = DepthSensorParams().readout_delay_s) -> float | None:
    """Gate Y from the box and the newest depth frame available by `t_us` (as the EV tracker node does)."""
    i = int(np.searchsorted(rec.depth_t_us + int(round(readout_delay_s * 1e6)), t_us, side="right")) - 1
    if i < 0:
        return None
    fused = fuse_depth(box, rec.depth_frames[i], rec.intrinsics, rec.camera_pos_m, rec.camera_quat_xyzw, GateParams().outer_diameter_m / 2)
    return None if fused is None else float(fused[1][1])


def score_depth_tracker(
    rec: HoverRecording, params: DepthTrackerParams = DepthTrackerParams(), skip_s: float = 0.1, readout_delay_s: float = DepthSensorParams().readout_delay_s
) -> TrackScore:
    """The depth tracker on every depth frame; IoU against the ground truth at the capture time."""
    tr = DepthTracker(rec.intrinsics, params)
    ious, lateral, latency_ms, detections = [], [], [], 0
    for t_us, frame in zip(rec.depth_t_us, rec.depth_frames):
        t0 = time.perf_counter()
        det = tr.detect(frame, rec.camera_pos_m, rec.camera_quat_xyzw)
        latency_ms.append(readout_delay_s * 1e3 + (time.perf_counter() - t0) * 1e3)
        detections += det is not None
        gt = rec.boxes[int(np.argmin(np.abs(rec.frame_t_us - t_us)))]
        if gt is not None and gt.fully_in_view and t_us >= skip_s * 1e6 + rec.frame_t_us[0]:
            ious.append(iou(det.box, gt) if det is not None else 0.0)
            if det is not None:
                lateral.append(abs(det.position_m[1] - float(np.interp(t_us, rec.frame_t_us, rec.gate_y_m))))
    return _score(ious, lateral, latency_ms, detections / max(len(rec.depth_frames), 1))


def evaluate_tracking(depths_m=(2.0, 3.0, 4.0, 5.0, 6.0), seconds: float = TRACKING_HOVER_S, seed: int = 0, progress: bool = False,
                      renderer: str = "raycast") -> dict:
    """Both trackers on the same hover recordings at each depth: `evplanner eval tracking`."""
    from tqdm import tqdm

    out: dict = {"ev": {}, "depth": {}}
    for d in tqdm(depths_m, desc="depths", disable=not progress):
        rec = hover_events(d, seconds, gate_y_m=-0.5, seed=seed, camera=CameraParams(renderer=renderer))
        for name, score in (("ev", score_ev_tracker(rec)), ("depth", score_depth_tracker(rec))):
            out[name][f"{d:g}"] = msgspec.structs.asdict(score)
    return out


def summary_lines(report: dict) -> list[str]:
    """`evaluate_tracking`'s report for a person: one line per tracker and depth."""
    return [f"{name:>5} {d:>3} m: mean IoU {r['mean_iou']:.3f} peak {r['peak_iou']:.3f} lateral {r['lateral_error_m']:.3f} m "
            f"latency p50 {r['latency_ms_p50']:.1f} ms p99 {r['latency_ms_p99']:.1f} ms frames {r['frames']}"
            for name in ("ev", "depth") for d, r in report[name].items()]
