import math

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from evplanner.errors import ConfigError
from evplanner.planner import paper_algorithm1, predict_gate_y
from evplanner.world.gate import GateMotion, GateParams, fold_into_range

L = 2.0


def simulate_gate(y0, direction, speed, t, dt=1e-4):
    """Brute-force reference: integrate the gate's motion with explicit reversals."""
    y, d = y0, direction
    for _ in range(round(t / dt)):
        y += d * speed * dt
        if y > L:
            y, d = 2 * L - y, -1
        elif y < -L:
            y, d = -2 * L - y, 1
    return y


@given(st.floats(-L, L), st.sampled_from([-1, 1]), st.floats(0.1, 2.0), st.floats(0.0, 12.0))
def test_ground_truth_motion_matches_brute_force(y0, direction, speed, t):
    gm = GateMotion(GateParams(speed_m_s=speed), y0, direction)
    assert gm.y_m(t) == pytest.approx(simulate_gate(y0, direction, speed, t), abs=speed * 2e-4 + 1e-9)


@given(st.floats(-L, L), st.sampled_from([-1, 1]), st.floats(0.1, 2.0), st.floats(0.0, 20.0), st.floats(0.0, 15.0))
def test_prediction_is_exact_for_readings_on_one_leg(y0, direction, speed, t1, horizon):
    """Any number of bounces: with two true readings on the same leg, the prediction is the truth."""
    gm = GateMotion(GateParams(speed_m_s=speed), y0, direction)
    dt = 0.05
    assume(abs(gm.velocity_m_s(t1) - gm.velocity_m_s(t1 + dt)) < 1e-6)
    assume(abs(abs(gm.velocity_m_s(t1 + dt / 2)) - speed) < 1e-6)
    y1, y2 = gm.y_m(t1), gm.y_m(t1 + dt)
    got = predict_gate_y(y1, y2, dt, horizon, L)
    assert got == pytest.approx(gm.y_m(t1 + dt + horizon), abs=1e-9)
    assert -L <= got <= L


@given(st.floats(-1.99, 1.99), st.floats(-1.99, 1.99), st.floats(0.05, 0.5), st.floats(0.1, 3.0))
def test_agrees_with_the_papers_rules_where_they_apply(y1, y2, dt, t_traj):
    paper = paper_algorithm1(y1, y2, dt, t_traj, L)
    assume(paper is not None)
    d1 = abs(y2 - y1) / dt * t_traj
    assume(d1 < 4 * L - 0.01)  # the printed rules know one bounce at most
    d2 = L - y2 if y2 > y1 else L + y2
    assume(d1 < d2 + 2 * L)
    assert predict_gate_y(y1, y2, dt, t_traj, L) == pytest.approx(paper, abs=1e-9)


def test_edge_cases_the_public_code_gets_wrong():
    # Gate exactly at y = 0: the printed rules have no branch.
    assert paper_algorithm1(-0.08, 0.0, 0.1, 1.0, L) is None
    assert predict_gate_y(-0.08, 0.0, 0.1, 1.0, L) == pytest.approx(0.8)
    # d1 == d2: the gate reaches the end exactly at the horizon.
    assert paper_algorithm1(1.0, 1.5, 0.5, 0.5, L) is None
    assert predict_gate_y(1.0, 1.5, 0.5, 0.5, L) == pytest.approx(2.0)
    # Two bounces: 0.8 m/s for 6 s from y=0 going + : 0 -> 2 -> -2 -> -0.8.
    assert predict_gate_y(-0.08, 0.0, 0.1, 6.0, L) == pytest.approx(-0.8)
    assert paper_algorithm1(-0.08, 0.01, 0.1, 6.0, L) != pytest.approx(-0.79)
    # A still gate stays where it is.
    assert paper_algorithm1(0.5, 0.5, 0.1, 3.0, L) is None
    assert predict_gate_y(0.5, 0.5, 0.1, 3.0, L) == pytest.approx(0.5)
    # A reading just past +-L (sensor noise) is clamped, not extrapolated outside the range.
    assert predict_gate_y(1.95, 2.03, 0.1, 0.0, L) == pytest.approx(2.0)


@pytest.mark.parametrize(
    "args",
    [(0.0, 0.1, 0.0, 1.0, L), (0.0, 0.1, -0.1, 1.0, L), (math.nan, 0.1, 0.1, 1.0, L), (0.0, 0.1, 0.1, -1.0, L), (0.0, 0.1, 0.1, 1.0, 0.0)],
)
def test_invalid_inputs_raise(args):
    with pytest.raises(ConfigError):
        predict_gate_y(*args)


@given(st.floats(-100, 100))
def test_fold_stays_in_range_and_is_identity_inside(y):
    f = float(fold_into_range(y, L))
    assert -L - 1e-12 <= f <= L + 1e-12
    if -L <= y <= L:
        assert f == pytest.approx(y, abs=1e-12)
    # Folding is periodic with period 4L and even about +-L.
    assert float(fold_into_range(y + 4 * L, L)) == pytest.approx(f, abs=1e-9)


def test_gate_rejects_bad_start():
    with pytest.raises(ConfigError):
        GateMotion(GateParams(), 2.5, 1)
    with pytest.raises(ConfigError):
        GateMotion(GateParams(), 0.0, 0)
    assert np.isclose(GateParams().inner_radius_m, 0.9)
