import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from evplanner.planner import PlannerParams, plan_through_gate
from evplanner.trajectory.flatness import rotor_thrust_demand
from evplanner.vehicle import BEBOP2, Mixer
from evplanner.world import GateParams

GATE = GateParams()
MIXER = Mixer(BEBOP2)
PARAMS = PlannerParams()


@settings(max_examples=40, deadline=None)
@given(st.floats(1.0, 8.0), st.floats(-2.5, 2.5), st.floats(-2.0, 2.0), st.floats(0.5, 10.0))
def test_planner_never_commands_a_path_the_rotors_cannot_fly(depth, drone_y, gate_y, cruise):
    start = np.array([GATE.plane_x_m + depth, drone_y, 1.5])
    t_nom = depth / cruise
    plan = plan_through_gate(start, 0.0, t_nom, lambda t: gate_y, GATE, BEBOP2, MIXER, np.pi, PARAMS)
    ts = np.linspace(plan.path.t0_s, plan.path.t_end_s, 1000)
    demand = rotor_thrust_demand(plan.path.sample(ts, 2), plan.path.sample(ts, 3), plan.path.sample(ts, 4), np.pi, BEBOP2, MIXER)
    assert demand.max() <= PARAMS.max_thrust_fraction * MIXER.t_max_n * 1.02
    assert demand.min() >= 0.0
    assert plan.t_traj_s >= t_nom
    assert plan.t_traj_lengthened == (plan.t_traj_s > t_nom)
    np.testing.assert_allclose(plan.path.sample([plan.t_cross_s])[0], [GATE.plane_x_m, gate_y, GATE.centre_z_m], atol=1e-9)
    np.testing.assert_allclose(plan.path.sample([0.0])[0], start, atol=1e-12)
    stop = plan.path.sample([plan.path.t_end_s])[0]
    assert abs(stop[0] - (GATE.plane_x_m - PARAMS.stop_past_gate_m)) < 1e-9
