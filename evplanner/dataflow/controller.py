"""The controller's logic: track the latest trajectory (or hold the start point) with the Lee controller."""

from __future__ import annotations

import numpy as np

from evplanner.config import FlightConfig
from evplanner.errors import BadMessage
from evplanner.control.lee import LeeController
from evplanner.messages import Header, RotorCommand, SimState, Trajectory
from evplanner.dataflow.convert import drone_state_from_msg, path_from_msg
from evplanner.trajectory.path import TrajectorySample


class ControllerCore:
    def __init__(self, config: FlightConfig):
        self.config = config
        sc = config.world  # the drone holds where it took off, facing as it did
        self.lee = LeeController(config.drone, config.gains, sc.start_yaw_rad)
        self.hold_m = np.array(sc.start_m)
        self.path = None
        self.trajectory_seq = -1

    def on_trajectory(self, msg: Trajectory) -> None:
        """A trajectory that is not a path (no segment, a non-finite time or coefficient, a
        duration <= 0) is refused (`BadMessage`): the last good one is kept."""
        try:
            numbers = np.array([msg.t0_s, *msg.durations_s], dtype=float)
            coeffs = np.asarray(msg.coeffs, dtype=float) if msg.coeffs else np.zeros((0, 6, 3))
            if not (np.isfinite(numbers).all() and np.isfinite(coeffs).all()):
                raise BadMessage("trajectory with a non-finite start, duration or coefficient")
            path = path_from_msg(msg)
        except (ValueError, TypeError, IndexError) as e:
            raise BadMessage(f"trajectory: {e}") from None
        self.path, self.trajectory_seq = path, msg.header.seq

    def handle(self, msg: Trajectory | SimState) -> list[tuple[str, object]]:
        match msg:
            case Trajectory():
                self.on_trajectory(msg)
                return []
            case SimState():
                return [("control/rotors", self.on_state(msg))]

    def reference(self, t_s: float) -> TrajectorySample:
        if self.path is not None:
            return self.path.at(t_s)
        z = np.zeros(3)
        return TrajectorySample(t_s, self.hold_m, z, z, z, z)

    def on_state(self, msg: SimState) -> RotorCommand:
        d = msg.drone
        values = [msg.header.stamp_s, *d.pos_m, *d.quat_xyzw, *d.vel_m_s, *d.omega_body_rad_s]
        if not (np.isfinite(values).all() and 0.0 <= msg.header.stamp_s <= 1e6 and 0.5 < np.linalg.norm(d.quat_xyzw) < 2.0):
            raise BadMessage("sim state with a non-finite or out-of-range stamp, pose or rate")
        s = drone_state_from_msg(msg.drone, msg.header.stamp_s)
        out = self.lee.update(s.pos, s.vel, s.rot, s.omega_body_rad_s, self.reference(s.t_s))
        return RotorCommand(
            header=Header(stamp_s=msg.header.stamp_s, tick=msg.header.tick, flight=msg.header.flight, source_stamp_s=msg.header.stamp_s),
            omega_cmd_rad_s=[float(x) for x in out.omega_cmd_rad_s],
            saturated=out.saturated,
            trajectory_seq=self.trajectory_seq,
        )
