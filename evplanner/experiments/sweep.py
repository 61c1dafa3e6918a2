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

import hashlib
import json
import os
import threading
import time
import tomllib
from itertools import product
from pathlib import Path

import msgspec

from evplanner.errors import ConfigError
from evplanner.safepath import atomic_output

SETTINGS: dict[str, object] = {
    "depth_m": 4.0, "drone_y_m": 0.0, "gate_y_m": 2.0, "gate_direction": -1, "gate_speed_m_s": 0.8,
    "tracker": "oracle", "velocity_model": "pgnn", "cruise_speed_m_s": 3.0, "energy_set": "public_code", "latency": "model",
    "commit_rule": "span",
}
"""What an experiment may set, with the value a flight gets when it does not (`fly`'s defaults)."""

ROW_FIELDS = (
    "success", "collided", "crossed_inside", "crossing_offset_m", "energy_j", "hover_energy_j", "flight_energy_j", "hover_time_s",
    "flight_time_s", "perception_time_s", "t_traj_s", "detections_used", "detection_latency_ms_p50", "detection_latency_ms_p99",
    "min_clearance_m", "timed_out", "v_pred_m_s", "velocity_fallback", "sim_time_s", "wall_time_s",
)


class Experiment(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    name: str
    description: str = ""
    runs: int = 1
    seed0: int = 0
    grid: dict[str, list] = {}
    fixed: dict[str, object] = {}

    def __post_init__(self):
        if self.runs < 1:
            raise ConfigError(f"experiment {self.name}: runs must be >= 1")
        unknown = sorted((set(self.grid) | set(self.fixed)) - set(SETTINGS))
        if unknown:
            raise ConfigError(f"experiment {self.name}: unknown setting(s) {', '.join(unknown)} (known: {', '.join(SETTINGS)})")
        if set(self.grid) & set(self.fixed):
            raise ConfigError(f"experiment {self.name}: {', '.join(sorted(set(self.grid) & set(self.fixed)))} both in grid and fixed")
        for k, v in self.grid.items():
            if not v:
                raise ConfigError(f"experiment {self.name}: grid {k} has no values")

    def flights(self) -> list[dict]:
        """Every flight: its settings (all of `SETTINGS`), seed and id, in a fixed order."""
        keys = list(self.grid)
        out = []
        for values in product(*(self.grid[k] for k in keys)):
            settings = {**SETTINGS, **self.fixed, **dict(zip(keys, values))}
            for run in range(self.runs):
                seed = self.seed0 + run
                out.append({"id": flight_id(settings, seed), "seed": seed, **settings})
        return out


def flight_id(settings: dict, seed: int) -> str:
    return hashlib.sha1(json.dumps({"settings": settings, "seed": seed}, sort_keys=True).encode()).hexdigest()[:16]


def load_experiment(path: str | Path) -> Experiment:
    try:
        data = tomllib.loads(Path(path).read_text())
    except OSError as e:
        raise ConfigError(f"{path}: cannot read ({e.strerror})") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML ({e})") from None
    try:
        return msgspec.convert(data, Experiment)
    except msgspec.ValidationError as e:
        raise ConfigError(f"{path}: {e}") from None


def flight_config_of(flight: dict):
    """The `FlightConfig` a flight's settings stand for (the camera stops at the commit)."""
    from evplanner.experiments.flights import flight_config

    s = flight
    return flight_config(s["depth_m"], s["drone_y_m"], s["gate_y_m"], s["gate_speed_m_s"], int(s["gate_direction"]), s["tracker"],
                         s["cruise_speed_m_s"], s["energy_set"], s["seed"], velocity_model=s["velocity_model"], latency=s["latency"],
                         commit_rule=s["commit_rule"])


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
    cfg = flight_config_of(flight)
    t0 = time.perf_counter()
    outcome = _PIPELINE.fly(cfg)
    r = outcome.result
    return {**flight, **{k: getattr(r, k) for k in ROW_FIELDS}, "flight_wall_s": time.perf_counter() - t0}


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
    repo = str(Path(__file__).resolve().parents[2])
    env = {"env_vars": {"PYTHONPATH": os.pathsep.join(filter(None, [repo, os.environ.get("PYTHONPATH")])), "RAY_USAGE_STATS_ENABLED": "0"}}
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
              ray_address: str | None = None) -> dict:
    """Fly every flight of the experiment not yet in `out_dir/flights.jsonl`; write the table.
    `ray_address`: run the flights as Ray tasks (`"local"` or a cluster's address) instead of
    local worker processes; the rows are the same flight for flight (lockstep, seeded)."""
    from tqdm import tqdm

    from evplanner.experiments.flights import needs_pgnn

    exp = load_experiment(path)
    if runs is not None:
        exp = msgspec.structs.replace(exp, runs=runs)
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
    todo = [f for f in flights if f["id"] not in done]
    configs = [flight_config_of(f) for f in todo]
    perception = any(c.frame_rate_hz > 0 for c in configs)
    pgnn = any(needs_pgnn(c) for c in configs)
    t0 = time.perf_counter()
    bar = tqdm(total=len(flights), initial=len(flights) - len(todo), desc=f"sweep {exp.name}", unit="flight", disable=not progress)
    if todo:
        results = (_ray_results(todo, workers, perception, pgnn, ray_address) if ray_address
                   else _local_results(todo, workers, perception, pgnn))
        with open(lines, "a") as sink:
            for row in results:
                sink.write(json.dumps(row) + "\n")
                sink.flush()
                os.fsync(sink.fileno())
                done[row["id"]] = row
                bar.update(1)
    bar.close()
    rows = [done[f["id"]] for f in flights]
    table = write_table(rows, out)
    return {"experiment": exp.name, "flights": len(flights), "flown_now": len(todo), "wall_time_s": time.perf_counter() - t0,
            "successes": sum(bool(r["success"]) for r in rows), **table}


def write_table(rows: list[dict], out: Path) -> dict:
    """`flights.csv` and `flights.parquet`: one row per flight, in the experiment's order."""
    import csv

    import pyarrow as pa
    import pyarrow.parquet as pq

    columns = list(rows[0]) if rows else ["id"]
    with atomic_output(out / "flights.csv") as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns)
        w.writeheader()
        w.writerows(rows)
    with atomic_output(out / "flights.parquet") as tmp:
        pq.write_table(pa.Table.from_pylist(rows), tmp)
    return {"csv": str(out / "flights.csv"), "parquet": str(out / "flights.parquet")}
