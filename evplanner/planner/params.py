"""Planner parameters: the one place they live."""

from __future__ import annotations

import msgspec


class PlannerParams(msgspec.Struct, frozen=True):
    cruise_speed_m_s: float = 3.0
    """Fixed speed that sets the nominal flight time t_traj = depth / speed (until the PgNN)."""
    delta_t_s: float = 0.1
    """Sensing interval between the two gate readings Algorithm 1 uses."""
    velocity_agreement_m_s: float = 0.05
    """Consecutive velocity estimates must agree this well; else the window straddled a bounce."""
    stop_past_gate_m: float = 1.0
    max_thrust_fraction: float = 0.8
    """A planned path may ask at most this fraction of any rotor's maximum thrust."""
    min_thrust_fraction: float = 0.05
    t_traj_search_step_s: float = 0.05
    t_traj_max_s: float = 12.0
    check_rate_hz: float = 200.0
    """Sampling rate of the feasibility check along a candidate path."""


class ReplanParams(msgspec.Struct, frozen=True):
    """When a new gate estimate may replace the plan in flight. Each new plan restarts from the
    reference the controller is tracking, so a replan never jumps; the rule keeps estimates that
    jitter from making the path chatter."""

    min_shift_m: float = 0.05
    """The predicted crossing must move at least this far in the gate plane: below it the
    estimate's own jitter (a few centimetres) would replan every frame for nothing."""
    min_interval_s: float = 0.1
    """At most one replan per this long (a rate limit: 10 Hz)."""
    freeze_before_crossing_s: float = 0.05
    """No replan in the last 50 ms before the planned crossing: there the drone can no longer
    move sideways by more than a few millimetres, and a new path would only add jerk."""
    window_points: int = 24
    """After the commit the estimator fits only the newest this many readings (and none older
    than its `window_s`): a change of course is taken in once about half of them follow it,
    which a faster tracker reaches sooner. 24 readings are 0.29 s of EV's 83 Hz; Depth's 30 Hz
    keeps its 0.6 s window, which takes in a maneuver after about 0.3 s. (On the 4 m flight with
    no maneuver, 12 made EV replan 9 times, against 6-7 with 24.)"""

    def __post_init__(self):
        from evplanner.errors import ConfigError

        for name in self.__struct_fields__:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v >= 0 and v == v and v != float("inf")):
                raise ConfigError(f"replan {name} must be a finite number >= 0, got {v!r}")
        if not (isinstance(self.window_points, int) and self.window_points >= 3):
            raise ConfigError(f"replan window_points must be an integer >= 3, got {self.window_points!r}")
