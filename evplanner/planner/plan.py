"""Turning a gate prediction into a flyable minimum-jerk flight through the gate.

The flight is two segments: from the hover point to the predicted gate point at t_traj (crossing
velocity and acceleration left free, so the pair is the true minimum-jerk path), then to a stop
`stop_past_gate_m` past the gate plane. The planner never commands a path the rotors cannot fly:
when the nominal t_traj would saturate them, it searches for the shortest feasible t_traj, and the
gate is predicted for that time instead.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import msgspec

from evplanner.errors import InfeasibleError
from evplanner.planner.params import PlannerParams
from evplanner.trajectory.flatness import check_feasible
from evplanner.trajectory.path import PiecewiseQuintic, minimum_jerk_path
from evplanner.vehicle.allocation import Mixer
from evplanner.vehicle.params import DroneParams
from evplanner.world.gate import GateParams


class FlightPlan(msgspec.Struct, frozen=True):
    path: PiecewiseQuintic
    t_start_s: float
    t_traj_s: float
    t_traj_nominal_s: float
    t_traj_lengthened: bool
    gate_point_m: np.ndarray
    stop_point_m: np.ndarray
    max_rotor_thrust_fraction: float

    @property
    def t_cross_s(self) -> float:
        return self.t_start_s + self.t_traj_s


def gate_path(start_m: np.ndarray, gate_point_m: np.ndarray, t_traj_s: float, gate: GateParams, params: PlannerParams, t0_s: float) -> PiecewiseQuintic:
    """Hover point -> gate point at t_traj -> stop past the gate, minimum jerk."""
    stop = gate_point_m + np.array([-params.stop_past_gate_m, 0.0, 0.0])
    mean_speed = float(np.linalg.norm(gate_point_m - start_m)) / t_traj_s
    t_stop = max(2.0 * params.stop_past_gate_m / max(mean_speed, 1e-3), 0.4)
    return minimum_jerk_path(np.stack([start_m, gate_point_m, stop]), [t_traj_s, t_stop], t0_s=t0_s)


def path_feasibility(path: PiecewiseQuintic, yaw_rad: float, drone: DroneParams, mixer: Mixer, params: PlannerParams):
    """The flatness check of `path` at `params.check_rate_hz`: every rotor inside the planner's
    thrust range (the commit's test, and every replan's)."""
    ts = np.arange(path.t0_s, path.t_end_s, 1.0 / params.check_rate_hz)
    return check_feasible(path.sample(ts, 2), path.sample(ts, 3), path.sample(ts, 4), yaw_rad, drone, mixer,
                          params.max_thrust_fraction, params.min_thrust_fraction)


def plan_through_gate(
    start_m: np.ndarray,
    t_now_s: float,
    t_traj_nominal_s: float,
    predict_y: Callable[[float], float],
    gate: GateParams,
    drone: DroneParams,
    mixer: Mixer,
    yaw_rad: float,
    params: PlannerParams,
) -> FlightPlan:
    """`predict_y(t_abs)` gives the gate's predicted Y at absolute time t_abs."""

    def attempt(t_traj: float):
        y = predict_y(t_now_s + t_traj)
        gp = np.array([gate.plane_x_m, y, gate.centre_z_m])
        path = gate_path(start_m, gp, t_traj, gate, params, t_now_s)
        return path_feasibility(path, yaw_rad, drone, mixer, params), path, gp

    t = t_traj_nominal_s
    rep, path, gp = attempt(t)
    if not rep.feasible:
        lo = t
        while True:
            t += params.t_traj_search_step_s
            if t > params.t_traj_max_s:
                raise InfeasibleError(f"no feasible flight time up to {params.t_traj_max_s} s")
            rep, path, gp = attempt(t)
            if rep.feasible:
                break
            lo = t
        hi = t
        for _ in range(6):
            mid = 0.5 * (lo + hi)
            r2, p2, g2 = attempt(mid)
            if r2.feasible:
                hi, rep, path, gp = mid, r2, p2, g2
            else:
                lo = mid
        t = hi
    stop = path.sample([path.t_end_s])[0]
    return FlightPlan(path, t_now_s, t, t_traj_nominal_s, t > t_traj_nominal_s, gp, stop, rep.max_rotor_thrust_fraction)
