"""The analytic bound on late maneuvers: its window is exactly where the bound's own test fails,
it grows with the reaction time and the velocity change, and the drone's lateral limit is the
thrust's."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from evplanner.planner.reaction import absorbed, failure_window_s, lateral_accel_limit_m_s2
from evplanner.vehicle.params import BEBOP2


@given(st.floats(0.0, 0.5), st.floats(-4.0, 4.0), st.floats(0.5, 40.0), st.floats(0.0, 1.0))
@settings(max_examples=300, deadline=None)
def test_the_window_is_where_the_test_fails(tau, dv, a, c):
    window = failure_window_s(tau, dv, a, c)
    for t in np.linspace(0.0, 3.0, 601)[1:]:
        inside = window is not None and window[0] + 1e-9 < t < window[1] - 1e-9
        edge = window is not None and (abs(t - window[0]) <= 1e-9 or abs(t - window[1]) <= 1e-9)
        if not edge:
            assert absorbed(t, tau, dv, a, c) is (not inside), (t, window)


@given(st.floats(0.0, 0.3), st.floats(0.0, 0.3), st.floats(0.5, 3.0), st.floats(5.0, 40.0), st.floats(0.1, 0.8))
@settings(max_examples=200, deadline=None)
def test_a_slower_reaction_never_absorbs_more(tau, extra, dv, a, c):
    fast, slow = failure_window_s(tau, dv, a, c), failure_window_s(tau + extra, dv, a, c)
    if fast is not None:
        assert slow is not None and slow[0] <= fast[0] + 1e-9 and slow[1] >= fast[1] - 1e-9


def test_the_numbers_of_a_worked_case():
    # a = 4 m/s^2, tau = 0.1 s, dv = 2 m/s, c = 0.5 m: the ring moves past the clearance from
    # 0.25 s before the crossing, but the correction keeps up until the first root of
    # 2 (T - 0.1)^2 = 2 T - 0.5 (0.284 s), and from the second (0.916 s) on there is time again.
    lo, hi = failure_window_s(0.1, 2.0, 4.0, 0.5)
    for t in (lo, hi):
        assert 2 * (t - 0.1) ** 2 == pytest.approx(2 * t - 0.5)
    assert (lo, hi) == (pytest.approx(0.2838, abs=1e-4), pytest.approx(0.9162, abs=1e-4))
    assert failure_window_s(0.1, 2.0, 10.0, 0.5) is None  # at 10 m/s^2 the drone always keeps up
    assert failure_window_s(0.1, 0.0, 10.0, 0.5) is None  # no change, nothing to absorb
    lo, hi = failure_window_s(0.3, 2.0, 40.0, 0.2)  # a slow reaction: it fails from 0.1 s, before it can even react
    assert lo == pytest.approx(0.1) and hi > 0.3 and 20 * (hi - 0.3) ** 2 == pytest.approx(2 * hi - 0.2)


def test_the_lateral_limit_is_the_thrust_left_after_holding_height():
    a = lateral_accel_limit_m_s2(BEBOP2, 0.8)
    t_over_m = 4 * BEBOP2.max_rotor_thrust_n * 0.8 / BEBOP2.mass_kg
    assert a == pytest.approx(math.sqrt(t_over_m**2 - BEBOP2.gravity_m_s2**2)) and 30 < a < 45
    assert lateral_accel_limit_m_s2(BEBOP2, 0.2) == 0.0  # 0.2 of the maximum cannot even hold the weight (T/W 3.9 at 0.8)


def test_the_clearance_and_a_trackers_reaction_time():
    from evplanner.planner.reaction import reaction_time_s, ring_clearance_m
    from evplanner.vehicle.params import BEBOP2
    from evplanner.world.gate import GateParams

    d = BEBOP2
    assert ring_clearance_m(GateParams(), d) == pytest.approx(GateParams().inner_radius_m - max(abs(r.y_m) for r in d.rotors) - d.propeller_radius_m)
    # EV: 24 readings at 94 Hz span 0.255 s, half of it taken to turn the fit; Depth at 30 Hz is capped by the 0.6 s window.
    assert reaction_time_s(0.018, 94.0, 24, 0.6) == pytest.approx(0.018 + 24 / 94 / 2)
    assert reaction_time_s(0.046, 30.0, 24, 0.6) == pytest.approx(0.046 + 0.3)
    assert reaction_time_s(0.05, 0.0, 24, 0.6) == pytest.approx(0.35)


def test_the_success_intervals_are_wilsons():
    from evplanner.experiments.report import _wilson

    lo, hi = _wilson(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-4) and hi == pytest.approx(0.9433, abs=1e-4)
    assert _wilson(0, 5)[0] == 0.0 and _wilson(5, 5)[1] == 1.0


def test_the_maneuver_reports_pairs_and_bound_shares():
    from evplanner.experiments.report import _share_allowed, _success_pairs

    row = lambda t, dv, run, ok, lead=0.5: {"tracker": t, "start": "d4/y1", "maneuver_dv_m_s": dv, "run": run, "success": ok, "maneuver_lead_s": lead}  # noqa: E731
    ev = [row("ev", 1.0, 0, True), row("ev", -1.0, 0, True), row("ev", 3.0, 0, False)]
    depth = [row("depth", 1.0, 0, False), row("depth", -1.0, 0, True)]  # dv 3 was not flown by Depth
    assert sorted(_success_pairs(ev, depth)) == [0.0, 1.0]
    a, c = 36.9, 0.685
    # 0.5 s before the crossing with dv 1 m/s: 0.5 m, inside the clearance; with dv 3 m/s: 1.5 m, and
    # a (0.5 - tau)^2 / 2 covers the 0.815 m beyond it for tau = 0.15 s (2.26 m) but not for tau = 0.35 s (0.42 m).
    assert _share_allowed(ev, 0.15, a, c) == 1.0 and _share_allowed(ev, 0.35, a, c) == pytest.approx(2 / 3)
