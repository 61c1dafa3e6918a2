import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from evplanner.vehicle import BEBOP2, Mixer, MotorLag, allocation_matrix

thrusts = hnp.arrays(np.float64, 4, elements=st.floats(0.0, 6.0))


@given(thrusts)
def test_allocation_round_trip_exact(t):
    mixer = Mixer(BEBOP2)
    back = mixer.thrusts(mixer.wrench(t))
    assert np.max(np.abs(back - t)) < 1e-9


def test_allocation_layout():
    a = allocation_matrix(BEBOP2)
    assert a.shape == (4, 4)
    np.testing.assert_allclose(a[0], 1.0)
    # Equal thrusts give no torque: the centre of mass is at the rotors' centroid.
    np.testing.assert_allclose(a @ np.full(4, 1.2), [4.8, 0, 0, 0], atol=1e-12)
    # Diagonal pairs spin the same way and the two pairs oppose: yaw needs a differential.
    spins = [r.spin for r in BEBOP2.rotors]
    assert spins[0] == spins[1] == -spins[2] == -spins[3]


@given(hnp.arrays(np.float64, 4, elements=st.floats(-5, 30)))
def test_saturated_thrusts_stay_in_limits(w):
    mixer = Mixer(BEBOP2)
    t, sat = mixer.saturated_thrusts(w)
    assert t.min() >= mixer.t_min_n - 1e-9 and t.max() <= mixer.t_max_n + 1e-9
    exact = mixer.thrusts(w)
    if exact.min() >= mixer.t_min_n and exact.max() <= mixer.t_max_n:
        assert not sat
        np.testing.assert_allclose(t, exact, atol=1e-12)


def test_saturation_keeps_roll_pitch_over_yaw():
    mixer = Mixer(BEBOP2)
    wrench = np.array([4.93, 0.05, 0.0, 0.2])  # yaw demand far beyond what the rotors can give
    t, sat = mixer.saturated_thrusts(wrench)
    got = mixer.wrench(t)
    assert sat
    assert got[1] == pytest.approx(0.05, rel=1e-9)
    assert got[0] == pytest.approx(4.93, rel=1e-9)


@pytest.mark.parametrize("up", [True, False])
def test_motor_lag_is_first_order_with_direction_dependent_time_constant(up):
    dt = 1 / 2400
    w0, w1 = (300.0, 500.0) if up else (500.0, 300.0)
    lag = MotorLag(BEBOP2, dt, np.full(4, w0))
    tau = BEBOP2.motor_time_constant_up_s if up else BEBOP2.motor_time_constant_down_s
    n = round(tau / dt)
    for _ in range(n):
        lag.step(np.full(4, w1))
    expected = w1 + (w0 - w1) * math.exp(-n * dt / tau)
    np.testing.assert_allclose(lag.omega_rad_s, expected, rtol=1e-12)


def test_motor_speed_limit():
    lag = MotorLag(BEBOP2, 1 / 240, np.full(4, 380.0))
    for _ in range(2000):
        lag.step(np.full(4, 2000.0))
    assert lag.omega_rad_s.max() <= 838.0 + 1e-9
    assert BEBOP2.thrust_to_weight == pytest.approx(4.9, abs=0.1)
