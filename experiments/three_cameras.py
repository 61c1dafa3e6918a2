"""The event camera, the depth camera and the frame camera on the same flights: each tracker's
IoU against the recorded ground truth and its detection age at 2-6 m, from `compare` on
recordings of one pipeline of processes.

Every tracker runs on every perceiving flight (the planner flies on one of them), so each flight
scores all three. At each depth the flight is flown once on each tracker (seeds 0, 1, 2), in
lockstep (ages charged as `fly` charges them: the sensor's model plus the live calibration's wall
part; the frame camera, which the shipped calibration has no rows of, its model figures) and in
realtime (ages measured on the wall clock for all three alike).

    python experiments/three_cameras.py -o docs/three-cameras-<date>.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from evplanner.config import Clock, FlightConfig
from evplanner.experiments.compare import compare
from evplanner.machine import record as machine_record
from evplanner.runtime.pipeline import Pipeline
from evplanner.scenario import Scenario
from evplanner.trackers import PERCEIVING

DEPTHS_M = (2.0, 3.0, 4.0, 5.0, 6.0)
GATE_Y_M = 0.5
"""The ring starts near the image centre, so every depth has frames with it fully in view (IoU is
scored on those)."""


def fly_all(clock: Clock, path: Path) -> list[dict]:
    flights = []
    with Pipeline(run_id=f"three-{clock}", perception=True, procs=True, record_path=str(path)) as p:
        for depth_m in DEPTHS_M:
            for seed, tracker in enumerate(PERCEIVING):
                cfg = FlightConfig(scenario=Scenario(depth_m=depth_m, gate_y_m=GATE_Y_M), tracker=tracker, seed=seed)
                outcome = p.fly(cfg, clock, timeout_s=120.0)
                r = outcome.result
                flights.append({"depth_m": depth_m, "tracker": tracker, "seed": seed, "success": bool(r and r.success),
                                "energy_j": r and r.energy_j, "reason": outcome.reason})
    return flights


def summarise(rows: list[dict], flights: list[dict]) -> dict:
    """Per depth and tracker, over the flights at that depth: the mean of each flight's mean IoU,
    the median of its age p50 and the largest age p90, the detection rate."""
    out: dict = {}
    for i, f in enumerate(flights):
        f["flight"] = i
    depth_of = {f["flight"]: f["depth_m"] for f in flights}
    if any(r["flown"] != flights[r["flight"]]["tracker"] for r in rows):
        raise SystemExit("the recording's flights are not the ones flown, in order")
    for depth_m in DEPTHS_M:
        for tracker in PERCEIVING:
            rs = [r for r in rows if r["tracker"] == tracker and depth_of.get(r["flight"]) == depth_m]
            ious = [r["mean_iou"] for r in rs if r["mean_iou"] is not None]
            out.setdefault(f"{depth_m:g}", {})[tracker] = {
                "flights": len(rs), "mean_iou": statistics.fmean(ious) if ious else None, "min_flight_iou": min(ious) if ious else None,
                "age_p50_ms": statistics.median(r["age_ms"]["p50"] for r in rs) if rs else None,
                "age_p90_ms": max(r["age_ms"]["p90"] for r in rs) if rs else None,
                "rate_hz": statistics.median(r["rate_hz"] for r in rs) if rs else None,
            }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", required=True)
    a = ap.parse_args()
    report: dict = {"what": __doc__.split("\n\n")[0].replace("\n", " "), "depths_m": DEPTHS_M, "gate_y_m": GATE_Y_M,
                    "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()), "machine": machine_record(), "clocks": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for clock in (Clock.LOCKSTEP, Clock.REALTIME):
            t0 = time.perf_counter()
            path = Path(tmp) / f"{clock}.mcap"
            flights = fly_all(clock, path)
            rows = compare([path], Path(tmp) / f"cmp-{clock}")["rows"]
            keep = ("flight", "tracker", "flown", "detections", "rate_hz", "age_ms", "mean_iou", "lateral_error_m")
            report["clocks"][str(clock)] = {"wall_s": time.perf_counter() - t0, "flights": flights, "by_depth": summarise(rows, flights),
                                            "rows": [{k: r[k] for k in keep} for r in rows]}
    Path(a.output).write_text(json.dumps(report, indent=1) + "\n")
    for clock, c in report["clocks"].items():
        print(f"{clock}: {sum(f['success'] for f in c['flights'])}/{len(c['flights'])} flights succeeded")
        for depth, by in c["by_depth"].items():
            print(f"  {depth} m: " + "; ".join(f"{t} IoU {v['mean_iou'] or 0:.3f} age p50 {v['age_p50_ms'] or 0:.1f} ms" for t, v in by.items()))


if __name__ == "__main__":
    main()
