"""PNG plots a person would rather look at than read."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from evplanner.safepath import atomic_output  # noqa: E402


def save_figure(fig, path: str) -> None:
    """Write `fig` atomically (never a half PNG under `path`) and free it. The format is given
    explicitly so a `path` without a suffix still gets a PNG, under exactly that name."""
    fmt = Path(path).suffix[1:].lower() or "png"
    try:
        with atomic_output(path) as tmp:
            fig.savefig(tmp, dpi=100, format=fmt)
    finally:
        plt.close(fig)


def plot_flight(log, config, result, path: str) -> None:
    pos = np.array(log.pos)
    ref = np.array(log.ref)
    t = np.array(log.t_s)
    gate = config.world.gate_params
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    ax = axes[0]
    ax.plot(pos[:, 0], pos[:, 1], label="flown")
    ax.plot(ref[:, 0], ref[:, 1], "--", label="commanded")
    if result.gate_y_at_crossing_m is not None:
        gy = result.gate_y_at_crossing_m
        ax.plot([gate.plane_x_m] * 2, [gy - gate.inner_radius_m, gy + gate.inner_radius_m], "r-", lw=3, label="gate opening at crossing")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.invert_xaxis()
    ax.set_title("top view")
    ax.legend()
    ax.axis("equal")
    axes[1].plot(t, np.linalg.norm(pos - ref, axis=1))
    axes[1].set_xlabel("t (s)")
    axes[1].set_ylabel("tracking error (m)")
    axes[2].plot(t, log.power_w)
    axes[2].set_xlabel("t (s)")
    axes[2].set_ylabel("actuation power (W)")
    axes[2].set_title(f"energy {result.energy_j:.1f} J, {'success' if result.success else 'failure'}")
    fig.tight_layout()
    save_figure(fig, path)


def plot_table(rows: list[dict], path: str) -> None:
    fig, ax = plt.subplots(figsize=(14, 4.5))
    labels = [f"{r['depth_m']:g}m {r['drone_y_m']:+g}/{r['gate_y_m']:+g} {r['gate_direction']:+d}" for r in rows]
    colors = ["tab:green" if r["success"] else "tab:red" for r in rows]
    ax.bar(range(len(rows)), [r["energy_j"] for r in rows], color=colors)
    ax.set_xticks(range(len(rows)), labels, rotation=90, fontsize=6)
    ax.set_ylabel("energy (J)")
    ax.set_title("oracle flights over the paper's start configurations (green: success)")
    fig.tight_layout()
    save_figure(fig, path)


def plot_tracking(report: dict, path: str) -> None:
    """Mean and peak IoU vs depth for both trackers (the paper's tracking figure)."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, style in (("ev", "o-"), ("depth", "s--")):
        depths = sorted(report[name], key=float)
        x = [float(d) for d in depths]
        ax.plot(x, [report[name][d]["mean_iou"] for d in depths], style, label=f"{name} mean IoU")
        ax.plot(x, [report[name][d]["peak_iou"] for d in depths], style, alpha=0.5, label=f"{name} peak IoU")
    ax.set_xlabel("depth (m)")
    ax.set_ylabel("IoU vs ground-truth box")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    save_figure(fig, path)


def plot_closed_loop(report: dict, path: str) -> None:
    """Success rate and mean energy per start configuration, one bar per tracker."""
    confs = report["configurations"]
    trackers = report["trackers"]
    x = np.arange(len(confs))
    w = 0.8 / len(trackers)
    fig, axes = plt.subplots(2, 1, figsize=(12, 6.5), sharex=True)
    for i, tr in enumerate(trackers):
        axes[0].bar(x + i * w, [c[tr]["success_rate"] for c in confs], w, label=tr)
        axes[1].bar(x + i * w, [c[tr]["energy_j_mean"] or 0.0 for c in confs], w, label=tr)
    axes[0].set_ylabel("success rate")
    axes[0].set_ylim(0, 1.05)
    axes[1].set_ylabel("mean energy, successful flights (J)")
    axes[1].set_xticks(x + 0.4 - w / 2, [c["config"] for c in confs], rotation=45, fontsize=8)
    axes[0].legend(ncol=len(trackers))
    axes[0].set_title(f"closed loop over Zenoh (lockstep), {report['seeds']} seed(s) per flight of the paper's table, t_traj: {report.get('velocity_model', 'fixed')}")
    fig.tight_layout()
    save_figure(fig, path)
