"""The planner's logic: estimate the gate's motion, then commit once to a feasible flight through it.

`oracle` mode reads the ground-truth gate position carried in the sim state (perfect perception,
the upper bound for ablations). A perceiving mode (`ev`, `depth`, `frame`: the tracker rows) reads only that tracker's detections: a
detection is used once the sim time reaches its `stamp_s` (when it is available), its position
is taken at its `source_stamp_s` (when the data was sensed), and the robust estimator decides
when the fit is good enough to commit. The gate's plane and height, and so the depth that sets
t_traj, are the medians of the detected positions: nothing of the ground truth is read.
"""

from __future__ import annotations

import logging

import msgspec
import numpy as np

from evplanner.config import Clock, FlightConfig, Fixed, Learned
from evplanner.messages import Detection, Header, SimState, Trajectory
from evplanner.dataflow.convert import path_msg, trajectory_msg
from evplanner.failsafe import landing_path
from evplanner.planner.estimate import CommitRule, GateMotionEstimator
from evplanner.planner.oracle import OracleEstimator
from evplanner.planner.plan import FlightPlan, plan_through_gate
from evplanner.planner.reaction import ring_clearance_m
from evplanner.planner.replan import replan_due, toward_feasibly
from evplanner.stats import percentiles
from evplanner.vehicle.allocation import Mixer


log = logging.getLogger("evplanner.planner")


class PlannerCore:
    def __init__(self, config: FlightConfig, clock: str = Clock.LOCKSTEP, speed_source=None):
        """`speed_source(depth_m, model) -> SpeedReply | None`: the velocity model (default: the
        shipped models in this process; the planner service asks the `pgnn` service). In
        `realtime` the perception-loss failsafe is armed; lockstep has no use for it (a dead
        tracker aborts the flight, and a gate out of view is waited for)."""
        self.config = config
        self.realtime = clock == Clock.REALTIME
        self.speed_source = speed_source
        self.mode = config.tracker
        # Perceiving, the planner is told the nominal set-up only; the oracle knows the flown one.
        self.gate = (config.scenario if config.perceiving else config.world).gate_params
        self.mixer = Mixer(config.drone)
        if config.perceiving:
            self.estimator = GateMotionEstimator(self.gate.half_range_m, config.perception.estimator)
        else:
            self.estimator = OracleEstimator(config.planner, self.gate.half_range_m)
        self.waiting: list[Detection] = []
        self.gate_points_m: list[tuple[float, float, float]] = []
        self.latencies_ms: list[float] = []
        self.first_reading_s: float | None = None
        self.plan: FlightPlan | None = None
        self.replan = config.perception.replan if config.perceiving and config.perception.camera_after_commit else None
        """The replan rule while the camera stays on after the commit (whole-flight perception); None: plan once."""
        self.replans = 0
        self.replans_refused = 0
        """New estimates of which the rotors could fly no part of the correction (the plan was kept)."""
        self.replans_partial = 0
        """Replans that took only the part of the correction the rotors can fly in the time left."""
        self._last_plan_s = 0.0
        self._v: tuple[float, bool] = (0.0, False)
        """The commit's speed and whether it fell back (every plan of the flight carries them)."""
        self._t_nominal_s: float | None = None
        self.failsafe: str | None = None
        self._heard_s: float | None = None
        """Sim time of the last detection from this planner's tracker (with or without the gate: a
        realtime tracker says "no gate" for each input it found none in), or of the flight's first
        state until one comes: the perception-loss timer's start."""

    def perceives_at(self, tick: int, sim_config: FlightConfig | None = None) -> bool:
        """Whether the sim renders (so the trackers detect) at `tick`, by the sim's config (which a
        `--mode` override does not change) and this planner's commit."""
        return (sim_config or self.config).renders_at(tick, committed=self.plan is not None or self.failsafe is not None)

    def handle(self, msg: Detection | SimState) -> list[tuple[str, object]]:
        match msg:
            case Detection():
                if msg.tracker == self.mode:
                    self._heard_s = max(self._heard_s if self._heard_s is not None else -float("inf"), msg.header.stamp_s)
                if msg.tracker == self.mode and msg.gate_y_m is not None and msg.header.source_stamp_s is not None and (self.plan is None or self.replan):
                    self.waiting.append(msg)
                return []
            case SimState():
                traj = self.on_state(msg)
                return [] if traj is None else [("plan/trajectory", traj)]

    def _observe_detections(self, t_s: float) -> None:
        ready = [d for d in self.waiting if d.header.stamp_s <= t_s + 1e-9]
        if not ready:
            return
        self.waiting = [d for d in self.waiting if d.header.stamp_s > t_s + 1e-9]
        for d in sorted(ready, key=lambda d: d.header.source_stamp_s):
            if self.first_reading_s is None:
                self.first_reading_s = d.header.stamp_s
            self.latencies_ms.append((d.header.stamp_s - d.header.source_stamp_s) * 1e3)
            self.estimator.observe(d.header.source_stamp_s, d.gate_y_m)
            if d.position_m is not None:
                self.gate_points_m.append(d.position_m)

    def _commit_horizon(self, msg: SimState, t_s: float) -> tuple[float | None, float | None]:
        """(planned crossing time, clearance) for the `uncertainty` commit rule; (None, None)
        otherwise. The crossing is `t + depth / v` with the velocity model's speed, asked once per
        flight; the clearance is the ring's free radius less the drone's half-width."""
        p = self.config.perception.estimator
        if not self.config.perceiving or p.commit_rule is not CommitRule.UNCERTAINTY or self.estimator.fit is None:
            return None, None
        if self._t_nominal_s is None:
            depth_m = float(abs(msg.drone.pos_m[0] - self.perceived_gate().plane_x_m))
            self._t_nominal_s = depth_m / self.speed_for(depth_m)[0]
        d = self.config.drone
        return t_s + self._t_nominal_s, ring_clearance_m(self.gate, d)

    def perceived_gate(self):
        """The gate's plane (X) and height (Z) as perceived: medians of the detections' positions.
        `oracle` mode (and a window without any 3-D position) uses the known gate geometry."""
        if not self.config.perceiving or not self.gate_points_m:
            return self.gate
        pts = np.array(self.gate_points_m)
        return msgspec.structs.replace(self.gate, plane_x_m=float(np.median(pts[:, 0])), centre_z_m=float(np.median(pts[:, 2])))

    def on_state(self, msg: SimState) -> Trajectory | None:
        """A trajectory the first time the estimate is good enough; None otherwise."""
        t = msg.header.stamp_s
        if self.failsafe is not None:
            return None
        if self.plan is not None:
            return None if self.replan is None else self._replanned(msg)
        if self.config.perceiving:
            self._heard_s = t if self._heard_s is None else self._heard_s
            if self.realtime and t - self._heard_s > self.config.failsafe.perception_timeout_s + 1e-9:
                return self._land(msg, "perception_loss")
            self._observe_detections(t)
        elif t + 1e-9 >= self.estimator.next_reading_s():
            self.estimator.observe(t, msg.gate_y_m)
            self.first_reading_s = t if self.first_reading_s is None else self.first_reading_s
        else:
            return None
        if not self.estimator.ready(*self._commit_horizon(msg, t)):
            return None
        sc = self.config.world  # its own heading at take-off
        gate = self.perceived_gate()
        start = np.array(msg.drone.pos_m)
        depth_m = float(abs(start[0] - gate.plane_x_m))
        v, fallback = self.speed_for(depth_m)
        t_nominal = depth_m / v
        self.plan = plan_through_gate(
            start, t, t_nominal, self.estimator.predict, gate, self.config.drone, self.mixer, sc.start_yaw_rad, self.config.planner,
        )
        self._last_plan_s, self._v = t, (v, fallback)
        if self.replan is not None:
            self.estimator.max_points = self.replan.window_points  # in flight: take in a change of course sooner
        return self._trajectory(msg)

    def _trajectory(self, msg: SimState) -> Trajectory:
        t, (v, fallback) = msg.header.stamp_s, self._v
        header = Header(stamp_s=t, tick=msg.header.tick, flight=msg.header.flight, source_stamp_s=t)
        lat = percentiles(self.latencies_ms)
        return trajectory_msg(
            self.plan, header, self.mode, perception_started_s=self.first_reading_s, detections_used=len(self.latencies_ms),
            detection_latency_ms_p50=lat["p50"], detection_latency_ms_p99=lat["p99"],
            velocity_model=self.config.velocity_model, v_pred_m_s=v, velocity_fallback=fallback, replan=self.replans,
        )

    def _replanned(self, msg: SimState) -> Trajectory | None:
        """A new plan for the rest of the flight when the newest estimate moves the crossing by
        the rule (`planner/replan.py`) and the rotors can fly it; None otherwise. The crossing
        time stays the commit's (the speed model chose it), and so do the gate's plane and height
        (perceived from the hover, steadier than from a moving camera): only Y is re-estimated."""
        t, used = msg.header.stamp_s, len(self.latencies_ms)
        self._observe_detections(t)
        plan = self.plan
        if len(self.latencies_ms) == used or self.estimator.fit is None:
            return None
        x, _, z = plan.gate_point_m  # the plane and height as perceived from the hover: the gate's motion is along Y
        point = np.array([x, self.estimator.predict(plan.t_cross_s), z])
        if not replan_due(self.replan, t, plan.t_cross_s, self._last_plan_s, plan.gate_point_m, point):
            return None
        found = toward_feasibly(plan.path, t, plan.t_cross_s, plan.gate_point_m, point, self.replan.min_shift_m,
                                self.config.world.start_yaw_rad, self.config.drone, self.mixer, self.config.planner)
        if found is None:
            self.replans_refused += 1
            return None
        self.replans_partial += int(not np.array_equal(found[0], point))
        point, path, thrust = found
        stop = path.sample([path.t_end_s])[0]
        self.plan = msgspec.structs.replace(plan, path=path, gate_point_m=point, stop_point_m=stop, max_rotor_thrust_fraction=thrust)
        self.replans, self._last_plan_s = self.replans + 1, t
        return self._trajectory(msg)

    def _land(self, msg: SimState, reason: str) -> Trajectory:
        """Detections stopped before the commit: the failsafe landing, from the hover, through the controller."""
        log.warning("flight %d: no %s detection for %.2f s before the commit: landing (%s)",
                    msg.header.flight, self.mode, msg.header.stamp_s - self._heard_s, reason)
        self.failsafe = reason
        t, d = msg.header.stamp_s, msg.drone
        path = landing_path(d.pos_m, d.vel_m_s, t, self.config.drone.rest_height_m, self.config.failsafe)
        header = Header(stamp_s=t, tick=msg.header.tick, flight=msg.header.flight, source_stamp_s=t)
        return path_msg(path, header, tracker=self.mode, failsafe=reason, velocity_model=self.config.velocity_model,
                        detections_used=len(self.latencies_ms), perception_started_s=self.first_reading_s)

    def speed_for(self, depth_m: float) -> tuple[float, bool]:
        """(speed, fell back): the velocity model's speed for `depth_m`, or the fixed cruise speed
        (logged) when the model gives no usable answer."""
        cruise = self.config.planner.cruise_speed_m_s
        match self.config.speed_model:
            case Fixed(speed_m_s=v):
                return (cruise if v is None else v), False
            case Learned(name=name):
                pass
        if self.speed_source is None:
            from evplanner.pgnn.speeds import answer

            self.speed_source = answer
        reply = self.speed_source(depth_m, name)
        if reply is None or reply.error is not None or reply.speed_m_s is None:
            log.warning("velocity model %s gave no speed for %.2f m (%s): flying the fixed %.1f m/s",
                        name, depth_m, "no answer in time" if reply is None else reply.error, cruise)
            return cruise, True
        if reply.extrapolated:
            log.warning("velocity model %s: depth %.2f m is outside its training range (answer clamped)", name, depth_m)
        return reply.speed_m_s, False
