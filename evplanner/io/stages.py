"""A detection's latency, stage by stage: the stage names in pipeline order, each detection's
stages from its `StageTimes` and arrival time, and the CDF plot (`bench latency`, `compare`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from evplanner.trackers import TRACKER_ROWS


STAGES = ("render_s", "sensor_s", "frame_hop_s", "sensor_queue_s", "sensor_compute_s", "sensor_hop_s", "queue_s", "compute_s", "planner_hop_s", "total_s")
"""The stages in pipeline order (`planner_hop_s` and `total_s` measured at the subscriber)."""


def stage_table(dets: list[tuple[int, object]]) -> dict[str, list[float]]:
    """Per stage, each detection's seconds, from (arrival wall ns, Detection) pairs."""
    out: dict[str, list[float]] = {s: [] for s in STAGES}
    for recv_ns, d in dets:
        st = d.stages
        for name in STAGES[:-2]:
            out[name].append(getattr(st, name))
        hop = max(0.0, (recv_ns - d.header.wall_ns) * 1e-9) if d.header.wall_ns else 0.0
        out["planner_hop_s"].append(hop)
        since_frame = max(0.0, (recv_ns - d.header.source_wall_ns) * 1e-9) if d.header.source_wall_ns else 0.0
        out["total_s"].append(st.render_s + st.sensor_s + since_frame)
    return out


def plot_cdf(stages: dict[str, dict[str, list[float]]], path: str, title: str = "EV vs Depth detection latency, live (realtime, one process per service)") -> str:
    """CDFs of the end-to-end latency and of each stage, EV against Depth."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [s for s in STAGES if any(stages[t][s] for t in stages)]
    cols = 4
    rows = -(-len(names) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3 * rows), squeeze=False)
    colours = {t.mode: t.colour_hex for t in TRACKER_ROWS}
    for ax, name in zip(axes.flat, names):
        for tracker, by_stage in stages.items():
            xs = np.sort(np.maximum(np.asarray(by_stage[name]) * 1e3, 1e-3))
            if xs.size:
                ax.step(xs, np.arange(1, xs.size + 1) / xs.size, where="post", color=colours.get(tracker), label=f"{tracker} (p50 {np.median(xs):.2f} ms)")
        ax.set_title(name.removesuffix("_s").replace("_", " ") + (" (end to end)" if name == "total_s" else ""))
        ax.set_xscale("log")
        ax.set_xlabel("ms (log)")
        ax.set_ylabel("fraction")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    fig.suptitle(title)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
