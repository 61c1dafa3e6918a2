"""Experiment drivers behind the CLI: build configs from arguments, run flights and sweeps, plot."""

from __future__ import annotations

import functools

import msgspec
import numpy as np

from evplanner.energy.params import energy_set
from evplanner.config import Clock, Learned
from evplanner.errors import ConfigError, FlightAborted
from pathlib import Path

from evplanner.dataflow.flight import FlightConfig, FlightLog, fly_in_process
from evplanner.planner.params import PlannerParams
from evplanner.scenario import MAX_GATE_SPEED_M_S, Scenario, paper_scenarios
from evplanner.tracking.params import PerceptionParams, PerceptionSpan
from evplanner.world.camera import CameraParams
from evplanner.world.gate import GateManeuver


def flight_config(
    depth_m, drone_y_m, gate_y_m, gate_speed_m_s, gate_direction, tracker, cruise_speed_m_s, energy_name, seed, camera_rate_hz: int = 0,
    velocity_model: str = "fixed", max_sim_time_s: float = 30.0, latency: str = "calibrated", renderer: str | None = None,
    camera_after_commit: bool = False, commit_rule: str = "uncertainty", gate_maneuver: GateManeuver | None = None,
    perception_span: PerceptionSpan = PerceptionSpan.HOVER_ONLY,
) -> FlightConfig:
    scenario = Scenario(depth_m, drone_y_m, gate_y_m, gate_speed_m_s, gate_direction, gate_maneuver=gate_maneuver)
    perception = perception_span.params(PerceptionParams())
    perception = msgspec.structs.replace(perception, camera_after_commit=camera_after_commit or perception.camera_after_commit,
                                         latency=msgspec.structs.replace(perception.latency, mode=latency),
                                         estimator=msgspec.structs.replace(perception.estimator, commit_rule=commit_rule))
    camera = CameraParams() if renderer is None else CameraParams(renderer=renderer)
    return FlightConfig(
        perception=perception,
        camera=camera,
        max_sim_time_s=max_sim_time_s,
        scenario=scenario,
        tracker=tracker,
        seed=seed,
        planner=PlannerParams(cruise_speed_m_s=cruise_speed_m_s),
        energy=energy_set(energy_name),
        render_rate_hz=camera_rate_hz,
        velocity_model=velocity_model,
    )


@functools.lru_cache(maxsize=256)
def _reference_crossing_s(config_json: bytes) -> float:
    cfg = msgspec.json.decode(config_json, type=FlightConfig)
    result = fly_in_process(cfg)[0]
    if result.crossing_time_s is None:
        raise ConfigError(f"the reference flight of this start never crossed the gate plane ({'timed out' if result.timed_out else 'failed'})")
    return result.crossing_time_s


def maneuver_before_crossing(config: FlightConfig, lead_s: float, dv_m_s: float) -> GateManeuver:
    """The maneuver `lead_s` before the crossing of `config`'s start as its hover-only oracle
    flight crosses it (the same world, seed and speed model; no maneuver): the ring's velocity
    then plus `dv_m_s`, cut at +-MAX_GATE_SPEED_M_S."""
    reference = msgspec.structs.replace(config, tracker="oracle", perception=PerceptionSpan.HOVER_ONLY.params(config.perception),
                                        scenario=msgspec.structs.replace(config.scenario, gate_maneuver=None), render_rate_hz=0)
    t_s = max(_reference_crossing_s(msgspec.json.encode(reference)) - lead_s, 0.0)
    v_now = reference.world.gate_motion.velocity_m_s(t_s)
    return GateManeuver(t_s, float(np.clip(v_now + dv_m_s, -MAX_GATE_SPEED_M_S, MAX_GATE_SPEED_M_S)))


def latency_mode(config: FlightConfig, clock: str) -> str:
    """`measured` where detection ages are measured (realtime, or lockstep `--latency measured`:
    such a flight is not bit-reproducible), else the lockstep mode that charged them: `calibrated`
    (drawn from the latency calibration with the run's seed) or `model` (the constant figures;
    also what a `calibrated` flight's tracker is charged where the calibration has no rows of it)."""
    if clock == Clock.REALTIME:
        return "measured"
    from evplanner.tracking.latency import charged_mode

    latency = config.perception.latency
    return charged_mode(latency.mode, latency.calibration, config.tracker)


def latency_calibration(config: FlightConfig, clock: str) -> dict[str, str] | None:
    """The calibration a `calibrated` flight drew from: {path, sha256} (None in other modes)."""
    if latency_mode(config, clock) != "calibrated":
        return None
    from evplanner.tracking.latency import load_calibration

    return load_calibration(config.perception.latency.calibration).ref()


NOT_LATE = {"late_ticks": 0, "max_late_ms": 0.0, "max_late_at_s": 0.0, "late_p99_ms": 0.0, "dropped": {}, "unreported": [], "behind": False}
"""The realtime fields of a flight without deadlines (lockstep, in-process): nothing late, nothing dropped."""


def flight_report(result, config: FlightConfig | None = None, **extra) -> dict:
    """The JSON of a flight: the result's fields, `detection_latency_ms` as {p50, p99} (in place of
    the flat p50 and p99), and `extra`."""
    report = {**msgspec.structs.asdict(result), "aborted": False, "reason": None, **NOT_LATE, "recording_flight": None}
    del report["detection_latency_ms_p50"], report["detection_latency_ms_p99"]
    if config is not None:
        report["latency_mode"] = latency_mode(config, extra.get("clock", Clock.LOCKSTEP))
        report["latency_calibration"] = latency_calibration(config, extra.get("clock", Clock.LOCKSTEP))
        report["reproducible"] = report["latency_mode"] in ("model", "calibrated")
        report["perception"] = config.perception.span.value if config.perceiving else None
        m = config.world.gate_maneuver
        report["gate_maneuver"] = None if m is None else msgspec.structs.asdict(m)
        report["maneuver_to_crossing_s"] = None if m is None or result.crossing_time_s is None else result.crossing_time_s - m.t_s
    report["detection_latency_ms"] = {"p50": result.detection_latency_ms_p50, "p99": result.detection_latency_ms_p99}
    report.update(extra)
    return report


class FlyOptions(msgspec.Struct, frozen=True):
    clock: Clock = Clock.LOCKSTEP
    record: str | None = None
    """None: no recording; "": the default path recordings/<run-id>.mcap; else that path."""
    record_frames: bool = False
    rrd: str | None = None
    procs: bool = False
    in_process: bool = False
    run_id: str | None = None
    plot_path: str | None = None
    recordings_dir: str = "recordings"
    connect: str | None = None
    """Fly on an already running pipeline (e.g. `evplanner up`) through this router."""
    force: bool = False
    """Write over existing output files (`--force`); never over an input."""


def run_flight(config: FlightConfig, opts: FlyOptions = FlyOptions(), progress: bool = False) -> dict:
    """One flight, over the Zenoh services unless `opts.in_process`; the JSON report `fly` prints."""
    opts = resolve_outputs(opts)  # the paths checked are the paths written (one run id, drawn once)
    if opts.in_process:
        if opts.record is not None or opts.rrd is not None or opts.procs or opts.clock != Clock.LOCKSTEP:
            raise ConfigError("--in-process runs without Zenoh: it cannot record, mirror, use --procs or a realtime clock")
        log = FlightLog() if opts.plot_path else None
        result, _ = fly_in_process(config, log)
        if opts.plot_path:
            from evplanner.experiments.plots import plot_flight

            plot_flight(log, config, result, opts.plot_path)
        return flight_report(result, config, run_id=None, recording=None, rrd=None, rtf=result.sim_time_s / max(result.wall_time_s, 1e-9), clock="in-process", plot=opts.plot_path)
    if opts.plot_path:
        raise ConfigError("--plot needs --in-process (the plot uses the in-process flight log)")
    run_id, record, rrd = _outputs(opts)
    try:
        if opts.connect:
            return _fly_attached(config, opts, run_id)
        with _pipeline(opts, run_id, record, rrd, perception=config.frame_rate_hz > 0, pgnn=needs_pgnn(config)) as p:
            outcome = p.fly(config, clock=opts.clock)
            health = p.health(outcome, config)
    except FlightAborted as e:
        return aborted_report(config, e, run_id=run_id, recording=record, rrd=rrd, clock=opts.clock)
    return flight_report(outcome.result, config, run_id=run_id, recording=record, rrd=rrd, rtf=outcome.rtf, clock=outcome.clock, **health)


def aborted_report(config: FlightConfig, e: FlightAborted, **extra) -> dict:
    """The JSON of a flight that could not finish: why, and which service (or the router) failed."""
    return {"success": False, "aborted": True, "reason": e.reason, "service": e.service, "tracker": config.tracker, "seed": config.seed, **extra}


def resolve_outputs(opts: FlyOptions) -> FlyOptions:
    """`opts` with its run id and output paths filled in (defaults under `recordings_dir`), checked
    by the overwrite rule (evplanner/safepath.py) before anything starts: an existing file (or a
    killed recorder's `.part`) only with `force`, and never one output over another."""
    from evplanner.runtime.pipeline import new_run_id
    from evplanner.safepath import check_outputs

    run_id = opts.run_id or new_run_id()
    folder = Path(opts.recordings_dir)
    record = None if opts.record is None else (opts.record or str(folder / f"{run_id}.mcap"))
    rrd = None if opts.rrd is None else (opts.rrd or str(folder / f"{run_id}.rrd"))
    check_outputs({"--record": record, "--record's .part": record and record + ".part", "--rrd": rrd, "--plot": opts.plot_path}, force=opts.force)
    return msgspec.structs.replace(opts, run_id=run_id, record=record, rrd=rrd)


def _outputs(opts: FlyOptions) -> tuple[str, str | None, str | None]:
    """Run id, MCAP path and .rrd path of a run (`resolve_outputs`)."""
    opts = resolve_outputs(opts)
    return opts.run_id, opts.record, opts.rrd


def _pipeline(opts: FlyOptions, run_id: str, record, rrd, perception: bool, pgnn: bool = False):
    from evplanner.runtime.pipeline import Pipeline

    folder = Path(opts.recordings_dir)
    logs = str(folder / run_id / "logs") if opts.procs else None
    return Pipeline(run_id=run_id, procs=opts.procs, record_path=record, rrd_path=rrd, log_dir=logs, perception=perception, pgnn=pgnn,
                    record_frames=opts.record_frames, record_force=opts.force)


def needs_pgnn(config: FlightConfig) -> bool:
    return isinstance(config.speed_model, Learned)


def run_demo(config: FlightConfig, opts: FlyOptions, trackers=("ev", "depth")) -> dict:
    """The same scenario flown by each tracker on one pipeline (one recording, one .rrd)."""
    run_id, record, rrd = _outputs(opts)
    flights = {}
    with _pipeline(opts, run_id, record, rrd, perception=True, pgnn=needs_pgnn(config)) as p:
        for tracker in trackers:
            cfg = msgspec.structs.replace(config, tracker=tracker)
            outcome = p.fly(cfg, clock=opts.clock)
            flights[tracker] = flight_report(outcome.result, config, rtf=outcome.rtf, clock=outcome.clock, **p.health(outcome, cfg))
    return {"run_id": run_id, "recording": record, "rrd": rrd, "scenario": msgspec.structs.asdict(config.scenario),
            "world": msgspec.structs.asdict(config.world), "flights": flights}


def run_table(gate_speed_m_s: float, cruise_speed_m_s: float, plot_path: str | None, progress: bool) -> dict:
    from tqdm import tqdm

    rows = []
    flights = paper_scenarios(gate_speed_m_s)
    for name, sc in tqdm(flights, desc="oracle flights (in-process)", disable=not progress, unit="flight"):
        cfg = FlightConfig(scenario=sc, planner=PlannerParams(cruise_speed_m_s=cruise_speed_m_s))
        r, _ = fly_in_process(cfg)
        rows.append(
            {
                "config": name,
                "depth_m": sc.depth_m,
                "drone_y_m": sc.drone_y_m,
                "gate_y_m": sc.gate_y_m,
                "gate_direction": sc.gate_direction,
                **flight_report(r),
            }
        )
    report = {"flights": len(rows), "successes": sum(r["success"] for r in rows), "rows": rows}
    if plot_path:
        from evplanner.experiments.plots import plot_table

        plot_table(rows, plot_path)
    return report


def _fly_attached(config: FlightConfig, opts: FlyOptions, run_id: str) -> dict:
    """Fly on services someone else started (same run id, same router)."""
    from evplanner.runtime.pipeline import attached_fly

    flight = attached_fly(run_id, opts.connect, config, opts.clock)
    rec = flight.recording
    o = flight.outcome
    return flight_report(o.result, config, run_id=run_id, recording=None if rec is None else rec.path, recording_flight=None if rec is None else rec.flight_index,
                         rrd=None, rtf=o.rtf, clock=o.clock, **flight.health)


def flight_line(report: dict) -> str:
    """One flight's outcome on one line: verdict, energy, times, perception, t_traj, speed model, clearance."""
    verdict = "SUCCESS" if report["success"] else "FAILURE"
    t_traj = report["t_traj_s"]
    lat = report["detection_latency_ms"]
    speed = "" if report["v_pred_m_s"] is None else f" v={report['v_pred_m_s']:.2f} m/s"
    perception = f"perception={report['perception_time_s']:.2f} s " + (
        f"latency p50/p99={lat['p50']:.1f}/{lat['p99']:.1f} ms ({report['detections_used']} detections) " if lat["p50"] is not None else ""
    )
    return (
        f"{report['tracker']:>6} {verdict}: crossed inside={report['crossed_inside']} collided={report['collided']} "
        f"energy={report['energy_j']:.1f} J (hover {report['hover_energy_j']:.1f} J) "
        f"flight={report['flight_time_s']:.2f} s hover={report['hover_time_s']:.2f} s {perception}"
        f"t_traj={'-' if t_traj is None else f'{t_traj:.2f}'} s{' (lengthened)' if report['t_traj_lengthened'] else ''} "
        f"[{report['velocity_model']}{speed}{', FELL BACK to the fixed speed' if report['velocity_fallback'] else ''}] "
        f"clearance={report['min_clearance_m']:.3f} m"
    )


def fly_lines(report: dict) -> list[str]:
    """`run_flight`'s report for a person: the flight's line with its clock, rtf and run, then the files it wrote."""
    lines = [flight_line(report) + f"  [{report['clock']}, rtf {report['rtf']:.1f}x, run {report['run_id']}]"]
    for what in ("recording", "rrd", "plot"):
        if report.get(what):
            flight = report.get("recording_flight") if what == "recording" else None
            lines.append(f"{what}: {report[what]}" + ("" if flight is None else f" (flight {flight} in it)"))
    return lines


def behind_text(report: dict) -> str:
    """What a realtime flight that fell behind lost: its late ticks and its drops by stage."""
    drops = {k: n for k, n in report["dropped"].items() if n}
    return (f"rtf {report['rtf']:.3f}, {report['late_ticks']} ticks late (max {report['max_late_ms']:.1f} ms at {report.get('max_late_at_s', 0.0):.2f} s), "
            f"dropped {sum(drops.values())}" + (f" ({', '.join(f'{k} {n}' for k, n in sorted(drops.items()))})" if drops else "")
            + (f", unreported: {', '.join(report['unreported'])}" if report.get("unreported") else ""))


def demo_lines(report: dict, seed: int) -> list[str]:
    """`run_demo`'s report for a person: the scenario, each tracker's flight, EV minus Depth, the files it wrote."""
    s = report["scenario"]
    lines = [f"scenario: depth {s['depth_m']:g} m, drone y {s['drone_y_m']:+g} m, gate y {s['gate_y_m']:+g} m moving {s['gate_direction']:+d} "
             f"at {s['gate_speed_m_s']:g} m/s (seed {seed})"]
    lines += [flight_line(r) for r in report["flights"].values()]
    ev, dp = report["flights"]["ev"], report["flights"]["depth"]
    lines.append(f"EV vs Depth: energy {ev['energy_j'] - dp['energy_j']:+.1f} J, hover {ev['hover_time_s'] - dp['hover_time_s']:+.2f} s")
    return lines + [f"{what}: {report[what]}" for what in ("recording", "rrd") if report.get(what)]


def table_lines(report: dict) -> list[str]:
    """`run_table`'s report for a person: one line per start configuration, then the success count."""
    lines = [f"{row['config']:>10} drone_y={row['drone_y_m']:+.0f} gate_y={row['gate_y_m']:+.0f} dir={row['gate_direction']:+d} "
             f"{'ok ' if row['success'] else 'FAIL'} E={row['energy_j']:.1f} J t_traj={row['t_traj_s']:.2f} s" for row in report["rows"]]
    return lines + [f"success {report['successes']}/{report['flights']}"]
