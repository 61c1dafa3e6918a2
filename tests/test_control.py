import msgspec
import numpy as np
import pytest

from evplanner.control import ROTORS_BEBOP2_GAINS
from evplanner.energy import hover_power_w
from evplanner.dataflow.flight import FlightConfig, FlightLog, track_path
from evplanner.trajectory import PiecewiseQuintic, QuinticSegment, minimum_jerk_path
from evplanner.vehicle import BEBOP2


def test_hover_ten_seconds_holds_position_and_hover_speed():
    start = np.array([2.0, 0.0, 1.5])
    hold = minimum_jerk_path(np.stack([start, start]), [10.0])
    log = FlightLog()
    r = track_path(FlightConfig(), hold, log=log)
    pos = np.array(log.pos)
    assert np.linalg.norm(pos - start, axis=1).max() < 0.02
    w = np.array(log.rotor_speed_rad_s)
    assert np.abs(w / BEBOP2.hover_rotor_speed_rad_s - 1).max() < 0.01
    assert r.flown_energy_j == pytest.approx(10 * hover_power_w(), rel=0.005)


def _segment_4m_1_5s():
    start = np.array([[2.0, 0, 1.5], [0, 0, 0], [0, 0, 0]])
    end = np.array([[-2.0, 0, 1.5], [0, 0, 0], [0, 0, 0]])
    return PiecewiseQuintic([QuinticSegment(1.5, start, end)])


def test_tracks_4m_rest_to_rest_in_1_5s():
    r = track_path(FlightConfig(), _segment_4m_1_5s(), hover_before_s=0.25)
    assert r.max_position_error_m < 0.15
    assert r.flown_energy_j == pytest.approx(r.model_energy_j, rel=0.05)
    assert r.saturated_fraction == 0.0


def test_the_rotors_gains_miss_the_0_15_m_tracking_bound():
    """Why the controller has its own gains: RotorS's attitude gains miss the 0.15 m bound on the
    same segment that ours meet."""
    r = track_path(FlightConfig(gains=ROTORS_BEBOP2_GAINS), _segment_4m_1_5s(), hover_before_s=0.25)
    assert r.max_position_error_m > 0.15


def test_rotor_drag_is_felt_and_compensated():
    no_comp = msgspec.structs.replace(FlightConfig().gains, drag_compensation=False)
    a = track_path(FlightConfig(), _segment_4m_1_5s(), hover_before_s=0.25)
    b = track_path(FlightConfig(gains=no_comp), _segment_4m_1_5s(), hover_before_s=0.25)
    assert b.max_position_error_m > 1.5 * a.max_position_error_m
