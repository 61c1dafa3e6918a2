"""The best known flight (optimal control, flown): below the centre-crossing reference, a model
the flight agrees with, a crossing inside the clearance, and the same flight from the same call."""

import json
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from evplanner.config import FlightConfig
from evplanner.experiments.best import (
    BestParams, best_flight, clearance_m, fly_centre_crossing, fly_solution, gate_segments, solve_ocp,
)
from evplanner.scenario import NO_VARIATION, Scenario
from evplanner.world.gate import GateMotion

D4_Y2_RUN1 = Scenario(depth_m=4.0, drone_y_m=2.0, gate_y_m=1.0, gate_direction=-1)
"""Start d4/y2, run 1 of the energy experiment (variant 1 of the start point, seed 1)."""
NOMINAL = FlightConfig(seed=1, variation=NO_VARIATION)
"""That start's nominal world (no run variation): the reference figures below were flown in it."""
OLD_SPEED_M_S = 7.572949016875158
"""The speed the centre-crossing search (`eval limit`) picks there: 271.75 J in
results/energy/flights.jsonl; an off-centre flight of the planner flies 264.9 J there, which the
best known flight must not exceed either."""
MODEL_VS_FLOWN = 0.06
"""The flown energy is within 6 % of the model's: the controller tracks the optimum with feedback
and motor lag the optimum plans around, and pays a few per cent for it (3.1 % here)."""


@pytest.fixture(scope="module")
def best():
    return best_flight(D4_Y2_RUN1, NOMINAL)


def test_the_best_flight_flies_below_the_centre_crossing_reference_and_an_off_centre_planner_flight(best):
    old = fly_centre_crossing(D4_Y2_RUN1, OLD_SPEED_M_S, NOMINAL)
    assert old.success and old.energy_j == pytest.approx(271.75, abs=0.01)
    assert best["success"] and best["hover_time_s"] == 0.0
    assert best["energy_j"] <= 264.9 < old.energy_j
    assert best["energy_j"] <= 0.95 * old.energy_j  # 242.4 J: 0.892x
    assert best["lower_bound_j"] is None and "not a limit" in best["bound"]


def test_model_and_flown_energy_agree_and_the_crossing_is_inside_the_clearance(best):
    assert abs(best["energy_j"] / best["model_energy_j"] - 1) <= MODEL_VS_FLOWN
    assert best["model_energy_j"] < best["energy_j"]  # the model flies perfectly; the flight does not
    r = clearance_m(D4_Y2_RUN1, FlightConfig(), BestParams())
    assert r == pytest.approx(0.9 - 0.21463 - 0.1)
    assert best["clearance_margin_m"] == 0.1 and best["clearance_m"] == r  # flown at the first margin: no widening
    assert best["crossing_offset_m"] <= r + 1e-6
    assert best["crossed_inside"] and not best["collided"] and best["min_clearance_m"] > 0
    assert 0.2 <= best["t_cross_s"] < best["t_end_s"] < 3.0
    sol = best["solution"]
    # The end rule: at rest 1 m past the gate plane, at the crossing's y and z.
    assert sol.states[-1, :3] == pytest.approx(sol.crossing_m + np.array([-1.0, 0.0, 0.0]), abs=1e-6)
    assert np.abs(sol.states[-1, 3:6]).max() <= 1e-6


def test_the_same_solution_flies_the_same_flight_and_a_pinned_nearby_crossing_costs_more(best):
    sol = best["solution"]
    again = fly_solution(D4_Y2_RUN1, sol, NOMINAL)
    assert again.energy_j == best["energy_j"]
    # 0.1 m nearer the ring's centre, 3 % later: inside the clearance, so a point of the same
    # problem, which the optimum beats (IPOPT is local: this checks a neighbour, it proves nothing).
    centre = np.array([sol.gate_y_at_crossing_m, D4_Y2_RUN1.gate.centre_z_m])
    inward = sol.crossing_m[1:] + 0.1 * (centre - sol.crossing_m[1:]) / np.linalg.norm(centre - sol.crossing_m[1:])
    pinned = solve_ocp(D4_Y2_RUN1, NOMINAL, BestParams(), fixed_crossing=(sol.t_cross_s * 1.03, *inward), guess=sol)
    assert pinned.success and pinned.objective > sol.objective
    assert sol.objective - sol.model_energy_j < 0.05 * sol.model_energy_j  # the smoothing term is small


@settings(max_examples=40, deadline=None, derandomize=True)
@given(y0=st.floats(-2.0, 2.0), direction=st.sampled_from([-1, 1]), speed=st.floats(0.1, 4.0), s=st.floats(0.0, 1.0))
def test_each_bounce_free_segment_is_the_gates_motion(y0, direction, speed, s):
    sc = Scenario(gate_y_m=y0, gate_direction=direction, gate_speed_m_s=speed)
    motion = GateMotion(sc.gate_params, y0, direction)
    segs = gate_segments(sc, 10.0)
    assert segs[0][0] == 0.0 and segs[-1][1] == 10.0
    for t0, t1, y_at_t0, vy in segs:
        assert abs(vy) == pytest.approx(speed, rel=1e-6)
        t = t0 + s * (t1 - t0)
        assert y_at_t0 + vy * (t - t0) == pytest.approx(float(motion.y_m(t)), abs=1e-6)


@pytest.mark.slow
def test_eval_best_on_the_command_line_is_the_same_flight(best):
    out = subprocess.run([sys.executable, "-m", "evplanner", "eval", "best", "--depth", "4", "--drone-y", "2", "--gate-y", "1",
                          "--gate-direction", "-1", "--gate-speed", "0.8", "--seed", "1", "--json"],
                         capture_output=True, text=True, timeout=300, check=True)
    report = json.loads(out.stdout)
    assert report["success"] and report["seed"] == 1
    # The command line flies the run as seed 1 varies it: the energy experiment's committed `best`
    # row of d4/y2 run 1 (seed 1), flown by the sweep (to 1e-9 relative, the cross-machine rule).
    rows = [json.loads(line) for line in open("results/energy/flights.jsonl")]
    (row,) = [r for r in rows if r["tracker"] == "best" and r["start"] == "d4/y2" and r["run"] == 1]
    assert row["seed"] == 1 and report["scenario"] != best["scenario"]
    for k in ("energy_j", "model_energy_j", "crossing_offset_m", "t_cross_s"):
        assert report[k] == pytest.approx(row[k], rel=1e-9), k


def test_the_energy_experiments_best_rows_are_the_best_flight_with_a_flights_fields(best, monkeypatch):
    """The sweep's `best` tracker (energy.toml) at d4/y2 run 1: the row of the flight solved above
    (the solve is the fixture's; the scenario is the row's own)."""
    import evplanner.experiments.best as best_mod
    from evplanner.experiments import sweep

    exp = sweep.load_experiment("experiments/energy.toml")
    flight = next(f for f in exp.flights() if f["tracker"] == "best" and f["start"] == "d4/y2" and f["run"] == 1)
    seen = []
    monkeypatch.setattr(best_mod, "best_flight", lambda sc, base: seen.append((sc, base.seed, base.variation)) or best)
    sweep._best_of.cache_clear()
    row = sweep._fly(flight)
    assert seen == [(D4_Y2_RUN1, 1, FlightConfig().variation)]  # the nominal start, varied by the row's own seed
    for k in ("success", "energy_j", "model_energy_j", "crossing_offset_m", "t_cross_s", "hover_energy_j", "flight_energy_j"):
        assert row[k] == best[k], k
    assert row["hover_time_s"] == 0.0 and row["tracker"] == "best" and row["seed"] == 1
    assert set(sweep.ROW_FIELDS) <= set(row)


def test_bench_best_resumes_from_its_points_and_computes_the_committed_checks(tmp_path):
    """The committed run's rows as the points file: nothing is flown again, and the checks and the
    distribution are the committed JSON's (computed, not written)."""
    from evplanner.experiments.best_bench import best_benchmark

    committed = json.loads(open("docs/bench-best-2026-12-19.json").read())
    rows = [dict(r) for r in committed["rows"]]
    next(r for r in rows if r["key"] == "d4/y2|1.0|-1")["perturbations"] = committed["perturbation_flights"]
    out = tmp_path / "bench.json"
    (tmp_path / "bench.json.points.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    report = best_benchmark("all", 50, 0, out=str(out))
    assert report["d4_y2_run1_at_or_below_264_9_j"] and report["d4_y2_run1"]["energy_j"] <= 264.9
    assert report["configurations"] == 66 and report["start_points"] == 25 and len(report["start_points_all_at_or_below_old_figure"]) == 25
    pr = report["perturbation_ratio"]
    assert pr == committed["perturbation_ratio"] and pr["n"] == 50 and pr["min"] >= 0.995
    assert all(r["energy_j"] <= r["centre_crossing_j"] for r in report["rows"])
