"""Judging a flight: contacts, gate crossing and clearance, checked after every physics step."""

from __future__ import annotations

import math

import msgspec

from evplanner.world.scene import DroneState, World


class Outcome(msgspec.Struct, frozen=True):
    collided: bool
    contacts: list[str]
    crossed: bool
    crossed_inside: bool
    crossing_offset_m: float | None
    """Distance in the gate plane from the drone's centre to the ring's centre when it crossed."""
    gate_y_at_crossing_m: float | None
    min_clearance_m: float
    """Closest approach of the drone's collision shapes to the ring over the flight."""
    touchdown_speed_m_s: float | None = None
    """The drone's speed at its first contact with the ground (None: no contact)."""
    touchdown_t_s: float | None = None
    crossing_t_s: float | None = None
    """When the drone's centre crossed the gate plane (None: it never did)."""


class OutcomeMonitor:
    """Success = the drone's centre crosses the gate plane inside the ring's inner radius and the drone
    touches nothing (gate or ground) at any time."""

    def __init__(self, world: World, clearance_window_m: float = 1.0):
        self.world = world
        self.gate = world.gate
        self.window = clearance_window_m
        self.contacts: set[str] = set()
        self.min_clearance_m = math.inf
        self.crossing: tuple[float, float] | None = None
        self.crossing_t_s: float | None = None
        self.touchdown: tuple[float, float] | None = None
        """(time, speed) of the first contact with the ground."""

    def update(self, prev: DroneState, cur: DroneState) -> None:
        touched = self.world.contacts()
        self.contacts.update(touched)
        if self.touchdown is None and "ground" in touched:
            self.touchdown = (cur.t_s, float(math.sqrt(sum(v * v for v in prev.vel))))  # before the contact stopped it
        plane = self.gate.plane_x_m
        if abs(cur.pos[0] - plane) < self.window:
            # Only pairs closer than the best so far matter; a small query range prunes the rest.
            self.min_clearance_m = min(self.min_clearance_m, self.world.clearance_to_gate_m(min(self.min_clearance_m, self.window)))
        if self.crossing is None and prev.pos[0] > plane >= cur.pos[0]:
            f = (prev.pos[0] - plane) / (prev.pos[0] - cur.pos[0])
            y = prev.pos[1] + f * (cur.pos[1] - prev.pos[1])
            z = prev.pos[2] + f * (cur.pos[2] - prev.pos[2])
            self.crossing_t_s = float(prev.t_s + f * (cur.t_s - prev.t_s))
            gate_y = self.world.gate_motion.y_m(self.crossing_t_s)
            self.crossing = (math.hypot(y - gate_y, z - self.gate.centre_z_m), gate_y)

    def outcome(self) -> Outcome:
        c = self.crossing
        return Outcome(
            collided=bool(self.contacts),
            contacts=sorted(self.contacts),
            crossed=c is not None,
            crossed_inside=c is not None and c[0] < self.gate.inner_radius_m,
            crossing_offset_m=None if c is None else c[0],
            gate_y_at_crossing_m=None if c is None else c[1],
            min_clearance_m=self.min_clearance_m,
            touchdown_speed_m_s=None if self.touchdown is None else self.touchdown[1],
            touchdown_t_s=None if self.touchdown is None else self.touchdown[0],
            crossing_t_s=self.crossing_t_s,
        )
