"""Failsafes: the sim's landing when rotor commands stop, the planner's when detections stop."""

from __future__ import annotations

import os
import signal
import threading
import time

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from evplanner.config import Clock, FlightConfig
from evplanner.dataflow.controller import ControllerCore
from evplanner.dataflow.flight import fly_in_process
from evplanner.dataflow.graph import ROLES
from evplanner.dataflow.planner import PlannerCore
from evplanner.dataflow.sim import SimCore
from evplanner.failsafe import DEFAULT_FAILSAFE, landing_path
from evplanner.scenario import Scenario, NO_VARIATION

FS = DEFAULT_FAILSAFE
REST_Z_M = FlightConfig().drone.rest_height_m


@settings(max_examples=60, deadline=None)
@given(
    pos=st.tuples(st.floats(-5, 5), st.floats(-3, 3), st.floats(0.3, 3.0)),
    vel=st.tuples(st.floats(-5, 5), st.floats(-3, 3), st.floats(-3, 2)),
    t0=st.floats(0, 20),
)
def test_the_landing_starts_where_the_drone_is_stops_it_and_descends_at_the_land_speed(pos, vel, t0):
    path = landing_path(pos, vel, t0, REST_Z_M)
    assert path.t0_s == t0
    np.testing.assert_allclose(path.sample([t0])[0], pos, atol=1e-9)
    np.testing.assert_allclose(path.sample([t0], 1)[0], vel, atol=1e-9)
    end = path.sample([path.t_end_s])[0]
    assert end[2] == pytest.approx(REST_Z_M - FS.land_below_ground_m)
    np.testing.assert_allclose(path.sample([path.t_end_s], 1)[0], 0.0, atol=1e-9)
    brake_end = t0 + path.segments[0].duration_s
    brake_z = path.sample(np.linspace(t0, brake_end, 200))[:, 2]
    if pos[2] >= 0.5 and vel[2] >= -2.0:
        assert brake_z.min() >= REST_Z_M  # braking never reaches the ground
    assert path.sample([brake_end])[0][2] >= min(pos[2], REST_Z_M + 0.3) - 1e-9
    ts = np.linspace(brake_end, path.t_end_s, 400)
    vz = path.sample(ts, 1)[:, 2]
    assert vz.max() <= 1e-9 and -vz.min() <= FS.land_speed_m_s * (1 + 1e-6)
    np.testing.assert_allclose(path.sample(ts)[:, :2], np.broadcast_to(end[:2], (len(ts), 2)), atol=1e-9)  # straight down after the brake


def _fly_cutting_commands(after_commit_s: float) -> tuple[object, object, float]:
    """An oracle flight whose rotor commands stop `after_commit_s` after the commit (the realtime
    sim's rule, in process): (result, final state, largest tilt in degrees)."""
    cfg = FlightConfig(variation=NO_VARIATION)  # the nominal world the bounds were measured in (a seed's variation moves the tilt about 1 degree)
    sim, ctrl, planner, cut, tilt_deg = SimCore(cfg), ControllerCore(cfg), PlannerCore(cfg), None, 0.0
    try:
        while not sim.finished:
            state = sim.state()
            if (traj := planner.on_state(state)) is not None:
                sim.set_trajectory(traj)
                ctrl.on_trajectory(traj)
                cut = sim.t_s + after_commit_s
            cmd = ctrl.on_state(state)
            sim.step(sim.realtime_command(cmd if cut is None or sim.t_s < cut else None), strict=False)
            tilt_deg = max(tilt_deg, float(np.degrees(np.arccos(np.clip(sim.world.state().rot[2, 2], -1.0, 1.0)))))
        return sim.result(), sim.world.state(), tilt_deg
    finally:
        sim.close()


@pytest.mark.parametrize("after_commit_s", [0.05, 0.2, 1.2])
def test_lost_commands_are_held_then_the_sim_lands_the_drone(after_commit_s):
    r, end, tilt_deg = _fly_cutting_commands(after_commit_s)
    assert r.failsafe == "command_loss" and not r.success and not r.timed_out
    assert tilt_deg < 75.0  # the hold ends before the open-loop command tips it over (without the attitude limit: 139-172 degrees)
    assert r.contacts == ["ground"] and not r.collided  # a landing, not a crash
    assert 0.05 < r.touchdown_speed_m_s <= FS.touchdown_speed_max_m_s
    assert end.pos[2] == pytest.approx(REST_Z_M, abs=0.01) and np.linalg.norm(end.vel) < 0.05
    assert r.crossed_inside == (after_commit_s > 1.0)  # 1.2 s after the commit it had already passed the gate


def test_commands_that_keep_coming_never_trigger_the_failsafe():
    r, _, _ = _fly_cutting_commands(1e9)
    assert r.success and r.failsafe is None and r.touchdown_speed_m_s is None


def test_commands_lost_after_the_flight_has_been_flown_land_it_without_undoing_its_success():
    r, _, _ = _fly_cutting_commands(2.2)  # the default flight's trajectory ends 2.19 s after its commit, the settle 0.5 s later
    assert r.failsafe == "command_loss" and r.success and r.crossed_inside and not r.collided


def test_a_realtime_sim_that_gets_no_trajectory_lands_the_drone():
    cfg = FlightConfig(failsafe=msgspec.structs.replace(FS, plan_timeout_s=1.0))
    sim, ctrl = SimCore(cfg), ControllerCore(cfg)
    try:
        while not sim.finished:
            sim.step(sim.realtime_command(ctrl.on_state(sim.state())), strict=False)
        r = sim.result()
    finally:
        sim.close()
    assert r.failsafe == "plan_loss" and not r.success and not r.collided and not r.timed_out
    assert r.touchdown_speed_m_s <= FS.touchdown_speed_max_m_s and r.hover_time_s > 1.0


def test_a_ground_contact_before_the_failsafe_is_not_its_landing():
    cfg = FlightConfig(scenario=Scenario(drone_z_m=0.5))
    sim = SimCore(cfg)
    try:
        for _ in range(240):  # rotors off for a second: it falls onto the ground
            sim.step(_stopped_command(sim), strict=False)
        assert sim.monitor.touchdown is not None
        sim.engage_landing("command_loss")
        while not sim.finished:
            sim.step(sim.realtime_command(None), strict=False)
        r = sim.result()
    finally:
        sim.close()
    assert r.failsafe == "command_loss" and r.collided and not r.success


def _stopped_command(sim):
    from evplanner.messages import RotorCommand

    return RotorCommand(header=sim.header(), omega_cmd_rad_s=[0.0] * 4, saturated=False)


class _Muted:
    """A tracker core that goes silent after its first `n` detections."""

    def __init__(self, core, n: int):
        self.core, self.n = core, n

    def __getattr__(self, name):
        return getattr(self.core, name)

    def handle(self, msg):
        out = self.core.handle(msg)
        detections = [o for o in out if o[0].startswith("track/")]
        self.n -= bool(detections)
        return out if self.n >= 0 else [o for o in out if not o[0].startswith("track/")]


@pytest.mark.parametrize("tracker", ["ev", "depth"])
def test_detections_that_stop_before_the_commit_make_a_realtime_planner_land(tracker):
    cfg = FlightConfig(tracker=tracker)
    name = f"tracker_{tracker}"
    muted = _Muted(ROLES[name].make(cfg, Clock.LOCKSTEP), 2)
    r, plan = fly_in_process(cfg, cores={name: muted, "planner": PlannerCore(cfg, Clock.REALTIME)})
    assert plan is None and r.failsafe == "perception_loss" and not r.success
    assert r.contacts == ["ground"] and not r.collided and r.touchdown_speed_m_s <= FS.touchdown_speed_max_m_s
    # the last detection came in the first ~0.1 s; the landing starts one timeout later
    assert FS.perception_timeout_s < r.hover_time_s < FS.perception_timeout_s + 0.15
    normal, _ = fly_in_process(cfg, cores={"planner": PlannerCore(cfg, Clock.REALTIME)})
    assert normal.success and normal.failsafe is None and normal.hover_time_s < 0.5
    short = msgspec.structs.replace(cfg, max_sim_time_s=3.0)
    lockstep, _ = fly_in_process(short, cores={name: _Muted(ROLES[name].make(short, Clock.LOCKSTEP), 2)})
    assert lockstep.failsafe is None and lockstep.timed_out  # lockstep has no perception-loss timer: it hovers on


OUT_OF_VIEW = Scenario(depth_m=2.0, drone_y_m=3.0, gate_y_m=-2.0, gate_direction=1, gate_speed_m_s=0.5)
"""A valid start whose gate is out of the camera's view for seconds: it must be waited for, not
taken for a lost tracker (a 1 s timer would land it)."""


@pytest.mark.parametrize("tracker", ["ev", "depth"])
def test_a_gate_out_of_view_at_the_start_is_waited_for(tracker):
    r, plan = fly_in_process(FlightConfig(tracker=tracker, scenario=OUT_OF_VIEW))
    assert r.success and r.failsafe is None and r.hover_time_s > 2 * FS.perception_timeout_s


@pytest.mark.parametrize("kind", ["ev", "depth"])
def test_a_realtime_tracker_that_sees_no_gate_says_so(kind, hover_frames_without_gate):
    """The planner's perception-loss timer hears a realtime tracker that is alive but sees nothing."""
    from evplanner.dataflow.perception import EvTrackerCore, EventSensorCore, ImageSensorCore, ImageTrackerCore
    from evplanner.trackers import SENSOR, TRACKER

    cfg = FlightConfig(tracker=kind)
    sensor, tracker = (EventSensorCore(cfg), EvTrackerCore(cfg, "realtime")) if kind == "ev" else (ImageSensorCore(cfg, SENSOR["depth"]), ImageTrackerCore(cfg, "realtime", TRACKER["depth"]))
    out = [m for f in hover_frames_without_gate for _, s in sensor.handle(f) for _, m in tracker.handle(s)]
    assert out and all(d.tracker == kind and d.box is None and d.gate_y_m is None for d in out)
    planner = PlannerCore(cfg, Clock.REALTIME)
    for d in out:
        planner.handle(d)
    assert planner._heard_s == max(d.header.stamp_s for d in out)
    lockstep = EvTrackerCore(cfg) if kind == "ev" else ImageTrackerCore(cfg, "lockstep", TRACKER["depth"])
    sensor = EventSensorCore(cfg) if kind == "ev" else ImageSensorCore(cfg, SENSOR["depth"])
    assert [m for f in hover_frames_without_gate for _, s in sensor.handle(f) for _, m in lockstep.handle(s)] == []


@pytest.fixture(scope="module")
def hover_frames_without_gate():
    """Camera frames of a hover with the gate moved out of the way (nothing to detect)."""
    cfg = FlightConfig(tracker="ev")
    sim = SimCore(cfg, gate_out_of_the_way=True)
    frames = []
    try:
        while len(frames) < 8:
            if sim.renders_now():
                frames.append(sim.frame())
            sim.step(_hover_command(sim), strict=False)
    finally:
        sim.close()
    return frames


def _hover_command(sim):
    from evplanner.messages import RotorCommand

    return RotorCommand(header=sim.header(), omega_cmd_rad_s=list(sim.world.motors.omega_rad_s), saturated=False)


# --- realtime, one OS process per service: SIGKILL mid-flight -------------------------------------


def _realtime_flight_killing(service: str, on_stream: str, delay_s: float, tracker: str):
    """Fly a realtime flight on a `--procs` pipeline; SIGKILL `service` `delay_s` after the first
    message on `on_stream`. Returns (outcome, how long after the kill the flight ended)."""
    from evplanner.bus.node import Node
    from evplanner.runtime.pipeline import Pipeline

    with Pipeline(procs=True, perception=tracker != "oracle") as p:
        watcher = Node("test-watch", p.run_id, inputs=[on_stream], outputs=[], connect=[p.endpoint]).open()
        killed_at: list[float] = []

        def kill_on_first() -> None:
            while not killed_at:
                ev = watcher.recv(0.1)
                if ev is not None and ev.key.endswith(on_stream):
                    time.sleep(delay_s)
                    os.kill(p._procs[service].pid, signal.SIGKILL)
                    killed_at.append(time.monotonic())

        th = threading.Thread(target=kill_on_first, daemon=True)
        th.start()
        try:
            outcome = p.fly(FlightConfig(tracker=tracker), Clock.REALTIME, timeout_s=60.0)
        finally:
            killed_at.append(0.0)
            th.join(5.0)
            watcher.close()
        assert p._procs[service].poll() == -signal.SIGKILL
        return outcome, time.monotonic() - killed_at[0]


@pytest.mark.slow
@pytest.mark.parametrize(("service", "on_stream", "delay_s", "tracker", "failsafe", "min_hover_s"), [
    ("controller", "plan/trajectory", 0.2, "oracle", "command_loss", 0.0),  # mid-flight: the sim's own landing
    ("tracker_ev", "track/ev", 0.0, "ev", "perception_loss", FS.perception_timeout_s),  # before the commit: hover, then the planner's
])
def test_a_service_sigkilled_in_a_realtime_flight_ends_it_in_a_failsafe_landing(service, on_stream, delay_s, tracker, failsafe, min_hover_s):
    outcome, after_kill_s = _realtime_flight_killing(service, on_stream, delay_s, tracker)
    r = outcome.result
    assert not outcome.aborted and outcome.failsafe == r.failsafe == failsafe and f"lost mid-flight: {service}" in outcome.reason
    assert r.contacts == ["ground"] and not r.collided and r.touchdown_speed_m_s <= FS.touchdown_speed_max_m_s
    assert r.hover_time_s > min_hover_s and after_kill_s < 15.0
