"""Energy regret of a speed model on held-out depths, flown in the simulator.

At each held-out depth a dense speed sweep (step `dense_step_m_s`, up to the first speeds the
drone can no longer track) gives the best flown energy E(v_best); each model's predicted speed
is flown too, and regret = E(v_pred) / E(v_best) - 1 (0.01 = 1 %). A prediction the drone cannot
track is reported as such (its regret still counts, with `trackable = False`).
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp

import numpy as np

from evplanner.experiments.energy_sweep import _fly_many
from evplanner.pgnn.dataset import Dataset, Sample, SweepParams

HELDOUT_DEPTHS_M = tuple(d + 0.5 for d in range(1, 10))
MAX_MEAN_REGRET = 0.01
MAX_REGRET = 0.03
"""The bounds a speed model's held-out regret must meet (mean <= 1 %, worst depth <= 3 %)."""


def within_bounds(r: dict) -> bool:
    """A model's regret (`regrets()`'s entry) against the bounds, computed: 0.0100001 is not <= 0.01."""
    return r["mean_regret"] <= MAX_MEAN_REGRET and r["max_regret"] <= MAX_REGRET


def _run(jobs: list[tuple[float, float]], params: SweepParams, workers: int) -> list[Sample]:
    if workers <= 1:
        return _fly_many(jobs, params)
    chunks = [jobs[i :: workers * 4] for i in range(workers * 4)]
    out: list[Sample] = []
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
        for f in [pool.submit(_fly_many, c, params) for c in chunks if c]:
            out += f.result()
    return out


def dense_best(depths_m, params: SweepParams, step_m_s: float = 0.1, v_max_m_s: float = 8.0, workers: int = 2,
               v_min_m_s: float | None = None) -> dict[float, Sample]:
    v0 = params.speeds_m_s[0] if v_min_m_s is None else v_min_m_s
    speeds = np.round(np.arange(v0, v_max_m_s + 1e-9, step_m_s), 3)
    samples = _run([(float(d), float(v)) for d in depths_m for v in speeds], params, workers)
    best = {}
    for d in depths_m:
        ok = [s for s in samples if s.depth_m == d and s.trackable]
        best[float(d)] = min(ok, key=lambda s: s.energy_j)
    return best


def regrets(models: dict, best: dict[float, Sample], params: SweepParams, workers: int = 2) -> dict:
    """`models`: name -> SpeedModel. Returns name -> {mean_regret, max_regret, per_depth}."""
    preds = {name: {d: m.speed_m_s(d) for d in best} for name, m in models.items()}
    jobs = sorted({(d, round(v, 6)) for p in preds.values() for d, (v, _) in p.items()})
    flown = {(s.depth_m, round(s.speed_m_s, 6)): s for s in _run(jobs, params, workers)}
    out = {}
    for name, p in preds.items():
        per = {}
        for d, (v, extrapolated) in p.items():
            s = flown[(d, round(v, 6))]
            per[f"{d:g}"] = {
                "v_pred_m_s": v, "v_best_m_s": best[d].speed_m_s, "energy_j": s.energy_j, "best_energy_j": best[d].energy_j,
                "regret": s.energy_j / best[d].energy_j - 1.0, "trackable": s.trackable, "extrapolated": extrapolated,
            }
        r = [x["regret"] for x in per.values()]
        out[name] = {"mean_regret": float(np.mean(r)), "max_regret": float(np.max(r)), "untrackable": sum(not x["trackable"] for x in per.values()), "per_depth": per}
    return out


def subset(ds: Dataset, n: int) -> list[float]:
    """`n` training depths spread over the table, both ends included."""
    depths = sorted(f.depth_m for f in ds.fits)
    idx = np.unique(np.round(np.linspace(0, len(depths) - 1, n)).astype(int))
    return [depths[i] for i in idx]
