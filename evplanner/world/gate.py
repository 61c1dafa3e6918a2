"""The ring gate: geometry and its back-and-forth motion along world Y."""

from __future__ import annotations

import numpy as np
import msgspec

from evplanner.errors import ConfigError


class GateParams(msgspec.Struct, frozen=True):
    """A torus whose axis is world X; it slides along Y and reverses at +-half_range_m."""

    outer_diameter_m: float = 2.0
    tube_diameter_m: float = 0.10
    centre_z_m: float = 1.5
    plane_x_m: float = -2.0
    speed_m_s: float = 0.8
    half_range_m: float = 2.0
    collision_segments: int = 32

    @property
    def tube_radius_m(self) -> float:
        return self.tube_diameter_m / 2

    @property
    def major_radius_m(self) -> float:
        return self.outer_diameter_m / 2 - self.tube_radius_m

    @property
    def inner_radius_m(self) -> float:
        """Radius of the free opening."""
        return self.outer_diameter_m / 2 - self.tube_diameter_m


def fold_into_range(y_unfolded, half_range_m: float):
    """Map an unbounded straight-line coordinate onto [-L, L] with reflections at both ends.

    A point moving at constant speed on the line maps to a point bouncing between -L and L: a
    triangle wave of period 4L. Handles any number of bounces.
    """
    length = half_range_m
    u = np.mod(np.asarray(y_unfolded, dtype=float) + length, 4 * length)
    return np.where(u <= 2 * length, u - length, 3 * length - u)


class GateManeuver(msgspec.Struct, frozen=True):
    """A change of course: at `t_s` after the start the ring's velocity along world Y becomes
    `velocity_m_s` (signed; 0 stops it), and it still bounces at +-L. Its bounds are the
    scenario's (`Scenario`)."""

    t_s: float
    velocity_m_s: float

    @classmethod
    def parse(cls, text: str) -> "GateManeuver":
        """`T:V` (the CLI's and a sweep's spelling): T seconds, V m/s."""
        try:
            t, v = (float(x) for x in text.split(":"))
        except ValueError:
            raise ConfigError(f"gate maneuver {text!r} is not T:V (seconds after the start : the new velocity in m/s, signed)") from None
        return cls(t, v)


class GateMotion:
    """Ground-truth lateral motion: y(t) for a gate starting at `y0_m` moving in `direction`, and
    after a `maneuver` moving at its velocity from where it then is."""

    def __init__(self, params: GateParams, y0_m: float, direction: int, maneuver: GateManeuver | None = None):
        if abs(y0_m) > params.half_range_m + 1e-9:
            raise ConfigError(f"gate start y {y0_m} m is outside +-{params.half_range_m} m")
        if direction not in (-1, 1):
            raise ConfigError(f"gate direction must be +1 or -1, got {direction}")
        self.params = params
        self.y0_m = float(y0_m)
        self.direction = int(direction)
        self.maneuver = maneuver
        L = params.half_range_m
        self._phases = [(0.0, self.y0_m, self.direction * params.speed_m_s)]
        """(start time, y then, velocity then) of each stretch of constant speed."""
        if maneuver is not None:
            y_t = float(fold_into_range(self.y0_m + self.direction * params.speed_m_s * maneuver.t_s, L))
            self._phases.append((float(maneuver.t_s), y_t, float(maneuver.velocity_m_s)))

    def y_m(self, t_s) -> np.ndarray | float:
        L = self.params.half_range_m
        if isinstance(t_s, float | int):
            t0, y0, v = next((p for p in reversed(self._phases[1:]) if t_s >= p[0]), self._phases[0])
            u = float(y0 + v * (t_s - t0) + L) % (4 * L)
            return u - L if u <= 2 * L else 3 * L - u
        t = np.asarray(t_s, dtype=float)
        out = fold_into_range(self.y0_m + self._phases[0][2] * t, L)
        for t0, y0, v in self._phases[1:]:
            out = np.where(t >= t0, fold_into_range(y0 + v * (t - t0), L), out)
        return out

    def velocity_m_s(self, t_s: float) -> float:
        eps = 1e-6
        return float((self.y_m(t_s + eps) - self.y_m(t_s - eps)) / (2 * eps))

    def centre(self, t_s: float) -> np.ndarray:
        return np.array([self.params.plane_x_m, self.y_m(t_s), self.params.centre_z_m])

    def segments(self, t_max_s: float) -> list[tuple[float, float, float, float]]:
        """The straight stretches of the motion up to `t_max_s`, split at each bounce and at the
        maneuver: (t0, t1, y at t0, dy/dt)."""
        L = self.params.half_range_m
        if len(self._phases) == 1 and self._phases[0][2] == 0:
            return [(0.0, t_max_s, self.y0_m, 0.0)]
        edges = {0.0, float(t_max_s)}
        for i, (t0, y0, v) in enumerate(self._phases):
            t_end = min(self._phases[i + 1][0] if i + 1 < len(self._phases) else t_max_s, t_max_s)
            edges.add(min(t0, t_max_s))
            if v != 0:
                period = 2 * L / abs(v)  # between bounces
                u0 = y0 + L if v > 0 else L - y0  # the distance travelled from the last wall
                first = t0 + (2 * L - u0) / abs(v)
                edges.update(first + k * period for k in range(int((t_end - t0) / period) + 2) if first + k * period < t_end)
        kept = [0.0]
        for e in sorted(edges)[1:]:
            if e - kept[-1] >= 1e-6:  # a stretch shorter than a microsecond joins its neighbour
                kept.append(e)
        kept[-1] = float(t_max_s)
        out = []
        for t0, t1 in zip(kept[:-1], kept[1:]):
            tm = 0.5 * (t0 + t1)
            slope = self.velocity_m_s(tm)
            out.append((t0, t1, float(self.y_m(tm)) - slope * (tm - t0), slope))
        return out


def torus_points(params: GateParams, n_major: int = 96, n_minor: int = 16) -> np.ndarray:
    """(n, 3) surface points of the ring in its own frame (axis x, centre at the origin)."""
    th = np.linspace(0, 2 * np.pi, n_major, endpoint=False)
    ph = np.linspace(0, 2 * np.pi, n_minor, endpoint=False)
    th, ph = np.meshgrid(th, ph, indexing="ij")
    rad = params.major_radius_m + params.tube_radius_m * np.cos(ph)
    pts = np.stack([params.tube_radius_m * np.sin(ph), rad * np.cos(th), rad * np.sin(th)], axis=-1)
    return pts.reshape(-1, 3)


def torus_mesh(params: GateParams, n_major: int = 96, n_minor: int = 16):
    """Vertices (n, 3), triangle indices (m,) and unit normals (n, 3) of the ring for rendering."""
    th = np.linspace(0, 2 * np.pi, n_major, endpoint=False)[:, None]
    ph = np.linspace(0, 2 * np.pi, n_minor, endpoint=False)[None, :]
    normals = np.stack(
        np.broadcast_arrays(np.sin(ph), np.cos(ph) * np.cos(th), np.cos(ph) * np.sin(th)), axis=-1
    ).reshape(-1, 3)
    centre = np.stack(np.broadcast_arrays(0.0 * th, params.major_radius_m * np.cos(th), params.major_radius_m * np.sin(th)), axis=-1)
    verts = (np.broadcast_to(centre, (n_major, n_minor, 3)).reshape(-1, 3)) + params.tube_radius_m * normals
    i, j = np.meshgrid(np.arange(n_major), np.arange(n_minor), indexing="ij")
    a = i * n_minor + j
    b = ((i + 1) % n_major) * n_minor + j
    c = ((i + 1) % n_major) * n_minor + (j + 1) % n_minor
    d = i * n_minor + (j + 1) % n_minor
    idx = np.stack([a, b, c, a, c, d], axis=-1).reshape(-1)
    return verts, idx, normals


def signed_distance(points_local: np.ndarray, params: GateParams) -> np.ndarray:
    """Exact signed distance from points (ring frame) to the torus surface."""
    q = np.hypot(points_local[..., 1], points_local[..., 2]) - params.major_radius_m
    return np.hypot(q, points_local[..., 0]) - params.tube_radius_m
