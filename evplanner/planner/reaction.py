"""How late a gate may change course and still be flown through: the analytic bound of a planner
that reacts after a delay, in the manner of Falanga, Kim and Scaramuzza ("How fast is too fast?",
RA-L 2019), who bound the latency a robot can tolerate by its speed, range and acceleration.

A maneuver T seconds before the crossing changes the ring's lateral velocity by dv, so the ring
crosses |dv| T away from where it was predicted. The ring's clearance c (its free radius less the
drone's half-width) absorbs up to c of that. Beyond it, the planner must move the crossing: it
sees the change `reaction_s` (tau) after it happened (its detection age plus the time its
estimator needs to take in the new course) and then has T - tau left, in which full lateral
acceleration a adds at most a (T - tau)^2 / 2 of sideways travel to the plan. So

    the maneuver is absorbed  iff  |dv| T - c <= a max(T - tau, 0)^2 / 2.

Nothing flown beats this: it allows an instant jump to full acceleration (a real path needs
finite jerk) and charges the planner nothing beyond tau. Maneuvers late enough (|dv| T <= c) need
no correction; early enough ones leave time for it; in between lies the window the bound gives.
"""

from __future__ import annotations

import math

from evplanner.vehicle.params import DroneParams
from evplanner.world.gate import GateParams


def ring_clearance_m(gate: GateParams, drone: DroneParams) -> float:
    """How far off the ring's centre the drone's centre may cross: the ring's free radius less
    the drone's half-width (its outermost rotor hub plus the propeller's radius)."""
    return gate.inner_radius_m - (max(abs(r.y_m) for r in drone.rotors) + drone.propeller_radius_m)


def reaction_time_s(detection_age_s: float, detection_rate_hz: float, window_points: int, window_s: float) -> float:
    """A tracker's reaction time to a change of course: the age of its detections plus the time
    until half of the estimator's in-flight window follows the new course (the robust fit's
    median slope turns then), the window being `window_points` readings at the tracker's rate,
    and at most `window_s`."""
    span_s = min(window_points / detection_rate_hz, window_s) if detection_rate_hz > 0 else window_s
    return detection_age_s + span_s / 2


def lateral_accel_limit_m_s2(drone: DroneParams, max_thrust_fraction: float) -> float:
    """The largest horizontal acceleration the rotors can give while holding height, at
    `max_thrust_fraction` of each rotor's maximum thrust: sqrt((T/m)^2 - g^2)."""
    thrust_n = len(drone.rotors) * drone.max_rotor_thrust_n * max_thrust_fraction
    return math.sqrt(max((thrust_n / drone.mass_kg) ** 2 - drone.gravity_m_s2**2, 0.0))


def absorbed(t_before_crossing_s: float, reaction_s: float, dv_m_s: float, accel_m_s2: float, clearance_m: float) -> bool:
    """The bound's test for one maneuver (see the module's docstring)."""
    s = max(t_before_crossing_s - reaction_s, 0.0)
    return bool(abs(dv_m_s) * t_before_crossing_s - clearance_m <= 0.5 * accel_m_s2 * s * s)


def failure_window_s(reaction_s: float, dv_m_s: float, accel_m_s2: float, clearance_m: float) -> tuple[float, float] | None:
    """The times before the crossing (lo, hi) at which a maneuver of `dv_m_s` cannot be absorbed
    by a planner reacting after `reaction_s`; None if every maneuver can be. Later than lo the ring
    moves too little to matter; earlier than hi there is time to fly to it."""
    dv, a, tau, c = abs(dv_m_s), accel_m_s2, reaction_s, clearance_m
    if dv == 0:
        return None
    onset = c / dv  # a maneuver later than this moves the crossing by less than the clearance
    disc = (a * tau + dv) ** 2 - 2 * a * (a * tau * tau / 2 + c)  # of a/2 T^2 - (a tau + dv) T + (a tau^2 / 2 + c)
    if a <= 0:
        return (onset, math.inf)
    if disc <= 0:
        return (onset, tau) if onset < tau else None
    root = math.sqrt(disc)
    t1, t2 = (a * tau + dv - root) / a, (a * tau + dv + root) / a
    lo = onset if onset <= tau else max(t1, onset)
    hi = max(t2, tau) if onset <= tau else t2
    return (lo, hi) if lo < hi else None
