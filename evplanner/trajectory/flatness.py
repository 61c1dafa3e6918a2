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


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def flat_outputs(acc, jerk, snap, yaw_rad: float, mass_kg: float, gravity_m_s2: float) -> FlatState:
    """Vectorised over rows of (n, 3) acceleration, jerk and snap."""
    acc, jerk, snap = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (acc, jerk, snap))
    t_vec = mass_kg * (acc + gravity_m_s2 * E3)
    thrust = np.linalg.norm(t_vec, axis=1)
    zb = t_vec / thrust[:, None]
    xc = np.array([np.cos(yaw_rad), np.sin(yaw_rad), 0.0])
    yb = _unit(np.cross(zb, xc))
    xb = np.cross(yb, zb)
    rot = np.stack([xb, yb, zb], axis=2)

    mj = mass_kg * jerk
    thrust_dot = np.einsum("ij,ij->i", zb, mj)
    h_w = (mj - thrust_dot[:, None] * zb) / thrust[:, None]
    p = -np.einsum("ij,ij->i", h_w, yb)
    q = np.einsum("ij,ij->i", h_w, xb)
    w_world = p[:, None] * xb + q[:, None] * yb
    wxz = np.cross(w_world, zb)
    ms = mass_kg * snap
    h_a = (ms - 2 * thrust_dot[:, None] * wxz - thrust[:, None] * np.cross(w_world, wxz)) / thrust[:, None]
    h_a = h_a - np.einsum("ij,ij->i", h_a, zb)[:, None] * zb
    ax = -np.einsum("ij,ij->i", h_a, yb)
    ay = np.einsum("ij,ij->i", h_a, xb)
    zeros = np.zeros_like(p)
    return FlatState(thrust, rot, np.stack([p, q, zeros], axis=1), np.stack([ax, ay, zeros], axis=1))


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
