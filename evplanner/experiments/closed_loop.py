"""The closed-loop comparison: every start configuration of the paper's table, flown by `oracle`,
`ev` and `depth` over the Zenoh services in lockstep (`evplanner eval closed-loop`).

Each worker process runs its own private pipeline (router + services) and flies its share of the
(scenario, seed) jobs with every tracker, so all trackers fly the same scenarios and seeds. The
camera stops once the planner has committed (`camera_after_commit=False`): the flight is the
same (the planner commits once) at a fraction of the rendering.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp

import msgspec
import numpy as np

from evplanner.config import FlightConfig, Learned, parse_velocity_model
from evplanner.errors import ConfigError
from evplanner.scenario import paper_scenarios
from evplanner.tracking.params import PerceptionParams

ROW_FIELDS = (
    "success", "collided", "crossed_inside", "crossing_offset_m", "energy_j", "hover_energy_j", "flight_energy_j",
    "hover_time_s", "perception_time_s", "t_traj_s", "detections_used", "detection_latency_ms_p50",
    "detection_latency_ms_p99", "min_clearance_m", "timed_out", "velocity_model", "v_pred_m_s", "velocity_fallback", "t_traj_lengthened",
)


def _fly_jobs(jobs: list[tuple[str, dict, int]], trackers: tuple[str, ...], velocity_model: str = "fixed") -> list[dict]:
    from evplanner.runtime.pipeline import Pipeline
    from evplanner.scenario import Scenario

    rows = []
    with Pipeline(perception=True, pgnn=isinstance(parse_velocity_model(velocity_model), Learned)) as p:
        for name, scenario, seed in jobs:
            sc = msgspec.convert(scenario, Scenario)
            for tracker in trackers:
                cfg = FlightConfig(scenario=sc, tracker=tracker, seed=seed, perception=PerceptionParams(camera_after_commit=False), velocity_model=velocity_model)
                r = p.fly(cfg).result
                rows.append({"config": name, "tracker": tracker, "seed": seed, "depth_m": sc.depth_m, "drone_y_m": sc.drone_y_m,
                             "gate_y_m": sc.gate_y_m, "gate_direction": sc.gate_direction,
                             **{k: getattr(r, k) for k in ROW_FIELDS}})
    return rows


def run_closed_loop(
    seeds: int = 1, trackers=("oracle", "ev", "depth"), workers: int = 1, gate_speed_m_s: float = 0.8, progress: bool = False, velocity_model: str = "fixed",
    configs: tuple[str, ...] = (), max_per_config: int | None = None,
) -> dict:
    """`configs`: only these start configurations (e.g. `d2/row0`); `max_per_config`: only the first
    that many of each configuration's flights (sign and direction variants)."""
    from tqdm import tqdm

    trackers = tuple(trackers)
    table = paper_scenarios(gate_speed_m_s)
    unknown = sorted(set(configs) - {name for name, _ in table})
    if unknown:
        raise ConfigError(f"unknown configuration(s) {', '.join(unknown)} (the table has {', '.join(dict.fromkeys(n for n, _ in table))})")
    taken: dict[str, int] = {}
    chosen = []
    for name, sc in table:
        if (not configs or name in configs) and (max_per_config is None or taken.get(name, 0) < max_per_config):
            taken[name] = taken.get(name, 0) + 1
            chosen.append((name, sc))
    jobs = [(name, msgspec.structs.asdict(sc), seed) for name, sc in chosen for seed in range(seeds)]
    chunks = [jobs[i : i + max(1, seeds)] for i in range(0, len(jobs), max(1, seeds))]
    rows: list[dict] = []
    bar = tqdm(total=len(jobs) * len(trackers), desc="closed-loop flights (Zenoh, lockstep)", unit="flight", disable=not progress)
    if workers <= 1:
        for chunk in chunks:
            rows += _fly_jobs(chunk, trackers, velocity_model)
            bar.update(len(chunk) * len(trackers))
    else:
        with cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
            futures = [pool.submit(_fly_jobs, chunk, trackers, velocity_model) for chunk in chunks]
            for f in cf.as_completed(futures):
                done = f.result()
                rows += done
                bar.update(len(done))
    bar.close()
    rows.sort(key=lambda r: (r["config"], r["drone_y_m"], r["gate_y_m"], r["gate_direction"], r["seed"], trackers.index(r["tracker"])))
    return {"seeds": seeds, "gate_speed_m_s": gate_speed_m_s, "velocity_model": velocity_model, "trackers": list(trackers), "configurations": summarise(rows, trackers), "rows": rows}


ROW_KEY = ("config", "drone_y_m", "gate_y_m", "gate_direction", "seed", "tracker")


def compare_rows(rows: list[dict], reference: list[dict]) -> list[str]:
    """Every difference between flown rows and a reference run's (same flight = same `ROW_KEY`),
    field by field over the fields both have, exactly: lockstep flights are deterministic."""
    ref = {tuple(r[k] for k in ROW_KEY): r for r in reference}
    out = []
    for r in rows:
        key = tuple(r[k] for k in ROW_KEY)
        other = ref.get(key)
        if other is None:
            out.append(f"{key}: not in the reference")
            continue
        out += [f"{key} {f}: {r[f]!r} != reference {other[f]!r}" for f in ROW_FIELDS if f in other and r[f] != other[f]]
    return out


def summarise(rows: list[dict], trackers) -> list[dict]:
    """Per configuration and tracker: successes, mean energy of the successful flights, and
    whether `ev` is within one flight in ten of `oracle`."""
    out = []
    for name in dict.fromkeys(r["config"] for r in rows):
        entry: dict = {"config": name}
        for tr in trackers:
            mine = [r for r in rows if r["config"] == name and r["tracker"] == tr]
            ok = [r for r in mine if r["success"]]
            lat = [r["detection_latency_ms_p50"] for r in mine if r["detection_latency_ms_p50"] is not None]
            entry[tr] = {
                "flights": len(mine), "successes": len(ok), "success_rate": len(ok) / max(len(mine), 1),
                "energy_j_mean": float(np.mean([r["energy_j"] for r in ok])) if ok else None,
                "hover_time_s_mean": float(np.mean([r["hover_time_s"] for r in mine])) if mine else None,
                "detection_latency_ms_p50_mean": float(np.mean(lat)) if lat else None,
            }
        if "ev" in entry and "oracle" in entry:
            n = entry["ev"]["flights"]
            entry["ev_within_one_in_ten_of_oracle"] = entry["ev"]["successes"] >= entry["oracle"]["successes"] - n / 10
        out.append(entry)
    return out


def table_lines(report: dict, trackers) -> list[str]:
    """`run_closed_loop`'s report for a person: per configuration, each tracker's successes and mean
    energy, and whether EV is within one flight in ten of the oracle."""
    lines = []
    for c in report["configurations"]:
        cells = "  ".join(f"{t} {c[t]['successes']}/{c[t]['flights']} {c[t]['energy_j_mean'] or float('nan'):6.1f} J" for t in trackers)
        verdict = "" if "ev_within_one_in_ten_of_oracle" not in c else ("  ev ok" if c["ev_within_one_in_ten_of_oracle"] else "  EV WORSE")
        lines.append(f"{c['config']:>10}  {cells}{verdict}")
    return lines
