"""Conversions between library objects and messages."""

from __future__ import annotations

import numpy as np

from evplanner.geometry import quat_to_matrix
from evplanner.messages import DroneStateMsg, Header, Trajectory
from evplanner.planner.plan import FlightPlan
from evplanner.trajectory.path import PiecewiseQuintic
from evplanner.trajectory.quintic import QuinticSegment
from evplanner.world.scene import DroneState


MAX_DEPTH_MM = np.iinfo(np.uint16).max


def intensity_u8(intensity: np.ndarray) -> np.ndarray:
    """A rendered [0, 1] intensity image as a camera's 8-bit output (round to nearest)."""
    return np.rint(np.clip(intensity, 0.0, 1.0) * 255.0).astype(np.uint8)


def intensity_01(img: np.ndarray) -> np.ndarray:
    """The intensity a frame's image stands for: value / 255 for 8-bit images, floats as they are."""
    return img / 255.0 if img.dtype == np.uint8 else img


def depth_mm(depth_m: np.ndarray) -> np.ndarray:
    """A depth image in metres (0 = no reading) as whole millimetres (uint16, 0 = no reading)."""
    mm = np.rint(depth_m * 1000.0)
    if mm.size and mm.max() > MAX_DEPTH_MM:
        raise ValueError(f"depth {mm.max() / 1000:.3f} m does not fit a uint16 millimetre image")
    return mm.astype(np.uint16)


def depth_m_of(mm: np.ndarray) -> np.ndarray:
    """Metres (float64) of a uint16 millimetre depth image."""
    return mm * 1e-3


def _vec(a) -> tuple:
    return tuple(float(x) for x in a)


def drone_state_msg(s: DroneState) -> DroneStateMsg:
    return DroneStateMsg(
        _vec(s.pos), _vec(s.quat), _vec(s.vel), _vec(s.omega_body_rad_s),
        [float(x) for x in s.rotor_speed_rad_s], [float(x) for x in s.rotor_accel_rad_s2],
    )


def drone_state_from_msg(m: DroneStateMsg, t_s: float) -> DroneState:
    quat = np.array(m.quat_xyzw)
    return DroneState(
        t_s, np.array(m.pos_m), quat, quat_to_matrix(quat), np.array(m.vel_m_s), np.array(m.omega_body_rad_s),
        np.array(m.rotor_speed_rad_s), np.array(m.rotor_accel_rad_s2),
    )


def path_msg(path: PiecewiseQuintic, header: Header, **fields) -> Trajectory:
    """A Trajectory message for `path`; plan fields default to "the whole path, through its end"."""
    end = _vec(path.sample([path.t_end_s])[0])
    defaults = dict(
        t_traj_s=path.duration_s, t_traj_nominal_s=path.duration_s, t_traj_lengthened=False,
        gate_point_m=end, stop_point_m=end, max_rotor_thrust_fraction=0.0,
    )
    return Trajectory(
        header=header, t0_s=path.t0_s, durations_s=[s.duration_s for s in path.segments],
        coeffs=[s.coeffs.tolist() for s in path.segments], **{**defaults, **fields},
    )


def trajectory_msg(plan: FlightPlan, header: Header, tracker: str, **perception) -> Trajectory:
    return path_msg(
        plan.path, header, t_traj_s=plan.t_traj_s, t_traj_nominal_s=plan.t_traj_nominal_s,
        t_traj_lengthened=plan.t_traj_lengthened, gate_point_m=_vec(plan.gate_point_m),
        stop_point_m=_vec(plan.stop_point_m), max_rotor_thrust_fraction=plan.max_rotor_thrust_fraction, tracker=tracker, **perception,
    )


def path_from_msg(m: Trajectory) -> PiecewiseQuintic:
    segs = [QuinticSegment.from_coeffs(d, np.array(c)) for d, c in zip(m.durations_s, m.coeffs)]
    return PiecewiseQuintic(segs, m.t0_s)
