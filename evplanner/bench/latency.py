"""Every tracker's perception latency, live, stage by stage (`evplanner bench latency`).

Realtime flights over the Zenoh services, each service its own process. Every tracker runs on
every flight (the planner flies on one; each flies `flights` of them); a subscriber on `track/*` stands where the planner does
and timestamps each detection's arrival, which gives the last hop. Every other stage comes with
the detection (`StageTimes`). A detection's end-to-end latency is the time from the scene it saw
to its arrival: the render, the sensor's own delay (the depth camera's readout, the event
frame's wait) and the wall clock from the frame's publication to the arrival.
"""

from __future__ import annotations

import time

import numpy as np

from evplanner.config import Clock
from evplanner.io.stages import plot_cdf, stage_table
from evplanner.stats import percentiles
from evplanner.trackers import PERCEIVING, TRACKER

def _summary(values: list[float]) -> dict:
    ms = [v * 1e3 for v in values]
    return {**percentiles(ms, (50, 90, 99)), "mean": float(np.mean(ms)) if ms else None, "n": len(ms)}


def _fly_realtime(p, cfg) -> dict:
    """One realtime flight on pipeline `p`: its outcome and health as a row."""
    outcome = p.fly(cfg, clock=Clock.REALTIME)
    r = outcome.result
    return {
        "tracker": cfg.tracker, "seed": cfg.seed, "flight": outcome.header.flight, "success": bool(r and r.success), "rtf": outcome.rtf,
        **p.health(outcome, cfg), "detections_used": r.detections_used if r else 0, "hover_time_s": r.hover_time_s if r else None,
        "energy_j": r.energy_j if r else None, "sim_time_s": r.sim_time_s if r else None,
    }


def latency_benchmark(flights: int = 3, plot_path: str | None = None, depth_m: float = 4.0, warmup: int = 0, keep_samples: bool = False) -> dict:
    """`flights` realtime flights per tracker (seeds 0..flights-1); per tracker and stage p50/p90/p99
    over the detections with a box (the ones a lockstep flight charges). `warmup` flights go
    first and are not counted (the pipeline's first flight pays for its processes' cold start).
    `keep_samples`: also `samples_s`, each stage's seconds per detection, per tracker (what
    `--calibrate` writes)."""
    import msgspec
    import zenoh

    from evplanner.bus import key, zenoh_config
    from evplanner.config import FlightConfig
    from evplanner.messages import Detection, decode
    from evplanner.runtime.pipeline import Pipeline
    from evplanner.scenario import Scenario

    got: list[tuple[int, bytes]] = []
    runs = []
    with Pipeline(run_id="bench-latency", perception=True, procs=True) as p:
        session = zenoh.open(zenoh_config("client", connect=[p.endpoint]))
        try:
            sub = session.declare_subscriber(key(p.run_id, "track/*"), lambda s: got.append((time.time_ns(), s.payload.to_bytes())))
            time.sleep(0.5)
            for seed in range(warmup):
                _fly_realtime(p, FlightConfig(tracker="ev", seed=1000 + seed, scenario=msgspec.structs.replace(Scenario(), depth_m=depth_m)))
            for tracker in PERCEIVING:
                for seed in range(flights):
                    runs.append(_fly_realtime(p, FlightConfig(tracker=tracker, seed=seed, scenario=msgspec.structs.replace(Scenario(), depth_m=depth_m))))
            time.sleep(0.5)
            sub.undeclare()
        finally:
            session.close()
    dets = [(t, decode(b, Detection)) for t, b in got]
    flight_ids = {r["flight"] for r in runs}
    stages = {tr: stage_table([(t, d) for t, d in dets if d.tracker == tr and d.box is not None and d.header.flight in flight_ids]) for tr in PERCEIVING}
    out: dict = {"flights": runs, "stages_ms": {tr: {s: _summary(v) for s, v in by.items()} for tr, by in stages.items()}}
    if keep_samples:
        out["samples_s"] = stages
    if plot_path:
        out["plot"] = plot_cdf(stages, plot_path)
    ends = [(TRACKER[tr].label, out["stages_ms"][tr]["total_s"]) for tr in PERCEIVING]
    out["summary"] = (
        "end to end p50/p90/p99: " + ", ".join(f"{label} {e['p50'] or 0:.1f}/{e['p90'] or 0:.1f}/{e['p99'] or 0:.1f} ms ({e['n']} detections)" for label, e in ends)
        + f"; rtf {', '.join(format(r['rtf'], '.2f') for r in runs)}; {_behind_line(runs)}"
    )
    return out


def _drops(run: dict) -> int:
    return sum(run["dropped"].values())


def _behind_line(runs: list[dict]) -> str:
    """How many flights fell behind, and which (with their late ticks and drops)."""
    late = [f"{x['tracker']}{x['seed']} ({x['late_ticks']} late ticks, max {x['max_late_ms']:.1f} ms at {x['max_late_at_s']:.2f} s, {_drops(x)} dropped"
            + (f", {', '.join(x['unreported'])} unreported" if x["unreported"] else "") + f", {x.get('cpu_steal_pct', 0.0):.1f} % CPU stolen)"
            for x in runs if x["behind"]]
    return f"{len(late)}/{len(runs)} flights fell behind" + (f": {'; '.join(late)}" if late else "")


def realtime_benchmark(flights: int = 5, record: str | None = None, rrd: str | None = None, velocity_model: str = "pgnn",
                       trackers: tuple[str, ...] = PERCEIVING, force: bool = False) -> dict:
    """`flights` realtime flights of each of `trackers` (seeds 0..flights-1) on one pipeline of
    processes with the default camera (120 Hz events, 30 Hz depth and frames), every tracker, the pgnn
    service, and the recorder (`record`: an MCAP path) and viewer (`rrd`) when given: per flight
    rtf, late ticks, drops by stage, behind, success and detections used; the median rtf per tracker.
    `behind_flights` names the flights that fell behind (`evplanner bench realtime` then fails)."""
    import statistics

    from evplanner.config import FlightConfig, Learned, parse_velocity_model
    from evplanner.runtime.pipeline import Pipeline

    runs = []
    pgnn = isinstance(parse_velocity_model(velocity_model), Learned)
    with Pipeline(run_id="bench-realtime", perception=True, procs=True, pgnn=pgnn, record_path=record, rrd_path=rrd, record_force=force) as p:
        for tracker in trackers:
            for seed in range(flights):
                runs.append(_fly_realtime(p, FlightConfig(tracker=tracker, seed=seed, velocity_model=velocity_model)))
    med = {tr: statistics.median(x["rtf"] for x in runs if x["tracker"] == tr) for tr in trackers}
    out = {"flights": runs, "median_rtf": med, "recorder": record is not None, "viewer": rrd is not None,
           "all_succeeded": all(x["success"] for x in runs), "dropped": sum(_drops(x) for x in runs),
           "late_ticks": sum(x["late_ticks"] for x in runs), "max_late_ms": max(x["max_late_ms"] for x in runs),
           "behind_flights": [f"{x['tracker']}{x['seed']}" for x in runs if x["behind"]],
           "cpu_steal_pct": {"median": statistics.median(x.get("cpu_steal_pct", 0.0) for x in runs), "max": max(x.get("cpu_steal_pct", 0.0) for x in runs)},
           "cpu_wake_latency_held": all(x.get("cpu_wake_latency_us", -1) >= 0 for x in runs)}
    out["summary"] = (
        f"realtime, recorder {'on' if record else 'off'}, viewer {'on' if rrd else 'off'}: median rtf "
        + ", ".join(f"{'EV' if tr == 'ev' else 'Depth'} {m:.3f}" for tr, m in med.items())
        + f"; {sum(x['success'] for x in runs)}/{len(runs)} succeeded; {_behind_line(runs)}; CPU stolen by the hypervisor "
        + f"median {out['cpu_steal_pct']['median']:.1f} %, max {out['cpu_steal_pct']['max']:.1f} %"
        + ("" if out["cpu_wake_latency_held"] else " (CPU wake-up latency not held: EVP_WAKE_LATENCY_US=off, or no write access to /dev/cpu_dma_latency; the sim's log says which)") + "; rtf per flight "
        + ", ".join(f"{x['tracker']}{x['seed']} {x['rtf']:.3f}" for x in runs)
    )
    return out
