"""`evplanner pgnn eval`: held-out regret of the shipped models, the sample-efficiency curve, plots."""

from __future__ import annotations

from pathlib import Path

import numpy as np


PLOTS = ("energy_vs_speed.png", "predicted_vs_best_speed.png", "sample_efficiency.png")
"""The PNGs `evaluate` writes into its plot folder."""


def evaluate(dataset_path=None, workers: int = 2, sizes=(3, 5, 10), plot_dir: str | None = None, progress: bool = False,
             depths_m=None, step_m_s: float = 0.1, speeds_m_s: tuple[float, float] | None = None) -> dict:
    """`depths_m` (default the 9 held-out depths 1.5..9.5 m), each swept densely at `step_m_s`
    over `speeds_m_s` (default 1..8 m/s) for its best flown energy; `bounds` says, computed, which
    models meet the regret bounds."""
    from tqdm import tqdm

    from evplanner.pgnn import files
    from evplanner.pgnn.dataset import load
    from evplanner.experiments.pgnn_eval import (
        HELDOUT_DEPTHS_M, MAX_MEAN_REGRET, MAX_REGRET, dense_best, regrets, subset, within_bounds,
    )
    from evplanner.pgnn.model import TrainParams, interpolation_baseline, load_model, train

    ds = load(dataset_path or files.DATASET)
    depths_m = tuple(float(d) for d in (depths_m or HELDOUT_DEPTHS_M))
    v_lo, v_hi = speeds_m_s or (None, 8.0)
    steps = tqdm(total=2 + len(sizes), desc="pgnn eval", unit="step", disable=not progress)
    best = dense_best(depths_m, ds.params, step_m_s=step_m_s, v_max_m_s=v_hi, workers=workers, v_min_m_s=v_lo)
    steps.update()
    models = {"pgnn": load_model(files.PGNN), "ann": load_model(files.ANN), "interp": interpolation_baseline(ds)}
    report = regrets(models, best, ds.params, workers)
    steps.update()
    report["bounds"] = {"max_mean_regret": MAX_MEAN_REGRET, "max_regret": MAX_REGRET,
                        **{name: within_bounds(report[name]) for name in models}}
    report["heldout_depths_m"] = list(depths_m)
    report["dense_step_m_s"] = step_m_s
    report["train_seconds"] = {k: m.info.train_seconds for k, m in models.items()}
    report["sample_efficiency"] = {}
    for n in sizes:
        depths = subset(ds, n)
        trained = {
            "pgnn": train(ds, TrainParams(), depths_m=depths),
            "ann": train(ds, TrainParams(physics_lambda=0.0), depths_m=depths),
            "interp": interpolation_baseline(ds, depths),
        }
        r = regrets(trained, best, ds.params, workers)
        report["sample_efficiency"][str(n)] = {k: {"mean_regret": v["mean_regret"], "max_regret": v["max_regret"], "depths_m": depths} for k, v in r.items()}
        steps.update()
    steps.close()
    report["fit_rms_rel_error"] = {f"{f.depth_m:g}": f.rms_rel_error for f in ds.fits}
    report["plots"] = []
    if plot_dir:
        Path(plot_dir).mkdir(parents=True, exist_ok=True)
        energy, speeds, efficiency = (f"{plot_dir}/{name}" for name in PLOTS)
        report["plots"] = [
            plot_energy(ds, energy), plot_speeds(report, best, speeds),
            plot_sample_efficiency(report, efficiency),
        ]
    return report


def plot_energy(ds, path: str) -> str:
    """The paper's energy figure: flown energy vs speed per depth, the fit, and v*."""
    from evplanner.experiments.plots import plt, save_figure

    fig, ax = plt.subplots(figsize=(8, 5))
    for f in ds.fits:
        pts = [s for s in ds.samples if s.depth_m == f.depth_m]
        ok = [s for s in pts if s.trackable]
        line, = ax.plot([s.speed_m_s for s in ok], [s.energy_j for s in ok], "o", ms=3, label=f"{f.depth_m:g} m")
        bad = [s for s in pts if not s.trackable and s.speed_m_s <= 8]
        ax.plot([s.speed_m_s for s in bad], [s.energy_j for s in bad], "x", ms=3, color=line.get_color(), alpha=0.4)
        v = np.linspace(f.v_min_m_s, f.v_max_m_s, 100)
        ax.plot(v, np.polynomial.polynomial.polyval(v, f.coeffs), "-", color=line.get_color(), lw=1)
        ax.plot([f.v_star_m_s], [f.energy_at_v_star_j], "*", ms=10, color=line.get_color())
    ax.set_xlabel("speed = depth / t_traj (m/s)")
    ax.set_ylabel("flown actuation energy (J)")
    ax.set_xlim(0.8, 8.2)
    ax.set_title("rest-to-rest minimum-jerk flights (x: not trackable, *: v*)")
    ax.legend(ncol=2, fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)
    return path


def plot_speeds(report: dict, best, path: str) -> str:
    from evplanner.experiments.plots import plt, save_figure

    fig, ax = plt.subplots(figsize=(6, 4))
    ds = sorted(best)
    ax.plot(ds, [best[d].speed_m_s for d in ds], "k*-", label="best (dense sweep)")
    for name, style in (("pgnn", "o-"), ("ann", "s--"), ("interp", "^:")):
        ax.plot(ds, [report[name]["per_depth"][f"{d:g}"]["v_pred_m_s"] for d in ds], style, label=name)
    ax.set_xlabel("held-out depth (m)")
    ax.set_ylabel("speed (m/s)")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path)
    return path


def plot_sample_efficiency(report: dict, path: str) -> str:
    """Mean and max held-out regret against the number of training depths."""
    from evplanner.experiments.plots import plt, save_figure

    sizes = sorted(report["sample_efficiency"], key=int)
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, style in (("pgnn", "o-"), ("ann", "s--"), ("interp", "^:")):
        line, = ax.plot([int(n) for n in sizes], [100 * report["sample_efficiency"][n][name]["mean_regret"] for n in sizes], style, label=f"{name} mean")
        ax.plot([int(n) for n in sizes], [100 * report["sample_efficiency"][n][name]["max_regret"] for n in sizes], style, color=line.get_color(), alpha=0.4, label=f"{name} max")
    ax.set_xlabel("training depths")
    ax.set_ylabel("held-out energy regret (%)")
    ax.grid(alpha=0.3)
    ax.legend(ncol=3, fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)
    return path


def summary_lines(report: dict) -> list[str]:
    """`evaluate`'s report for a person: each model's regret, the sample-efficiency curve, the plots,
    and which models meet the regret bounds."""
    lines = []
    for name in ("pgnn", "ann", "interp"):
        r = report[name]
        lines.append(f"{name:>6}: mean regret {100 * r['mean_regret']:.2f} %, max {100 * r['max_regret']:.2f} %, untrackable {r['untrackable']}")
    lines += [f"trained on {n:>2} depths: " + ", ".join(f"{k} mean {100 * v['mean_regret']:.2f} % max {100 * v['max_regret']:.2f} %" for k, v in r.items())
              for n, r in report["sample_efficiency"].items()]
    b = report["bounds"]
    return lines + [f"plots: {', '.join(report['plots'])}",
                    f"regret bounds (mean <= {100 * b['max_mean_regret']:g} %, max <= {100 * b['max_regret']:g} %): "
                    + ", ".join(f"{k} {'met' if b[k] else 'NOT met'}" for k in ("pgnn", "ann", "interp"))]
