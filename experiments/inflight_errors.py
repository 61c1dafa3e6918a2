"""How wrong each tracker's gate Y is once the drone flies: the error of every detection the
planner received after its commit, against the ring's true Y at the detection's source time, in
windows of sim time. Whole-flight perception, lockstep, in process, at 3 and 4 m. Beside it, the
4 m flight with and without a late maneuver (the ring turns at 1.2 s to -2.5 m/s), hover-only
against whole-flight, for each tracker: success, replans, crossing offset, energy, wall time.

It measures why whole-flight perception is not yet the default: without ego-motion compensation
the event camera's view of the moving scene swamps the ring's own events.

    python experiments/inflight_errors.py -o docs/inflight-errors-<date>.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from evplanner.dataflow.flight import fly_in_process
from evplanner.dataflow.planner import PlannerCore
from evplanner.experiments.flights import flight_config
from evplanner.machine import record as machine_record
from evplanner.messages import Detection
from evplanner.tracking.params import PerceptionSpan
from evplanner.world.gate import GateManeuver

WINDOWS_S = ((0.0, 0.6), (0.6, 1.0), (1.0, 1.3), (1.3, 1.5), (1.5, 1.7), (1.7, 2.5))


def flight_errors(tracker: str, depth_m: float, seed: int) -> dict:
    cfg = flight_config(depth_m, 0.0, 2.0, 0.8, -1, tracker, 3.0, "public_code", seed, velocity_model="pgnn",
                        perception_span=PerceptionSpan.WHOLE_FLIGHT)
    planner, truth, errors = PlannerCore(cfg), cfg.world.gate_motion, []
    handle = planner.handle

    def watched(msg):
        if isinstance(msg, Detection) and msg.tracker == tracker and planner.plan is not None and msg.gate_y_m is not None:
            errors.append((msg.header.source_stamp_s, msg.gate_y_m - float(truth.y_m(msg.header.source_stamp_s))))
        return handle(msg)

    planner.handle = watched
    result = fly_in_process(cfg, cores={"planner": planner})[0]
    e = np.array(errors).reshape(-1, 2)
    windows = []
    for lo, hi in WINDOWS_S:
        m = (e[:, 0] >= lo) & (e[:, 0] < hi)
        windows.append({"from_s": lo, "to_s": hi, "detections": int(m.sum()),
                        "median_error_m": float(np.median(e[m, 1])) if m.any() else None,
                        "p90_abs_error_m": float(np.quantile(np.abs(e[m, 1]), 0.9)) if m.any() else None})
    return {"tracker": tracker, "depth_m": depth_m, "seed": seed, "success": result.success, "replans": result.replans,
            "crossing_offset_m": result.crossing_offset_m, "commit_s": planner.plan.t_start_s, "crossing_s": planner.plan.t_cross_s,
            "windows": windows}


def outcome(tracker: str, span: str, maneuver: GateManeuver | None) -> dict:
    cfg = flight_config(4.0, 0.0, 2.0, 0.8, -1, tracker, 3.0, "public_code", 0, velocity_model="pgnn", gate_maneuver=maneuver,
                        perception_span=PerceptionSpan(span))
    r = fly_in_process(cfg)[0]
    return {"tracker": tracker, "perception": span, "gate_maneuver": None if maneuver is None else [maneuver.t_s, maneuver.velocity_m_s],
            "success": r.success, "replans": r.replans, "crossing_offset_m": r.crossing_offset_m, "energy_j": r.energy_j,
            "maneuver_to_crossing_s": None if maneuver is None or r.crossing_time_s is None else r.crossing_time_s - maneuver.t_s,
            "sim_time_s": r.sim_time_s, "wall_time_s": r.wall_time_s}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", required=True)
    args = ap.parse_args()
    flights = [flight_errors(tracker, depth, seed) for tracker in ("ev", "depth") for depth in (3.0, 4.0) for seed in (0, 1)]
    outcomes = [outcome(t, span, m) for t in ("ev", "depth") for m in (None, GateManeuver(1.2, -2.5)) for span in ("hover-only", "whole-flight")]
    out = {"what": __doc__.splitlines()[0], "machine": machine_record(), "flights": flights, "outcomes": outcomes}
    Path(args.output).write_text(json.dumps(out, indent=1) + "\n")
    for f in flights:
        print(f["tracker"], f["depth_m"], f["seed"], f["success"], f["replans"],
              " ".join(f"{w['median_error_m']:+.2f}" if w["median_error_m"] is not None else "-" for w in f["windows"]))
    for o in outcomes:
        print(o["tracker"], o["perception"], o["gate_maneuver"], o["success"], o["replans"], f"{o['crossing_offset_m'] or float('nan'):.3f}",
              f"{o['wall_time_s'] / o['sim_time_s']:.2f} wall/sim")


if __name__ == "__main__":
    main()
