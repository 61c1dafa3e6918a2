"""The physical limit of a start configuration: the least energy any planner could fly it with.

Perfect knowledge of the gate's motion at t = 0 (`TruthEstimator`: no perception, no hover), the
flight through the ring's centre at the energy-minimising flight time, found by flying every
speed of a grid in the in-process loop (the same physics, motors and energy meter as every
other flight) and refining around the best with a golden-section search. The crossing point is
the ring's centre, as every planner here aims; an off-centre crossing within the clearance could
save a little more, which this figure does not claim.
"""

from __future__ import annotations

import math

import msgspec

from evplanner.config import FlightConfig
from evplanner.scenario import Scenario


def fly_with_truth(scenario: Scenario, speed_m_s: float, base: FlightConfig = FlightConfig()):
    """One flight at `speed_m_s` (t_traj = depth / v) planned at t = 0 on the true gate motion."""
    from evplanner.dataflow.flight import fly_in_process
    from evplanner.dataflow.planner import PlannerCore
    from evplanner.planner.oracle import TruthEstimator
    from evplanner.world.gate import GateMotion

    cfg = msgspec.structs.replace(base, scenario=scenario, tracker="oracle", velocity_model=f"fixed:{speed_m_s:.6g}")
    planner = PlannerCore(cfg)
    planner.estimator = TruthEstimator(GateMotion(scenario.gate_params, scenario.gate_y_m, scenario.gate_direction))
    return fly_in_process(cfg, cores={"planner": planner})[0]


def physical_limit(scenario: Scenario, speeds_m_s=tuple(0.5 * k for k in range(2, 17)), refine_steps: int = 6,
                   base: FlightConfig = FlightConfig()) -> dict:
    """The least energy over successful flights at the grid's speeds, refined by golden section
    between the best speed's neighbours; with the flights it took."""
    tried: dict[float, object] = {}

    def energy(v: float) -> float:
        if v not in tried:
            tried[v] = fly_with_truth(scenario, v, base)
        r = tried[v]
        return r.energy_j if r.success else math.inf

    grid = sorted(speeds_m_s)
    best = min(grid, key=energy)
    if math.isinf(energy(best)):
        return {"energy_j": None, "speed_m_s": None, "flights": len(tried)}
    i = grid.index(best)
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    g = (math.sqrt(5) - 1) / 2
    for _ in range(refine_steps):
        a, b = hi - g * (hi - lo), lo + g * (hi - lo)
        if energy(a) <= energy(b):
            hi = b
        else:
            lo = a
    v = min(tried, key=energy)
    r = tried[v]
    return {"energy_j": r.energy_j, "speed_m_s": v, "hover_energy_j": r.hover_energy_j, "flight_energy_j": r.flight_energy_j,
            "hover_time_s": r.hover_time_s, "t_traj_s": r.t_traj_s, "flights": len(tried)}
