"""Failsafes (issue 14): the sim's landing when rotor commands stop, the planner's when detections stop."""

from __future__ import annotations

import os
import signal
import threading
import time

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

FS = DEFAULT_FAILSAFE
REST_Z_M = FlightConfig().drone.rest_height_m


@settings(max_examples=60, deadline=None)
@given(
    pos=st.tuples(st.floats(-5, 5), st.floats(-3, 3), st.floats(0.3, 3.0)),
    vel=st.tuples(st.floats(-5, 5), st.floats(-3, 3), st.floats(-2, 2)),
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
    ts = np.linspace(t0 + FS.brake_s, path.t_end_s, 400)
    vz = path.sample(ts, 1)[:, 2]
    assert vz.max() <= 1e-9 and -vz.min() <= FS.land_speed_m_s * (1 + 1e-6)
    np.testing.assert_allclose(path.sample(ts)[:, :2], np.broadcast_to(end[:2], (len(ts), 2)), atol=1e-9)  # straight down after the brake


def _fly_cutting_commands(after_commit_s: float) -> tuple[object, np.ndarray]:
    """An oracle flight whose rotor commands stop `after_commit_s` after the commit (the realtime
    sim's rule, in process)."""
    cfg = FlightConfig()
    sim, ctrl, planner, cut = SimCore(cfg), ControllerCore(cfg), PlannerCore(cfg), None
    try:
        while not sim.finished:
            state = sim.state()
            if (traj := planner.on_state(state)) is not None:
                sim.set_trajectory(traj)
                ctrl.on_trajectory(traj)
                cut = sim.t_s + after_commit_s
            cmd = ctrl.on_state(state)
            sim.step(sim.realtime_command(cmd if cut is None or sim.t_s < cut else None), strict=False)
        return sim.result(), sim.world.state()
    finally:
        sim.close()


@pytest.mark.parametrize("after_commit_s", [0.2, 1.2])
def test_lost_commands_are_held_then_the_sim_lands_the_drone(after_commit_s):
    r, end = _fly_cutting_commands(after_commit_s)
    assert r.failsafe == "command_loss" and not r.success and not r.timed_out
    assert r.contacts == ["ground"] and not r.collided  # a landing, not a crash
    assert 0.05 < r.touchdown_speed_m_s <= FS.touchdown_speed_max_m_s
    assert end.pos[2] == pytest.approx(REST_Z_M, abs=0.01) and np.linalg.norm(end.vel) < 0.05
    assert r.crossed_inside == (after_commit_s > 1.0)  # 1.2 s after the commit it had already passed the gate


def test_commands_that_keep_coming_never_trigger_the_failsafe():
    r, _ = _fly_cutting_commands(1e9)
    assert r.success and r.failsafe is None and r.touchdown_speed_m_s is None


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
def test_detections_that_stop_before_the_commit_make_the_planner_land(tracker):
    cfg = FlightConfig(tracker=tracker)
    name = f"tracker_{tracker}"
    r, plan = fly_in_process(cfg, cores={name: _Muted(ROLES[name].make(cfg, Clock.LOCKSTEP), 2)})
    assert plan is None and r.failsafe == "perception_loss" and not r.success
    assert r.contacts == ["ground"] and not r.collided and r.touchdown_speed_m_s <= FS.touchdown_speed_max_m_s
    # the last detection came in the first ~0.1 s; the landing starts one timeout later
    assert FS.perception_timeout_s < r.hover_time_s < FS.perception_timeout_s + 0.15
    normal, _ = fly_in_process(cfg)
    assert normal.success and normal.failsafe is None and normal.hover_time_s < 0.5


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
def test_realtime_controller_killed_mid_flight_lands_on_the_sims_failsafe():
    outcome, after_kill_s = _realtime_flight_killing("controller", "plan/trajectory", 0.2, "oracle")
    r = outcome.result
    assert not outcome.aborted and r.failsafe == "command_loss"
    assert r.contacts == ["ground"] and not r.collided and r.touchdown_speed_m_s <= FS.touchdown_speed_max_m_s
    assert after_kill_s < 15.0


@pytest.mark.slow
def test_realtime_ev_tracker_killed_before_the_commit_hovers_then_lands():
    outcome, _ = _realtime_flight_killing("tracker_ev", "track/ev", 0.0, "ev")
    r = outcome.result
    assert not outcome.aborted and r.failsafe == "perception_loss"
    assert r.contacts == ["ground"] and not r.collided and r.touchdown_speed_m_s <= FS.touchdown_speed_max_m_s
    assert r.hover_time_s > FS.perception_timeout_s
