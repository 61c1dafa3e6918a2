"""Tracking data and scores: hover the drone in front of the moving ring, render, emulate events,
run a tracker, compare its boxes with the sim's ground-truth projected box."""

from __future__ import annotations

import math

import msgspec
import numpy as np

from evplanner.events.emulator import EventCameraParams, EventEmulator
from evplanner.tracking.snn import SnnTrackerParams, SpikingTracker, iou
from evplanner.world.camera import CameraParams
from evplanner.world.gate import GateMotion, GateParams
from evplanner.world.scene import BoundingBox, World


class HoverRecording(msgspec.Struct):
    """Events of a hover (tonic layout) and the ground-truth box at every rendered frame."""

    events: np.ndarray
    frame_t_us: np.ndarray
    boxes: list[BoundingBox | None]
    width_px: int
    height_px: int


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
) -> HoverRecording:
    """The drone holds still `depth_m` in front of the gate plane while the ring slides."""
    gate = GateParams(speed_m_s=gate_speed_m_s)
    rng = np.random.default_rng(seed)
    world = World(GateMotion(gate, gate_y_m, 1), [gate.plane_x_m + depth_m, 0.0, 1.5], math.pi, rng, camera=camera, physics_rate_hz=physics_rate_hz)
    emu = EventEmulator(camera.width_px, camera.height_px, events, np.random.default_rng(rng.integers(2**63)))
    steps = physics_rate_hz // camera_rate_hz
    evs, times, boxes = [], [], []
    try:
        hover = np.array(world.motors.omega_rad_s)
        for _ in range(int(round(seconds * camera_rate_hz)) + 1):
            t_us = int(round(world.t_s * 1e6))
            evs.append(emu.step(world.render().intensity, t_us))
            times.append(t_us)
            boxes.append(world.gate_box())
            for _ in range(steps):
                world.step(hover)
    finally:
        world.close()
    return HoverRecording(np.concatenate(evs), np.array(times), boxes, camera.width_px, camera.height_px)


class TrackScore(msgspec.Struct, frozen=True):
    mean_iou: float
    peak_iou: float
    frames: int
    """Time steps with the ring fully in view (every one counts; a missed detection scores 0)."""
    detection_rate: float


def score_ev_tracker(rec: HoverRecording, params: SnnTrackerParams = SnnTrackerParams(), skip_s: float = 0.1) -> TrackScore:
    """Run the spiking tracker step by step; IoU against the ground truth nearest each step's end.

    The first `skip_s` are the tracker's warm-up (the first frame only initialises the emulator)."""
    tr = SpikingTracker(rec.width_px, rec.height_px, params)
    t = rec.events["t"]
    ious, detections, steps = [], 0, 0
    b0 = int(rec.frame_t_us[0])
    end = int(rec.frame_t_us[-1])
    while b0 < end:
        b1 = b0 + params.bin_us
        lo, hi = np.searchsorted(t, [b0, b1], side="right")
        box, _ = tr.step(rec.events[lo:hi])
        steps += 1
        detections += box is not None
        gt = rec.boxes[int(np.argmin(np.abs(rec.frame_t_us - b1)))]
        if gt is not None and gt.fully_in_view and b1 >= skip_s * 1e6 + rec.frame_t_us[0]:
            ious.append(iou(box, gt) if box is not None else 0.0)
        b0 = b1
    return TrackScore(float(np.mean(ious)) if ious else 0.0, float(np.max(ious)) if ious else 0.0, len(ious), detections / max(steps, 1))
