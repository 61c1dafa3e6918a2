"""Failsafes: what the vehicle does when its commands or its perception stop (PX4's offboard loss).

PX4 holds the last offboard setpoint for `COM_OF_LOSS_T` and then switches to its fallback (hold,
then land). Here the sim holds the last *rotor* command (open loop: no attitude control, so the
hold is short: see `command_timeout_s`) for `command_timeout_s`, then flies its own hover-and-land: brake to rest, descend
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

Failsafe = Literal["command_loss", "perception_loss", "plan_loss"]


class FailsafeParams(msgspec.Struct, frozen=True):
    command_timeout_s: float = 0.25
    """The sim holds the last rotor command this long (60 control periods) before its own landing,
    unless the attitude limits below end the hold sooner."""
    hold_tilt_max_deg: float = 60.0
    hold_rate_max_rad_s: float = 12.0
    hold_attitude_after_s: float = 0.02
    """Once a command has been held this long (a controller a few periods late is not lost), a tilt
    or body rate past these ends the hold at once (PX4's attitude failure detector, `FD_FAIL_R/P`). Held open loop, the command of a drone
    that is pitching into its flight keeps pitching it: cut 0.03-0.06 s after the commit, a plain
    0.25 s hold tips it past 135 degrees (one such flight touched down at 3.3 m/s). Normal flights of the
    paper's table reach 45 degrees and 8.2 rad/s; a 0.1 s timeout alone would be safe too, but a loaded
    2-core machine stalls a realtime controller for that long now and then."""
    plan_timeout_s: float = 15.0
    """Realtime: no trajectory this long after the flight's start (a lost planner, a gate never
    seen) makes the sim land (`plan_loss`); a gate out of view at the start can take ~9 s."""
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


BRAKE_CLEARANCE_M = 0.3
"""The brake ends at least this far above the resting height (then the descent lands it)."""


def landing_path(pos_m, vel_m_s, t0_s: float, rest_z_m: float, params: FailsafeParams = DEFAULT_FAILSAFE) -> PiecewiseQuintic:
    """Brake from (pos, vel) to rest (stopping where a linear deceleration would, pos + vel * T / 2,
    but at least `BRAKE_CLEARANCE_M` above the resting height), then a minimum-jerk descent to
    below the resting height whose peak speed is `land_speed_m_s` (1.875 x the mean speed of a
    rest-to-rest quintic). The brake takes `brake_s`, or less where a slower one would dip to the
    ground (a fast descent close to it): the shortest of 1, 1/2, 1/4 of it that stays above."""
    p, v, z3 = np.asarray(pos_m, dtype=float), np.asarray(vel_m_s, dtype=float), np.zeros(3)
    floor_z = rest_z_m + 0.02
    for brake_s in (params.brake_s, params.brake_s / 2, params.brake_s / 4):
        stop = p + v * brake_s / 2.0
        stop[2] = max(stop[2], rest_z_m + BRAKE_CLEARANCE_M)
        brake = QuinticSegment(brake_s, np.vstack([p, v, z3]), np.vstack([stop, z3, z3]))
        if brake.sample(np.linspace(0.0, brake_s, 50))[:, 2].min() >= min(floor_z, p[2]):
            break
    ground = np.array([stop[0], stop[1], rest_z_m - params.land_below_ground_m])
    descend_s = 1.875 * float(stop[2] - ground[2]) / params.land_speed_m_s
    descend = QuinticSegment(descend_s, np.vstack([stop, z3, z3]), np.vstack([ground, z3, z3]))
    return PiecewiseQuintic([brake, descend], t0_s)
