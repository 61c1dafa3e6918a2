"""Quintic (minimum-jerk) polynomial segments with position/velocity/acceleration boundary conditions."""

from __future__ import annotations

import math

import numpy as np


def boundary_matrix(duration_s: float) -> np.ndarray:
    """6x6 A with A @ coeffs = (p0, v0, a0, p1, v1, a1) for p(t) = sum_k coeffs[k] t^k."""
    t = duration_s
    a = np.zeros((6, 6))
    a[0, 0] = 1.0
    a[1, 1] = 1.0
    a[2, 2] = 2.0
    for k in range(6):
        a[3, k] = t**k
        if k >= 1:
            a[4, k] = k * t ** (k - 1)
        if k >= 2:
            a[5, k] = k * (k - 1) * t ** (k - 2)
    return a


def jerk_cost_matrix(duration_s: float) -> np.ndarray:
    """Q with integral_0^T jerk(t)^2 dt = coeffs @ Q @ coeffs."""
    q = np.zeros((6, 6))
    for i in range(3, 6):
        for j in range(3, 6):
            ci = i * (i - 1) * (i - 2)
            cj = j * (j - 1) * (j - 2)
            p = i + j - 5
            q[i, j] = ci * cj * duration_s**p / p
    return q


def derivative_basis(t: np.ndarray, order: int) -> np.ndarray:
    """(len(t), 6) matrix B with B @ coeffs = d^order p / dt^order at times t."""
    t = np.asarray(t, dtype=float)
    out = np.zeros((t.size, 6))
    for k in range(order, 6):
        out[:, k] = math.factorial(k) / math.factorial(k - order) * t ** (k - order)
    return out


def derivative_coefficients(coeffs: np.ndarray, orders: int = 5) -> np.ndarray:
    out = np.zeros((orders,) + coeffs.shape)
    for d in range(orders):
        for k in range(d, 6):
            out[d, k - d] = math.factorial(k) / math.factorial(k - d) * coeffs[k]
    return out


class QuinticSegment:
    """One minimum-jerk segment in n dimensions over [0, duration_s] (local time)."""

    def __init__(self, duration_s: float, start: np.ndarray, end: np.ndarray):
        """`start` and `end` are (3, dim) arrays of (position, velocity, acceleration) rows."""
        if not duration_s > 0:
            raise ValueError(f"segment duration must be > 0, got {duration_s}")
        start = np.atleast_2d(np.asarray(start, dtype=float))
        end = np.atleast_2d(np.asarray(end, dtype=float))
        self.duration_s = float(duration_s)
        bcs = np.vstack([start, end])
        self.coeffs = np.linalg.solve(boundary_matrix(duration_s), bcs)
        self.derivative_coeffs = derivative_coefficients(self.coeffs)
        """(5, 6, dim): coefficients, in powers of t, of the 0th..4th derivatives."""

    @classmethod
    def from_coeffs(cls, duration_s: float, coeffs: np.ndarray) -> "QuinticSegment":
        """A segment from its polynomial coefficients (6, dim), e.g. as received in a message."""
        if not duration_s > 0 or np.shape(coeffs)[0] != 6:
            raise ValueError(f"need duration > 0 and 6 coefficient rows, got {duration_s}, {np.shape(coeffs)}")
        seg = cls.__new__(cls)
        seg.duration_s = float(duration_s)
        seg.coeffs = np.asarray(coeffs, dtype=float)
        seg.derivative_coeffs = derivative_coefficients(seg.coeffs)
        return seg

    def sample(self, t_s, order: int = 0) -> np.ndarray:
        """(len(t), dim) values of the `order`-th derivative at local times (clipped to the segment)."""
        t = np.clip(np.atleast_1d(np.asarray(t_s, dtype=float)), 0.0, self.duration_s)
        return derivative_basis(t, order) @ self.coeffs


def rest_to_rest(distance: np.ndarray, duration_s: float) -> QuinticSegment:
    """Rest-to-rest segment from the origin over `distance` (any dimension)."""
    d = np.atleast_1d(np.asarray(distance, dtype=float))
    z = np.zeros_like(d)
    return QuinticSegment(duration_s, np.vstack([z, z, z]), np.vstack([d, z, z]))
