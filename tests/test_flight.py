import msgspec
import numpy as np
import pytest

from evplanner.dataflow.flight import FlightConfig, fly_in_process
from evplanner.messages import Header
from evplanner.dataflow.convert import path_msg
from evplanner.dataflow.controller import ControllerCore
from evplanner.dataflow.sim import SimCore
from evplanner.planner import PlannerParams
from evplanner.planner.plan import gate_path
from evplanner.scenario import NO_VARIATION, Scenario
from evplanner.trajectory import minimum_jerk_path
from evplanner.trajectory.flatness import check_feasible, rotor_thrust_demand
from evplanner.vehicle import BEBOP2, Mixer
from evplanner.world import GateMotion, GateParams


def test_every_start_configuration_of_the_paper_succeeds(paper_table_results):
    assert len(paper_table_results) == 66
    assert {name for name, _, _ in paper_table_results} == {f"d{d}/row{r}" for d in (2, 3, 4, 5, 6) for r in (0, 1, 2)}
    failures = [(name, sc, r) for name, sc, (r, _) in paper_table_results if not r.success]
    assert not failures
    for _, sc, (r, plan) in paper_table_results:
        assert r.crossing_offset_m < 0.25, sc
        assert r.min_clearance_m > 0.3, sc
        assert 200.0 < r.energy_j < 450.0, sc
        assert r.hover_energy_j == pytest.approx(r.hover_time_s * 120.28, rel=0.01)
        assert plan.max_rotor_thrust_fraction <= PlannerParams().max_thrust_fraction + 1e-12


def test_energy_grows_with_depth(paper_table_results):
    by_depth = {}
    for _, sc, (r, _) in paper_table_results:
        by_depth.setdefault(sc.depth_m, []).append(r.energy_j)
    medians = [np.median(by_depth[d]) for d in sorted(by_depth)]
    assert all(a < b for a, b in zip(medians, medians[1:]))


def test_same_seed_same_flight():
    cfg = FlightConfig(scenario=Scenario(depth_m=3.0, drone_y_m=1.0, gate_y_m=-1.0, gate_direction=1), seed=7)
    a, _ = fly_in_process(cfg)
    b, _ = fly_in_process(cfg)
    strip = lambda r: {k: v for k, v in msgspec.structs.asdict(r).items() if k != "wall_time_s"}  # noqa: E731
    assert strip(a) == strip(b)


def test_infeasible_nominal_time_is_lengthened_to_the_shortest_feasible():
    # The nominal world (no run variation): 2 m at 8 m/s is exactly 0.25 s.
    cfg = FlightConfig(scenario=Scenario(depth_m=2.0, drone_y_m=2.0, gate_y_m=-2.0, gate_direction=1), planner=PlannerParams(cruise_speed_m_s=8.0),
                       variation=NO_VARIATION)
    r, plan = fly_in_process(cfg)
    assert r.t_traj_lengthened and r.t_traj_s > r.t_traj_nominal_s == pytest.approx(0.25)
    assert r.success
    assert plan.max_rotor_thrust_fraction <= cfg.planner.max_thrust_fraction
    # Just below the chosen time the path would saturate: it is the shortest feasible one.
    gate = cfg.scenario.gate_params
    motion = GateMotion(gate, cfg.scenario.gate_y_m, cfg.scenario.gate_direction)
    start = plan.path.sample([plan.t_start_s])[0]
    mixer = Mixer(BEBOP2)
    t_short = plan.t_traj_s - 0.02
    gp = np.array([gate.plane_x_m, motion.y_m(plan.t_start_s + t_short), gate.centre_z_m])
    short = gate_path(start, gp, t_short, gate, cfg.planner, plan.t_start_s)
    ts = np.arange(short.t0_s, short.t_end_s, 0.005)
    rep = check_feasible(short.sample(ts, 2), short.sample(ts, 3), short.sample(ts, 4), np.pi, BEBOP2, mixer, cfg.planner.max_thrust_fraction, cfg.planner.min_thrust_fraction)
    assert not rep.feasible
    ts = np.linspace(plan.path.t0_s, plan.path.t_end_s, 400)
    demand = rotor_thrust_demand(plan.path.sample(ts, 2), plan.path.sample(ts, 3), plan.path.sample(ts, 4), np.pi, BEBOP2, mixer)
    assert demand.max() <= cfg.planner.max_thrust_fraction * mixer.t_max_n * 1.01


def _fly_path_past_static_gate(end_y_m: float, end_z_m: float = 1.5):
    """Fly a straight min-jerk line from 2 m in front of a still gate to 1 m behind it; judge it
    (in the nominal world: the ring's geometry is what is tested, not a run's variation)."""
    sc = Scenario(depth_m=2.0, drone_y_m=0.0, gate_y_m=0.0, gate_speed_m_s=0.0)
    start = np.array(sc.start_m)
    end = np.array([sc.gate.plane_x_m - 1.0, end_y_m, end_z_m])
    path = minimum_jerk_path(np.stack([start, end]), [2.5])
    cfg = FlightConfig(scenario=sc, variation=NO_VARIATION)
    sim = SimCore(cfg)
    try:
        ctrl = ControllerCore(cfg)
        traj = path_msg(path, Header(stamp_s=0.0, tick=0))
        ctrl.on_trajectory(traj)
        sim.set_trajectory(traj)
        while not sim.finished:
            sim.step(ctrl.on_state(sim.state()))
        return sim.monitor.outcome()
    finally:
        sim.close()


def test_clean_pass_through_the_centre():
    out = _fly_path_past_static_gate(0.0)
    assert out.crossed_inside and not out.collided
    assert out.crossing_offset_m < 0.02
    # Closest approach: ring inner radius minus the drone's half-span (about 0.24 m with propellers).
    assert 0.6 < out.min_clearance_m < 0.7


def test_hitting_the_ring_is_a_contact():
    out = _fly_path_past_static_gate(0.95 * 1.5)  # the line crosses the plane 2/3 of the way: on the tube
    assert out.collided and "gate" in out.contacts
    assert out.min_clearance_m <= 0.0


def test_passing_outside_the_ring_is_not_inside():
    out = _fly_path_past_static_gate(1.6 * 1.5)
    assert out.crossed and not out.crossed_inside and not out.collided
    assert out.crossing_offset_m > GateParams().inner_radius_m


def test_ground_contact_is_caught():
    out = _fly_path_past_static_gate(0.0, end_z_m=-0.5)
    assert "ground" in out.contacts
