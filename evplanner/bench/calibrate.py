"""The latency calibration, written and checked (`evplanner bench latency --calibrate --ks`).

`--calibrate` writes the live flights' per-stage samples (`tracking/latency.py`); `--ks` charges
lockstep detections from a calibration and compares their ages with the live ones: the two-sample
Kolmogorov-Smirnov distance per tracker, and their CDFs side by side.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import msgspec
import numpy as np

from evplanner.tracking.latency import build_calibration, load_calibration
from evplanner.trackers import PERCEIVING as TRACKERS


def ks_distance(a, b) -> float:
    """The two-sample Kolmogorov-Smirnov statistic: the largest gap between the empirical CDFs
    (scipy.stats.ks_2samp's statistic; numpy here, scipy is not a dependency)."""
    a, b = np.sort(np.asarray(a, float)), np.sort(np.asarray(b, float))
    if a.size == 0 or b.size == 0:
        raise ValueError("the KS distance needs samples on both sides")
    x = np.concatenate([a, b])
    return float(np.max(np.abs(np.searchsorted(a, x, side="right") / a.size - np.searchsorted(b, x, side="right") / b.size)))


class _Keep:
    """A tracker core whose detections with a box are kept (their charged age), as they go out."""

    def __init__(self, core, ages: list[float]):
        self.core, self.ages = core, ages

    def handle(self, msg):
        out = self.core.handle(msg)
        self.ages += [m.header.stamp_s - m.header.source_stamp_s for s, m in out if s.startswith("track/") and m.box is not None]
        return out


class _Tap:
    """A tracker core whose inputs are kept, in the order it handled them."""

    def __init__(self, core, inputs: list):
        self.core, self.inputs = core, inputs

    def handle(self, msg):
        self.inputs.append(msg)
        return self.core.handle(msg)


class _NoCommit:
    """A planner that never commits: the drone hovers and perception runs to the time limit."""

    plan = None

    def handle(self, msg):
        return []


def lockstep_ages(configs) -> dict[str, list[float]]:
    """Each tracker's charged detection ages (s) over lockstep in-process flights of `configs`
    (both trackers run on every flight, as in `bench latency`)."""
    from evplanner.config import Clock
    from evplanner.dataflow.flight import fly_in_process
    from evplanner.dataflow.graph import ROLES, TRACKER_NODES

    ages: dict[str, list[float]] = {tr: [] for tr in TRACKERS}
    for cfg in configs:
        cores = {TRACKER_NODES[tr]: _Keep(ROLES[TRACKER_NODES[tr]].make(cfg, Clock.LOCKSTEP), ages[tr]) for tr in TRACKERS}
        fly_in_process(cfg, cores=cores)
    return ages


def hover_inputs(config) -> dict[str, list]:
    """Each tracker's inputs, in the order it handled them, over one lockstep hover of `config`
    (the planner never commits, so perception runs for `max_sim_time_s`)."""
    from evplanner.config import Clock
    from evplanner.dataflow.flight import fly_in_process
    from evplanner.dataflow.graph import ROLES, TRACKER_NODES

    inputs: dict[str, list] = {tr: [] for tr in TRACKERS}
    fly_in_process(config, cores={"planner": _NoCommit(), **{TRACKER_NODES[tr]: _Tap(ROLES[TRACKER_NODES[tr]].make(config, Clock.LOCKSTEP), inputs[tr])
                                                            for tr in TRACKERS}})
    return inputs


def hover_ages(config, inputs: dict[str, list], seeds: dict[str, range]) -> dict[str, list[float]]:
    """The test's sample, cheaper than flights: the real tracker cores of `config` handle a
    hover's `inputs` (`hover_inputs`) again under each of the tracker's `seeds`, so each
    detection is charged by each seed's own draws (the sensor model's part repeats across seeds;
    the drawn part does not). A seed's draws are one stretch of consecutive calibration rows, so
    the sample needs a few dozen seeds to cover the calibration."""
    import msgspec

    from evplanner.config import Clock
    from evplanner.dataflow.graph import ROLES, TRACKER_NODES

    ages: dict[str, list[float]] = {tr: [] for tr in TRACKERS}
    for tr in TRACKERS:
        for seed in seeds.get(tr, ()):
            keep = _Keep(ROLES[TRACKER_NODES[tr]].make(msgspec.structs.replace(config, seed=seed), Clock.LOCKSTEP), ages[tr])
            for msg in inputs[tr]:
                keep.handle(msg)
    return ages


def bench_configs(flights: int, depth_m: float, seed0: int = 0, calibration: str = ""):
    """The flights `bench latency` flies: each tracker, seeds seed0.., at `depth_m`, lockstep in
    `calibrated` mode with `calibration`."""
    from evplanner.config import FlightConfig
    from evplanner.scenario import Scenario
    from evplanner.tracking.params import PerceptionParams

    p = PerceptionParams()
    p = msgspec.structs.replace(p, latency=msgspec.structs.replace(p.latency, mode="calibrated", calibration=calibration))
    sc = msgspec.structs.replace(Scenario(), depth_m=depth_m)
    return [FlightConfig(tracker=tr, seed=seed0 + s, scenario=sc, perception=p) for tr in TRACKERS for s in range(flights)]


def ks_report(live_s: dict[str, list[float]], lockstep_s: dict[str, list[float]], plot_path: str | None = None, live_name: str = "live") -> dict:
    """Per tracker: the KS distance between the lockstep charged ages and the live ages, sizes
    and quantiles (ms); the CDF plot when `plot_path` is given."""
    out: dict = {}
    for tr in TRACKERS:
        a, b = np.asarray(lockstep_s[tr]) * 1e3, np.asarray(live_s[tr]) * 1e3
        q = lambda x: {f"p{p}": float(np.percentile(x, p)) for p in (10, 50, 90, 99)}  # noqa: E731
        out[tr] = {"ks": ks_distance(a, b), "n_lockstep": int(a.size), f"n_{live_name}": int(b.size), "lockstep_ms": q(a), f"{live_name}_ms": q(b)}
    if plot_path:
        out["plot"] = _plot(live_s, lockstep_s, plot_path, live_name, out)
    return out


def _plot(live_s, lockstep_s, path: str, live_name: str, ks: dict) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter, NullFormatter

    from evplanner.safepath import atomic_output

    fig, axes = plt.subplots(1, len(TRACKERS), figsize=(11, 4))
    for ax, tr in zip(axes, TRACKERS):
        for name, xs, style in ((live_name, live_s[tr], "-"), ("lockstep, charged", lockstep_s[tr], "--")):
            x = np.sort(np.asarray(xs) * 1e3)
            ax.step(x, np.arange(1, x.size + 1) / x.size, style, where="post", label=f"{name} (n {x.size}, p50 {np.median(x):.1f} ms)")
        ax.set_title(f"{tr}: detection age, KS distance {ks[tr]['ks']:.3f}")
        ax.set_xscale("log")
        ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x:g}"))
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("ms (log)")
        ax.set_ylabel("fraction")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return path


def write_calibration(samples_s: dict, path: str, *, flights: int, depth_m: float, command: str, runs: list[dict] = ()) -> dict:
    """Write the calibration file (atomically) from `bench latency`'s samples; its reference."""
    from evplanner.io.recording import code_revision
    from evplanner.safepath import atomic_output

    data = build_calibration(samples_s, flights=flights, commit=code_revision(abbrev=40), date_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                             load_average=list(os.getloadavg()), command=command, depth_m=depth_m, runs=runs)
    with atomic_output(path) as tmp:
        Path(tmp).write_text(json.dumps(data, separators=(",", ":")) + "\n")
    return load_calibration(str(path)).ref()


def calibrate_and_check(flights: int, plot_path: str | None = None, output: str | None = None, ks: bool = False, ks_plot: str | None = None,
                        calibration: str = "", lockstep_flights: int | None = None, depth_m: float = 4.0, command: str = "") -> dict:
    """`bench latency` with `--calibrate` (`output`: write the calibration from this run's live
    flights, after one warm-up flight) and/or `--ks` (lockstep flights charged from the new
    calibration, else from `calibration`, against this run's live ages). `lockstep_flights` per
    tracker, 5 x `flights` by default: a flight's charges are one stretch of consecutive
    calibration rows (live queueing), so it takes many flights to cover the calibration."""
    from evplanner.bench.latency import latency_benchmark

    calibrating = output is not None
    out = latency_benchmark(flights, plot_path, depth_m=depth_m, warmup=1 if calibrating else 0, keep_samples=calibrating or ks)
    samples = out.pop("samples_s", None)
    if calibrating:
        out["calibration"] = write_calibration(samples, output, flights=flights, depth_m=depth_m, command=command, runs=out["flights"])
        calibration = output
        out["summary"] += f"; calibration written to {output} (sha256 {out['calibration']['sha256'][:12]})"
    if ks:
        cal = load_calibration(calibration)
        lock = lockstep_ages(bench_configs(lockstep_flights or 5 * flights, depth_m, calibration=calibration))
        out["ks"] = {"calibration": cal.ref(), **ks_report({tr: samples[tr]["total_s"] for tr in TRACKERS}, lock, ks_plot)}
        out["summary"] += "; KS lockstep vs live: " + ", ".join(f"{tr} {out['ks'][tr]['ks']:.3f}" for tr in TRACKERS)
    return out
