"""`evplanner sweep`: a declared grid, flown once per flight even across a kill."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from evplanner.errors import ConfigError
from evplanner.experiments.sweep import WALL_CLOCK_FIELDS, Experiment, done_flights, load_experiment, run_sweep

REPO = Path(__file__).resolve().parents[1]
SMOKE = REPO / "experiments" / "smoke.toml"


def test_an_experiment_expands_to_its_grid_times_runs_with_stable_ids(tmp_path):
    exp = load_experiment(SMOKE)
    flights = exp.flights()
    assert len(flights) == 2 * 2 * 2 and len({f["id"] for f in flights}) == 8
    assert [f["id"] for f in load_experiment(SMOKE).flights()] == [f["id"] for f in flights]
    assert {(f["depth_m"], f["tracker"], f["seed"]) for f in flights} == {(d, t, s) for d in (2.0, 3.0) for t in ("oracle", "ev") for s in (0, 1)}
    assert all(f["velocity_model"] == "fixed" and f["gate_y_m"] == 1.0 and f["gate_speed_m_s"] == 0.8 for f in flights)
    with pytest.raises(ConfigError, match="unknown setting"):
        Experiment(name="x", grid={"depht_m": [1.0]})
    with pytest.raises(ConfigError, match="both in grid and fixed"):
        Experiment(name="x", grid={"depth_m": [1.0]}, fixed={"depth_m": 2.0})
    bad = tmp_path / "bad.toml"
    bad.write_text("name = [")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_experiment(bad)


def test_a_torn_last_line_is_not_a_finished_flight(tmp_path):
    lines = tmp_path / "flights.jsonl"
    lines.write_text(json.dumps({"id": "a", "success": True}) + "\n" + '{"id": "b", "succ')
    assert list(done_flights(lines)) == ["a"]


@pytest.mark.slow
def test_a_killed_sweep_resumes_and_flies_every_flight_exactly_once(tmp_path):
    out = tmp_path / "smoke"
    cmd = [sys.executable, "-m", "evplanner", "sweep", str(SMOKE), "-o", str(out), "--workers", "2", "--json"]
    sweep = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    lines = out / "flights.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline and len(done_flights(lines)) < 2:
        time.sleep(0.2)
    assert len(done_flights(lines)) >= 2, "no flight finished"
    os.kill(sweep.pid, signal.SIGKILL)
    sweep.wait(10)
    before = done_flights(lines)
    assert 2 <= len(before) < 8
    report = json.loads(subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300, check=True).stdout)
    assert report["flights"] == 8 and report["flown_now"] == 8 - len(before) and report["successes"] == 8
    ids = [json.loads(line)["id"] for line in lines.read_text().splitlines()]
    assert sorted(ids) == sorted(f["id"] for f in load_experiment(SMOKE).flights())  # each exactly once
    table = pq.read_table(out / "flights.parquet").to_pylist()
    assert [r["id"] for r in table] == [f["id"] for f in load_experiment(SMOKE).flights()]
    assert all(r["success"] and r["energy_j"] == pytest.approx(r["hover_energy_j"] + r["flight_energy_j"]) for r in table)
    ev = [r for r in table if r["tracker"] == "ev"]
    assert all(r["detections_used"] > 0 and r["detection_latency_ms_p50"] > 0 for r in ev)
    # a finished sweep flies nothing again; another experiment cannot reuse the folder
    assert run_sweep(SMOKE, out)["flown_now"] == 0
    other = tmp_path / "other.toml"
    other.write_text(SMOKE.read_text().replace("runs = 2", "runs = 3"))
    with pytest.raises(ConfigError, match="another experiment"):
        run_sweep(other, out)


@pytest.mark.slow
def test_ray_local_gives_the_local_workers_results_flight_for_flight(tmp_path):
    pytest.importorskip("ray")
    exp = tmp_path / "small.toml"
    exp.write_text('name = "small"\nruns = 2\n[grid]\ntracker = ["oracle", "ev"]\n[fixed]\nvelocity_model = "fixed"\ndepth_m = 3.0\ngate_y_m = 1.0\n')
    local = run_sweep(exp, tmp_path / "local", workers=2)
    on_ray = run_sweep(exp, tmp_path / "ray", workers=2, ray_address="local")
    assert local["flights"] == on_ray["flights"] == on_ray["flown_now"] == 4 and on_ray["successes"] == 4
    wall = set(WALL_CLOCK_FIELDS)  # the only fields the wall clock sets
    rows = [[{k: v for k, v in r.items() if k not in wall} for r in pq.read_table(tmp_path / d / "flights.parquet").to_pylist()] for d in ("local", "ray")]
    assert rows[0] == rows[1]
    assert any(r["detections_used"] > 0 for r in rows[1])
