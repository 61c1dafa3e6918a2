"""One closed-loop flight in one process: the node cores called in their dataflow order.

Per tick: sim frame (camera ticks) and state -> sensors -> trackers -> planner (may commit a
trajectory) -> controller -> sim step, each node handling its inputs in the graph's order. The
Zenoh services run the same cores on the same messages in the same order, so this is also their
reference (lockstep flights over the bus are bit-identical to it).
"""

from __future__ import annotations

from collections.abc import Callable

import logging

import msgspec
import numpy as np

from evplanner.config import TRACKERS, Clock, FlightConfig, FlightResult
from evplanner.energy.model import energy_j
from evplanner.messages import CameraFrame, Header
from evplanner.dataflow.controller import ControllerCore
from evplanner.dataflow.convert import path_msg
from evplanner.dataflow.graph import ROLES, handle, services_for
from evplanner.dataflow.sim import SimCore
from evplanner.planner.plan import FlightPlan
from evplanner.scenario import PathStart
from evplanner.trajectory.flatness import rotor_thrust_demand
from evplanner.trajectory.path import PiecewiseQuintic

log_ = logging.getLogger("evplanner.dataflow.flight")
__all__ = ["TRACKERS", "FlightConfig", "FlightLog", "FlightResult", "fly_in_process", "track_path"]


class FlightLog(msgspec.Struct):
    """Per-tick samples of a flight, for analysis and plots."""

    t_s: list[float] = msgspec.field(default_factory=list)
    pos: list[np.ndarray] = msgspec.field(default_factory=list)
    ref: list[np.ndarray] = msgspec.field(default_factory=list)
    rotor_speed_rad_s: list[np.ndarray] = msgspec.field(default_factory=list)
    power_w: list[float] = msgspec.field(default_factory=list)

    def append(self, sim: SimCore, ctrl: ControllerCore) -> None:
        s = sim.world.state()
        self.t_s.append(s.t_s)
        self.pos.append(s.pos)
        self.ref.append(ctrl.reference(s.t_s).p)
        self.rotor_speed_rad_s.append(s.rotor_speed_rad_s)
        self.power_w.append(sim.meter.last_power_w)


def fly_in_process(
    config: FlightConfig, log: FlightLog | None = None, on_frame: Callable[[CameraFrame], None] | None = None,
    cores: dict[str, object] | None = None,
) -> tuple[FlightResult, FlightPlan | None]:
    """Fly one flight and judge it. Deterministic for a given config (seed included).

    With `config.render_rate_hz` > 0 the camera renders at that rate and each frame goes to `on_frame`.
    `cores` replaces nodes' cores by name (the best known flight's all-knowing planner).
    """
    sim = SimCore(config)
    try:
        cores = {name: (cores or {}).get(name) or ROLES[name].make(config, Clock.LOCKSTEP) for name in services_for(config)}
        while not sim.finished:
            tick: list[tuple[str, object]] = []
            if sim.renders_now():
                frame = sim.frame()
                tick.append(("sim/frame", frame))
                if on_frame is not None:
                    on_frame(frame)
            tick.append(("sim/state", sim.state()))
            for name, core in cores.items():
                role = ROLES[name]
                inputs = sorted((m for m in tick if m[0] in role.data), key=lambda m: role.tick_order(m[0], m[1].header))
                tick += [out for _, msg in inputs for out in handle(core, msg, lambda e, n=name: log_.warning("%s dropped a message: %s", n, e))]
            for stream, msg in tick:
                if stream == "plan/trajectory":
                    sim.set_trajectory(msg)
                elif stream == "control/rotors":
                    sim.step(msg)
            if log is not None:
                log.append(sim, cores["controller"])
        return sim.result(), cores["planner"].plan
    finally:
        sim.close()


class TrackingResult(msgspec.Struct, frozen=True):
    max_position_error_m: float
    flown_energy_j: float
    model_energy_j: float
    saturated_fraction: float
    contacts: list[str]


def track_path(config: FlightConfig, path: PiecewiseQuintic, hover_before_s: float = 0.0, log: FlightLog | None = None) -> TrackingResult:
    """Hover at the path's start, then track `path` (started at `hover_before_s`); energy over the path.

    The gate is moved out of the way: this measures tracking alone. `model_energy_j` is the motor
    model evaluated along the commanded path by flatness (the rotor speeds a perfect tracker would
    need), the reference the flown energy is checked against.
    """
    path = path.shifted(hover_before_s)
    start = path.sample([path.t0_s])[0]
    sc = PathStart(**{**msgspec.structs.asdict(config.scenario), "depth_m": float(start[0] - config.scenario.gate.plane_x_m),
                      "drone_y_m": float(start[1]), "drone_z_m": float(start[2])})  # no gate in view: not a depth-camera start
    config = msgspec.structs.replace(config, scenario=sc, settle_after_s=0.0)
    sim = SimCore(config, gate_out_of_the_way=True)
    try:
        ctrl = ControllerCore(config)
        traj = path_msg(path, Header(stamp_s=0.0, tick=0))
        ctrl.on_trajectory(traj)
        sim.set_trajectory(traj)
        while not sim.finished:
            sim.step(ctrl.on_state(sim.state()))
            if log is not None:
                log.append(sim, ctrl)
        r = sim.result()
        dt = sim.world.dt_s
    finally:
        sim.close()
    ts = np.arange(path.t0_s, path.t_end_s, dt) + dt
    thr = rotor_thrust_demand(path.sample(ts, 2), path.sample(ts, 3), path.sample(ts, 4), sc.start_yaw_rad, config.drone, ctrl.lee.mixer)
    omega = ctrl.lee.mixer.speeds_from_thrusts(thr)
    model = energy_j(omega, np.gradient(omega, dt, axis=0), dt, sim.meter.coeffs)
    return TrackingResult(r.max_tracking_error_m, r.flight_energy_j, model, r.saturated_fraction, r.contacts)
