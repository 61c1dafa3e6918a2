"""Replanning in flight: a new minimum-jerk path to the updated crossing, from where the reference is.

The new path starts at the current reference's position, velocity and acceleration (so the
reference stays C2: the controller sees no step), reaches the gate point predicted by the newest
estimate at the planned crossing time (the speed model's choice is kept), and stops past the gate
as the first plan does. When the rotors cannot fly the whole correction in the time left, the
largest part of it they can fly is taken (`toward_feasibly`: closer to the new crossing is
better than keeping the old one); only when no part of at least the rule's minimum shift is
flyable is the replan refused and the old plan kept.
"""

from __future__ import annotations

import numpy as np

from evplanner.planner.params import PlannerParams, ReplanParams
from evplanner.planner.plan import path_feasibility
from evplanner.trajectory.path import PiecewiseQuintic, minimum_jerk_path
from evplanner.vehicle.allocation import Mixer
from evplanner.vehicle.params import DroneParams


def replan_due(rule: ReplanParams, t_now_s: float, t_cross_s: float, last_plan_s: float, planned_point_m, new_point_m) -> bool:
    """Whether a new estimate replans: the crossing moved by at least `min_shift_m` in the gate
    plane, the last plan is at least `min_interval_s` old, and the crossing is more than
    `freeze_before_crossing_s` away."""
    shift = float(np.hypot(new_point_m[1] - planned_point_m[1], new_point_m[2] - planned_point_m[2]))
    return (shift >= rule.min_shift_m and t_now_s - last_plan_s >= rule.min_interval_s - 1e-9
            and t_cross_s - t_now_s > rule.freeze_before_crossing_s)


def replanned_path(path: PiecewiseQuintic, t_now_s: float, t_cross_s: float, gate_point_m, params: PlannerParams) -> PiecewiseQuintic:
    """From the reference of `path` at `t_now_s` through `gate_point_m` at `t_cross_s`, then to a
    stop `stop_past_gate_m` past the gate plane in the time `path` took for it, minimum jerk over
    both segments (from the same state to the same crossing, that is `path` itself)."""
    ref = path.at(t_now_s)
    gate_point = np.asarray(gate_point_m, dtype=float)
    stop = gate_point + np.array([-params.stop_past_gate_m, 0.0, 0.0])
    t_stop = path.segments[-1].duration_s  # the stop keeps its time: the same estimate gives the same path
    return minimum_jerk_path(np.stack([ref.p, gate_point, stop]), [t_cross_s - t_now_s, t_stop], start_va=(ref.v, ref.a), t0_s=t_now_s)


def feasible(path: PiecewiseQuintic, yaw_rad: float, drone: DroneParams, mixer: Mixer, params: PlannerParams) -> float | None:
    """The largest fraction of a rotor's maximum thrust that `path` asks for, if every rotor stays
    inside the planner's thrust range along it (the commit's check); None if not."""
    rep = path_feasibility(path, yaw_rad, drone, mixer, params)
    return rep.max_rotor_thrust_fraction if rep.feasible else None


def toward_feasibly(path: PiecewiseQuintic, t_now_s: float, t_cross_s: float, planned_point_m, new_point_m, min_shift_m: float,
                    yaw_rad: float, drone: DroneParams, mixer: Mixer, params: PlannerParams, halvings: int = 6):
    """(gate point, path, max thrust fraction) of the largest fraction of the move from
    `planned_point_m` to `new_point_m` whose replanned path the rotors can fly: all of it if
    they can, else by bisection (`halvings` steps: to 1/64 of the move); None when not even a
    move of `min_shift_m` is."""
    old, new = np.asarray(planned_point_m, dtype=float), np.asarray(new_point_m, dtype=float)

    def attempt(frac: float):
        point = new.copy() if frac == 1.0 else old + frac * (new - old)
        cand = replanned_path(path, t_now_s, t_cross_s, point, params)
        thrust = feasible(cand, yaw_rad, drone, mixer, params)
        return None if thrust is None else (point, cand, thrust)

    best = attempt(1.0)
    if best is not None:
        return best
    lo, hi = 0.0, 1.0
    for _ in range(halvings):
        mid = (lo + hi) / 2
        found = attempt(mid)
        if found is not None:
            lo, best = mid, found
        else:
            hi = mid
    if best is None or lo * float(np.linalg.norm(new - old)) < min_shift_m:
        return None
    return best
