"""The stages a live tracker measures again when a recording is replayed through it, against the
recording's own: how close can `replay --through tracker_ev` come to the live figures?

The replay's tracker re-measures three stages (its inputs' hop from their publisher, its queue and
its compute); every other stage is carried by the recorded messages and comes back exactly. This
replays the shipped sample N times and writes, per run and flight, the p50 of each re-measured
stage, the sample's own p50s, and the spread of each: the evidence behind the 0-50 ms bound of
tests/test_compare.py (a millisecond-scale stage on a shared 2-core host varies more from one run
to the next than the 20 % the issue asked for, and the sample's own two flights differ as much).

    python experiments/replay_stages.py --runs 5 -o docs/replay-stages-<date>.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

from evplanner.experiments.compare import compare
from evplanner.machine import record as machine_record
from evplanner.runtime.through import replay_through

SAMPLE = Path(__file__).resolve().parents[1] / "recordings" / "samples" / "ev-depth-3m.mcap"
REMEASURED = ("sensor_hop_s", "queue_s", "compute_s")


def _p50s(rows: list[dict], recording: str) -> dict[int, dict[str, float]]:
    return {r["flight"]: {s: r["stages_ms"][s]["p50"] for s in REMEASURED}
            for r in rows if r["recording"] == recording and r["tracker"] == "ev"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--rate", type=float, default=0.0, help="replay --rate (a lockstep sample is paced by the tracker's acks)")
    ap.add_argument("-o", "--output", required=True)
    a = ap.parse_args()
    runs, live = [], None
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(a.runs):
            out = Path(tmp) / f"through-{i}.mcap"
            t0 = time.perf_counter()
            assert replay_through(SAMPLE, ["tracker_ev"], out, rate=a.rate)["identical"]
            rows = compare([SAMPLE, out], Path(tmp) / f"cmp-{i}")["rows"]
            live = _p50s(rows, SAMPLE.name)
            runs.append({"run": i, "wall_s": time.perf_counter() - t0, "p50_ms": _p50s(rows, out.name)})
    summary = {}
    for flight, ref in live.items():
        for s in REMEASURED:
            xs = [r["p50_ms"][flight][s] for r in runs]
            summary[f"flight{flight}.{s}"] = {"live_ms": ref[s], "replay_median_ms": statistics.median(xs), "replay_min_ms": min(xs),
                                              "replay_max_ms": max(xs), "median_over_live": statistics.median(xs) / ref[s],
                                              "within_20_percent": sum(abs(x / ref[s] - 1) <= 0.2 for x in xs)}
    flights = sorted(live)
    own = {s: max(live[f][s] for f in flights) / min(live[f][s] for f in flights) for s in REMEASURED}
    report = {"sample": SAMPLE.name, "runs": a.runs, "rate": a.rate, "machine": machine_record(), "load_average": os.getloadavg(), "live_p50_ms": live,
              "sample_flight_to_flight_ratio": own, "summary": summary, "per_run": runs,
              "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    Path(a.output).write_text(json.dumps(report, indent=1) + "\n")
    for k, v in summary.items():
        print(f"{k:24s} live {v['live_ms']:6.2f} ms  replay p50 {v['replay_median_ms']:6.2f} ms "
              f"[{v['replay_min_ms']:.2f}, {v['replay_max_ms']:.2f}]  within 20 %: {v['within_20_percent']}/{a.runs}")
    print("the sample's own flight-to-flight ratio (max/min):", {s: round(r, 2) for s, r in own.items()})


if __name__ == "__main__":
    main()
