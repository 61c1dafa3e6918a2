"""Real-time accounting that cannot hide a lag: every tick's lateness against
its deadline, drops counted at every stage (node queues, seq gaps, the trackers' stale inputs),
and `behind` from them; a realtime flight with a forced stall says so, and `--strict` exits 4."""

import json
import threading
import time

import pytest

from evplanner.bus import Node, key
from evplanner.bus import limits
from evplanner.config import FlightConfig
from evplanner.dataflow.pacing import Pacing, behind, camera_period_ms, stage_drops
from evplanner.messages import Header, RotorCommand, encode

PHYSICS_S = 1 / 240


class FakeClock:
    """A wall clock the test moves: each tick's work takes `work_s`, and `stall(s)` adds a stall."""

    def __init__(self):
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _fly(pacing: Pacing, clock: FakeClock, ticks: int, work_s, stall_at: int = -1, stall_s: float = 0.0) -> None:
    """Run `ticks` ticks of a paced loop: work, maybe a stall, then sleep what `done` says."""
    pacing.start()
    for k in range(ticks):
        clock.t += work_s(k)
        if k == stall_at:
            clock.t += stall_s
        clock.t += pacing.done((k + 1) * PHYSICS_S)


def test_a_stall_that_is_caught_up_still_shows_in_every_late_tick_and_the_maximum():
    """A 100 ms stall at tick 100 of a 240-tick flight, whose ticks take 1 ms: the sim catches up on
    its absolute deadlines (ticks of 1 ms against 4.17 ms periods) and ends on time, so a
    last-tick figure would say rtf 1.0 and nothing late. Every tick of the catch-up is late, by 100 ms
    less 3.17 ms per tick caught up: 31 ticks late, 30 of them later than one physics period."""
    clock = FakeClock()
    pacing = Pacing(PHYSICS_S, now=clock)
    _fly(pacing, clock, 240, lambda k: 1e-3, stall_at=100, stall_s=0.1)
    s = pacing.summary(240 * PHYSICS_S)
    late = [x for x in pacing.late_s if x > 0]
    assert len(pacing.late_s) == 240 and pacing.late_s[-1] == 0.0
    assert s["max_late_ms"] == pytest.approx(100.0 - (PHYSICS_S - 1e-3) * 1e3, abs=1e-6)  # the stalled tick had its 1 ms of work on time
    assert s["max_late_at_s"] == pytest.approx(101 * PHYSICS_S)  # the stalled tick, 100 (its deadline: after its step)
    expected = [0.1 - (PHYSICS_S - 1e-3) * (i + 1) for i in range(40)]
    assert late == pytest.approx([x for x in expected if x > 0], abs=1e-9)
    assert s["late_ticks"] == sum(x > PHYSICS_S for x in expected) == 30 and len(late) == 31
    assert s["rtf"] == pytest.approx(1.0, abs=1e-12)  # caught up: the whole flight kept real time
    assert s["late_p99_ms"] > PHYSICS_S * 1e3  # 7.1 % of the ticks late: the p99 is one of them
    assert behind(FlightConfig(tracker="ev"), s["max_late_ms"], {}) is True


def test_an_overall_lag_gives_an_rtf_below_one_and_every_tick_late():
    """Ticks that take 6 ms against 4.17 ms periods never catch up: the flight's rtf is 4.17 / 6 = 0.694."""
    clock = FakeClock()
    pacing = Pacing(PHYSICS_S, now=clock)
    _fly(pacing, clock, 240, lambda k: 6e-3)
    s = pacing.summary(240 * PHYSICS_S)
    assert s["rtf"] == pytest.approx(PHYSICS_S / 6e-3, rel=1e-9)
    assert s["max_late_ms"] == pytest.approx(240 * (6e-3 - PHYSICS_S) * 1e3, rel=1e-9)
    assert s["late_ticks"] == 238  # tick k is (k + 1) x 1.83 ms late: all but the first two


def test_a_paced_flight_that_keeps_up_has_no_late_tick():
    clock = FakeClock()
    pacing = Pacing(PHYSICS_S, now=clock)
    _fly(pacing, clock, 240, lambda k: 3e-3 if k % 7 else 4e-3)
    s = pacing.summary(240 * PHYSICS_S)
    assert s == {"rtf": pytest.approx(1.0, abs=1e-12), "late_ticks": 0, "max_late_ms": 0.0, "max_late_at_s": 0.0, "late_p99_ms": 0.0}
    assert behind(FlightConfig(tracker="ev"), s["max_late_ms"], {"tracker_ev.stale_batches": 0, "sim.lost": 0}) is False


def test_behind_is_a_tick_later_than_a_camera_period_or_any_drop_or_a_stage_that_did_not_report():
    ev = FlightConfig(tracker="ev")  # 120 Hz camera
    oracle = FlightConfig()  # no camera: judged against the perception camera's period
    assert camera_period_ms(ev) == pytest.approx(1e3 / 120) and camera_period_ms(FlightConfig(render_rate_hz=30)) == pytest.approx(1e3 / 30)
    assert camera_period_ms(oracle) == camera_period_ms(ev)
    assert behind(ev, 8.3, {}) is False and behind(ev, 8.4, {}) is True
    assert behind(FlightConfig(render_rate_hz=30), 30.0, {}) is False
    assert behind(ev, 0.0, {"planner.lost": 1}) is True and behind(ev, 0.0, {}, ["tracker_depth"]) is True
    assert stage_drops("tracker_ev", {"refused": 2, "bad": 0, "lost": 1}, {"stale_batches": 7}) == {
        "tracker_ev.refused": 2, "tracker_ev.bad": 0, "tracker_ev.lost": 1, "tracker_ev.stale_batches": 7}


def _cmd(k: int) -> RotorCommand:
    return RotorCommand(header=Header(stamp_s=k / 240, tick=k), omega_cmd_rad_s=[380.0] * 4, saturated=False)


def test_a_node_counts_queue_refusals_and_seq_gaps_per_flight_and_reports_them_in_its_status(router, monkeypatch):
    """Over a real router: a reader whose queue holds about 20 commands gets 60 at once (the rest refused),
    then 5 more with 7 seqs skipped by the publisher (7 lost). Its status, asked of its loop
    by another node, has both under `flight_drops` for its flight, and they count from that
    flight's start (the drops of an earlier flight are not this one's)."""
    size = len(encode(_cmd(0)))
    monkeypatch.setitem(limits.QUEUE_MAX_BYTES, "control/rotors", 20 * size)
    with Node("ctl", "t", outputs=["control/rotors"], connect=[router]) as pub, \
         Node("sim", "t", inputs=["control/rotors"], connect=[router]) as sub, Node("fly", "t", connect=[router]) as client:
        assert pub.wait_matched("control/rotors", 10)
        k_ = key("t", "control/rotors")
        pub.publish("control/rotors", _cmd(0))
        assert sub.recv(5.0).msg.header.tick == 0
        pub.last_seq["control/rotors"] += 3  # flight 1: 3 lost before the flight that counts
        pub.publish("control/rotors", _cmd(1))
        assert sub.recv(5.0) is not None and sub.seq_lost[k_] == 3
        sub.flight = 2
        for k in range(60):
            pub.publish("control/rotors", _cmd(k))
        time.sleep(1.0)
        got = []
        while (ev := sub.recv(0.5)) is not None:
            got.append(ev.msg.header.tick)
        refused = sub.refused["queue full"]
        assert len(got) + refused == 60 and refused >= 35 and got == list(range(len(got)))
        pub.last_seq["control/rotors"] += 7
        for k in range(5):
            pub.publish("control/rotors", _cmd(k))
        while sub.recv(0.5) is not None:
            pass
        assert sub.seq_lost[k_] == 3 + 7 and sub.flight_drops() == {"refused": refused, "bad": 0, "lost": 7}
        stop = threading.Event()

        def serve():  # the reader's loop answers status queries
            while not stop.is_set():
                sub.recv(0.1)

        loop = threading.Thread(target=serve, daemon=True)
        loop.start()
        try:
            st = client.status("sim", 5.0)
        finally:
            stop.set()
            loop.join(2.0)
        assert st is not None and st.flight == 2 and st.flight_drops == {"refused": refused, "bad": 0, "lost": 7}
        assert st.lost == {k_: 10} and st.dropped == {k_: refused}


def test_a_publisher_that_starts_again_from_seq_0_is_not_a_loss(router):
    with Node("sim", "t", inputs=["control/rotors"], connect=[router]) as sub:
        for _ in range(2):  # the controller restarted: a new session, seq from 0 again
            with Node("ctl", "t", outputs=["control/rotors"], connect=[router]) as pub:
                assert pub.wait_matched("control/rotors", 10)
                for k in range(3):
                    pub.publish("control/rotors", _cmd(k))
                assert [sub.recv(5.0).msg.header.seq for _ in range(3)] == [0, 1, 2]
        assert sum(sub.seq_lost.values()) == 0 and sub.flight_drops()["lost"] == 0


def test_a_realtime_flight_with_forced_stalls_is_behind_with_its_drops_by_stage_and_strict_exits_4(monkeypatch, capsys):
    """`evplanner fly --clock realtime --camera-rate 30 --strict --json` (an oracle flight with the
    camera on for the whole flight, so both trackers work throughout) on a pipeline of threads
    and a real router, with three stalls forced: the sim sleeps 250 ms in its tick at 0.4 s, the
    EV tracker 200 ms on a batch at 0.9 s, the depth tracker 200 ms on a frame at 1.1 s. The sim
    catches up, but reports the stall: max_late_ms >= 250 and the ticks of the catch-up late.
    Each tracker finds the inputs queued behind its stall too old (> 60 ms) and counts them under
    its stage. The flight is `behind`, and with `--strict` the CLI exits 4 (not 1, though the
    2 s flight timed out before its end)."""
    from evplanner.cli import main
    from evplanner.dataflow.perception import EvTrackerCore, ImageTrackerCore
    from evplanner.trackers import TRACKER
    from evplanner.dataflow.sim import SimCore

    def stall_once(cls, name, when, seconds):
        original, done = getattr(cls, name), []

        def wrapper(self, *args, **kw):
            if not done and when(self, *args, **kw):
                done.append(True)
                time.sleep(seconds)
            return original(self, *args, **kw)

        monkeypatch.setattr(cls, name, wrapper)

    stall_once(SimCore, "step", lambda core, cmd, strict=True: core.tick == 96 and not strict, 0.25)
    stall_once(EvTrackerCore, "_events", lambda core, msg: msg.header.stamp_s >= 0.9 and core.charge.realtime, 0.2)
    stall_once(ImageTrackerCore, "handle", lambda core, msg: core.mode == "depth" and msg.header.source_stamp_s >= 1.1 and core.charge.realtime, 0.2)
    rc = main(["fly", "--clock", "realtime", "--camera-rate", "30", "--velocity-model", "fixed", "--max-sim-time", "2", "--strict", "--json"])
    cap = capsys.readouterr()
    assert rc == 4 and cap.out, cap.err[-3000:]
    out = json.loads(cap.out)
    assert out["clock"] == "realtime" and out["behind"] is True and out["timed_out"] is True
    # The stall starts at tick 95's deadline, so tick 96 is done 250 ms later: one tick (4.17 ms) past its own deadline at
    # the least. Caught up at <= ~3 ms a tick.
    assert out["max_late_ms"] >= 250.0 - 1e3 / 240 and out["late_ticks"] >= 20
    assert out["late_p99_ms"] > 4.17 and out["rtf"] <= 1.0
    d = out["dropped"]
    assert d["tracker_ev.stale_batches"] >= 5 and d["tracker_depth.stale_frames"] >= 1
    reported = {"sim", "event_sensor", "depth_sensor", "tracker_ev", "tracker_depth", "planner", "controller"} - set(out["unreported"])
    assert {"sim", "tracker_ev", "tracker_depth"} <= reported
    assert {f"{s}.{k}" for s in reported for k in ("refused", "bad", "lost")} <= set(d)
    assert "dropped_batches" not in out


def test_a_realtime_depth_tracker_skips_and_counts_frames_it_reaches_too_late():
    """A depth frame whose camera frame went out 1 s ago is skipped (counted, nothing published,
    nothing kept); one just out is tracked (a realtime tracker answers every frame it takes:
    a detection or "no gate"). Lockstep never skips: it has no wall clock."""
    import numpy as np

    from evplanner.dataflow.perception import ImageTrackerCore
    from evplanner.trackers import TRACKER
    from evplanner.messages import Array, DepthFrame

    def frame(core, age_s: float) -> DepthFrame:
        return DepthFrame(header=Header(stamp_s=0.1, tick=1, source_stamp_s=0.067, source_wall_ns=time.time_ns() - int(age_s * 1e9)),
                          depth_mm=Array.of(np.full((240, 320), 5000, np.uint16)), intrinsics=core.model.tracker.k, camera_pos_m=(0, 0, 1.5),
                          camera_quat_xyzw=(0, 0, 0, 1))

    core = ImageTrackerCore(FlightConfig(tracker="depth"), "realtime", TRACKER["depth"])
    assert core.handle(frame(core, 1.0)) == [] and core.counters() == {"stale_frames": 1} and core.frames.frames == []
    out = core.handle(frame(core, 0.0))
    assert [s for s, _ in out] == ["track/depth"] and core.counters() == {"stale_frames": 1}
    lockstep = ImageTrackerCore(FlightConfig(tracker="depth"), "lockstep", TRACKER["depth"])
    lockstep.handle(frame(lockstep, 1.0))
    assert lockstep.counters() == {"stale_frames": 0} and len(lockstep.frames.frames) == 1


def test_fly_help_lists_exit_code_4_and_strict():
    from click.testing import CliRunner

    from evplanner.cli import cli

    text = CliRunner().invoke(cli, ["fly", "--help"]).output
    assert "4  realtime: the flight fell behind" in text and "--strict" in text
    bench = CliRunner().invoke(cli, ["bench", "realtime", "--help"]).output
    assert "Exits 4" in bench and "--tracker" in bench
