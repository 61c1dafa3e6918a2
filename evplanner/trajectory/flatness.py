"""Differential flatness of a quadrotor with fixed yaw: what a reference demands of the vehicle.

From acceleration, jerk and snap of the reference, the collective thrust, attitude, body rates and
body angular accelerations follow (Mellinger & Kumar 2011). Used as controller feedforward and to
check, before flying, that a path keeps every rotor inside its thrust range.
"""

from __future__ import annotations

import math

import numpy as np
import msgspec

from evplanner.geometry import cross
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
    yb = _unit(cross(zb, xc))
    xb = cross(yb, zb)
    rot = np.stack([xb, yb, zb], axis=2)

    mj = mass_kg * jerk
    thrust_dot = np.einsum("ij,ij->i", zb, mj)
    h_w = (mj - thrust_dot[:, None] * zb) / thrust[:, None]
    p = -np.einsum("ij,ij->i", h_w, yb)
    q = np.einsum("ij,ij->i", h_w, xb)
    w_world = p[:, None] * xb + q[:, None] * yb
    wxz = cross(w_world, zb)
    ms = mass_kg * snap
    h_a = (ms - 2 * thrust_dot[:, None] * wxz - thrust[:, None] * cross(w_world, wxz)) / thrust[:, None]
    h_a = h_a - np.einsum("ij,ij->i", h_a, zb)[:, None] * zb
    ax = -np.einsum("ij,ij->i", h_a, yb)
    ay = np.einsum("ij,ij->i", h_a, xb)
    zeros = np.zeros_like(p)
    return FlatState(thrust, rot, np.stack([p, q, zeros], axis=1), np.stack([ax, ay, zeros], axis=1))


def flat_rates_single(acc, jerk, snap, yaw_rad: float, mass_kg: float, gravity_m_s2: float):
    """Body rates and angular accelerations (each (3,)) for one sample: `flat_outputs` in scalar
    arithmetic, because the controller calls it every tick and numpy's per-call cost dominates there."""
    ax, ay, az = float(acc[0]), float(acc[1]), float(acc[2]) + gravity_m_s2
    n = math.sqrt(ax * ax + ay * ay + az * az)
    thrust = mass_kg * n
    zx, zy, zz = ax / n, ay / n, az / n
    cx, cy = math.cos(yaw_rad), math.sin(yaw_rad)
    # y_b = z_b x x_c / |.|, x_b = y_b x z_b
    yx, yy, yz = -zz * cy, zz * cx, zx * cy - zy * cx
    ny = math.sqrt(yx * yx + yy * yy + yz * yz)
    yx, yy, yz = yx / ny, yy / ny, yz / ny
    xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx
    jx, jy, jz = mass_kg * float(jerk[0]), mass_kg * float(jerk[1]), mass_kg * float(jerk[2])
    td = zx * jx + zy * jy + zz * jz
    hx, hy, hz = (jx - td * zx) / thrust, (jy - td * zy) / thrust, (jz - td * zz) / thrust
    p = -(hx * yx + hy * yy + hz * yz)
    q = hx * xx + hy * xy + hz * xz
    wx, wy, wz = p * xx + q * yx, p * xy + q * yy, p * xz + q * yz
    # w x z_b, then w x (w x z_b)
    ux, uy, uz = wy * zz - wz * zy, wz * zx - wx * zz, wx * zy - wy * zx
    vx, vy, vz = wy * uz - wz * uy, wz * ux - wx * uz, wx * uy - wy * ux
    sx, sy, sz = mass_kg * float(snap[0]), mass_kg * float(snap[1]), mass_kg * float(snap[2])
    gx = (sx - 2 * td * ux - thrust * vx) / thrust
    gy = (sy - 2 * td * uy - thrust * vy) / thrust
    gz = (sz - 2 * td * uz - thrust * vz) / thrust
    gd = gx * zx + gy * zy + gz * zz
    gx, gy, gz = gx - gd * zx, gy - gd * zy, gz - gd * zz
    alpha_x = -(gx * yx + gy * yy + gz * yz)
    alpha_y = gx * xx + gy * xy + gz * xz
    return np.array([p, q, 0.0]), np.array([alpha_x, alpha_y, 0.0])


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
    torque = fs.alpha_rad_s2 * inertia + cross(fs.omega_rad_s, fs.omega_rad_s * inertia)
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
