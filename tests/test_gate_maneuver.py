"""A gate that changes course: at T its velocity becomes V (signed), it keeps bouncing at +-L, the
sim, the best flight's segments and the CLI fly that motion, and its bounds are the scenario's."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from evplanner.errors import ConfigError
from evplanner.scenario import MAX_GATE_SPEED_M_S, Scenario
from evplanner.world.gate import GateManeuver, GateMotion, GateParams, fold_into_range

L = GateParams().half_range_m
speeds = st.floats(0.0, MAX_GATE_SPEED_M_S)
velocities = st.floats(-MAX_GATE_SPEED_M_S, MAX_GATE_SPEED_M_S)
starts = st.floats(-L, L)
directions = st.sampled_from([-1, 1])
times = st.floats(0.0, 8.0)


@given(starts, directions, speeds, times, velocities, st.lists(st.floats(0.0, 12.0), min_size=1, max_size=20))
@settings(max_examples=200, deadline=None)
def test_a_maneuvering_gate_stays_in_its_travel_and_is_continuous_with_the_new_velocity_after_it(y0, d, speed, t_m, v, ts):
    g = GateParams(speed_m_s=speed)
    m = GateMotion(g, y0, d, GateManeuver(t_m, v))
    plain = GateMotion(g, y0, d)
    ys = np.asarray(m.y_m(np.array(ts)))
    assert np.all(np.abs(ys) <= L + 1e-9)
    assert [m.y_m(t) for t in ts] == pytest.approx(list(ys), abs=1e-9)  # the scalar and the array paths agree
    for t in ts:
        if t < t_m:
            assert m.y_m(t) == plain.y_m(t)  # nothing changes before the maneuver
    assert abs(m.y_m(t_m + 1e-7) - m.y_m(max(t_m - 1e-7, 0.0))) <= 2e-7 * max(speed, abs(v)) + 1e-9  # no jump at T
    # Away from a wall, the ring moves at V after the maneuver.
    t = t_m + 1e-3
    if abs(m.y_m(t)) < L - 0.05:
        assert m.velocity_m_s(t) == pytest.approx(v, abs=1e-6)


@given(starts, directions, speeds, times, velocities)
@settings(max_examples=100, deadline=None)
def test_the_straight_stretches_are_the_motion_split_at_each_bounce_and_at_the_maneuver(y0, d, speed, t_m, v):
    m = GateMotion(GateParams(speed_m_s=speed), y0, d, GateManeuver(t_m, v))
    segs = m.segments(10.0)
    assert segs[0][0] == 0.0 and segs[-1][1] == 10.0
    assert all(a[1] == b[0] for a, b in zip(segs[:-1], segs[1:]))  # they tile [0, 10]
    if 1e-6 < t_m < 10.0 - 1e-6:
        assert any(abs(s[0] - t_m) <= 1e-6 for s in segs)  # the maneuver starts a stretch (or joins one a microsecond away)
    for t0, t1, y_at_t0, slope in segs:
        for t in np.linspace(t0, t1, 7)[1:-1]:
            assert y_at_t0 + slope * (t - t0) == pytest.approx(m.y_m(float(t)), abs=1e-6)


def test_without_a_maneuver_the_stretches_are_those_of_the_bouncing_gate():
    g = GateParams(speed_m_s=0.8)
    segs = GateMotion(g, 2.0, -1).segments(12.0)
    assert [round(s[0], 9) for s in segs] == [0.0, 5.0, 10.0]  # 2L / v = 5 s between the walls
    assert [s[3] for s in segs] == pytest.approx([-0.8, 0.8, -0.8])
    assert GateMotion(GateParams(speed_m_s=0.0), 0.5, 1).segments(3.0) == [(0.0, 3.0, 0.5, 0.0)]


@pytest.mark.parametrize("maneuver, message", [
    (GateManeuver(1.0, 4.5), "gate maneuver velocity 4.5 m/s is outside +-4"),
    (GateManeuver(-0.1, 1.0), "gate maneuver time -0.1 s is outside 0..60"),
    (GateManeuver(float("nan"), 1.0), "gate_maneuver_t_s must be a finite number"),
    (GateManeuver(1.0, float("inf")), "gate_maneuver_velocity_m_s must be a finite number"),
])
def test_a_maneuver_out_of_bounds_is_refused_by_the_scenario(maneuver, message):
    with pytest.raises(ConfigError, match=re.escape(message)):
        Scenario(gate_maneuver=maneuver)


@pytest.mark.parametrize("text", ["1", "a:b", "1:2:3", ""])
def test_a_maneuver_that_is_not_t_colon_v_is_one_clear_error(text):
    with pytest.raises(ConfigError, match="is not T:V"):
        GateManeuver.parse(text)
    assert GateManeuver.parse("0.5:-2") == GateManeuver(0.5, -2.0)


def test_the_sim_and_the_best_flights_segments_fly_the_scenarios_maneuver():
    from evplanner.config import FlightConfig
    from evplanner.dataflow.sim import SimCore
    from evplanner.experiments.best import gate_segments

    sc = Scenario(gate_maneuver=GateManeuver(0.5, -2.5))
    cfg = FlightConfig(scenario=sc)
    assert cfg.world.gate_maneuver == sc.gate_maneuver  # a run's variation leaves the maneuver as asked
    sim = SimCore(cfg)
    try:
        w = cfg.world
        at_maneuver = float(fold_into_range(w.gate_y_m + w.gate_direction * w.gate_speed_m_s * 0.5, L))
        assert sim.motion.y_m(1.0) == pytest.approx(at_maneuver - 2.5 * 0.5)  # no wall on the way
    finally:
        sim.close()
    assert [s[3] for s in gate_segments(sc, 1.5)] == pytest.approx([-0.8, -2.5])


def test_fly_with_a_maneuver_reports_it_and_the_time_from_it_to_the_crossing(capsys):
    from evplanner.cli import main

    capsys.readouterr()
    # The README's command, in process.
    assert main(["fly", "--in-process", "--json", "--tracker", "ev", "--depth", "4", "--gate-maneuver", "0.45:-0.1", "--perception", "whole-flight"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["success"] and r["perception"] == "whole-flight" and r["replans"] >= 1
    assert r["gate_maneuver"] == {"t_s": 0.45, "velocity_m_s": -0.1}
    assert r["crossing_time_s"] is not None and r["maneuver_to_crossing_s"] == pytest.approx(r["crossing_time_s"] - 0.45)
    assert 1.0 < r["maneuver_to_crossing_s"] < 1.4
    assert math.isfinite(r["energy_j"])
    capsys.readouterr()
    assert main(["fly", "--in-process", "--json", "--gate-maneuver", "1:9"]) == 2
    assert capsys.readouterr().err.strip() == "evplanner: error: gate maneuver velocity 9 m/s is outside +-4 m/s (at least 1 s between bounces)"


def test_a_sweep_sets_the_maneuver_checks_it_first_and_a_flight_without_one_keeps_its_id():
    import hashlib

    from evplanner.experiments.sweep import ADDED_SETTINGS, SETTINGS, Experiment, flight_config_of

    plain = Experiment(name="x", grid={"depth_m": [3.0]}).flights()[0]
    before = {k: v for k, v in plain.items() if k not in ("id", "part", "run", "seed", *ADDED_SETTINGS)}  # a flight as it was before the settings
    assert plain["id"] == hashlib.sha1(json.dumps({"settings": before, "seed": plain["seed"]}, sort_keys=True).encode()).hexdigest()[:16]
    turned = Experiment(name="x", grid={"depth_m": [3.0], "gate_maneuver": ["", "0.5:1.5"]}).flights()
    assert Experiment(name="x", grid={"depth_m": [3.0], "gate_maneuver": ["0.50:1.50"]}).flights()[0]["id"] == turned[1]["id"]
    assert turned[0]["id"] == plain["id"] and turned[1]["id"] != plain["id"]
    assert flight_config_of(turned[1]).world.gate_maneuver == GateManeuver(0.5, 1.5)
    assert flight_config_of(turned[0]).world.gate_maneuver is None and SETTINGS["gate_maneuver"] == ""
    with pytest.raises(ConfigError, match=re.escape("gate_maneuver = '1:5': gate maneuver velocity 5 m/s is outside +-4")):
        Experiment(name="x", fixed={"gate_maneuver": "1:5"})
    with pytest.raises(ConfigError, match="is not T:V"):
        Experiment(name="x", grid={"gate_maneuver": ["soon"]})


def test_a_sweep_sets_the_perception_span_and_a_flight_of_the_papers_keeps_its_id():
    from evplanner.experiments.sweep import Experiment, flight_config_of

    plain, whole = Experiment(name="x", grid={"tracker": ["ev"], "perception": ["hover-only", "whole-flight"]}).flights()
    assert plain["id"] == Experiment(name="x", grid={"tracker": ["ev"]}).flights()[0]["id"] != whole["id"]
    assert flight_config_of(plain).perception.span == "hover-only" and flight_config_of(whole).perception.span == "whole-flight"
    with pytest.raises(ConfigError, match="x: perception 'always'"):
        Experiment(name="x", fixed={"perception": "always"})


def test_a_sweep_places_a_maneuver_before_the_crossing_of_its_starts_reference_flight():
    from evplanner.dataflow.flight import fly_in_process
    from evplanner.experiments.sweep import Experiment, flight_config_of

    grid = {"start": ["d4/y0"], "maneuver_lead_s": [0.4], "maneuver_dv_m_s": [0.0, -2.0]}
    same, turned = (flight_config_of(f) for f in Experiment(name="x", grid=grid).flights())
    flown = fly_in_process(same)[0]  # the oracle, its ring turning to the velocity it already had
    assert flown.success and flown.crossing_time_s - same.world.gate_maneuver.t_s == pytest.approx(0.4, abs=1e-9)
    m = turned.world.gate_maneuver
    assert m.t_s == same.world.gate_maneuver.t_s
    assert m.velocity_m_s == pytest.approx(same.world.gate_maneuver.velocity_m_s - 2.0)
    missed = fly_in_process(turned)[0]  # open loop: the ring moves 0.8 m off the planned crossing
    assert not missed.success and missed.crossing_time_s - m.t_s == pytest.approx(0.4, abs=0.01)  # a brush with the ring slows it a tick
    with pytest.raises(ConfigError, match="maneuver_lead_s = 11.0 is outside 0..10 s"):
        Experiment(name="x", fixed={"maneuver_lead_s": 11.0})
    with pytest.raises(ConfigError, match="gate_maneuver cannot be set as well"):
        Experiment(name="x", fixed={"maneuver_lead_s": 0.5, "gate_maneuver": "1:1"})
