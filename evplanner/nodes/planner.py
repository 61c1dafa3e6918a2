"""The planner's logic: estimate the gate's motion, then commit once to a feasible flight through it.

`oracle` mode reads the ground-truth gate position carried in the sim state (perfect perception,
the upper bound for ablations); perception modes arrive with the perception issue.
"""

from __future__ import annotations

import numpy as np

from evplanner.config import FlightConfig
from evplanner.messages import Header, SimState, Trajectory
from evplanner.nodes.convert import trajectory_msg
from evplanner.planner.oracle import OracleEstimator
from evplanner.planner.plan import FlightPlan, plan_through_gate
from evplanner.vehicle.allocation import Mixer


class PlannerCore:
    def __init__(self, config: FlightConfig):
        self.config = config
        self.gate = config.scenario.gate_params
        self.mixer = Mixer(config.drone)
        self.estimator = OracleEstimator(config.planner, self.gate.half_range_m)
        self.plan: FlightPlan | None = None

    def on_state(self, msg: SimState) -> Trajectory | None:
        """A trajectory the first time the estimate is good enough; None otherwise."""
        t = msg.header.stamp_s
        if self.plan is not None or t + 1e-9 < self.estimator.next_reading_s():
            return None
        self.estimator.observe(t, msg.gate_y_m)
        if not self.estimator.ready():
            return None
        sc = self.config.scenario
        t_nominal = sc.depth_m / self.config.planner.cruise_speed_m_s
        self.plan = plan_through_gate(
            np.array(msg.drone.pos_m), t, t_nominal, self.estimator.predict, self.gate, self.config.drone,
            self.mixer, sc.start_yaw_rad, self.config.planner,
        )
        header = Header(stamp_s=t, tick=msg.header.tick, flight=msg.header.flight, source_stamp_s=t)
        return trajectory_msg(self.plan, header, self.config.tracker)
