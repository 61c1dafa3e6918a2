"""Multi-segment minimum-jerk paths through waypoints at given times.

Each segment is a quintic defined by the (position, velocity, acceleration) at its two knots. Knot
positions are fixed; the start and end states are fixed; interior velocities may be fixed (e.g. a
required crossing velocity) or left free. The free knot derivatives are chosen to minimise the total
integral of squared jerk, a linear least-squares problem solved exactly, so the result is the true
piecewise minimum-jerk path (C2 everywhere, C4 at free knots).
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence

import numpy as np
import msgspec

from evplanner.trajectory.quintic import QuinticSegment, boundary_matrix, jerk_cost_matrix


class TrajectorySample(msgspec.Struct, frozen=True):
    """Reference at one instant: position, velocity, acceleration, jerk, snap (each (3,) world frame)."""

    t_s: float
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    j: np.ndarray
    s: np.ndarray


class PiecewiseQuintic:
    """A sequence of quintic segments starting at absolute time `t0_s`; holds its end state after."""

    def __init__(self, segments: Sequence[QuinticSegment], t0_s: float = 0.0):
        if not segments:
            raise ValueError("a path needs at least one segment")
        self.segments = list(segments)
        self.t0_s = float(t0_s)
        self.knot_times_s = self.t0_s + np.concatenate([[0.0], np.cumsum([s.duration_s for s in self.segments])])
        self._knots = self.knot_times_s.tolist()

    @property
    def duration_s(self) -> float:
        return float(self.knot_times_s[-1] - self.t0_s)

    @property
    def t_end_s(self) -> float:
        return float(self.knot_times_s[-1])

    def shifted(self, t0_s: float) -> "PiecewiseQuintic":
        return PiecewiseQuintic(self.segments, t0_s)

    def sample(self, t_s, order: int = 0) -> np.ndarray:
        """(len(t), dim) `order`-th derivative at absolute times; before start/after end it holds."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        idx = np.clip(np.searchsorted(self.knot_times_s, t, side="right") - 1, 0, len(self.segments) - 1)
        out = np.empty((t.size, self.segments[0].coeffs.shape[1]))
        for i, seg in enumerate(self.segments):
            m = idx == i
            if not m.any():
                continue
            local = t[m] - self.knot_times_s[i]
            vals = seg.sample(local, order)
            if order > 0:
                vals[(local < 0) | (local > seg.duration_s)] = 0.0
            out[m] = vals
        return out

    def at(self, t_s: float) -> TrajectorySample:
        """All derivatives at one time (what a tracking controller needs each tick)."""
        t = float(t_s)
        i = bisect.bisect_right(self._knots, t) - 1
        i = min(max(i, 0), len(self.segments) - 1)
        seg = self.segments[i]
        local = t - self._knots[i]
        outside = local < 0 or local > seg.duration_s
        local = min(max(local, 0.0), seg.duration_s)
        powers = np.array([1.0, local, local**2, local**3, local**4, local**5])
        vals = np.einsum("k,dkn->dn", powers, seg.derivative_coeffs)
        if outside:
            vals[1:] = 0.0
        return TrajectorySample(t, vals[0], vals[1], vals[2], vals[3], vals[4])


def minimum_jerk_path(
    waypoints: np.ndarray,
    durations_s: Sequence[float],
    start_va: tuple[np.ndarray, np.ndarray] | None = None,
    end_va: tuple[np.ndarray, np.ndarray] | None = None,
    knot_velocities: dict[int, np.ndarray] | None = None,
    t0_s: float = 0.0,
) -> PiecewiseQuintic:
    """Minimum-jerk path through `waypoints` ((n+1, dim)) with segment `durations_s` (n).

    `start_va`/`end_va` default to rest. `knot_velocities` fixes the velocity at interior knots by
    index (1..n-1); other interior velocities and all interior accelerations are optimised.
    """
    wp = np.atleast_2d(np.asarray(waypoints, dtype=float))
    n_seg = len(durations_s)
    if wp.shape[0] != n_seg + 1:
        raise ValueError(f"{wp.shape[0]} waypoints need {wp.shape[0] - 1} durations, got {n_seg}")
    if any(not d > 0 for d in durations_s):
        raise ValueError(f"segment durations must be > 0, got {list(durations_s)}")
    dim = wp.shape[1]
    zero = np.zeros(dim)
    v0, a0 = start_va if start_va is not None else (zero, zero)
    v1, a1 = end_va if end_va is not None else (zero, zero)
    knot_velocities = knot_velocities or {}

    n_knot = n_seg + 1
    n_var = 3 * n_knot  # per knot: p, v, a
    hess = np.zeros((n_var, n_var))
    for i, dur in enumerate(durations_s):
        m = np.linalg.inv(boundary_matrix(dur))
        h = m.T @ jerk_cost_matrix(dur) @ m
        sl = np.r_[3 * i : 3 * i + 6]
        hess[np.ix_(sl, sl)] += h

    states = np.zeros((n_knot, 3, dim))
    states[:, 0] = wp
    states[0, 1], states[0, 2] = v0, a0
    states[-1, 1], states[-1, 2] = v1, a1
    fixed = np.zeros(n_var, dtype=bool)
    fixed[0::3] = True
    fixed[[1, 2, n_var - 2, n_var - 1]] = True
    for k, vel in knot_velocities.items():
        if not 0 < k < n_knot - 1:
            raise ValueError(f"knot velocity index {k} is not an interior knot")
        states[k, 1] = vel
        fixed[3 * k + 1] = True
    free = ~fixed
    if free.any():
        flat = states.reshape(n_var, dim)
        rhs = -hess[np.ix_(free, fixed)] @ flat[fixed]
        flat[free] = np.linalg.solve(hess[np.ix_(free, free)], rhs)
        states = flat.reshape(n_knot, 3, dim)
    segs = [QuinticSegment(d, states[i], states[i + 1]) for i, d in enumerate(durations_s)]
    return PiecewiseQuintic(segs, t0_s)


def jerk_cost(path: PiecewiseQuintic) -> float:
    """Integral of squared jerk over the path, summed over dimensions."""
    return float(sum(np.trace(s.coeffs.T @ jerk_cost_matrix(s.duration_s) @ s.coeffs) for s in path.segments))
