"""Replanning in flight: the new path continues the reference in position, velocity and
acceleration, reaches the updated crossing at the planned time and stops past the gate; the rule
replans only on a real shift, at most at its rate and never in the last moments."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from evplanner.errors import ConfigError
from evplanner.planner.params import PlannerParams, ReplanParams
from evplanner.planner.plan import gate_path
from evplanner.planner.replan import feasible, replan_due, replanned_path, toward_feasibly
from evplanner.vehicle.allocation import Mixer
from evplanner.vehicle.params import BEBOP2
from evplanner.world.gate import GateParams

GATE = GateParams()
PARAMS = PlannerParams()
START = np.array([GATE.plane_x_m + 4.0, 0.5, 1.5])


def _first_plan(gate_y_m: float, t_traj_s: float, t0_s: float = 0.3):
    point = np.array([GATE.plane_x_m, gate_y_m, GATE.centre_z_m])
    return gate_path(START, point, t_traj_s, GATE, PARAMS, t0_s), t0_s + t_traj_s


@given(st.floats(-1.5, 1.5), st.floats(1.0, 2.5), st.floats(0.0, 1.0), st.floats(-1.0, 1.0), st.floats(-0.2, 0.2))
@settings(max_examples=150, deadline=None)
def test_a_replan_continues_the_reference_to_the_updated_crossing_and_stops_past_the_gate(gate_y, t_traj, when, dy, dz):
    path, t_cross = _first_plan(gate_y, t_traj)
    t_now = path.t0_s + when * (t_cross - path.t0_s - 0.06)
    new_point = np.array([GATE.plane_x_m, gate_y + dy, GATE.centre_z_m + dz])
    new = replanned_path(path, t_now, t_cross, new_point, PARAMS)
    before, after = path.at(t_now), new.at(t_now)
    for a, b in ((before.p, after.p), (before.v, after.v), (before.a, after.a)):
        assert np.allclose(a, b, atol=1e-9)  # C2 at the switch: no step in what the controller tracks
    assert np.allclose(new.at(t_cross).p, new_point, atol=1e-9)
    end = new.at(new.t_end_s)
    assert np.allclose(end.p, new_point + [-PARAMS.stop_past_gate_m, 0, 0], atol=1e-9)
    assert np.allclose(end.v, 0, atol=1e-9) and np.allclose(end.a, 0, atol=1e-9)


def test_a_replan_to_the_same_crossing_is_the_same_path():
    path, t_cross = _first_plan(1.0, 1.6)
    t_now = path.t0_s + 0.5
    same = replanned_path(path, t_now, t_cross, path.at(t_cross).p, PARAMS)
    ts = np.linspace(t_now, t_cross, 50)
    assert np.allclose(same.sample(ts), path.sample(ts), atol=1e-6)  # minimum jerk from the same state to the same point


def test_a_small_correction_is_feasible_and_a_late_jump_of_metres_is_not():
    mixer = Mixer(BEBOP2)
    path, t_cross = _first_plan(0.5, 1.6)
    yaw = np.pi
    nudged = replanned_path(path, path.t0_s + 0.8, t_cross, [GATE.plane_x_m, 0.7, GATE.centre_z_m], PARAMS)
    assert 0.05 < feasible(nudged, yaw, BEBOP2, mixer, PARAMS) <= PARAMS.max_thrust_fraction
    jump = replanned_path(path, t_cross - 0.1, t_cross, [GATE.plane_x_m, -1.5, GATE.centre_z_m], PARAMS)
    assert feasible(jump, yaw, BEBOP2, mixer, PARAMS) is None


def test_a_correction_too_big_for_the_time_left_is_flown_as_far_as_the_rotors_can():
    """A late jump of metres: not kept as the old plan, but the largest part of it that stays
    inside the thrust range (bisection to 1/64), and the next 1/64 more is not flyable."""
    mixer, yaw = Mixer(BEBOP2), np.pi
    path, t_cross = _first_plan(0.5, 1.6)
    planned, wanted = np.array([GATE.plane_x_m, 0.5, GATE.centre_z_m]), np.array([GATE.plane_x_m, -1.5, GATE.centre_z_m])
    t_now = t_cross - 0.6  # 0.4 m of the 2 m are flyable there, 1 m is not
    point, part, thrust = toward_feasibly(path, t_now, t_cross, planned, wanted, 0.05, yaw, BEBOP2, mixer, PARAMS)
    frac = float((planned[1] - point[1]) / 2.0)
    assert 0.2 <= frac < 0.5 and thrust <= PARAMS.max_thrust_fraction
    assert np.allclose(part.at(t_cross).p, point, atol=1e-9)
    further = replanned_path(path, t_now, t_cross, planned + (frac + 1 / 64) * (wanted - planned), PARAMS)
    assert feasible(further, yaw, BEBOP2, mixer, PARAMS) is None
    # A correction the rotors can fly is taken whole, and one with no flyable part of 5 cm is refused.
    small = planned + [0.0, 0.2, 0.0]
    assert np.array_equal(toward_feasibly(path, path.t0_s + 0.8, t_cross, planned, small, 0.05, yaw, BEBOP2, mixer, PARAMS)[0], small)
    assert toward_feasibly(path, t_cross - 0.02, t_cross, planned, wanted, 0.05, yaw, BEBOP2, mixer, PARAMS) is None


def test_in_flight_the_estimator_keeps_only_its_newest_readings():
    from evplanner.planner.estimate import GateMotionEstimator

    est = GateMotionEstimator(GATE.half_range_m)
    for i in range(40):  # 0.8 m/s, then -1.2 m/s from 0.3 s, at 100 Hz
        t = i * 0.01
        est.observe(t, 0.8 * min(t, 0.3) - 1.2 * max(t - 0.3, 0.0))
    assert est.fit.v_m_s == pytest.approx(0.8, abs=0.05)  # 0.6 s window: the turn is a minority
    est.max_points = 8
    est.observe(0.40, 0.8 * 0.3 - 1.2 * 0.1)
    assert len(est.t) == 8 and est.fit.v_m_s == pytest.approx(-1.2, abs=1e-9)
    with pytest.raises(ConfigError, match="window_points must be an integer >= 3"):
        ReplanParams(window_points=2)


@pytest.mark.parametrize("t_now, last, shift_m, due", [
    (1.0, 0.5, 0.10, True),
    (1.0, 0.5, 0.04, False),  # below the minimum shift: the estimate's jitter
    (1.0, 0.95, 0.10, False),  # 50 ms after the last plan: rate-limited
    (1.0, 0.9, 0.10, True),  # exactly the interval
    (1.96, 0.5, 0.50, False),  # 40 ms before the crossing: frozen
])
def test_the_rule_replans_on_a_real_shift_at_its_rate_and_not_just_before_the_crossing(t_now, last, shift_m, due):
    planned = np.array([GATE.plane_x_m, 0.0, 1.5])
    assert replan_due(ReplanParams(), t_now, 2.0, last, planned, planned + [0.0, shift_m * 0.6, shift_m * 0.8]) is due


@pytest.mark.parametrize("field", ["min_shift_m", "min_interval_s", "freeze_before_crossing_s"])
def test_a_replan_rule_out_of_bounds_is_refused(field):
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match=f"replan {field} must be a finite number >= 0"):
            ReplanParams(**{field: bad})


def _flight(tracker: str, span: str, maneuver=(0.42, 0.2)):
    """A lockstep flight at 4 m whose ring turns from -0.8 to +0.2 m/s at 0.42 s, right as the
    hover-only planner commits (1.2 s before the crossing), with every trajectory the planner sent."""
    from evplanner.dataflow.flight import fly_in_process
    from evplanner.dataflow.planner import PlannerCore
    from evplanner.experiments.flights import flight_config
    from evplanner.tracking.params import PerceptionSpan
    from evplanner.world.gate import GateManeuver

    cfg = flight_config(4.0, 0.0, 2.0, 0.8, -1, tracker, 3.0, "public_code", 0, velocity_model="pgnn",
                        gate_maneuver=None if maneuver is None else GateManeuver(*maneuver), perception_span=PerceptionSpan(span))
    planner, sent = PlannerCore(cfg), []
    make = planner._trajectory

    def keep(msg):
        sent.append(make(msg))
        return sent[-1]

    planner._trajectory = keep
    return fly_in_process(cfg, cores={"planner": planner})[0], sent


def test_whole_flight_perception_replans_through_a_late_maneuver_that_the_hover_only_flight_misses():
    from evplanner.dataflow.convert import path_from_msg

    missed, plans = _flight("ev", "hover-only")
    assert not missed.success and missed.replans == 0 and len(plans) == 1 and missed.crossing_offset_m > 1.0  # measured 1.24 m
    flown, plans = _flight("ev", "whole-flight")
    assert flown.success and flown.replans == len(plans) - 1 >= 1 and flown.crossing_offset_m < 0.45  # measured 0.33 m
    assert [p.replan for p in plans] == list(range(len(plans)))
    for before, after in zip(plans[:-1], plans[1:]):  # each replan continues the reference it replaces
        a, b = path_from_msg(before).at(after.t0_s), path_from_msg(after).at(after.t0_s)
        assert np.allclose(a.p, b.p, atol=1e-9) and np.allclose(a.v, b.v, atol=1e-9) and np.allclose(a.a, b.a, atol=1e-9)
        assert after.t0_s - before.t0_s >= ReplanParams().min_interval_s - 1e-9
    assert abs(flown.energy_j - missed.energy_j) / missed.energy_j < 0.05
    assert flown.hover_time_s == missed.hover_time_s  # the commit is the same; only the flight after it differs
