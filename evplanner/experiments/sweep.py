"""Sweeps: a declared grid of flights, flown by worker processes, resumable (`evplanner sweep`).

An experiment is a TOML file (`experiments/<name>.toml`): `runs` per grid point, the `grid`
(setting -> values, crossed), and `fixed` settings. Each flight is the grid point's settings
plus its seed (`seed0 + run`); its id is a hash of both, so the same file gives the same flights.

The output folder keeps a copy of the experiment and `flights.jsonl`, one line per finished
flight, appended and flushed to disk as each one lands: a killed sweep loses at most the flights
in the air, and a restarted one flies only what the file does not have (a torn last line is
ignored). The tidy table (`flights.csv`, `flights.parquet`: one row per flight, every input
setting, seed, outcome, energies, hover time, detections, latency, crossing offset, wall time)
is written from the JSON lines at the end. Each worker keeps one private pipeline (router and
services) and resets it between flights; run-to-run variation comes only from the seed (sensor
noise and the event camera's pixel mismatch), never from timing, since flights are lockstep.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import threading
import time
import tomllib
from itertools import product
from pathlib import Path

import msgspec

from evplanner.errors import ConfigError, parse_mode
from evplanner.io.recording import code_revision
from evplanner.safepath import atomic_output
from evplanner.scenario import Scenario
from evplanner.tracking.params import PerceptionSpan
from evplanner.world.gate import GateManeuver

SETTINGS: dict[str, object] = {
    "depth_m": 4.0, "drone_y_m": 0.0, "gate_y_m": 2.0, "gate_direction": -1, "gate_speed_m_s": 0.8,
    "tracker": "oracle", "velocity_model": "pgnn", "cruise_speed_m_s": 3.0, "energy_set": "public_code", "latency": "calibrated",
    "commit_rule": "uncertainty", "ev_extra_latency_ms": 0.0, "depth_extra_latency_ms": 0.0, "event_noise_scale": 1.0,
    "depth_noise_scale": 1.0, "contrast_threshold": 0.25, "exposure_gain": 1.0, "cell": "", "start": "", "measure": "flight",
    "gate_maneuver": "", "perception": "hover-only", "maneuver_lead_s": 0.0, "maneuver_dv_m_s": 0.0,
}
"""What an experiment may set, with the value a flight gets when it does not (`fly`'s defaults).

- `cell`: one of the paper's 15 table cells (`d2/row0` .. `d6/row2`); it sets the start (depth,
  drone and ring y, gate direction) to the cell's sign and direction variant `run % variants`.
- `start`: one of the 25 start points (`d2/y-1`: depth 2 m, drone y -1 m), the ring's start from
  the paper's table, spread over its variants the same way.
- `tracker = "best"`: the best known flight of the flight's start (`experiments/best.py`: the whole
  flight solved as an optimal control problem, then flown), the reference the others are measured
  against; a local optimum, not a limit.
- `measure = "tracking"`: a hover in front of the ring scored for IoU and lateral error
  (`tracking/evaluate.py`), not a flight.
- `*_extra_latency_ms`: processing latency added to every detection; `*_noise_scale`: the
  sensors' noise figures times this; `contrast_threshold`: the event camera's C+ = C-;
  `exposure_gain`: the rendered intensity times this (a dim scene).
- `gate_maneuver`: `T:V`, the ring's change of course (`fly --gate-maneuver`); "" for none.
- `perception`: `hover-only` (perceive, commit, fly open loop) or `whole-flight` (perceive and
  replan to the crossing: `fly --perception`).
- `maneuver_lead_s` > 0: the ring changes course this long before the crossing, by
  `maneuver_dv_m_s` (signed, added to its velocity then; the sum cut at +-4 m/s). The crossing
  is that of the same start's hover-only oracle flight (`flights.maneuver_before_crossing`)."""

ADDED_SETTINGS: dict[str, object] = {"gate_maneuver": "", "perception": "hover-only", "maneuver_lead_s": 0.0, "maneuver_dv_m_s": 0.0}
"""Settings added after results were first committed, each with the value every flight had before
it existed. A flight whose setting has that value keeps the id it had (the setting is left out of
the id), and a row without the setting flew that value."""

MEASURES = ("flight", "tracking")

ROW_FIELDS = (
    "success", "collided", "crossed_inside", "crossing_offset_m", "energy_j", "hover_energy_j", "flight_energy_j", "hover_time_s",
    "flight_time_s", "perception_time_s", "t_traj_s", "detections_used", "detection_latency_ms_p50", "detection_latency_ms_p99",
    "min_clearance_m", "timed_out", "v_pred_m_s", "velocity_fallback", "t_traj_lengthened", "max_tracking_error_m", "gate_y_predicted_m",
    "gate_y_at_crossing_m", "saturated_fraction", "sim_time_s", "wall_time_s", "replans", "crossing_time_s",
)
TRACKING_FIELDS = ("mean_iou", "peak_iou", "frames", "detection_rate", "lateral_error_m")
WALL_CLOCK_FIELDS = ("wall_time_s", "flight_wall_s")
"""The only row fields that differ between two sweeps of the same experiment."""


class Part(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One crossed grid of an experiment (an experiment is one or more)."""

    name: str = ""
    runs: int | None = None
    grid: dict[str, list] = {}
    fixed: dict[str, object] = {}


class Experiment(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    name: str
    description: str = ""
    runs: int = 1
    seed0: int = 0
    grid: dict[str, list] = {}
    fixed: dict[str, object] = {}
    part: list[Part] = []
    """`[[part]]` tables: grids flown one after another (each with its own `grid`, `fixed` and
    optionally `runs`), on top of the experiment's own `fixed`; without any, the experiment's
    `grid` is its one part."""

    def __post_init__(self):
        if self.runs < 1 or any(p.runs is not None and p.runs < 1 for p in self.part):
            raise ConfigError(f"experiment {self.name}: runs must be >= 1")
        if self.part and self.grid:
            raise ConfigError(f"experiment {self.name}: a top-level grid and [[part]] tables: put the grid in a part")
        for p in self.parts:
            where = f"experiment {self.name}" + (f", part {p.name}" if p.name else "")
            fixed = {**self.fixed, **p.fixed}
            unknown = sorted((set(p.grid) | set(fixed)) - set(SETTINGS))
            if unknown:
                raise ConfigError(f"{where}: unknown setting(s) {', '.join(unknown)} (known: {', '.join(SETTINGS)})")
            if set(p.grid) & set(fixed):
                raise ConfigError(f"{where}: {', '.join(sorted(set(p.grid) & set(fixed)))} both in grid and fixed")
            for k, v in p.grid.items():
                if not v:
                    raise ConfigError(f"{where}: grid {k} has no values")
            self._check_values(where, p.grid, fixed)
        if len({p.name for p in self.parts}) < len(self.parts):
            raise ConfigError(f"experiment {self.name}: two parts with the same name")

    def smoke(self) -> Experiment:
        """A few flights of the same shape (the tests' version): one run, each grid's first and
        last values, every tracker, the first start point or cell."""
        def cut(k, v):
            return v if k == "tracker" else v[:1] if k in ("start", "cell") else list(dict.fromkeys([v[0], v[-1]]))

        parts = [msgspec.structs.replace(p, runs=None, grid={k: cut(k, v) for k, v in p.grid.items()}) for p in self.part]
        return msgspec.structs.replace(self, name=f"{self.name}-smoke", runs=1, part=parts, grid={k: cut(k, v) for k, v in self.grid.items()})

    def _check_values(self, where: str, grid: dict[str, list], fixed: dict[str, object]) -> None:
        """Each value of the setting's type (numbers as numbers, names as names), and no start
        given twice: a `cell` or `start` sets the depth, the drone and ring y and the direction."""
        for k, values in [*grid.items(), *((k, [v]) for k, v in fixed.items())]:
            want = type(SETTINGS[k])
            for v in values:
                numeric = want in (int, float) and isinstance(v, (int, float)) and not isinstance(v, bool)
                if not (numeric or isinstance(v, want)):
                    raise ConfigError(f"{where}: {k} = {v!r} is not a {want.__name__}")
        named = [k for k in ("cell", "start") if k in grid or k in fixed]
        clash = sorted({"depth_m", "drone_y_m", "gate_y_m", "gate_direction"} & (set(grid) | set(fixed)))
        if named and clash:
            raise ConfigError(f"{where}: {named[0]} sets the start; {', '.join(clash)} cannot be set as well")
        if fixed.get("measure", SETTINGS["measure"]) == "tracking" or "tracking" in grid.get("measure", []):
            bad = sorted({t for t in grid.get("tracker", [fixed.get("tracker", SETTINGS["tracker"])])} - {"ev", "depth"})
            if bad:
                raise ConfigError(f"{where}: measure = tracking scores a tracker: ev or depth, not {', '.join(bad)}")
        for v in [*grid.get("maneuver_lead_s", []), *([fixed["maneuver_lead_s"]] if "maneuver_lead_s" in fixed else [])]:
            if not 0 <= v <= 10:
                raise ConfigError(f"{where}: maneuver_lead_s = {v!r} is outside 0..10 s")
        if ("maneuver_lead_s" in grid or "maneuver_lead_s" in fixed) and ("gate_maneuver" in grid or "gate_maneuver" in fixed):
            raise ConfigError(f"{where}: maneuver_lead_s places the maneuver; gate_maneuver cannot be set as well")
        for v in [*grid.get("perception", []), *([fixed["perception"]] if "perception" in fixed else [])]:
            parse_mode(PerceptionSpan, v, f"{where}: perception")
        for v in [*grid.get("gate_maneuver", []), *([fixed["gate_maneuver"]] if "gate_maneuver" in fixed else [])]:
            if v:
                try:
                    Scenario(gate_maneuver=GateManeuver.parse(v))
                except ConfigError as e:
                    raise ConfigError(f"{where}: gate_maneuver = {v!r}: {e}") from None

    @property
    def parts(self) -> list[Part]:
        return self.part or [Part(grid=self.grid)]

    def flights(self, defaults: dict | None = None) -> list[dict]:
        """Every flight: its part, settings (all of `SETTINGS`, the start resolved), seed and id, in a fixed order.
        `defaults`: the settings' defaults to use instead of today's `SETTINGS` (the report
        reading results flown before a default changed: `report._flown_defaults`)."""
        out = []
        for p in self.parts:
            keys = list(p.grid)
            for values in product(*(p.grid[k] for k in keys)):
                settings = _normalised({**(SETTINGS if defaults is None else defaults), **self.fixed, **p.fixed, **dict(zip(keys, values))})
                for run in range(self.runs if p.runs is None else p.runs):
                    seed = self.seed0 + run
                    flight = {**settings, **start_of(settings, run)}
                    out.append({"id": flight_id(flight, seed), "part": p.name, "run": run, "seed": seed, **flight})
        return out


def _normalised(settings: dict) -> dict:
    """Numbers as the setting's type (`depth_m = 2` is 2.0) and a maneuver as `T:V` in shortest
    form (`1.0:2` is `1:2`), so one flight has one id however written."""
    out = {k: float(v) if type(SETTINGS[k]) is float and isinstance(v, int) else v for k, v in settings.items()}
    if out.get("gate_maneuver"):
        m = GateManeuver.parse(out["gate_maneuver"])
        out["gate_maneuver"] = f"{m.t_s:g}:{m.velocity_m_s:g}"
    return out


def start_of(settings: dict, run: int) -> dict:
    """The start a `cell` or `start` setting stands for at this run (nothing if neither is set)."""
    from evplanner.scenario import paper_scenarios

    cell, start = settings["cell"], settings["start"]
    if not cell and not start:
        return {}
    if cell and start:
        raise ConfigError("a flight has a cell or a start point, not both")
    table = paper_scenarios(settings["gate_speed_m_s"])
    if cell:
        variants = [sc for name, sc in table if name == cell]
        known = sorted({name for name, _ in table})
    else:
        variants = [sc for _, sc in table if start == start_point_name(sc.depth_m, sc.drone_y_m)]
        known = sorted({start_point_name(sc.depth_m, sc.drone_y_m) for _, sc in table})
    if not variants:
        raise ConfigError(f"unknown {'cell' if cell else 'start point'} {cell or start!r} (known: {', '.join(known)})")
    sc = variants[run % len(variants)]
    return {"depth_m": sc.depth_m, "drone_y_m": sc.drone_y_m, "gate_y_m": sc.gate_y_m, "gate_direction": sc.gate_direction}


def start_point_name(depth_m: float, drone_y_m: float) -> str:
    return f"d{depth_m:g}/y{drone_y_m:g}"


def flight_id(settings: dict, seed: int) -> str:
    kept = {k: v for k, v in settings.items() if not (k in ADDED_SETTINGS and v == ADDED_SETTINGS[k])}
    return hashlib.sha1(json.dumps({"settings": kept, "seed": seed}, sort_keys=True).encode()).hexdigest()[:16]


def load_experiment(path: str | Path) -> Experiment:
    try:
        data = tomllib.loads(Path(path).read_text())
    except OSError as e:
        raise ConfigError(f"{path}: cannot read ({e.strerror})") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML ({e})") from None
    try:
        exp = msgspec.convert(data, Experiment)
    except msgspec.ValidationError as e:
        raise ConfigError(f"{path}: {e}") from None
    for f in exp.flights():
        flight_config_of(f)  # every flight's settings are valid before any is flown
    return exp


def flight_config_of(flight: dict):
    """The `FlightConfig` a flight's settings stand for (the camera stops at the commit)."""
    from evplanner.experiments.flights import flight_config

    s = flight
    if s["measure"] not in MEASURES:
        raise ConfigError(f"unknown measure {s['measure']!r} (choose from {', '.join(MEASURES)})")
    tracker = "oracle" if s["tracker"] == "best" else s["tracker"]
    cfg = flight_config(s["depth_m"], s["drone_y_m"], s["gate_y_m"], s["gate_speed_m_s"], int(s["gate_direction"]), tracker,
                        s["cruise_speed_m_s"], s["energy_set"], s["seed"], velocity_model=s["velocity_model"], latency=s["latency"],
                        commit_rule=s["commit_rule"], gate_maneuver=GateManeuver.parse(s["gate_maneuver"]) if s["gate_maneuver"] else None,
                        perception_span=PerceptionSpan(s["perception"]))
    p = cfg.perception
    ev, dep, k = p.events, p.depth, s["event_noise_scale"]
    events = msgspec.structs.replace(ev, contrast_on=s["contrast_threshold"], contrast_off=s["contrast_threshold"],
                                     shot_noise_hz=ev.shot_noise_hz * k, leak_hz=ev.leak_hz * k, hot_pixel_hz=ev.hot_pixel_hz * k)
    k = s["depth_noise_scale"]
    depth = msgspec.structs.replace(dep, noise_sigma0_m=dep.noise_sigma0_m * k, noise_k_per_m=dep.noise_k_per_m * k)
    latency = msgspec.structs.replace(p.latency, ev_extra_ms=s["ev_extra_latency_ms"], depth_extra_ms=s["depth_extra_latency_ms"])
    perception = msgspec.structs.replace(p, events=events, depth=depth, latency=latency)
    cfg = msgspec.structs.replace(cfg, perception=perception, camera=msgspec.structs.replace(cfg.camera, exposure_gain=s["exposure_gain"]))
    if s["maneuver_lead_s"] > 0:
        from evplanner.experiments.flights import maneuver_before_crossing

        maneuver = maneuver_before_crossing(cfg, s["maneuver_lead_s"], s["maneuver_dv_m_s"])
        cfg = msgspec.structs.replace(cfg, scenario=msgspec.structs.replace(cfg.scenario, gate_maneuver=maneuver))
    return cfg


def done_flights(path: Path) -> dict[str, dict]:
    """The finished flights in `flights.jsonl` by id (a torn last line from a kill is skipped)."""
    out: dict[str, dict] = {}
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue
            out[row["id"]] = row
    return out


_PIPELINE = None


def _watch_parent(parent_pid: int) -> None:
    """A worker whose sweep was killed exits (closing its pipeline's services with it)."""
    while os.getppid() == parent_pid:
        time.sleep(0.5)
    os._exit(1)


def _worker_start(perception: bool, pgnn: bool, parent_pid: int) -> None:
    """One private pipeline per worker process, kept for all its flights."""
    from multiprocessing.util import Finalize

    from evplanner.runtime.pipeline import Pipeline

    global _PIPELINE
    threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True).start()
    _PIPELINE = Pipeline(perception=perception, pgnn=pgnn).__enter__()
    Finalize(_PIPELINE, _PIPELINE.__exit__, args=(None, None, None), exitpriority=10)  # a pool worker exits without atexit


def _fly(flight: dict) -> dict:
    t0 = time.perf_counter()
    if flight["measure"] == "tracking":
        row = _track(flight)
    elif flight["tracker"] == "best":
        row = _best(flight)
    else:
        r = _PIPELINE.fly(flight_config_of(flight)).result
        row = {k: getattr(r, k) for k in ROW_FIELDS}
    return {**flight, **dict.fromkeys(ROW_FIELDS + TRACKING_FIELDS), **row, "flight_wall_s": time.perf_counter() - t0}


@functools.lru_cache(maxsize=256)
def _best_of(config_json: bytes) -> dict:
    from evplanner.config import FlightConfig
    from evplanner.experiments.best import sweep_row

    cfg = msgspec.json.decode(config_json, type=FlightConfig)
    return sweep_row(cfg.scenario, cfg)


def _best(flight: dict) -> dict:
    """The best known flight of the flight's run (its start as the run's seed varies it: the same
    world its EV and Depth flights fly), as a row: a flight's fields plus `model_energy_j`,
    `crossing_offset_m` and `t_cross_s`."""
    return dict(_best_of(msgspec.json.encode(flight_config_of(flight))))


def _track(flight: dict) -> dict:
    """Hover `depth_m` in front of the ring for 1.5 s; the flight's tracker scored on it."""
    from evplanner.tracking.evaluate import TRACKING_HOVER_S, hover_events, score_depth_tracker, score_ev_tracker

    cfg = flight_config_of(flight)
    p = cfg.perception
    rec = hover_events(cfg.scenario.depth_m, TRACKING_HOVER_S, cfg.scenario.gate_speed_m_s, cfg.scenario.gate_y_m, camera=cfg.camera,
                       events=p.events, seed=cfg.seed, depth_params=p.depth)
    if cfg.tracker == "ev":
        score = score_ev_tracker(rec, p.snn)
    elif cfg.tracker == "depth":
        score = score_depth_tracker(rec, p.depth_tracker, readout_delay_s=p.depth.readout_delay_s)
    else:
        raise ConfigError(f"measure = tracking needs tracker ev or depth, not {cfg.tracker}")
    return {**{k: getattr(score, k) for k in TRACKING_FIELDS}, "success": score.detection_rate > 0}


def _local_results(todo: list[dict], workers: int, perception: bool, pgnn: bool):
    """Each finished flight's row as it lands, from spawned worker processes."""
    import concurrent.futures as cf
    import multiprocessing as mp

    with cf.ProcessPoolExecutor(
        max_workers=max(1, min(workers, len(todo))), mp_context=mp.get_context("spawn"),
        initializer=_worker_start, initargs=(perception, pgnn, os.getpid()),
    ) as pool:
        for fut in cf.as_completed([pool.submit(_fly, f) for f in todo]):
            yield fut.result()


class _RayWorker:
    """A Ray actor holding one private pipeline for all the flights it is given."""

    def __init__(self, perception: bool, pgnn: bool):
        from evplanner.runtime.pipeline import Pipeline

        global _PIPELINE
        _PIPELINE = Pipeline(perception=perception, pgnn=pgnn).__enter__()

    def fly(self, flight: dict) -> dict:
        return _fly(flight)

    def close(self) -> None:
        _PIPELINE.__exit__(None, None, None)


def _ray_results(todo: list[dict], workers: int, perception: bool, pgnn: bool, address: str):
    """The same flights as Ray tasks on `workers` actors: a local Ray instance on loopback
    (`address="local"`) or an existing cluster (`ray start --head` on one machine, `ray start
    --address=HEAD:6379` on the others, then `--ray HEAD:6379`)."""
    try:
        import ray
        from ray.util.actor_pool import ActorPool
    except ImportError:
        raise ConfigError("--ray needs Ray: pip install 'evplanner[ray]'") from None
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # nothing leaves the machine
    env = {"env_vars": {"RAY_USAGE_STATS_ENABLED": "0"}}  # the workers import evplanner as installed (Ray also puts our cwd on their path)
    if address == "local":
        ray.init(num_cpus=workers, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False, runtime_env=env)
    else:
        ray.init(address=address, log_to_driver=False, runtime_env=env)
    try:
        actor = ray.remote(num_cpus=1)(_RayWorker)
        actors = [actor.remote(perception, pgnn) for _ in range(max(1, min(workers, len(todo))))]
        yield from ActorPool(actors).map_unordered(lambda a, f: a.fly.remote(f), todo)
        ray.get([a.close.remote() for a in actors])
    finally:
        ray.shutdown()


def run_sweep(path: str | Path, out_dir: str | Path, workers: int = 1, runs: int | None = None, progress: bool = False,
              ray_address: str | None = None, smoke: bool = False) -> dict:
    """Fly every flight of the experiment not yet in `out_dir/flights.jsonl`; write the table.
    `ray_address`: run the flights as Ray tasks (`"local"` or a cluster's address) instead of
    local worker processes; the rows are the same flight for flight (lockstep, seeded)."""
    from tqdm import tqdm

    from evplanner.experiments.flights import needs_pgnn

    exp = load_experiment(path)
    if smoke:
        exp = exp.smoke()
    if runs is not None:
        exp = msgspec.structs.replace(exp, runs=runs, part=[msgspec.structs.replace(p, runs=None) for p in exp.part])
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    spec = out / "experiment.json"
    declared = msgspec.json.encode(exp)
    if spec.exists() and spec.read_bytes() != declared:
        raise ConfigError(f"{out} holds the results of another experiment (or other settings): use another -o folder")
    spec.write_bytes(declared)
    flights = exp.flights()
    lines = out / "flights.jsonl"
    done = done_flights(lines)
    todo = list({f["id"]: f for f in flights if f["id"] not in done}.values())  # two parts may share a flight: flown once
    configs = [flight_config_of(f) for f in todo if f["measure"] == "flight" and f["tracker"] != "best"]
    perception = any(c.frame_rate_hz > 0 for c in configs)
    pgnn = any(needs_pgnn(c) for c in configs)
    t0, commit = time.perf_counter(), code_revision()  # the code that flies them: taken before, not after
    sweep = {"experiment": exp.name, "flights": len(flights), "flown_now": 0, "wall_time_s": 0.0, "workers": workers,
             "engine": "ray" if ray_address else "local", "commit": commit, "machine": _machine()}
    bar = tqdm(total=len(flights), initial=len(flights) - len(todo), desc=f"sweep {exp.name}", unit="flight", disable=not progress)
    try:
        if todo:
            results = (_ray_results(todo, workers, perception, pgnn, ray_address) if ray_address
                       else _local_results(todo, workers, perception, pgnn))
            with open(lines, "a") as sink:
                for row in results:
                    row = {**row, "machine": _machine()["fingerprint"], **_calibration_of(row)}
                    sink.write(json.dumps(row) + "\n")
                    sink.flush()
                    os.fsync(sink.fileno())
                    done[row["id"]] = row
                    sweep["flown_now"] += 1
                    bar.update(1)
        rows = [{**done[f["id"]], "part": f["part"], "run": f["run"]} for f in flights]
        table = write_table(rows, out)
    except BaseException as e:  # Ctrl-C (interrupted) or an error: the flights it flew cost wall time too
        _log_sweep(out, {**sweep, "wall_time_s": time.perf_counter() - t0, "finished": None, "interrupted": isinstance(e, KeyboardInterrupt),
                         "error": "interrupted" if isinstance(e, KeyboardInterrupt) else f"{type(e).__name__}: {e}"})
        raise
    finally:
        bar.close()
    wall_s = time.perf_counter() - t0
    _log_sweep(out, {**sweep, "wall_time_s": wall_s, "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "interrupted": False})
    return {"experiment": exp.name, "flights": len(flights), "distinct_flights": len(done), "flown_now": len(todo), "wall_time_s": wall_s,
            "successes": sum(bool(r["success"]) for r in rows), **table}


def _log_sweep(out: Path, sweep: dict) -> None:
    """One line in `sweeps.jsonl` per sweep, finished or interrupted: its share of the work, for the
    report's wall times (`finished` is null and `interrupted` true for one stopped early)."""
    with open(out / "sweeps.jsonl", "a") as log:
        log.write(json.dumps(sweep) + "\n")


def _calibration_of(row: dict) -> dict:
    """A `calibrated` flight's latency calibration (the SHA-256 of its file): a row is flown again
    the same only with the same calibration."""
    from evplanner.trackers import PERCEIVING
    from evplanner.tracking.latency import load_calibration

    if row.get("latency") != "calibrated" or row.get("measure", "flight") != "flight" or row.get("tracker") not in PERCEIVING:
        return {}
    cal = load_calibration()
    return {"latency_calibration_sha256": cal.sha256} if cal.has(row["tracker"]) else {}


def _machine() -> dict:
    """The machine flying this sweep (`evplanner.machine.record()`): in `sweeps.jsonl`, and its
    fingerprint in every row, since a row is bit-exact only on its machine (`report --check`)."""
    from evplanner.machine import record

    return record()


def write_table(rows: list[dict], out: Path) -> dict:
    """`flights.csv` and `flights.parquet`: one row per flight, in the experiment's order."""
    import csv

    import pyarrow as pa
    import pyarrow.parquet as pq

    columns = list(dict.fromkeys(k for r in rows for k in r)) if rows else ["id"]
    with atomic_output(out / "flights.csv") as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns)
        w.writeheader()
        w.writerows(rows)
    with atomic_output(out / "flights.parquet") as tmp:
        pq.write_table(pa.Table.from_pylist(rows), tmp)
    return {"csv": str(out / "flights.csv"), "parquet": str(out / "flights.parquet")}
