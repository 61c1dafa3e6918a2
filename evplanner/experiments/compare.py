"""The trackers side by side from recordings (`evplanner compare`): latency, detection rate,
tracking quality against the recorded ground truth, and what each flight spent perceiving.

Every recording holds every tracker's detections of every perceiving flight (all of them run
whenever the camera renders), whichever one the planner flew on, so one recording already compares them; more
recordings (a live one, a `replay --through` output, another day's run) add rows side by side.
Per flight and tracker:

- latency: each detection's age when it became available (`stamp_s - source_stamp_s`: the
  lockstep model, or the measured one in realtime), and its stages (`StageTimes`, wall-clock
  compute and hops); in a realtime recording also end to end up to the recorder's arrival time.
  Every stage is a difference of two stamps of one clock, or it is left out with a note
  (`omitted`): see `stage_samples`;
- detection rate over the perception window (first to last detection, before the commit);
- IoU against the ground-truth box of the nearest camera frame with the ring fully in view,
  lateral error against the true gate y while hovering, both over time;
- from the flight's outcome, for the tracker the planner flew on: perception time before the
  commit, hover time and the hover and flight energy.
"""

from __future__ import annotations

from pathlib import Path

import msgspec
import numpy as np

from evplanner.io.stages import STAGES, plot_cdf
from evplanner.errors import ConfigError
from evplanner.io.recording import info, read_messages, stream_suffix
from evplanner.messages import CameraFrame, Detection, Outcome, Reset, SimState
from evplanner.safepath import atomic_output, check_not_input
from evplanner.stats import percentiles
from evplanner.trackers import PERCEIVING, TRACKER

TRACKERS = PERCEIVING
QUANTILES = (50, 90, 99)
OUTPUTS = ("compare.md", "latency-cdf.png", "tracking-over-time.png")
"""What `compare` writes into its folder: every one is checked before anything is written."""


class RecordedFlight(msgspec.Struct):
    """What a recording holds of one flight (a `ctl/reset` and what followed with its seq)."""

    recording: str
    seq: int
    reset: Reset
    frames: list[tuple[float, object]] = []
    """(stamp, ground-truth box or None where the ring is not fully in view)"""
    states: list[tuple[float, float, bool]] = []
    """(stamp, true gate y, hovering)"""
    detections: dict[str, list[tuple[int, Detection]]] = {}
    """tracker -> (log time ns, detection)"""
    outcome: Outcome | None = None
    log_to_wall_ns: int | None = None
    """Realtime: what turns this flight's log times into the recorder's wall clock (None: not recorded)."""


def recorded_flights(path: str | Path) -> list[RecordedFlight]:
    """The flights of a recording, in order, with the streams a comparison needs."""
    flights: list[RecordedFlight] = []
    current: dict[int, RecordedFlight] = {}
    """seq -> the latest flight with it (a second `fly --connect` counts resets from 0 again)"""
    wanted = ("ctl/reset", "sim/frame", "sim/state", *(TRACKER[t].output for t in TRACKERS), "sim/outcome")
    meta = info(path)["metadata"]
    for rec in read_messages(path, tolerate_truncation=True):
        if stream_suffix(rec.topic) not in wanted:
            continue
        m = rec.decoded()
        if isinstance(m, Reset):
            if m.header.seq in current and current[m.header.seq].reset == m:
                continue  # the same reset published again until acknowledged
            offset = meta.get(f"flight/{m.header.seq}", {}).get("log_to_wall_ns")
            current[m.header.seq] = RecordedFlight(str(path), m.header.seq, m, [], [], {t: [] for t in TRACKERS},
                                                   log_to_wall_ns=int(offset) if offset else None)
            flights.append(current[m.header.seq])
            continue
        f = current.get(m.header.flight)
        if f is None:
            continue
        if isinstance(m, CameraFrame):
            f.frames.append((m.header.stamp_s, m.gate_box if m.gate_fully_in_view else None))
        elif isinstance(m, SimState):
            f.states.append((m.header.stamp_s, m.gate_y_m, m.phase == "hover"))
        elif isinstance(m, Detection) and m.tracker in f.detections:
            f.detections[m.tracker].append((rec.log_time_ns, m))
        elif isinstance(m, Outcome):
            f.outcome = m
    return flights


def _ms(values_s) -> dict:
    return percentiles([v * 1e3 for v in values_s], QUANTILES)


def score_flight(f: RecordedFlight, tracker: str) -> dict:
    """One row: the tracker's detections in flight `f`, scored against its ground truth."""
    from evplanner.tracking.snn import iou

    dets = [d for _, d in f.detections[tracker]]
    frame_t = np.array([t for t, _ in f.frames])
    states = sorted(set(f.states))
    st_t, st_y = np.array([t for t, _, _ in states]), np.array([y for _, y, _ in states])
    hover_end_s = max((t for t, _, hovering in states if hovering), default=0.0)
    iou_t, lateral_t = [], []
    for d in dets:
        src = d.header.source_stamp_s
        if frame_t.size and d.box is not None:
            box = f.frames[int(np.argmin(np.abs(frame_t - src)))][1]
            if box is not None:
                iou_t.append((src, iou(d.box, box)))
        if d.gate_y_m is not None and st_t.size and src <= hover_end_s:
            lateral_t.append((src, abs(d.gate_y_m - float(np.interp(src, st_t, st_y)))))
    before = [d for d in dets if d.header.source_stamp_s <= hover_end_s]
    window_s = before[-1].header.source_stamp_s - before[0].header.source_stamp_s if len(before) > 1 else 0.0
    stages, omitted = stage_samples(f, tracker)
    row = {
        "recording": Path(f.recording).name, "flight": f.seq, "tracker": tracker, "flown": f.reset.config.tracker, "clock": str(f.reset.clock),
        "detections": len(dets), "detections_before_commit": len(before),
        "rate_hz": (len(before) - 1) / window_s if window_s > 0 else None,
        "age_ms": _ms([d.header.stamp_s - d.header.source_stamp_s for d in dets]),
        "stages_ms": {s: _ms(v) for s, v in stages.items() if v}, "omitted": omitted,
        "mean_iou": float(np.mean([v for _, v in iou_t])) if iou_t else None,
        "lateral_error_m": float(np.mean([v for _, v in lateral_t])) if lateral_t else None,
        "iou_over_time": iou_t, "lateral_over_time": lateral_t,
        "stage_samples_s": stages,
    }
    r = f.outcome.result if f.outcome is not None else None
    flew = r is not None and f.reset.config.tracker == tracker
    for k in ("success", "perception_time_s", "hover_time_s", "hover_energy_j", "flight_energy_j", "energy_j"):
        row[k] = getattr(r, k) if flew else None
    return row


FOREIGN_INPUT_S = 60.0
"""A detection published this long (wall) after the camera frame it came from was made from
another run's data: a replay's, stamped by the recording's clock (as a replay that does not move
the wall stamps onto its own clock, `Header.replay_offset_ns`, sends them)."""


def stage_samples(f: RecordedFlight, tracker: str) -> tuple[dict[str, list[float]], dict[str, str]]:
    """Per stage, each detection's seconds, every one the difference of two stamps of one clock;
    and, per stage left out for some or all detections, why. Compute and queue stages are one
    node's own clock. A hop differences the sender's stamp with the receiver's: kept unless the
    detection's input came from another run's clock (`FOREIGN_INPUT_S`). In realtime the
    tracker -> recorder hop and the end-to-end time use the recorder's wall clock at arrival,
    which needs the flight's `log_to_wall_ns`; a negative hop means two hosts' clocks."""
    dets = f.detections[tracker]
    foreign = [d.header.source_wall_ns > 0 and d.header.wall_ns - d.header.source_wall_ns > FOREIGN_INPUT_S * 1e9 for _, d in dets]
    omitted: dict[str, str] = {}
    stages = {}
    for s in STAGES[:-2]:
        kept = [(getattr(d.stages, s), far) for (_, d), far in zip(dets, foreign)]
        across = [far and v > FOREIGN_INPUT_S for v, far in kept]  # it differenced a stamp of the other run with this run's clock
        stages[s] = [v for (v, _), x in zip(kept, across) if not x]
        if any(across):
            omitted[s] = f"{sum(across)} of {len(dets)} detections left out: the node differenced a stamp of the recording's clock with its own (a replay that sent the recorded wall stamps)"
    if f.reset.clock != "realtime":
        return stages, omitted
    if f.log_to_wall_ns is None:
        for s in ("planner_hop_s", "total_s"):
            omitted[s] = "the recording does not map its log times to the recorder's wall clock (no log_to_wall_ns: recorded before it did)"
        return stages, omitted
    near = [(ns + f.log_to_wall_ns, d) for (ns, d), far in zip(dets, foreign) if not far]
    hops = [(at - d.header.wall_ns) * 1e-9 for at, d in near if d.header.wall_ns]
    totals = [d.stages.render_s + d.stages.sensor_s + (at - d.header.source_wall_ns) * 1e-9 for at, d in near if d.header.source_wall_ns]
    if any(h < -1e-3 for h in hops):
        for s in ("planner_hop_s", "total_s"):
            omitted[s] = "the tracker's and the recorder's clocks differ (a hop came out negative: two hosts?)"
        return stages, omitted
    stages["planner_hop_s"], stages["total_s"] = [max(0.0, h) for h in hops], totals
    return stages, omitted


def compare(paths: list[str | Path], out_dir: str | Path | None = None) -> dict:
    """Rows for every (recording, flight, tracker) with detections; the Markdown table and the
    PNGs in `out_dir` (default `<first recording>.compare/`)."""
    if not paths:
        raise ConfigError("compare needs at least one recording")
    rows = []
    for p in paths:
        for f in recorded_flights(p):
            rows += [score_flight(f, t) for t in TRACKERS if f.detections[t]]
    if not rows:
        raise ConfigError(f"{', '.join(map(str, paths))}: no detections (record a perception flight: fly --tracker ev --record)")
    out = Path(out_dir) if out_dir else Path(paths[0]).with_suffix(".compare")
    for p in paths:
        for target in (out, *(out / name for name in OUTPUTS)):
            check_not_input(target, p)
    out.mkdir(parents=True, exist_ok=True)
    table = markdown(rows)
    with atomic_output(out / OUTPUTS[0]) as tmp:
        Path(tmp).write_text(table)
    figures = _plots(rows, out)
    public = [{k: v for k, v in r.items() if k not in ("iou_over_time", "lateral_over_time", "stage_samples_s")} for r in rows]
    return {"recordings": [str(p) for p in paths], "output": str(out), "table": str(out / "compare.md"), "figures": figures, "rows": public}


def _f(x, fmt: str = ".1f") -> str:
    return "–" if x is None else format(x, fmt)


def _versus(rows: list[dict]) -> str:
    """"EV vs Depth vs ...": the labels of the trackers in `rows`, in table order."""
    found = {r["tracker"] for r in rows}
    return " vs ".join(t.label for t in TRACKER.values() if t.mode in found)


def markdown(rows: list[dict]) -> str:
    """The comparison as Markdown: one row per (recording, flight, tracker), then the stages."""
    def pct(d: dict) -> str:
        return " / ".join(_f(d.get(f"p{q}"), ".2f") for q in QUANTILES)

    lines = [f"# {_versus(rows)}", "", "Latency in ms as p50 / p90 / p99; IoU and lateral error against the recorded ground truth; "
             "perception, hover and energy from the flight's outcome, for the tracker the planner flew on.", "",
             "| recording | flight | tracker | flown | detections (before commit) | rate (Hz) | age (ms) | mean IoU | lateral (mm) | perception (s) | hover (s) | hover / flight energy (J) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        energy = "–" if r["hover_energy_j"] is None else f"{r['hover_energy_j']:.1f} / {r['flight_energy_j']:.1f}"
        lateral = None if r["lateral_error_m"] is None else r["lateral_error_m"] * 1e3
        lines.append(f"| {r['recording']} | {r['flight']} | {r['tracker']} | {r['flown']} | {r['detections']} ({r['detections_before_commit']}) | "
                     f"{_f(r['rate_hz'])} | {pct(r['age_ms'])} | {_f(r['mean_iou'], '.3f')} | {_f(lateral)} | {_f(r['perception_time_s'], '.3f')} | "
                     f"{_f(r['hover_time_s'], '.3f')} | {energy} |")
    stages = [s for s in STAGES if any(s in r["stages_ms"] for r in rows)]
    lines += ["", "Stages (ms, p50 / p90 / p99; wall-clock compute and hops):", "",
              "| recording | flight | tracker | " + " | ".join(s.removesuffix("_s").replace("_", " ") for s in stages) + " |",
              "|---|---|---|" + "---|" * len(stages)]
    for r in rows:
        lines.append(f"| {r['recording']} | {r['flight']} | {r['tracker']} | " + " | ".join(pct(r["stages_ms"].get(s, {})) for s in stages) + " |")
    notes = [f"- {r['recording']} #{r['flight']} {r['tracker']}, {s.removesuffix('_s').replace('_', ' ')}: {why}"
             for r in rows for s, why in r["omitted"].items()]
    if notes:
        lines += ["", "Left out (a stage is only the difference of two stamps of one clock):", "", *notes]
    return "\n".join(lines) + "\n"


def _plots(rows: list[dict], out: Path) -> list[str]:
    from evplanner.experiments.plots import save_figure
    import matplotlib.pyplot as plt

    by_tracker: dict[str, dict[str, list[float]]] = {t: {s: [] for s in STAGES} for t in TRACKERS}
    for r in rows:
        for s, v in r["stage_samples_s"].items():
            by_tracker[r["tracker"]][s] += v
    clocks = "/".join(sorted({r["clock"] for r in rows}))
    figures = [plot_cdf({t: v for t, v in by_tracker.items() if any(v.values())}, str(out / OUTPUTS[1]),
                        title=f"{_versus(rows)} detection latency stages, from recordings ({clocks})")]
    fig, (a1, a2, a3) = plt.subplots(1, 3, figsize=(16, 4))
    colours = {t.mode: t.colour_hex for t in TRACKER.values()}
    for r in rows:
        label = f"{r['tracker']} · {r['recording']} #{r['flight']}"
        if r["iou_over_time"]:
            t, v = zip(*r["iou_over_time"])
            a1.plot(t, v, ".-", color=colours[r["tracker"]], label=label, alpha=0.8)
        if r["lateral_over_time"]:
            t, v = zip(*r["lateral_over_time"])
            a2.plot(t, np.asarray(v) * 1e3, ".-", color=colours[r["tracker"]], label=label, alpha=0.8)
        a3.bar(label, r["age_ms"].get("p50") or 0.0, color=colours[r["tracker"]])
    a1.set(xlabel="sim time (s)", ylabel="IoU with the ground truth", title="IoU over time")
    a2.set(xlabel="sim time (s)", ylabel="lateral error (mm)", title="lateral error while hovering")
    a3.set(ylabel="detection age p50 (ms)", title="latency the planner is charged")
    a3.tick_params(axis="x", rotation=30, labelsize=7)
    for ax in (a1, a2):
        if ax.get_legend_handles_labels()[0]:  # a recording without ground truth draws no line here
            ax.legend(fontsize=7)
        else:
            ax.text(0.5, 0.5, "no ground truth to score against", ha="center", va="center", transform=ax.transAxes)
    fig.tight_layout()
    save_figure(fig, str(out / OUTPUTS[2]))
    return [*figures, str(out / OUTPUTS[2])]
