"""Scenario parameters and the paper's table of start configurations: the one place they live."""

from __future__ import annotations

import math

import msgspec

from evplanner.errors import ConfigError
from evplanner.world.gate import GateParams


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

    def _check_depth(self) -> None:
        lo, hi = DEPTH_RANGE_M
        if not lo <= self.depth_m <= hi:
            raise ConfigError(f"depth {self.depth_m:g} m is outside {lo:g}..{hi:g} m (the depth camera's range)")

    @property
    def gate_params(self) -> GateParams:
        return msgspec.structs.replace(self.gate, speed_m_s=self.gate_speed_m_s)

    @property
    def start_m(self) -> tuple[float, float, float]:
        return (self.gate.plane_x_m + self.depth_m, self.drone_y_m, self.drone_z_m)

    @property
    def start_yaw_rad(self) -> float:
        """Facing -x, toward the gate (the camera looks along the nose)."""
        return math.pi


class PathStart(Scenario, frozen=True):
    """The start of a tracking flight (`dataflow.flight.track_path`: the energy sweep's and the
    PgNN evaluation's rest-to-rest paths). The gate is moved out of the way (1 km off), so no
    camera looks for it and no tracker needs its distance: `depth_m` only places the start
    (`gate.plane_x_m + depth_m`), and the depth camera's range, a bound on what a gate flight
    can perceive, does not apply. The sweep's depth (the path's length) is bounded by the
    sweep itself; every other bound (finite numbers, height, the gate's own settings) holds."""

    def _check_depth(self) -> None:
        pass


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
