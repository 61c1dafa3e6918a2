"""`evplanner bench best`: the best known flight against the centre-crossing reference, and
whether it is a local optimum in the simulator (seeded perturbations of it, flown in the same loop).

Resumable: each point's figures are appended to `<out>.points.jsonl` as they land, and a rerun
with the same output flies only the points that file lacks.
"""

from __future__ import annotations

import json
import platform
import statistics
import time
from pathlib import Path

import msgspec

from evplanner.config import FlightConfig
from evplanner.scenario import NO_VARIATION, Scenario

D4_Y2_RUN1 = {"start": "d4/y2", "run": 1}
"""The reference case: start d4/y2, run 1 (variant 1 mod variants, seed 1: drone y 2, ring y 1, moving -y)."""
ISSUE_OFF_CENTRE_J = 264.9
"""An off-centre flight of the planner there (its path aimed 0.45 m off the ring's centre): the
best known flight must not cost more."""
BASELINE_ROWS = "results/energy/flights.jsonl"


def machine() -> dict:
    """CPU model, ISA flags and library versions of this machine (beside every committed figure)."""
    from evplanner.machine import record

    return {**record(), "python": platform.python_version()}


def energy_points(rows_path: str = BASELINE_ROWS) -> list[dict]:
    """The distinct start configurations of the energy experiment's reference rows ('limit', the
    centre-crossing search's figure, or 'best'), with the committed figure and the runs that fly each."""
    points: dict[tuple, dict] = {}
    for line in Path(rows_path).read_text().splitlines():
        r = json.loads(line)
        if r.get("tracker") not in ("limit", "best"):
            continue
        key = (r["start"], r["depth_m"], r["drone_y_m"], r["gate_y_m"], r["gate_direction"], r["gate_speed_m_s"])
        p = points.setdefault(key, {"start": r["start"], "depth_m": r["depth_m"], "drone_y_m": r["drone_y_m"], "gate_y_m": r["gate_y_m"],
                                    "gate_direction": r["gate_direction"], "gate_speed_m_s": r["gate_speed_m_s"], "runs": [],
                                    "committed_reference_j": r["energy_j"], "committed_reference": r["tracker"]})
        p["runs"].append(r["run"])
    for p in points.values():
        p["runs"].sort()
    return sorted(points.values(), key=lambda p: (p["depth_m"], p["drone_y_m"], min(p["runs"])))


def _scenario(p: dict) -> Scenario:
    return Scenario(p["depth_m"], p["drone_y_m"], p["gate_y_m"], p["gate_speed_m_s"], int(p["gate_direction"]))


def _point(p: dict, base: FlightConfig) -> tuple[dict, dict]:
    from evplanner.experiments.best import best_flight, centre_crossing_search

    sc = _scenario(p)
    t0 = time.perf_counter()
    old = centre_crossing_search(sc, base=base)
    b = best_flight(sc, base)
    fields = ("success", "energy_j", "model_energy_j", "model_vs_flown", "crossing_offset_m", "t_cross_s", "t_end_s", "min_clearance_m",
              "max_tracking_error_m", "saturated_fraction", "solver_status", "solve_s", "segment", "clearance_m")
    row = {**p, **{k: b.get(k) for k in fields}, "candidates": b["candidates"], "centre_crossing_j": old["energy_j"],
           "centre_crossing_speed_m_s": old["speed_m_s"], "wall_s": time.perf_counter() - t0}
    ref = row["committed_reference_j"] if p["committed_reference"] == "limit" else None
    row["ratio_to_centre_crossing"] = None if not (b["success"] and old["energy_j"]) else b["energy_j"] / old["energy_j"]
    row["ratio_to_committed_reference"] = None if not (b["success"] and ref) else b["energy_j"] / ref
    row["at_or_below_old_figure"] = bool(b["success"] and old["energy_j"] and b["energy_j"] <= min(old["energy_j"], ref or float("inf")))
    return row, b


def best_benchmark(points: str = "all", perturbations: int = 50, seed: int = 0, out: str | None = None, rows_path: str = BASELINE_ROWS,
                   progress: bool = False) -> dict:
    """Per start configuration the best known flight vs the centre-crossing search (flown in this
    run, and the committed figure); at d4/y2 run 1, `perturbations` seeded perturbations of it."""
    from tqdm import tqdm

    from evplanner.experiments.best import BestParams, perturbed_flights

    from evplanner.errors import ConfigError

    base = FlightConfig(variation=NO_VARIATION)  # per start point, in its nominal world: the world the reference figures were flown in
    try:
        all_points = energy_points(rows_path)
    except OSError as e:
        raise ConfigError(f"{rows_path}: cannot read the energy experiment's rows ({e.strerror})") from None
    target = next((p for p in all_points if p["start"] == D4_Y2_RUN1["start"] and D4_Y2_RUN1["run"] in p["runs"]), None)
    if target is None:
        raise ConfigError(f"{rows_path} has no 'limit' or 'best' row for d4/y2 run 1")
    chosen = all_points if points == "all" else [target] if points == "d4/y2" else [p for p in all_points if p["start"] == points]
    if not chosen:
        raise ConfigError(f"no energy start point {points!r} (all, or one of d2/y-2 .. d6/y2)")
    sink = Path(out + ".points.jsonl") if out else None
    done = {}
    if sink is not None and sink.exists():
        for line in sink.read_text().splitlines():
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                continue
            done[r["key"]] = r
    order = [target] + [p for p in chosen if p is not target] if target in chosen else chosen
    rows = []
    for p in tqdm(order, desc="bench best", unit="point", disable=not progress):
        key = f"{p['start']}|{p['gate_y_m']}|{p['gate_direction']}"
        want_perturb = p is target and perturbations > 0
        if key in done and (not want_perturb or done[key].get("perturbations") is not None):
            rows.append(done[key])
            continue
        row, b = _point(p, base)
        row["key"] = key
        if want_perturb and b["success"]:
            row["perturbations"] = perturbed_flights(_scenario(p), b, perturbations, seed, base, BestParams())
        rows.append(row)
        if sink is not None:
            with open(sink, "a") as f:
                f.write(json.dumps(row, default=float) + "\n")
    return summarise(rows, target, perturbations, seed, points)


def summarise(rows: list[dict], target: dict, perturbations: int, seed: int, points: str) -> dict:
    from evplanner.experiments.best import BestParams
    from evplanner.io.recording import code_revision

    t = next((r for r in rows if r["start"] == target["start"] and r["gate_y_m"] == target["gate_y_m"]
              and r["gate_direction"] == target["gate_direction"]), {"success": False, "energy_j": None})
    pert = t.get("perturbations") or []
    ratios = [q["ratio_to_best"] for q in pert if q["success"]]
    dist = None
    if ratios:
        qs = statistics.quantiles(ratios, n=4) if len(ratios) > 1 else [ratios[0]] * 3
        dist = {"n": len(pert), "successes": len(ratios), "median": statistics.median(ratios), "q1": qs[0], "q3": qs[2],
                "stdev": statistics.stdev(ratios) if len(ratios) > 1 else 0.0, "min": min(ratios), "max": max(ratios),
                "best_beaten_by_at_most_0.5_percent": min(ratios) >= 0.995}
    ok = [r for r in rows if r["success"]]
    by_start: dict[str, list[dict]] = {}
    for r in rows:
        by_start.setdefault(r["start"], []).append(r)
    return {
        "benchmark": "best", "points": points, "seed": seed, "perturbations": perturbations,
        "config": {"best_params": msgspec.structs.asdict(BestParams()), "perturbation": {"crossing_m": 0.1, "time_fraction": 0.05},
                   "baseline": "centre-crossing search flown in this run (old `eval limit`), and the committed 'limit' row"},
        "machine": machine(), "commit": code_revision(), "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "d4_y2_run1": {k: t.get(k) for k in ("success", "energy_j", "model_energy_j", "model_vs_flown", "crossing_offset_m", "t_cross_s",
                                               "min_clearance_m", "centre_crossing_j", "committed_reference_j", "solve_s")},
        "d4_y2_run1_at_or_below_264_9_j": bool(t["success"] and t["energy_j"] <= ISSUE_OFF_CENTRE_J),
        "perturbation_ratio": dist,
        "configurations": len(rows), "successes": len(ok),
        "start_points": len(by_start),
        "start_points_all_at_or_below_old_figure": sorted(s for s, rs in by_start.items() if all(r["at_or_below_old_figure"] for r in rs)),
        "model_vs_flown": {"median": statistics.median([r["model_vs_flown"] for r in ok]), "min": min(r["model_vs_flown"] for r in ok),
                           "max": max(r["model_vs_flown"] for r in ok)} if ok else None,
        "ratio_to_centre_crossing": {"median": statistics.median([r["ratio_to_centre_crossing"] for r in ok]),
                                     "min": min(r["ratio_to_centre_crossing"] for r in ok),
                                     "max": max(r["ratio_to_centre_crossing"] for r in ok)} if ok else None,
        "rows": [{k: v for k, v in r.items() if k != "perturbations"} for r in rows],
        "perturbation_flights": pert,
    }


def summary_line(report: dict) -> str:
    """`best_benchmark`'s report in one line: the d4/y2 run 1 best flight's energy and the start points at or below the centre-crossing figure."""
    e = report["d4_y2_run1"]["energy_j"]
    return (f"best known flight at d4/y2 run 1: {'not flown' if e is None else f'{e:.1f} J flown'}; "
            f"{len(report['start_points_all_at_or_below_old_figure'])} of {report['start_points']} start points at or below the old figure")
