"""The sim's logic: owns the world, the motors' energy and the flight's judgement.

Per tick: `state()` (and `frame()` on camera ticks) describe tick k; `step(command)` applies the
controller's command for one control period and moves to tick k+1.
"""

from __future__ import annotations

import time

import msgspec
import numpy as np

from evplanner.config import FlightConfig, FlightResult
from evplanner.energy.model import EnergyMeter
from evplanner.control.lee import LeeController
from evplanner.errors import ConfigError
from evplanner.failsafe import landing_path
from evplanner.geometry import matrix_to_quat
from evplanner.messages import Array, Box, CameraFrame, Header, OdometryReading, RotorCommand, SimState, Trajectory
from evplanner.dataflow.convert import drone_state_msg, intensity_u8, path_from_msg
from evplanner.outcome import OutcomeMonitor
from evplanner.seeds import rng as seeded
from evplanner.sensors.odometry import Odometry
from evplanner.world.gate import GateMotion
from evplanner.world.scene import World


class SimCore:
    def __init__(self, config: FlightConfig, gate_out_of_the_way: bool = False, flight_id: int = 0):
        self.config = config
        self.flight_id = flight_id
        sc = config.world
        gate = sc.gate_params
        if gate_out_of_the_way:
            gate = msgspec.structs.replace(gate, plane_x_m=1e3)
        self.motion = GateMotion(gate, sc.gate_y_m, sc.gate_direction, sc.gate_maneuver)
        rendering = config.frame_rate_hz > 0
        self.world = World(
            self.motion, np.array(sc.start_m), sc.start_yaw_rad, seeded(config.seed, "world_textures"), config.drone,
            config.camera if rendering else None, config.physics_rate_hz, render_scene=rendering,
        )
        self.meter = EnergyMeter(config.energy)
        self.odometry = Odometry(config.perception.odometry, seeded(config.seed, "odometry_noise"))
        self.monitor = OutcomeMonitor(self.world)
        self.tick = 0
        self.trajectory: Trajectory | None = None
        self.path = None
        """The path flown now: the commit's, or the latest replan's."""
        self.replans = 0
        self.hover_energy_j: float | None = None
        self.max_tracking_error_m = 0.0
        self.saturated_ticks = 0
        self._state = self.world.state()
        self._wall0 = time.perf_counter()
        self.failsafe: str | None = None
        """The failsafe flying the vehicle: the planner's landing (`perception_loss`) or, with
        `landing` set, the sim's own (`command_loss`, `plan_loss`)."""
        self.failsafe_s: float | None = None
        self._touched_before_failsafe = False
        self.landing = None
        self._landing_lee: LeeController | None = None
        self._last_command: RotorCommand | None = None
        self._last_command_s = 0.0

    def close(self) -> None:
        self.world.close()

    @property
    def t_s(self) -> float:
        return self._state.t_s

    @property
    def phase(self) -> str:
        if self.failsafe is not None:
            return "done" if self.finished else "failsafe"
        if self.path is None or self.t_s < self.path.t0_s - 1e-9:
            return "hover"
        if self.t_s < self.path.t_end_s - 1e-9:
            return "flight"
        return "done" if self.finished else "settle"

    @property
    def finished_by_plan(self) -> bool:
        """The trajectory has ended and the settle time after it has passed; in a failsafe, the
        settle time after touchdown (or after the landing's end) has passed."""
        settle = self.config.settle_after_s - 1e-9
        if self.failsafe is not None:
            end = (self.landing or self.path).t_end_s
            if self.monitor.touchdown is not None:
                end = min(end, self.monitor.touchdown[0])
            return self.t_s >= end + settle
        return self.path is not None and self.t_s >= self.path.t_end_s + settle

    @property
    def timed_out(self) -> bool:
        return not self.finished_by_plan and self.t_s >= self.config.max_sim_time_s - 1e-9

    @property
    def finished(self) -> bool:
        return self.finished_by_plan or self.timed_out

    def header(self, source_stamp_s: float | None = None) -> Header:
        return Header(stamp_s=self.t_s, tick=self.tick, flight=self.flight_id, source_stamp_s=source_stamp_s)

    def state(self) -> SimState:
        s = self._state
        return SimState(
            header=self.header(),
            drone=drone_state_msg(s),
            gate_y_m=float(self.motion.y_m(s.t_s)),
            gate_vy_m_s=self.motion.velocity_m_s(s.t_s),
            energy_j=self.meter.energy_j,
            power_w=self.meter.last_power_w,
            phase=self.phase,
        )

    def renders_now(self) -> bool:
        return self.config.renders_at(self.tick, committed=self.trajectory is not None)

    def frame(self) -> CameraFrame:
        t0 = time.perf_counter()
        img = self.world.render()
        cam = self.world.camera
        s = self._state
        eye, r_wc = cam.pose(s.pos, s.rot)
        box = self.world.gate_box(s)
        gyro, vel = self.odometry.read(s.omega_body_rad_s, s.vel)
        return CameraFrame(
            header=self.header(),
            intensity=Array.of(intensity_u8(img.intensity)),
            depth_m=Array.of(img.depth_m) if self.config.is_depth_frame(self.tick) else None,
            intrinsics=cam.K,
            camera_pos_m=tuple(float(x) for x in eye),
            camera_quat_xyzw=matrix_to_quat(r_wc),
            gate_box=None if box is None else Box(box.u_min, box.v_min, box.u_max, box.v_max),
            gate_fully_in_view=bool(box is not None and box.fully_in_view),
            odometry=OdometryReading(tuple(float(x) for x in gyro), tuple(float(x) for x in vel)),
            render_s=time.perf_counter() - t0,
        )

    def set_trajectory(self, msg: Trajectory) -> None:
        if self.landing is not None:
            return  # the sim's own landing is not given back
        if msg.failsafe is not None:
            self._failsafe_from_here(msg.failsafe)
        if msg.replan == 0 or self.trajectory is None:
            self.trajectory = msg  # the commit's: its hover, perception and speed are the flight's
        self.replans = max(self.replans, msg.replan)
        self.path = path_from_msg(msg)

    def _failsafe_from_here(self, reason: str) -> None:
        """From now on the flight is a failsafe landing: its touchdown is the next ground contact."""
        self.failsafe, self.failsafe_s = reason, self.t_s
        self._touched_before_failsafe = self.monitor.touchdown is not None
        self.monitor.touchdown = None

    def realtime_command(self, newest: RotorCommand | None) -> RotorCommand:
        """Realtime: the command to hold for this tick. `newest` (None: none came since the last
        tick) is held for `failsafe.command_timeout_s` of sim time; then the sim's own landing
        flies (`command_loss`) to the end of the flight."""
        fs = self.config.failsafe
        if newest is not None:
            self._last_command, self._last_command_s = newest, self.t_s
        elif self.landing is None:
            held_s = self.t_s - self._last_command_s
            if held_s > fs.command_timeout_s + 1e-9 or (held_s > fs.hold_attitude_after_s + 1e-9 and self._attitude_failed()):
                self.engage_landing("command_loss")
        if self.landing is None and self.trajectory is None and self.t_s > fs.plan_timeout_s + 1e-9:
            self.engage_landing("plan_loss")
        if self.landing is not None:
            return self._landing_command()
        if self._last_command is None:
            return RotorCommand(header=self.header(), omega_cmd_rad_s=list(self.world.motors.omega_rad_s), saturated=False)
        return self._last_command

    def _attitude_failed(self) -> bool:
        s, fs = self._state, self.config.failsafe
        return bool(s.rot[2, 2] < np.cos(np.radians(fs.hold_tilt_max_deg)) or np.linalg.norm(s.omega_body_rad_s) > fs.hold_rate_max_rad_s)

    def engage_landing(self, reason: str) -> None:
        """Fly the failsafe landing from here with ground truth and the sim's own Lee controller."""
        s = self._state
        self._failsafe_from_here(reason)
        self.landing = landing_path(s.pos, s.vel, s.t_s, self.config.drone.rest_height_m, self.config.failsafe)
        self._landing_lee = LeeController(self.config.drone, self.config.gains, self.config.world.start_yaw_rad)

    def _landing_command(self) -> RotorCommand:
        if self.monitor.touchdown is not None:
            omega = [0.0] * len(self.config.drone.rotors)  # landed: rotors stopped (PX4's land detector disarms)
            return RotorCommand(header=self.header(), omega_cmd_rad_s=omega, saturated=False)
        s = self._state
        out = self._landing_lee.update(s.pos, s.vel, s.rot, s.omega_body_rad_s, self.landing.at(s.t_s))
        return RotorCommand(header=self.header(), omega_cmd_rad_s=[float(x) for x in out.omega_cmd_rad_s], saturated=out.saturated)

    def step(self, cmd: RotorCommand, strict: bool = True) -> None:
        """Hold `cmd` for one control period; meter energy until the trajectory ends.

        `strict` (lockstep) requires the command to be the one computed for this tick; in
        realtime the newest command is applied whatever its age."""
        if strict and cmd.header.tick != self.tick:
            raise ConfigError(f"command for tick {cmd.header.tick} applied at tick {self.tick}")
        omega_cmd = np.asarray(cmd.omega_cmd_rad_s, dtype=float)
        self.saturated_ticks += cmd.saturated
        for _ in range(self.config.physics_steps_per_tick):
            prev = self._state
            if self.path is not None and self.hover_energy_j is None and prev.t_s >= self.path.t0_s - 1e-9:
                self.hover_energy_j = self.meter.energy_j
            self.world.step(omega_cmd)
            cur = self._state = self.world.state()
            metering = self.path is None or cur.t_s <= self.path.t_end_s + 1e-9 or (self.failsafe is not None and self.monitor.touchdown is None)
            if metering:
                self.meter.add(cur.rotor_speed_rad_s, cur.rotor_accel_rad_s2, self.world.dt_s)
            if self.landing is None and self.path is not None and self.path.t0_s - 1e-9 <= cur.t_s <= self.path.t_end_s + self.config.settle_after_s:
                err = float(np.linalg.norm(cur.pos - self.path.at(cur.t_s).p))
                self.max_tracking_error_m = max(self.max_tracking_error_m, err)
            self.monitor.update(prev, cur)
        self.tick += 1

    def _collided_and_flown(self, out) -> tuple[bool, bool]:
        """Whether the flight collided (a failsafe landing's soft touchdown is not a collision)
        and whether the committed trajectory was flown to its end (a failsafe after it, in the
        settle time, does not undo it)."""
        fs = self.config.failsafe
        landed = (self.failsafe is not None and not self._touched_before_failsafe and out.touchdown_speed_m_s is not None
                  and out.touchdown_speed_m_s <= fs.touchdown_speed_max_m_s and set(out.contacts) <= {"ground"})
        flown = self.path is not None and (self.failsafe is None or (self.trajectory.failsafe is None and self.failsafe_s >= self.path.t_end_s - 1e-9))
        return out.collided and not landed, flown

    def result(self) -> FlightResult:
        out = self.monitor.outcome()
        collided, flown = self._collided_and_flown(out)
        energy = self.meter.energy_j
        hover = energy if self.hover_energy_j is None else self.hover_energy_j
        tr = self.trajectory
        return FlightResult(
            success=out.crossed_inside and not collided and not self.timed_out and flown,
            collided=collided,
            crossed_inside=out.crossed_inside,
            crossing_offset_m=out.crossing_offset_m,
            contacts=out.contacts,
            energy_j=energy,
            hover_energy_j=hover,
            flight_energy_j=energy - hover,
            flight_time_s=(self.path.duration_s if self.replans == 0 else self.path.t_end_s - tr.t0_s) if self.path else 0.0,
            hover_time_s=tr.t0_s if tr else self.t_s,
            perception_time_s=(tr.t0_s - tr.perception_started_s) if tr and tr.perception_started_s is not None else 0.0,
            detections_used=tr.detections_used if tr else 0,
            detection_latency_ms_p50=tr.detection_latency_ms_p50 if tr else None,
            detection_latency_ms_p99=tr.detection_latency_ms_p99 if tr else None,
            min_clearance_m=out.min_clearance_m,
            max_tracking_error_m=self.max_tracking_error_m,
            velocity_model=tr.velocity_model if tr else self.config.velocity_model,
            v_pred_m_s=tr.v_pred_m_s if tr else None,
            velocity_fallback=tr.velocity_fallback if tr else False,
            t_traj_s=tr.t_traj_s if tr else None,
            t_traj_nominal_s=tr.t_traj_nominal_s if tr else None,
            t_traj_lengthened=tr.t_traj_lengthened if tr else False,
            gate_y_predicted_m=tr.gate_point_m[1] if tr else None,
            gate_y_at_crossing_m=out.gate_y_at_crossing_m,
            saturated_fraction=self.saturated_ticks / max(1, self.tick),
            tracker=self.config.tracker,
            seed=self.config.seed,
            sim_time_s=self.t_s,
            wall_time_s=time.perf_counter() - self._wall0,
            timed_out=self.timed_out,
            failsafe=self.failsafe,
            touchdown_speed_m_s=out.touchdown_speed_m_s, crossing_time_s=out.crossing_t_s, replans=self.replans,
        )
