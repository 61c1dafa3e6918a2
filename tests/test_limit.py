"""The physical limit: no planner that must perceive the gate can beat it."""

import pytest

from evplanner.config import FlightConfig
from evplanner.dataflow.flight import fly_in_process
from evplanner.experiments.limit import fly_with_truth, physical_limit
from evplanner.scenario import Scenario


def test_the_limit_flies_without_hover_and_below_every_planner_that_has_to_look():
    sc = Scenario(depth_m=4.0, gate_y_m=1.0)
    truth = fly_with_truth(sc, 3.0)
    oracle, _ = fly_in_process(FlightConfig(scenario=sc, velocity_model="fixed"))  # the same speed, ground truth read every 0.1 s
    assert truth.success and truth.hover_time_s == 0.0 and truth.hover_energy_j == 0.0
    assert oracle.success and oracle.hover_time_s > 0 and truth.energy_j < oracle.energy_j
    limit = physical_limit(sc, speeds_m_s=(2.0, 3.0, 4.0, 5.0), refine_steps=3)
    assert limit["energy_j"] <= truth.energy_j and limit["hover_time_s"] == 0.0
    assert 3.0 <= limit["speed_m_s"] <= 5.0 and limit["flights"] <= 4 + 2 * 3
    # the energy at the limit's speed is what a fresh flight at that speed gives (deterministic)
    assert fly_with_truth(sc, limit["speed_m_s"]).energy_j == pytest.approx(limit["energy_j"], rel=0, abs=0)
