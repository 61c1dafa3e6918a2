"""Scenario parameters and the paper's table of start configurations: the one place they live."""

from __future__ import annotations

import math

import msgspec
import numpy as np

from evplanner.errors import ConfigError
from evplanner.seeds import rng as seeded
from evplanner.world.gate import GateManeuver, GateMotion, GateParams, fold_into_range


DEPTH_RANGE_M = (1.0, 10.0)
"""The drone's start distance to the gate plane. Up to 10 m: the depth camera's range (beyond it
neither tracker gets the ring's distance) and the PgNN's training range. From 1 m: closer, the
2 m ring no longer fits in the camera's view and a rest-to-rest flight has no room to speed up."""
MAX_GATE_SPEED_M_S = 4.0
"""The ring must stay between two bounces for at least 1 s (2L / v >= 1 s with L = 2 m): the
estimator needs a bounce-free span (0.25 s minimum) and the flight a predictable crossing; at
50 m/s the ring would bounce 12 times a second."""
DRONE_Y_MARGIN_M = 1.0
"""The drone starts within +-(L + 1 m): the ring's centre never leaves +-L and its radius is 1 m,
so from further out no start could face the ring's opening."""


MAX_MANEUVER_TIME_S = 60.0
"""A maneuver comes during the flight (about 3 s here): a minute covers any hover that waits for it."""


MAX_YAW_OFFSET_RAD = 0.2
"""About 11 degrees: the ring stays well inside the camera's view from every start."""


class RunVariation(msgspec.Struct, frozen=True):
    """What differs between two real runs of one start configuration (its own random stream of the
    run's seed, evplanner/seeds.py), as standard deviations of
    normal draws cut at 3 sigma. Without it a seed changed only sensor noise that the tracker
    averages away, and runs with different seeds flew the same flight to 1e-9 J. The sizes are
    those of setting up a real run by hand: the gate's start phase (a start-y shift along its
    travel) and its pose, the drone's take-off point and heading, the gate motor's speed."""

    gate_phase_m: float = 0.10
    gate_speed_frac: float = 0.02
    gate_plane_x_m: float = 0.05
    gate_centre_z_m: float = 0.05
    drone_start_m: float = 0.05
    """Per axis."""
    drone_yaw_rad: float = 0.02

    def __post_init__(self):
        for name in self.__struct_fields__:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 <= v):
                raise ConfigError(f"run variation {name} must be a finite number >= 0, got {v!r}")
        if self.gate_speed_frac > 0.2 or self.drone_yaw_rad > MAX_YAW_OFFSET_RAD / 3:
            raise ConfigError(f"run variation is too large to be the same configuration: {self}")

    def draws(self, seed: int) -> dict[str, float]:
        """One normal draw per quantity, in a fixed order, each cut at +-3 sigma."""
        rng = seeded(seed, "run_variation")
        sigmas = {"gate_phase_m": self.gate_phase_m, "gate_speed_frac": self.gate_speed_frac, "gate_plane_x_m": self.gate_plane_x_m,
                  "gate_centre_z_m": self.gate_centre_z_m, "drone_x_m": self.drone_start_m, "drone_y_m": self.drone_start_m,
                  "drone_z_m": self.drone_start_m, "drone_yaw_rad": self.drone_yaw_rad}
        z = np.clip(rng.standard_normal(len(sigmas)), -3.0, 3.0)
        return {k: float(s * zk) for (k, s), zk in zip(sigmas.items(), z)}


NO_VARIATION = RunVariation(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
"""Every run of a configuration flies its nominal values (the paper's own setting)."""


def _finite(**values: float) -> None:
    for name, v in values.items():
        if not (isinstance(v, (int, float)) and math.isfinite(v)):
            raise ConfigError(f"{name} must be a finite number, got {v!r}")


class Scenario(msgspec.Struct, frozen=True):
    """One start configuration. The drone hovers `depth_m` in front of the gate plane, facing it.
    Each bound is checked here, so the CLI, a sweep and a service decoding a `Reset` share one rule."""

    depth_m: float = 4.0
    drone_y_m: float = 0.0
    gate_y_m: float = 2.0
    gate_speed_m_s: float = 0.8
    gate_direction: int = -1
    drone_z_m: float = 1.5
    gate: GateParams = GateParams()
    yaw_offset_rad: float = 0.0
    """The drone's start heading off the nominal (facing the gate): a run's variation."""
    gate_maneuver: GateManeuver | None = None
    """The ring's change of course, if any: the world's, never told to a perceiving planner."""

    def __post_init__(self):
        _finite(depth_m=self.depth_m, drone_y_m=self.drone_y_m, gate_y_m=self.gate_y_m, gate_speed_m_s=self.gate_speed_m_s, drone_z_m=self.drone_z_m)
        self._check_depth()
        L = self.gate.half_range_m
        if abs(self.gate_y_m) > L:
            raise ConfigError(f"gate start y {self.gate_y_m:g} m is outside +-L = +-{L:g} m (the gate's travel)")
        if abs(self.drone_y_m) > L + DRONE_Y_MARGIN_M:
            raise ConfigError(f"drone start y {self.drone_y_m:g} m is outside +-{L + DRONE_Y_MARGIN_M:g} m (the gate's travel + 1 m)")
        if self.gate_direction not in (-1, 1):
            raise ConfigError(f"gate direction must be +1 or -1, got {self.gate_direction}")
        if not 0 <= self.gate_speed_m_s <= MAX_GATE_SPEED_M_S:
            raise ConfigError(f"gate speed {self.gate_speed_m_s:g} m/s is outside 0..{MAX_GATE_SPEED_M_S:g} m/s (at least 1 s between bounces)")
        if not 0.5 <= self.drone_z_m <= 3.0:
            raise ConfigError(f"drone start height {self.drone_z_m:g} m is outside 0.5..3 m")
        if not (math.isfinite(self.yaw_offset_rad) and abs(self.yaw_offset_rad) <= MAX_YAW_OFFSET_RAD):
            raise ConfigError(f"start yaw offset {self.yaw_offset_rad!r} rad is outside +-{MAX_YAW_OFFSET_RAD:g} rad")
        if (m := self.gate_maneuver) is not None:
            _finite(gate_maneuver_t_s=m.t_s, gate_maneuver_velocity_m_s=m.velocity_m_s)
            if not 0 <= m.t_s <= MAX_MANEUVER_TIME_S:
                raise ConfigError(f"gate maneuver time {m.t_s:g} s is outside 0..{MAX_MANEUVER_TIME_S:g} s after the start")
            if abs(m.velocity_m_s) > MAX_GATE_SPEED_M_S:
                raise ConfigError(f"gate maneuver velocity {m.velocity_m_s:g} m/s is outside +-{MAX_GATE_SPEED_M_S:g} m/s (at least 1 s between bounces)")

    def _check_depth(self) -> None:
        lo, hi = DEPTH_RANGE_M
        if not lo <= self.depth_m <= hi:
            raise ConfigError(f"depth {self.depth_m:g} m is outside {lo:g}..{hi:g} m (the depth camera's range)")

    @property
    def gate_params(self) -> GateParams:
        return msgspec.structs.replace(self.gate, speed_m_s=self.gate_speed_m_s)

    @property
    def gate_motion(self) -> GateMotion:
        """The ring's true motion (its maneuver included)."""
        return GateMotion(self.gate_params, self.gate_y_m, self.gate_direction, self.gate_maneuver)

    @property
    def start_m(self) -> tuple[float, float, float]:
        return (self.gate.plane_x_m + self.depth_m, self.drone_y_m, self.drone_z_m)

    @property
    def start_yaw_rad(self) -> float:
        """Facing -x, toward the gate (the camera looks along the nose), off by the run's offset."""
        return math.pi + self.yaw_offset_rad

    def realized(self, seed: int, variation: RunVariation) -> Scenario:
        """This configuration as one real run of it flies: what `variation` lets differ between
        runs, drawn from the run's seed (its own stream, so textures, sensor noise and latency
        draws do not depend on it). Zero variation gives this scenario itself."""
        if variation == NO_VARIATION:
            return self
        d = variation.draws(seed)
        g, L = self.gate, self.gate.half_range_m
        # The gate's start phase: moved along its travel, folded at the ends (a fold reverses it).
        u = self.gate_y_m + self.gate_direction * d["gate_phase_m"]
        bounces = math.floor((u + L) / (2 * L))
        gate_y = float(fold_into_range(u, L))
        lo, hi = DEPTH_RANGE_M
        y_max = L + DRONE_Y_MARGIN_M
        return msgspec.structs.replace(
            self,
            depth_m=float(np.clip(self.depth_m + d["drone_x_m"] - d["gate_plane_x_m"], lo, hi)),
            drone_y_m=float(np.clip(self.drone_y_m + d["drone_y_m"], -y_max, y_max)),
            drone_z_m=float(np.clip(self.drone_z_m + d["drone_z_m"], 0.5, 3.0)),
            gate_y_m=float(np.clip(gate_y, -L, L)),
            gate_direction=self.gate_direction * (-1 if bounces % 2 else 1),
            gate_speed_m_s=float(np.clip(self.gate_speed_m_s * (1 + d["gate_speed_frac"]), 0.0, MAX_GATE_SPEED_M_S)),
            gate=msgspec.structs.replace(g, plane_x_m=g.plane_x_m + d["gate_plane_x_m"], centre_z_m=g.centre_z_m + d["gate_centre_z_m"]),
            yaw_offset_rad=float(np.clip(self.yaw_offset_rad + d["drone_yaw_rad"], -MAX_YAW_OFFSET_RAD, MAX_YAW_OFFSET_RAD)),
        )


class PathStart(Scenario, frozen=True):
    """The start of a tracking flight (`dataflow.flight.track_path`: the energy sweep's and the
    PgNN evaluation's rest-to-rest paths). The gate is moved out of the way (1 km off), so no
    camera looks for it and no tracker needs its distance: `depth_m` only places the start
    (`gate.plane_x_m + depth_m`), and the depth camera's range, a bound on what a gate flight
    can perceive, does not apply. The sweep's depth (the path's length) is bounded by the
    sweep itself; every other bound (finite numbers, height, the gate's own settings) holds."""

    def _check_depth(self) -> None:
        pass

    def realized(self, seed: int, variation: RunVariation) -> PathStart:
        """A tracking flight's start is where the path was asked to start: no run variation
        (the energy sweep and the PgNN's data measure the path, not the set-up)."""
        return self


# Paper Table "Success Rates": depth -> list of (drone y, ring start y options), '+-' written out
# as the pair of mirrored configurations. Depths 2-4: drone 0 -> ring +-2, drone +-1 -> ring -+1,
# drone +-2 -> ring +-1. Depth 5: ring 0, 0 or +-1, 0. Depth 6: ring +-2, +-1 or -+2, -+2.
def _mirror(drone_y: float, ring_ys: list[float]) -> list[tuple[float, float]]:
    out = [(drone_y, r) for r in ring_ys]
    if drone_y != 0:
        out += [(0.0 - drone_y, 0.0 - r) for r in ring_ys]
    else:
        out += [(0.0, 0.0 - r) for r in ring_ys if r != 0]
    return out


PAPER_TABLE: dict[float, list[tuple[float, list[tuple[float, float]]]]] = {}
for _d in (2.0, 3.0, 4.0):
    PAPER_TABLE[_d] = [(0.0, _mirror(0.0, [2.0])), (1.0, _mirror(1.0, [-1.0])), (2.0, _mirror(2.0, [1.0]))]
PAPER_TABLE[5.0] = [(0.0, _mirror(0.0, [0.0])), (1.0, _mirror(1.0, [0.0, 1.0])), (2.0, _mirror(2.0, [0.0]))]
PAPER_TABLE[6.0] = [(0.0, _mirror(0.0, [2.0])), (1.0, _mirror(1.0, [1.0, -2.0])), (2.0, _mirror(2.0, [-2.0]))]


def paper_scenarios(gate_speed_m_s: float = 0.8) -> list[tuple[str, Scenario]]:
    """Every flight of the table: 15 start configurations, each sign variant, both gate directions."""
    out = []
    for depth, rows in PAPER_TABLE.items():
        for row_y, variants in rows:
            for drone_y, ring_y in variants:
                for direction in (1, -1):
                    s = Scenario(depth, drone_y, ring_y, gate_speed_m_s, direction)
                    out.append((f"d{depth:g}/row{row_y:g}", s))
    return out
