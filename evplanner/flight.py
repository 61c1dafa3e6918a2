"""One closed-loop flight in one process: hover, perceive, plan, fly through the gate, stop.

The loop has a fixed stage order per physics step: read state -> perception/planning -> control
(at its own rate) -> step physics -> outcome checks. Time is sim time throughout.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import msgspec

from evplanner.control.lee import LeeController, LeeGains
from evplanner.energy.model import EnergyMeter, energy_j
from evplanner.energy.params import DEFAULT_ENERGY, MotorEnergyParams
from evplanner.errors import ConfigError
from evplanner.planner.oracle import OracleEstimator
from evplanner.planner.params import PlannerParams
from evplanner.planner.plan import FlightPlan, plan_through_gate
from evplanner.scenario import Scenario
from evplanner.trajectory.path import TrajectorySample
from evplanner.vehicle.params import BEBOP2, DroneParams
from evplanner.world.gate import GateMotion
from evplanner.world.camera import CameraImage, CameraParams
from evplanner.outcome import OutcomeMonitor
from evplanner.world.scene import DroneState, World

TRACKERS = ("oracle",)


class FlightConfig(msgspec.Struct, frozen=True):
    scenario: Scenario = Scenario()
    tracker: str = "oracle"
    seed: int = 0
    physics_rate_hz: int = 240
    control_rate_hz: int = 240
    settle_after_s: float = 0.5
    max_sim_time_s: float = 30.0
    planner: PlannerParams = PlannerParams()
    gains: LeeGains = LeeGains()
    energy: MotorEnergyParams = DEFAULT_ENERGY
    drone: DroneParams = BEBOP2
    render_rate_hz: int = 0
    """Render the on-board camera at this rate during the flight (0: physics only)."""
    camera: CameraParams = CameraParams()

    def __post_init__(self):
        if self.tracker not in TRACKERS:
            raise ConfigError(f"unknown tracker {self.tracker!r} (choose from {', '.join(TRACKERS)})")
        for what, rate in (("control", self.control_rate_hz), ("render", self.render_rate_hz)):
            if rate < 0 or (rate > 0 and self.physics_rate_hz % rate) or (what == "control" and rate == 0):
                raise ConfigError(f"{what} rate {rate} Hz must divide the physics rate {self.physics_rate_hz} Hz")


class FlightResult(msgspec.Struct, frozen=True):
    success: bool
    collided: bool
    crossed_inside: bool
    crossing_offset_m: float | None
    contacts: list[str]
    energy_j: float
    hover_energy_j: float
    flight_energy_j: float
    flight_time_s: float
    hover_time_s: float
    perception_time_s: float
    min_clearance_m: float
    max_tracking_error_m: float
    t_traj_s: float | None
    t_traj_nominal_s: float | None
    t_traj_lengthened: bool
    gate_y_predicted_m: float | None
    gate_y_at_crossing_m: float | None
    saturated_fraction: float
    tracker: str
    seed: int
    sim_time_s: float
    wall_time_s: float
    timed_out: bool


class FlightLog(msgspec.Struct):
    """Per-step samples of a flight, for analysis and plots."""

    t_s: list[float] = msgspec.field(default_factory=list)
    pos: list[np.ndarray] = msgspec.field(default_factory=list)
    ref: list[np.ndarray] = msgspec.field(default_factory=list)
    rotor_speed_rad_s: list[np.ndarray] = msgspec.field(default_factory=list)
    power_w: list[float] = msgspec.field(default_factory=list)

    def append(self, state: DroneState, ref_pos: np.ndarray, power_w: float) -> None:
        self.t_s.append(state.t_s)
        self.pos.append(state.pos)
        self.ref.append(ref_pos)
        self.rotor_speed_rad_s.append(state.rotor_speed_rad_s)
        self.power_w.append(power_w)


def hover_reference(t_s: float, pos: np.ndarray) -> TrajectorySample:
    z = np.zeros(3)
    return TrajectorySample(t_s, pos, z, z, z, z)


class ClosedLoop:
    """World + controller + energy meter, advanced one physics step at a time toward a reference."""

    def __init__(self, world: World, ctrl: LeeController, meter: EnergyMeter, control_rate_hz: int):
        if world.physics_rate_hz % control_rate_hz:
            raise ConfigError(f"control rate {control_rate_hz} Hz must divide the physics rate {world.physics_rate_hz} Hz")
        self.world, self.ctrl, self.meter = world, ctrl, meter
        self.ctrl_every = world.physics_rate_hz // control_rate_hz
        self.state = world.state()
        self.cmd = np.array(world.motors.omega_rad_s)
        self.saturated_ticks = 0
        self.control_ticks = 0
        self.metering = True

    def step(self, ref: TrajectorySample):
        s = self.state
        if self.world.step_count % self.ctrl_every == 0:
            out = self.ctrl.update(s.pos, s.vel, s.rot, s.omega_body_rad_s, ref)
            self.cmd = out.omega_cmd_rad_s
            self.saturated_ticks += out.saturated
            self.control_ticks += 1
        self.world.step(self.cmd)
        self.state = self.world.state()
        if self.metering:
            self.meter.add(self.state.rotor_speed_rad_s, self.state.rotor_accel_rad_s2, self.world.dt_s)
        return self.state


def make_loop(config: FlightConfig, world: World) -> ClosedLoop:
    ctrl = LeeController(config.drone, config.gains, config.scenario.start_yaw_rad)
    return ClosedLoop(world, ctrl, EnergyMeter(config.energy), config.control_rate_hz)


def fly(
    config: FlightConfig, log: FlightLog | None = None, on_frame: Callable[[CameraImage], None] | None = None
) -> tuple[FlightResult, FlightPlan | None]:
    """Fly one flight and judge it. Deterministic for a given config (seed included).

    With `config.render_rate_hz` > 0 the camera renders at that rate and each frame goes to `on_frame`.
    """
    wall0 = time.perf_counter()
    sc = config.scenario
    gate = sc.gate_params
    motion = GateMotion(gate, sc.gate_y_m, sc.gate_direction)
    start = np.array(sc.start_m)
    rendering = config.render_rate_hz > 0
    camera = config.camera if rendering else None
    render_every = config.physics_rate_hz // config.render_rate_hz if rendering else 0
    rng = np.random.default_rng(config.seed)
    with World(motion, start, sc.start_yaw_rad, rng, config.drone, camera, config.physics_rate_hz, render_scene=rendering) as world:
        loop = make_loop(config, world)
        monitor = OutcomeMonitor(world)
        estimator = OracleEstimator(config.planner, gate.half_range_m)
        plan: FlightPlan | None = None
        max_err = 0.0
        hover_energy = None
        timed_out = False
        while True:
            s = loop.state
            if plan is None and s.t_s + 1e-9 >= estimator.next_reading_s():
                estimator.observe(s.t_s, motion.y_m(s.t_s))
                if estimator.ready():
                    t_nom = sc.depth_m / config.planner.cruise_speed_m_s
                    plan = plan_through_gate(
                        s.pos, s.t_s, t_nom, estimator.predict, gate, config.drone, loop.ctrl.mixer, sc.start_yaw_rad, config.planner
                    )
                    hover_energy = loop.meter.energy_j
            if rendering and world.step_count % render_every == 0:
                frame = world.render()
                if on_frame is not None:
                    on_frame(frame)
            ref = plan.path.at(s.t_s) if plan is not None else hover_reference(s.t_s, start)
            s2 = loop.step(ref)
            monitor.update(s, s2)
            if plan is not None:
                loop.metering = s2.t_s < plan.path.t_end_s - 1e-9
                max_err = max(max_err, float(np.linalg.norm(s2.pos - ref.p)))
            if log is not None:
                log.append(s2, ref.p, loop.meter.last_power_w)
            if plan is not None and s2.t_s >= plan.path.t_end_s + config.settle_after_s:
                break
            if s2.t_s >= config.max_sim_time_s:
                timed_out = True
                break
        sim_time = world.t_s
    out = monitor.outcome()
    energy = loop.meter.energy_j
    hover_energy = energy if hover_energy is None else hover_energy
    result = FlightResult(
        success=out.crossed_inside and not out.collided and not timed_out,
        collided=out.collided,
        crossed_inside=out.crossed_inside,
        crossing_offset_m=out.crossing_offset_m,
        contacts=out.contacts,
        energy_j=energy,
        hover_energy_j=hover_energy,
        flight_energy_j=energy - hover_energy,
        flight_time_s=plan.path.duration_s if plan else 0.0,
        hover_time_s=plan.t_start_s if plan else sim_time,
        perception_time_s=plan.t_start_s if plan else sim_time,
        min_clearance_m=out.min_clearance_m,
        max_tracking_error_m=max_err,
        t_traj_s=plan.t_traj_s if plan else None,
        t_traj_nominal_s=plan.t_traj_nominal_s if plan else None,
        t_traj_lengthened=plan.t_traj_lengthened if plan else False,
        gate_y_predicted_m=float(plan.gate_point_m[1]) if plan else None,
        gate_y_at_crossing_m=out.gate_y_at_crossing_m,
        saturated_fraction=loop.saturated_ticks / max(1, loop.control_ticks),
        tracker=config.tracker,
        seed=config.seed,
        sim_time_s=sim_time,
        wall_time_s=time.perf_counter() - wall0,
        timed_out=timed_out,
    )
    return result, plan


class TrackingResult(msgspec.Struct, frozen=True):
    max_position_error_m: float
    flown_energy_j: float
    model_energy_j: float
    saturated_fraction: float


def track_path(config: FlightConfig, path, hover_before_s: float = 0.0, log: FlightLog | None = None) -> TrackingResult:
    """Hover at the path's start, then track `path` (started at `hover_before_s`); energy over the path.

    The gate is moved out of the way: this measures tracking alone.

    `model_energy_j` is the motor model evaluated along the commanded path by flatness (the rotor
    speeds a perfect tracker would need), the reference the flown energy is checked against.
    """
    from evplanner.trajectory.flatness import rotor_thrust_demand

    sc = config.scenario
    path = path.shifted(hover_before_s)
    start = path.sample([path.t0_s])[0]
    out_of_the_way = msgspec.structs.replace(sc.gate_params, plane_x_m=1e3)
    motion = GateMotion(out_of_the_way, sc.gate_y_m, sc.gate_direction)
    with World(motion, start, sc.start_yaw_rad, np.random.default_rng(config.seed), config.drone, None, config.physics_rate_hz, render_scene=False) as world:
        loop = make_loop(config, world)
        loop.metering = False
        max_err = 0.0
        while loop.state.t_s < path.t_end_s - 1e-9:
            t = loop.state.t_s
            loop.metering = t >= path.t0_s - 1e-9
            ref = path.at(t)
            s = loop.step(ref)
            if loop.metering:
                max_err = max(max_err, float(np.linalg.norm(s.pos - path.at(s.t_s).p)))
            if log is not None:
                log.append(s, path.at(s.t_s).p, loop.meter.last_power_w)
        dt = world.dt_s
    ts = np.arange(path.t0_s, path.t_end_s, dt) + dt
    thr = rotor_thrust_demand(path.sample(ts, 2), path.sample(ts, 3), path.sample(ts, 4), sc.start_yaw_rad, config.drone, loop.ctrl.mixer)
    omega = loop.ctrl.mixer.speeds_from_thrusts(thr)
    omega_dot = np.gradient(omega, dt, axis=0)
    model = energy_j(omega, omega_dot, dt, loop.meter.coeffs)
    return TrackingResult(max_err, loop.meter.energy_j, model, loop.saturated_ticks / max(1, loop.control_ticks))
