"""Planning: Algorithm 1 (gate prediction) and the feasible minimum-jerk flight through the gate."""

from evplanner.planner.algorithm1 import paper_algorithm1, predict_gate_y
from evplanner.planner.oracle import OracleEstimator
from evplanner.planner.params import PlannerParams
from evplanner.planner.plan import FlightPlan, gate_path, plan_through_gate

__all__ = ["FlightPlan", "OracleEstimator", "PlannerParams", "gate_path", "paper_algorithm1", "plan_through_gate", "predict_gate_y"]
