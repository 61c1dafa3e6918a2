"""The perception cores (event sensor, depth sensor, trackers) and the planner on detections,
without Zenoh: contents, stamps and latency accounting, bad input, and closed-loop flights."""


import math

import msgspec
import numpy as np
import pytest

from evplanner.config import FlightConfig
from evplanner.errors import BadMessage, ConfigError
from evplanner.events.emulator import EVENT_DTYPE
from evplanner.dataflow.flight import fly_in_process
from evplanner.messages import Array, CameraFrame, DepthFrame, Detection, EventBatch, Header
from evplanner.dataflow.perception import EvTrackerCore, EventSensorCore, ImageSensorCore, ImageTrackerCore
from evplanner.trackers import SENSOR, TRACKER
from evplanner.dataflow.planner import PlannerCore
from evplanner.dataflow.sim import SimCore
from evplanner.tracking.latency import load_calibration
from evplanner.tracking.params import PerceptionParams
from helpers import hover_camera_frames, hover_detections

FAST = PerceptionParams(camera_after_commit=False)
MODEL = msgspec.structs.replace(FAST, latency=msgspec.structs.replace(FAST.latency, mode="model"))
"""The constant latency model, for the tests of its figures (lockstep's default is `calibrated`)."""
# A detection's age in lockstep, from the documented figures rather than from `LatencyModel`
# (which must charge exactly these): SNN step 0.25 ms and depth tracker 1.59 ms (320x240 medians
# of `evplanner bench tracking`, docs/bench-tracking-2026-12-15.json), two bus hops of 0.62 ms
# (`bench bus`, 1 KB p50), and the depth camera's one-frame readout (1/30 s) before its tracker starts.
EV_AGE_MS = 0.25 + 2 * 0.62  # 1.49
DEPTH_AGE_MS = 1000 / 30 + 1.59 + 2 * 0.62  # 36.16


frames = hover_camera_frames


@pytest.fixture(scope="module")
def hover_frames():
    return frames(FlightConfig(tracker="ev"), 12)


def test_event_batches_are_sorted_inside_their_interval_and_seeded(hover_frames):
    cfg = FlightConfig(tracker="ev")
    a, b = EventSensorCore(cfg), EventSensorCore(cfg)
    assert a.handle(hover_frames[0]) == []  # the first frame only initialises
    b.handle(hover_frames[0])
    total = 0
    for f in hover_frames[1:]:
        out_a, out_b = a.handle(f), b.handle(f)
        assert len(out_a) == len(out_b) >= 1
        for (_, ba), (_, bb) in zip(out_a, out_b):
            ev = ba.events.numpy()
            assert ev.dtype == EVENT_DTYPE
            np.testing.assert_array_equal(ev, bb.events.numpy())
            assert np.all(np.diff(ev["t"]) >= 0)
            assert ev["t"].min() > ba.t_start_us and ev["t"].max() <= ba.t_end_us
            assert ba.t_end_us - ba.t_start_us <= cfg.perception.event_batch_us
            assert ba.header.source_stamp_s == pytest.approx(ba.t_end_us * 1e-6)
            assert ba.header.stamp_s == f.header.stamp_s
            total += ev.size
    # 11 frame intervals of noise alone are about 84k events/s * 92 ms; the moving ring adds more
    assert total > 0.8 * 84_000 * 11 / 120


def test_depth_sensor_captures_at_its_rate_with_its_readout_delay(hover_frames):
    cfg = FlightConfig(tracker="depth")
    core = ImageSensorCore(cfg, SENSOR["depth"])
    outs = [core.handle(f) for f in hover_frames]
    captured = [o[0][1] for o in outs if o]
    assert len(captured) == 3  # 12 frames at 120 Hz -> ticks 0, 4, 8 at 30 Hz
    d = captured[1]
    assert d.header.source_stamp_s == pytest.approx(hover_frames[4].header.stamp_s)
    assert d.header.stamp_s - d.header.source_stamp_s == pytest.approx(1 / 30)
    img = d.depth_mm.numpy()
    assert img.dtype == np.uint16 and img.shape == (240, 320)
    assert np.all((img == 0) | ((img >= 200) & (img <= 10_000)))


def batch(events: np.ndarray, t0: int, t1: int, w: int = 320, h: int = 240) -> EventBatch:
    return EventBatch(header=Header(stamp_s=t1 * 1e-6, tick=1, source_stamp_s=t1 * 1e-6), t_start_us=t0, t_end_us=t1, width_px=w, height_px=h, events=Array.of(events))


def events_at(xs, ys, ts) -> np.ndarray:
    ev = np.zeros(len(xs), dtype=EVENT_DTYPE)
    ev["x"], ev["y"], ev["t"], ev["p"] = xs, ys, ts, True
    return ev


@pytest.mark.parametrize(
    "bad, reason",
    [
        (batch(events_at([], [], []), 0, 4000), "empty event batch"),
        (batch(events_at([10, 400], [10, 10], [100, 200]), 0, 4000), "outside the 320x240 sensor"),
        (batch(events_at([10, -1], [10, 5], [100, 200]), 0, 4000), "outside the 320x240 sensor"),
        (batch(events_at([10, 11], [10, 10], [300, 200]), 0, 4000), "not sorted"),
        (batch(events_at([10], [10], [100]), 0, 4000, w=640, h=480), "640x480 sensor"),
        (EventBatch(header=Header(stamp_s=0.004, tick=1), t_start_us=0, t_end_us=4000, width_px=320, height_px=240, events=Array.of(np.zeros(3, np.float32))), "dtype"),
    ],
)
def test_ev_tracker_rejects_unusable_batches_and_keeps_its_state(bad, reason):
    core = EvTrackerCore(FlightConfig(tracker="ev"))
    with pytest.raises(BadMessage, match=reason):
        core.handle(bad)
    assert core.bin_start_us is None and core.pending.size == 0
    good = events_at(np.full(50, 100), np.full(50, 100), np.linspace(10, 12000, 50).astype(int))
    core.handle(batch(good, 0, 12000))
    assert core.bin_start_us == 12000


def test_depth_tracker_rejects_a_frame_of_the_wrong_shape():
    core = ImageTrackerCore(FlightConfig(tracker="depth"), "lockstep", TRACKER["depth"])
    frame = DepthFrame(header=Header(stamp_s=0.1, tick=1, source_stamp_s=0.067), depth_mm=Array.of(np.ones((10, 20), np.uint16)),
                       intrinsics=core.model.tracker.k, camera_pos_m=(0, 0, 1.5), camera_quat_xyzw=(0, 0, 0, 1))
    with pytest.raises(BadMessage, match=r"shape \(10, 20\)"):
        core.handle(frame)
    metres = msgspec.structs.replace(frame, depth_mm=Array.of(np.ones((240, 320), np.float32)))
    with pytest.raises(BadMessage, match="uint16 millimetres"):
        core.handle(metres)


def test_ev_detections_fuse_only_depth_frames_already_available(hover_frames):
    """No peeking: a depth frame whose readout ends after the SNN step cannot give its distance."""
    cfg = FlightConfig(tracker="ev", perception=MODEL)
    sensor, depth = EventSensorCore(cfg), ImageSensorCore(cfg, SENSOR["depth"])
    tracker = EvTrackerCore(cfg)
    dets = []
    for f in hover_frames:
        for s, d in depth.handle(f):
            tracker.handle(d)
        for s, b in sensor.handle(f):
            dets += [m for _, m in tracker.handle(b)]
    assert dets, "the moving ring gives detections within 100 ms"
    first_depth_available = 1 / 30  # captured at t = 0
    for d in dets:
        assert (d.position_m is not None) == (d.header.source_stamp_s >= first_depth_available - 1e-9)
        # the wait for the frame that delivered the step's last events, then the latency model
        assert 0 <= d.stages.sensor_s < 1 / 120
        assert (d.header.stamp_s - d.header.source_stamp_s) * 1e3 == pytest.approx(d.stages.sensor_s * 1e3 + EV_AGE_MS, abs=1e-9)
        assert d.latency_mode == "model" and d.stages.compute_s == d.compute_time_s > 0 and d.stages.sensor_compute_s > 0
        assert 0 < d.confidence < 1
    with_pos = [d for d in dets if d.position_m is not None]
    assert with_pos
    sim = SimCore(cfg)
    try:
        for d in with_pos:
            assert abs(d.gate_y_m - sim.motion.y_m(d.header.source_stamp_s)) < 0.15
            assert abs(d.position_m[0] - cfg.scenario.gate.plane_x_m) < 0.3
    finally:
        sim.close()


def test_planner_uses_a_detection_only_once_it_is_available():
    cfg = FlightConfig(tracker="depth")
    core = PlannerCore(cfg)
    det = Detection(header=Header(stamp_s=0.05, tick=0, source_stamp_s=0.01), tracker="depth", gate_y_m=1.0)
    other = Detection(header=Header(stamp_s=0.0, tick=0, source_stamp_s=0.0), tracker="ev", gate_y_m=1.0)
    core.handle(det)
    core.handle(other)  # another tracker's: ignored in depth mode
    assert core.waiting == [det]
    core._observe_detections(0.049)
    assert core.estimator.t == [] and core.waiting == [det]
    core._observe_detections(0.05)
    assert core.estimator.t == [0.01] and core.latencies_ms == [pytest.approx(40.0)]


@pytest.fixture(scope="module")
def perception_flights():
    return {tr: fly_in_process(FlightConfig(tracker=tr, perception=FAST)) for tr in ("oracle", "ev", "depth")}


def test_ev_and_depth_planners_fly_through_on_perception_alone(perception_flights):
    # The sensor's model (EV: the wait for the 120 Hz frame that delivers a step's last events;
    # Depth: the one-frame readout) plus a wall part drawn from the calibration (the default).
    wall_ms = {tr: load_calibration().wall_s[tr] * 1e3 for tr in ("ev", "depth")}
    for tr, lo_ms, hi_ms in (("ev", 0.0, 1000 / 120), ("depth", 1000 / 30, 1000 / 30)):
        r, plan = perception_flights[tr]
        assert r.success and r.tracker == tr
        assert lo_ms + wall_ms[tr].min() - 1e-9 <= r.detection_latency_ms_p50 <= r.detection_latency_ms_p99 <= hi_ms + wall_ms[tr].max() + 1e-9
        # the uncertainty rule (the default) commits on >= 3 points once the crossing is known
        assert FAST.estimator.commit_rule == "uncertainty" and r.detections_used >= 3
        assert abs(r.gate_y_predicted_m - r.gate_y_at_crossing_m) < 0.1
    oracle, ev, depth = (perception_flights[t][0] for t in ("oracle", "ev", "depth"))
    # The paper's point, in numbers: slower perception hovers longer and costs energy. Under
    # calibrated latency a flight's detections come from one stretch of the live calibration (seed
    # 0's EV one is slow: p50 ~37 ms), so the margin is a mean over seeds.
    assert oracle.hover_time_s < ev.hover_time_s < depth.hover_time_s and ev.energy_j < depth.energy_j
    more = [[fly_in_process(FlightConfig(tracker=tr, perception=FAST, seed=s))[0] for tr in ("ev", "depth")] for s in (1, 2, 3)]
    margins = [depth.hover_time_s - ev.hover_time_s] + [d.hover_time_s - e.hover_time_s for e, d in more]
    assert min(margins) > 0 and np.mean(margins) > 0.04 and all(e.energy_j < d.energy_j for e, d in more)


@pytest.mark.slow
def test_a_perception_flight_is_deterministic_and_does_not_depend_on_rendering_after_commit(perception_flights):
    r, _ = perception_flights["ev"]
    again, _ = fly_in_process(FlightConfig(tracker="ev", perception=FAST))
    strip = lambda x: {k: v for k, v in msgspec.structs.asdict(x).items() if k != "wall_time_s"}  # noqa: E731
    assert strip(again) == strip(r)
    other_seed, _ = fly_in_process(FlightConfig(tracker="ev", perception=FAST, seed=1))
    assert other_seed.energy_j != r.energy_j  # the seed reaches the sensors
    short = msgspec.structs.replace(FlightConfig(tracker="depth").scenario, depth_m=2.0)
    a, _ = fly_in_process(FlightConfig(tracker="depth", scenario=short, perception=FAST))
    b, _ = fly_in_process(FlightConfig(tracker="depth", scenario=short))
    assert strip(a) == strip(b)


def test_a_realtime_ev_tracker_drops_batches_it_reaches_too_late():
    import time

    core = EvTrackerCore(FlightConfig(tracker="ev"), clock="realtime")
    ev = events_at(np.full(50, 100), np.full(50, 100), np.linspace(10, 12000, 50).astype(int))
    stale = batch(ev, 0, 12000)
    stale = msgspec.structs.replace(stale, header=msgspec.structs.replace(stale.header, wall_ns=time.time_ns() - 10**9))
    assert core.handle(stale) == [] and core.late_batches == 1 and core.bin_start_us is None
    fresh = msgspec.structs.replace(stale, header=msgspec.structs.replace(stale.header, wall_ns=time.time_ns()))
    core.handle(fresh)
    assert core.late_batches == 1 and core.bin_start_us == 12000


def test_images_of_a_non_numeric_dtype_are_refused_not_crashed_on(hover_frames):
    f = hover_frames[0]  # a depth capture tick
    words = np.full((240, 320), "a")
    bad = msgspec.structs.replace(f, intensity=Array.of(words), depth_m=Array.of(words))
    for core in (EventSensorCore(FlightConfig(tracker="ev")), ImageSensorCore(FlightConfig(tracker="depth"), SENSOR["depth"])):
        with pytest.raises(BadMessage, match="dtype"):
            core.handle(bad)


def test_a_batch_without_a_camera_orientation_gives_a_box_but_no_position(hover_frames):
    cfg = FlightConfig(tracker="ev")
    sensor, depth, tracker = EventSensorCore(cfg), ImageSensorCore(cfg, SENSOR["depth"]), EvTrackerCore(cfg)
    dets = []
    for f in hover_frames:
        for s, d in depth.handle(f):
            tracker.handle(d)
        for s, b in sensor.handle(f):
            dets += [m for _, m in tracker.handle(msgspec.structs.replace(b, camera_quat_xyzw=None))]
    assert dets and all(d.box is not None and d.position_m is None for d in dets)
    k = hover_frames[0].intrinsics
    with pytest.raises(BadMessage, match="focal"):
        tracker.handle(msgspec.structs.replace(batch(events_at([1], [1], [100]), 0, 4000), intrinsics=msgspec.structs.replace(k, fx=0.0)))


def test_an_oracle_flight_can_render_at_a_rate_the_depth_camera_does_not_divide():
    """A viewer's 40 Hz camera: the depth sensor takes the first frame of each 1/30 s period."""
    from evplanner.world.camera import intrinsics

    cfg = FlightConfig(render_rate_hz=40, scenario=msgspec.structs.replace(FlightConfig().scenario, depth_m=2.0))
    core = ImageSensorCore(cfg, SENSOR["depth"])
    frames = [CameraFrame(header=Header(stamp_s=k / 40, tick=6 * k), intensity=Array.of(np.zeros((240, 320), np.float32)),
                          depth_m=Array.of(np.full((240, 320), 3.0, np.float32)), intrinsics=intrinsics(cfg.camera),
                          camera_pos_m=(0.0, 0.0, 1.5), camera_quat_xyzw=(0.0, 0.0, 0.0, 1.0)) for k in range(40)]
    captured = [f.header.stamp_s for f in frames if core.handle(f)]
    assert len(captured) == 30 and all(b - a <= 0.05 + 1e-9 for a, b in zip(captured, captured[1:]))
    r, _ = fly_in_process(msgspec.structs.replace(cfg, max_sim_time_s=6.0))
    assert r.success


def test_a_planner_mode_override_waits_by_the_sims_camera_schedule():
    """`planner --mode ev` on an oracle reset without a camera must not wait for tracker acks."""
    from evplanner.dataflow.graph import ROLES

    sim_cfg = FlightConfig()
    core = PlannerCore(msgspec.structs.replace(sim_cfg, tracker="ev"))
    deps = ROLES["planner"].depends(sim_cfg, ("tracker_ev", "tracker_depth"), core)
    assert set(deps) == {"tracker_ev", "tracker_depth"}
    assert not any(needed(k) for needed in deps.values() for k in range(480))
    rendering = FlightConfig(tracker="ev")
    deps = ROLES["planner"].depends(rendering, ("tracker_ev",), PlannerCore(rendering))
    assert [k for k in range(8) if deps["tracker_ev"](k)] == [0, 2, 4, 6]


def test_measured_latency_charges_each_detections_own_measured_stages(hover_frames):
    """`--latency measured`: the sensor's model plus every stage the run measured for that
    detection (its render, its sensor's and its tracker's compute; in-process the hops measure 0)
    and the model's one tracker -> planner hop, flagged on every detection."""
    base = PerceptionParams(camera_after_commit=False)
    cfg = FlightConfig(tracker="ev", perception=msgspec.structs.replace(base, latency=msgspec.structs.replace(base.latency, mode="measured")))
    dets = hover_detections(cfg, hover_frames)
    assert {d.tracker for d in dets} == {"ev", "depth"}
    hop_s = cfg.perception.latency.bus_hop_ms * 1e-3
    previous = {"ev": -math.inf, "depth": -math.inf}
    for d in dets:
        st = d.stages
        assert d.latency_mode == "measured" and st.compute_s == d.compute_time_s > 0 and st.sensor_compute_s > 0
        measured = st.render_s + st.frame_hop_s + st.sensor_compute_s + st.sensor_hop_s + st.compute_s
        own = d.header.source_stamp_s + st.sensor_s + measured + hop_s
        # never available before the same tracker's previous detection (a tracker handles its inputs in order)
        assert d.header.stamp_s == pytest.approx(max(own, previous[d.tracker]), abs=1e-12)
        assert own - d.header.source_stamp_s > st.sensor_s + st.compute_s + hop_s
        previous[d.tracker] = d.header.stamp_s
    assert all(d.stages.sensor_s == pytest.approx(1 / 30) for d in dets if d.tracker == "depth")
    with pytest.raises(ConfigError, match="latency mode"):
        msgspec.structs.replace(base.latency, mode="guess")


@pytest.mark.slow
def test_the_uncertainty_commit_rule_lets_the_faster_tracker_commit_sooner_and_save_energy():
    """Under the fixed-span rule both trackers hover ~0.3 s; committing once the crossing is known
    well enough, EV (83 Hz, 1.5 ms old) commits before Depth (30 Hz, 36 ms old), both before the
    span rule, and every flight still crosses inside the ring."""
    from evplanner.planner.estimate import EstimatorParams
    from evplanner.scenario import Scenario

    def fly(tracker, rule):
        p = PerceptionParams(estimator=EstimatorParams(commit_rule=rule))
        return fly_in_process(FlightConfig(tracker=tracker, scenario=Scenario(depth_m=4.0, gate_y_m=1.0), perception=p))[0]

    ev, depth, ev_span = fly("ev", "uncertainty"), fly("depth", "uncertainty"), fly("ev", "span")
    assert ev.success and depth.success and ev_span.success
    assert ev.hover_time_s < depth.hover_time_s < ev_span.hover_time_s
    assert ev.energy_j < depth.energy_j < ev_span.energy_j
    assert abs(ev.crossing_offset_m) < 0.2 and abs(depth.crossing_offset_m) < 0.2
