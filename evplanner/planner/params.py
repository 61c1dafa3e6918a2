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
