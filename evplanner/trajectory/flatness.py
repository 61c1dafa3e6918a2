"""Differential flatness of a quadrotor with fixed yaw: what a reference demands of the vehicle.

From acceleration, jerk and snap of the reference, the collective thrust, attitude, body rates and
body angular accelerations follow (Mellinger & Kumar 2011). Used as controller feedforward and to
check, before flying, that a path keeps every rotor inside its thrust range.
"""

from __future__ import annotations


import numpy as np
import msgspec

from evplanner.vehicle.allocation import Mixer
from evplanner.vehicle.params import DroneParams

E3 = np.array([0.0, 0.0, 1.0])


class FlatState(msgspec.Struct, frozen=True):
    """Per-sample demands: thrust (n,), rotation (n, 3, 3), body rates and accelerations (n, 3)."""

    thrust_n: np.ndarray
    rotation: np.ndarray
    omega_rad_s: np.ndarray
    alpha_rad_s2: np.ndarray


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _scale(k, a):
    return (k * a[0], k * a[1], k * a[2])


def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _perp(a, z):
    """Component of `a` orthogonal to the unit vector `z`."""
    return _sub(a, _scale(_dot(a, z), z))


def _flat(acc, jerk, snap, yaw_rad: float, m: float, g: float):
    """The flatness map on components, each a float or an (n,) array (the same code serves both).

    Body frame: z along thrust, y = z x x_c / |.| with x_c the heading, x = y x z. Returns thrust,
    (x, y, z) axes, body rates (p, q, r) and body angular accelerations, all as component tuples.
    """
    tv = (acc[0], acc[1], acc[2] + g)
    norm = _dot(tv, tv) ** 0.5
    thrust = m * norm
    z = _scale(1.0 / norm, tv)
    xc = (np.cos(yaw_rad), np.sin(yaw_rad), 0.0)
    n = _cross(z, xc)
    n_norm = _dot(n, n) ** 0.5
    y = _scale(1.0 / n_norm, n)
    x = _cross(y, z)
    mj = _scale(m, jerk)
    thrust_dot = _dot(z, mj)
    h = _scale(1.0 / thrust, _perp(mj, z))  # dz/dt
    p, q = -_dot(h, y), _dot(h, x)
    n_dot = _cross(h, xc)
    r = -_dot(n_dot, x) / n_norm
    w = tuple(p * x[i] + q * y[i] + r * z[i] for i in range(3))
    w_x_h = _cross(w, h)
    ms = _scale(m, snap)
    a_x_z = _perp(tuple(ms[i] - 2 * thrust_dot * h[i] - thrust * w_x_h[i] for i in range(3)), z)
    a_x_z = _scale(1.0 / thrust, a_x_z)
    alpha_x, alpha_y = -_dot(a_x_z, y), _dot(a_x_z, x)
    z_ddot = tuple(a_x_z[i] + w_x_h[i] for i in range(3))
    n_ddot = _cross(z_ddot, xc)
    x_dot = _cross(w, x)
    alpha_z = -(_dot(n_ddot, x) + _dot(n_dot, x_dot)) / n_norm + _dot(n_dot, x) * _dot(n, n_dot) / n_norm**3
    return thrust, (x, y, z), (p, q, r), (alpha_x, alpha_y, alpha_z)


def flat_outputs(acc, jerk, snap, yaw_rad: float, mass_kg: float, gravity_m_s2: float) -> FlatState:
    """Vectorised over rows of (n, 3) acceleration, jerk and snap."""
    acc, jerk, snap = (np.atleast_2d(np.asarray(v, dtype=float)).T for v in (acc, jerk, snap))
    thrust, axes, rates, alpha = _flat(acc, jerk, snap, yaw_rad, mass_kg, gravity_m_s2)
    rot = np.stack([np.stack(ax, axis=-1) for ax in axes], axis=2)
    return FlatState(thrust, rot, np.stack(rates, axis=-1), np.stack(alpha, axis=-1))


def flat_rates_single(acc, jerk, snap, yaw_rad: float, mass_kg: float, gravity_m_s2: float):
    """Body rates and angular accelerations (each (3,)) for one sample, in float arithmetic:
    the controller calls this every tick, where numpy's per-call cost would dominate."""
    _, _, rates, alpha = _flat(
        [float(v) for v in acc], [float(v) for v in jerk], [float(v) for v in snap], yaw_rad, mass_kg, gravity_m_s2
    )
    return np.array(rates, dtype=float), np.array(alpha, dtype=float)


class FeasibilityReport(msgspec.Struct, frozen=True):
    feasible: bool
    max_rotor_thrust_fraction: float
    min_rotor_thrust_n: float


def rotor_thrust_demand(
    acc: np.ndarray, jerk: np.ndarray, snap: np.ndarray, yaw_rad: float, drone: DroneParams, mixer: Mixer
) -> np.ndarray:
    """(n, rotors) thrusts a perfect tracker would need along the reference."""
    fs = flat_outputs(acc, jerk, snap, yaw_rad, drone.mass_kg, drone.gravity_m_s2)
    inertia = np.asarray(drone.inertia_kg_m2)
    torque = fs.alpha_rad_s2 * inertia + np.cross(fs.omega_rad_s, fs.omega_rad_s * inertia)
    wrench = np.column_stack([fs.thrust_n, torque])
    return wrench @ mixer.inverse.T


def check_feasible(
    acc: np.ndarray,
    jerk: np.ndarray,
    snap: np.ndarray,
    yaw_rad: float,
    drone: DroneParams,
    mixer: Mixer,
    max_thrust_fraction: float,
    min_thrust_fraction: float,
) -> FeasibilityReport:
    """Feasible when every rotor's thrust stays within [min, max] fractions of its maximum all along.

    The fractions keep headroom on both sides for the feedback controller to correct errors.
    """
    thr = rotor_thrust_demand(acc, jerk, snap, yaw_rad, drone, mixer)
    frac = float(thr.max() / mixer.t_max_n)
    tmin = float(thr.min())
    ok = frac <= max_thrust_fraction and tmin >= min_thrust_fraction * mixer.t_max_n
    return FeasibilityReport(ok, frac, tmin)
