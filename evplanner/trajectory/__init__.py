"""Minimum-jerk trajectories: quintic segments and multi-segment paths."""

from evplanner.trajectory.path import PiecewiseQuintic, TrajectorySample, jerk_cost, minimum_jerk_path
from evplanner.trajectory.quintic import QuinticSegment, rest_to_rest

__all__ = ["PiecewiseQuintic", "QuinticSegment", "TrajectorySample", "jerk_cost", "minimum_jerk_path", "rest_to_rest"]
