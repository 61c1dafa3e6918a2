"""Tracking while the drone flies (`evplanner eval tracking --in-flight`): the trackers' boxes on
an approach flight against the sim's ground-truth box, frame by frame.

Each flight is the whole-flight pipeline in one process, flown on the depth tracker's estimates
(the tracker that is right in flight), so every tracker sees the same frames of the same
approach. Beside the EV tracker of the config (with ego-motion compensation) runs a second one
without it, fed the same messages: the paper's tracker on the same events.

Scored frames: the rendered frames with the whole ring in view, after a warm-up. An EV frame
scores the IoU of the newest EV box whose events end within one SNN step before it (none: 0); a
depth frame (the frames the depth sensor captures) the box of the detection from that capture
(none: 0). "Hover" frames are before the planner's commit, "flight" frames after it.
"""

from __future__ import annotations

import msgspec
import numpy as np

from evplanner.config import Clock
from evplanner.errors import BadMessage
from evplanner.messages import CameraFrame, Detection
from evplanner.tracking.params import PerceptionSpan

INFLIGHT_DEPTHS_M = (2.0, 3.0, 4.0, 5.0, 6.0)
WARM_UP_S = 0.1
"""The first frames only set the emulator's reference levels and fill the SNN's window."""


def _scores(slots: list[tuple[float, bool, float]]) -> dict:
    """Mean IoU over all slots, over the hover's and over the flight's (with their counts)."""
    a = np.array(slots, dtype=float).reshape(-1, 3)
    out = {}
    for name, m in (("", np.ones(len(a), bool)), ("_hover", a[:, 1] == 0), ("_flight", a[:, 1] == 1)):
        out[f"mean_iou{name}"] = float(a[m, 2].mean()) if m.any() else None
        out[f"frames{name}"] = int(m.sum())
    return out


def inflight_flight(depth_m: float, seed: int = 0, gate_y_m: float = -0.5) -> dict:
    """One approach flight from `depth_m`: each tracker's scores (`_scores`), and the flight's."""
    from evplanner.dataflow.flight import fly_in_process
    from evplanner.dataflow.graph import ROLES
    from evplanner.dataflow.perception import EvTrackerCore
    from evplanner.experiments.flights import flight_config
    from evplanner.tracking.snn import iou

    cfg = flight_config(depth_m, 0.0, gate_y_m, 0.8, 1, "depth", 3.0, "public_code", seed, velocity_model="pgnn",
                        perception_span=PerceptionSpan.WHOLE_FLIGHT)
    plain = msgspec.structs.replace(cfg, perception=msgspec.structs.replace(cfg.perception, ego_motion=None))
    cores = {name: ROLES[name].make(cfg, Clock.LOCKSTEP) for name in ("tracker_ev", "tracker_depth", "planner")}
    shadow = EvTrackerCore(plain)
    seen: dict[str, list[Detection]] = {"ev": [], "ev_uncompensated": [], "depth": []}

    def tap(core, name, twin=None):
        inner = core.handle

        def handle(msg):
            out = inner(msg)
            seen[name] += [m for _, m in out if isinstance(m, Detection) and m.box is not None]
            if twin is not None:
                try:
                    seen["ev_uncompensated"].extend(m for _, m in twin.handle(msg) if isinstance(m, Detection) and m.box is not None)
                except BadMessage:  # the compensated core refused it too (the same checks)
                    pass
            return out

        core.handle = handle

    tap(cores["tracker_ev"], "ev", shadow)
    tap(cores["tracker_depth"], "depth")
    frames: list[CameraFrame] = []
    result, _ = fly_in_process(cfg, on_frame=frames.append, cores=cores)
    plan = cores["planner"].plan
    commit_s = plan.t_start_s if plan is not None else float("inf")
    bin_s = cfg.perception.snn.bin_us * 1e-6
    scored = [f for f in frames if f.gate_fully_in_view and f.gate_box is not None and f.header.stamp_s >= WARM_UP_S]
    out: dict = {"depth_m": depth_m, "seed": seed, "success": result.success, "commit_s": commit_s, "frames_rendered": len(frames)}
    for name, dets in seen.items():
        src = np.array([d.header.source_stamp_s for d in dets])
        slots = []
        for f in scored:
            t = f.header.stamp_s
            if name == "depth":
                if f.depth_m is None:
                    continue
                hit = np.flatnonzero(np.abs(src - t) < 1e-9) if src.size else []
            else:
                hit = np.flatnonzero((src <= t + 1e-9) & (src > t - bin_s)) if src.size else []
            box = dets[int(hit[-1])].box if len(hit) else None
            slots.append((t, t >= commit_s, 0.0 if box is None else iou(box, f.gate_box)))
        out[name] = _scores(slots)
    return out


def evaluate_in_flight(depths_m=INFLIGHT_DEPTHS_M, seed: int = 0, progress: bool = False) -> dict:
    """`eval tracking --in-flight`: per tracker the mean IoU over all scored frames of the
    flights (EV also without compensation), and per depth each flight's scores."""
    from tqdm import tqdm

    flights = [inflight_flight(d, seed) for d in tqdm(depths_m, desc="flights", disable=not progress)]

    def pooled(name: str, key: str = "mean_iou") -> float | None:
        parts = [(f[name][key], f[name]["frames" + key[len("mean_iou"):]]) for f in flights if f[name][key] is not None]
        n = sum(w for _, w in parts)
        return sum(v * w for v, w in parts) / n if n else None

    ev = {k: pooled("ev", k) for k in ("mean_iou", "mean_iou_hover", "mean_iou_flight")}
    ev.update({f"{k}_uncompensated": pooled("ev_uncompensated", k) for k in ("mean_iou", "mean_iou_hover", "mean_iou_flight")})
    depth = {k: pooled("depth", k) for k in ("mean_iou", "mean_iou_hover", "mean_iou_flight")}
    return {"in_flight": True, "seed": seed, "ev": ev, "depth": depth, "flights": flights}


def summary_lines(report: dict) -> list[str]:
    """`evaluate_in_flight`'s report for a person."""
    fmt = lambda x: "-" if x is None else f"{x:.3f}"  # noqa: E731
    lines = [f"{'depth':>5} {'EV':>6} {'EV raw':>6} {'Depth':>6}   in flight: {'EV':>6} {'EV raw':>6} {'Depth':>6} (frames)"]
    for f in report["flights"]:
        lines.append(f"{f['depth_m']:>4g}m {fmt(f['ev']['mean_iou']):>6} {fmt(f['ev_uncompensated']['mean_iou']):>6} {fmt(f['depth']['mean_iou']):>6}"
                     f"   {'':>10} {fmt(f['ev']['mean_iou_flight']):>6} {fmt(f['ev_uncompensated']['mean_iou_flight']):>6} "
                     f"{fmt(f['depth']['mean_iou_flight']):>6} ({f['ev']['frames_flight']})")
    e, d = report["ev"], report["depth"]
    lines.append(f"  all {fmt(e['mean_iou']):>6} {fmt(e['mean_iou_uncompensated']):>6} {fmt(d['mean_iou']):>6}"
                 f"   {'':>10} {fmt(e['mean_iou_flight']):>6} {fmt(e['mean_iou_flight_uncompensated']):>6} {fmt(d['mean_iou_flight']):>6}")
    lines.append("EV raw: the same events without ego-motion compensation (the paper's tracker)")
    return lines
