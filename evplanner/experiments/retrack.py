"""Replaying a recording's sensor data through the trackers (`evplanner retrack`).

Per flight in the recording (a `ctl/reset` starts one): the recorded depth frames and event
batches go through fresh EV and depth tracker cores built from the recorded flight config, in
lockstep order (tick, then the tracker's input order), so a recording of a lockstep flight gives
back exactly the detections recorded live (`identical` counts them). Each detection is scored
against the recorded ground truth: IoU with the sim's projected box at the nearest camera frame
where the ring is fully in view, lateral error against the recorded gate Y while the drone
hovers (in flight the ring grows past the image), and its latency.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from evplanner.config import Clock
from evplanner.messages import CameraFrame, Detection, Reset, SimState, lockstep_part
from evplanner.io.recording import Truncation, read_messages, stream_suffix
from evplanner.stats import percentiles
from evplanner.trackers import PERCEIVING, SENSOR_ROWS, TRACKER_ROWS


def truncation_warning(path, t: Truncation) -> str:
    return (f"{path} ended early (not a complete MCAP file: {t.error}): scored only the {t.messages} complete messages in its "
            f"{t.size_bytes / 1e6:.2f} MB, so its last flight may be cut short (evplanner recover salvages the file)")


def retrack(path: str | Path) -> dict:
    """Per flight and tracker: detections, how many are as recorded, IoU, lateral error, latency;
    `sim_time_s` (the flights' sim time), `wall_time_s` (this run, reading the file included) and
    `setup_s` (before it: loading the trackers' compiled kernels, once per process). `complete`:
    False for a file that ended early, scored as far as it goes (`warnings` says how far)."""
    from evplanner.dataflow.graph import ROLES, TRACKER_NODES
    from evplanner.dataflow.serve import warm_up
    from evplanner.tracking.snn import iou

    sensed = {s.output for s in SENSOR_ROWS}
    wanted = {"ctl/reset", "sim/frame", "sim/state", *sensed, *(t.output for t in TRACKER_ROWS)}
    setup0 = time.perf_counter()
    for name in TRACKER_NODES.values():
        warm_up(ROLES[name].make)
    wall0 = time.perf_counter()
    flights: dict[int, dict] = {}
    truncated: list[Truncation] = []
    for rec in read_messages(path, tolerate_truncation=True, truncated=truncated):
        suffix = stream_suffix(rec.topic)
        if suffix not in wanted:
            continue
        m = rec.decoded()
        if isinstance(m, Reset):
            flights[m.header.seq] = {"config": m.config, "inputs": [], "frames": [], "states": [], "recorded": {t: [] for t in PERCEIVING}}
            continue
        f = flights.get(m.header.flight)
        if f is None:
            continue
        if suffix in sensed:
            f["inputs"].append((suffix, m))
        elif isinstance(m, CameraFrame):
            f["frames"].append((m.header.stamp_s, m.gate_box if m.gate_fully_in_view else None))
        elif isinstance(m, SimState):
            f["states"].append((m.header.stamp_s, m.gate_y_m, m.phase == "hover"))
        elif isinstance(m, Detection):
            f["recorded"][m.tracker].append(m)
    out = {"recording": str(path), "flights": {}, "sim_time_s": 0.0, "complete": not truncated, "warnings": [truncation_warning(path, t) for t in truncated]}
    for seq, f in flights.items():
        if not f["inputs"]:
            continue
        cfg = f["config"]
        report = {"tracker_flown": cfg.tracker}
        frame_t = np.array([t for t, _ in f["frames"]])
        states = sorted(set(f["states"]))
        st_t, st_y = np.array([t for t, _, _ in states]), np.array([y for _, y, _ in states])
        hover_end_s = max((t for t, _, hovering in states if hovering), default=0.0)
        out["sim_time_s"] += float(st_t[-1] - st_t[0]) if st_t.size else 0.0
        for name in PERCEIVING:
            role = ROLES[TRACKER_NODES[name]]
            core = role.make(cfg, Clock.LOCKSTEP)
            ins = sorted((p for p in f["inputs"] if p[0] in role.data), key=lambda p: role.tick_order(p[0], p[1].header))
            dets = [d for stream, m in ins for _, d in core.handle(m)]
            ious, lateral = [], []
            for d in dets:
                src = d.header.source_stamp_s
                if frame_t.size:
                    box = f["frames"][int(np.argmin(np.abs(frame_t - src)))][1]
                    if box is not None and d.box is not None:
                        ious.append(iou(d.box, box))
                if d.gate_y_m is not None and st_t.size and src <= hover_end_s:
                    lateral.append(abs(d.gate_y_m - float(np.interp(src, st_t, st_y))))
            recorded = [lockstep_part(d) for d in f["recorded"][name]]
            report[name] = {
                "detections": len(dets),
                "recorded_detections": len(recorded),
                "identical": sum(a == b for a, b in zip((lockstep_part(d) for d in dets), recorded)),
                "mean_iou": float(np.mean(ious)) if ious else None,
                "lateral_error_m": float(np.mean(lateral)) if lateral else None,
                "latency_ms": percentiles([(d.header.stamp_s - d.header.source_stamp_s) * 1e3 for d in dets]),
                "compute_ms": percentiles([d.compute_time_s * 1e3 for d in dets]),
            }
        out["flights"][str(seq)] = report
    out["wall_time_s"] = time.perf_counter() - wall0
    out["setup_s"] = wall0 - setup0
    out["rtf"] = out["sim_time_s"] / max(out["wall_time_s"], 1e-9)
    return out


def summary_lines(report: dict) -> list[str]:
    """`retrack`'s report for a person: per flight and tracker, detections (how many as recorded),
    mean IoU, lateral error and latency."""
    lines = []
    for seq, f in report["flights"].items():
        for name in (t for t in PERCEIVING if t in f):
            r = f[name]
            iou_txt = "-" if r["mean_iou"] is None else f"{r['mean_iou']:.3f}"
            lat_txt = "-" if r["lateral_error_m"] is None else f"{r['lateral_error_m']:.3f} m"
            lat = r["latency_ms"]
            lines.append(f"flight {seq} ({f['tracker_flown']}) {name:>5}: {r['detections']} detections ({r['identical']}/{r['recorded_detections']} as recorded), "
                         f"mean IoU {iou_txt}, lateral {lat_txt}, latency p50/p99 {lat['p50'] or 0:.1f}/{lat['p99'] or 0:.1f} ms")
    return lines
