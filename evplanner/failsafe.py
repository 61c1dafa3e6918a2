"""Failsafes: what the vehicle does when its commands or its perception stop (PX4's offboard loss).

PX4 holds the last offboard setpoint for `COM_OF_LOSS_T` and then switches to its fallback (hold,
then land). Here the sim holds the last *rotor* command (open loop: no attitude control, so the
hold is short) for `command_timeout_s`, then flies its own hover-and-land: brake to rest, descend
at up to `land_speed_m_s` and stop the rotors on touchdown. The planner, before it has committed,
holds hover while detections stop and, after `perception_timeout_s`, commands the same landing
through the controller. Either way the flight ends `settle_after_s` after touchdown, and its result
names the failsafe; a touchdown faster than `touchdown_speed_max_m_s` counts as a collision.
"""

from __future__ import annotations

from typing import Literal

import msgspec
import numpy as np

from evplanner.trajectory.path import PiecewiseQuintic
from evplanner.trajectory.quintic import QuinticSegment

Failsafe = Literal["command_loss", "perception_loss"]


class FailsafeParams(msgspec.Struct, frozen=True):
    command_timeout_s: float = 0.25
    """The sim holds the last rotor command this long (60 control periods) before its own landing."""
    perception_timeout_s: float = 1.0
    """Before the commit: no detection from the planner's tracker for this long (counted from the
    flight's start until the first one) makes the planner land."""
    brake_s: float = 1.0
    """The landing's first segment: from the current velocity to rest, over this time."""
    land_speed_m_s: float = 0.7
    """Peak descent speed of the landing (PX4's `MPC_LAND_SPEED` default)."""
    land_below_ground_m: float = 0.05
    """The descent aims this far below the drone's resting height, so that it does touch down."""
    touchdown_speed_max_m_s: float = 1.0
    """A failsafe landing's speed at its first ground contact must be at most this (else a crash)."""


DEFAULT_FAILSAFE = FailsafeParams()


def landing_path(pos_m, vel_m_s, t0_s: float, rest_z_m: float, params: FailsafeParams = DEFAULT_FAILSAFE) -> PiecewiseQuintic:
    """Brake from (pos, vel) to rest over `brake_s` (stopping where a linear deceleration would,
    pos + vel * brake_s / 2), then a minimum-jerk descent to below the resting height whose peak
    speed is `land_speed_m_s` (1.875 x the mean speed of a rest-to-rest quintic)."""
    p, v, z3 = np.asarray(pos_m, dtype=float), np.asarray(vel_m_s, dtype=float), np.zeros(3)
    stop = p + v * params.brake_s / 2.0
    ground = np.array([stop[0], stop[1], rest_z_m - params.land_below_ground_m])
    stop[2] = max(stop[2], ground[2] + 0.05)  # a descent too fast to stop above the ground: stop just above it
    drop_m = float(stop[2] - ground[2])
    descend_s = 1.875 * drop_m / params.land_speed_m_s
    brake = QuinticSegment(params.brake_s, np.vstack([p, v, z3]), np.vstack([stop, z3, z3]))
    descend = QuinticSegment(descend_s, np.vstack([stop, z3, z3]), np.vstack([ground, z3, z3]))
    return PiecewiseQuintic([brake, descend], t0_s)
