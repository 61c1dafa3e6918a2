import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from evplanner.energy import (
    DEFAULT_ENERGY,
    PAPER_TABLE,
    PUBLIC_CODE,
    EnergyMeter,
    hover_power_w,
    motor_power_w,
    power_coefficients,
)
from evplanner.energy.params import MotorEnergyParams
from evplanner.vehicle import BEBOP2


def test_default_set_hover_power_is_the_papers_120_w():
    assert DEFAULT_ENERGY is PUBLIC_CODE
    assert hover_power_w() == pytest.approx(120.0, rel=0.03)


def test_paper_table_set_hover_power_is_146_w():
    assert hover_power_w(energy=PAPER_TABLE) == pytest.approx(146.0, rel=0.02)


def test_hover_rotor_speed_matches_weight():
    w = BEBOP2.hover_rotor_speed_rad_s
    assert w == pytest.approx(380.0, abs=1.0)
    assert 4 * BEBOP2.thrust_coeff_n_per_rad2_s2 * w**2 == pytest.approx(BEBOP2.mass_kg * 9.81, rel=1e-12)


def test_polynomial_equals_e_times_i_in_steady_state():
    """With w' = 0 the polynomial must be exactly e * i of the motor equations."""
    for p in (PUBLIC_CODE, PAPER_TABLE):
        w = np.linspace(0, 838, 50)
        i = (p.friction_torque_nm + p.viscous_damping_nm_s * w + p.drag_torque_coeff * w**2) / p.torque_constant
        e = p.resistance_ohm * i + p.voltage_constant * w
        np.testing.assert_allclose(motor_power_w(w, 0.0, power_coefficients(p)), e * i, rtol=1e-12)


def test_acceleration_term_forms():
    exact = power_coefficients(PAPER_TABLE)[5]
    j = PAPER_TABLE.rotor_inertia_kg_m2
    assert exact == pytest.approx(0.3 * j**2 / 0.532**2, rel=1e-12)
    paper = power_coefficients(MotorEnergyParams(name="x", c5_form="paper"))[5]
    assert paper == pytest.approx(2 * 0.3 * j * 9.04969e-9 / 0.532**2, rel=1e-12)
    assert PAPER_TABLE.load_inertia_kg_m2 == pytest.approx(3 * 0.001 * 0.077**2 / 4, rel=1e-12)


@given(st.floats(0, 838), st.floats(-2e4, 2e4))
def test_power_grows_with_acceleration_magnitude(w, wd):
    c = power_coefficients(PAPER_TABLE)
    assert motor_power_w(w, wd, c) >= motor_power_w(w, 0.0, c)


def test_meter_integrates_hover_power():
    m = EnergyMeter()
    w = np.full(4, BEBOP2.hover_rotor_speed_rad_s)
    for _ in range(2400):
        m.add(w, np.zeros(4), 1 / 240)
    assert m.energy_j == pytest.approx(10 * hover_power_w(), rel=1e-9)
