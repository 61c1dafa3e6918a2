"""The perception services over real Zenoh: lockstep flights equal the in-process reference,
unusable sensor data is dropped with a logged reason, and the services keep flying."""

import logging
import time

import msgspec
import numpy as np
import pytest
import zenoh

from evplanner.bus import key, zenoh_config
from evplanner.config import FlightConfig
from evplanner.events.emulator import EVENT_DTYPE
from evplanner.dataflow.flight import fly_in_process
from evplanner.messages import Array, CameraFrame, DepthFrame, EventBatch, Header, encode, lockstep_part
from evplanner.io.recording import info, read_messages
from evplanner.runtime.pipeline import Pipeline
from evplanner.scenario import Scenario
from evplanner.tracking.params import PerceptionParams
from evplanner.world.camera import CameraParams, intrinsics

FAST = PerceptionParams(camera_after_commit=False)
SCENARIO = Scenario(depth_m=3.0, drone_y_m=1.0, gate_y_m=-1.0, gate_direction=1)
RUN = "perception"


def strip(result) -> dict:
    return {k: v for k, v in msgspec.structs.asdict(result).items() if k != "wall_time_s"}


@pytest.fixture(scope="module")
def pipeline():
    with Pipeline(run_id=RUN, perception=True) as p:
        yield p


@pytest.mark.parametrize("tracker", ["ev", "depth"])
def test_lockstep_perception_flight_over_zenoh_equals_the_in_process_loop(pipeline, tracker):
    cfg = FlightConfig(scenario=SCENARIO, tracker=tracker, seed=3, perception=FAST)
    ref, _ = fly_in_process(cfg)
    outcome = pipeline.fly(cfg)
    assert outcome.result.success and ref.success
    assert strip(outcome.result) == strip(ref)  # bit-identical: same cores, same messages, same order


def _publish(session, suffix: str, msg) -> None:
    pub = session.declare_publisher(key(RUN, suffix), congestion_control=zenoh.CongestionControl.BLOCK)
    deadline = time.monotonic() + 10
    while not pub.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.02)  # a fresh session learns of the subscribers asynchronously
    pub.put(encode(msg))
    time.sleep(0.2)
    pub.undeclare()


def test_unusable_sensor_data_is_dropped_with_its_reason_and_flights_go_on(pipeline, caplog):
    caplog.set_level(logging.WARNING)
    cfg = FlightConfig(scenario=SCENARIO, tracker="ev", seed=4, perception=FAST)
    # A realtime flight leaves every core handling each message as it arrives (its outcome does
    # not matter here: threads sharing one interpreter cannot keep a perception flight real-time).
    rt = pipeline.fly(msgspec.structs.replace(cfg, max_sim_time_s=1.0), clock="realtime")
    flight = rt.header.flight
    nodes = {node.service: (node, th) for node, th in pipeline._threads}
    deadline = time.monotonic() + 60
    while any(n._q.qsize() for n, _ in nodes.values()) and time.monotonic() < deadline:
        time.sleep(0.1)  # a realtime tracker on a busy machine may still be working through its events
    k = intrinsics(CameraParams())
    pose = dict(camera_pos_m=(6.0, 0.0, 1.5), camera_quat_xyzw=(0.0, 0.0, 0.0, 1.0))
    h = Header(stamp_s=100.0, tick=24000, flight=flight, source_stamp_s=100.0)
    empty = np.zeros(0, dtype=EVENT_DTYPE)
    outside = np.zeros(3, dtype=EVENT_DTYPE)
    outside["x"], outside["y"], outside["t"] = [5, 320, 7], [5, 5, 300], [99_999_001, 99_999_002, 99_999_003]
    bad = [
        ("sensor/events", EventBatch(header=h, t_start_us=99_996_000, t_end_us=100_000_000, width_px=320, height_px=240, events=Array.of(empty), intrinsics=k, **pose), "empty event batch"),
        ("sensor/events", EventBatch(header=h, t_start_us=99_996_000, t_end_us=100_000_000, width_px=320, height_px=240, events=Array.of(outside), intrinsics=k, **pose), "outside the 320x240 sensor"),
        ("sensor/depth", DepthFrame(header=h, depth_mm=Array.of(np.ones((120, 160), np.uint16)), intrinsics=k, **pose), "shape (120, 160)"),
        ("sim/frame", CameraFrame(header=h, intensity=Array.of(np.ones((3, 3), np.float32)), intrinsics=k, **pose), "intensity image of shape (3, 3)"),
    ]
    # Each bad message is dropped exactly once by each service subscribed to it: two event
    # batches; one depth frame for each tracker; the one frame for each sensor (tick 24000 at
    # 120 Hz is a depth capture tick, so the depth sensor reads the missing depth image too).
    expected = {("tracker_ev", "sensor/events"): 2, ("tracker_ev", "sensor/depth"): 1, ("tracker_depth", "sensor/depth"): 1,
                ("event_sensor", "sim/frame"): 1, ("depth_sensor", "sim/frame"): 1}
    before = {(s, k): nodes[s][0].dropped[key(RUN, k)] for s, k in expected}
    raw = zenoh.open(zenoh_config("client", connect=[pipeline.endpoint]))
    try:
        for suffix, msg, _ in bad:
            _publish(raw, suffix, msg)
    finally:
        raw.close()
    dropped = lambda: {(s, k): nodes[s][0].dropped[key(RUN, k)] - before[(s, k)] for s, k in expected}  # noqa: E731
    deadline = time.monotonic() + 10
    while any(dropped()[sk] < n for sk, n in expected.items()) and time.monotonic() < deadline:
        time.sleep(0.05)  # a busy service may not have got to the last one yet
    time.sleep(0.3)  # and one dropped twice would show by now
    assert dropped() == expected
    assert all(nodes[s][1].is_alive() for s, _ in expected)
    logged = " ".join(r.getMessage() for r in caplog.records)
    for suffix, _, reason in bad:
        assert key(RUN, suffix) in logged and reason in logged, reason
    assert "no depth image" in logged  # the depth sensor's reason for the same bad frame
    # and the pipeline still flies, bit-identically
    ref, _ = fly_in_process(cfg)
    assert strip(pipeline.fly(cfg).result) == strip(ref)


@pytest.mark.slow
def test_a_recorded_perception_flight_retracks_to_the_same_detections(tmp_path):
    from evplanner.experiments.retrack import retrack

    path = tmp_path / "ev.mcap"
    # ring fully in view; both flights fly the span rule, which perceives 0.25 s (the uncertainty
    # rule, the default, commits after 4 depth frames, too few to show the retracked detections
    # identical, and its earlier commit leaves the second flight's EV boxes mostly under ego-motion)
    span = msgspec.structs.replace(FAST, estimator=msgspec.structs.replace(FAST.estimator, commit_rule="span"))
    cfg = FlightConfig(scenario=Scenario(depth_m=4.0, gate_y_m=1.0), tracker="ev", seed=6, perception=span)
    with Pipeline(run_id="retrack", perception=True, record_path=str(path)) as p:
        assert p.fly(cfg).result.success
        # the camera keeps running here, and the pipeline closes right after: the tracker the
        # planner does not fly on must still have published every detection before the end
        assert p.fly(msgspec.structs.replace(cfg, tracker="depth", perception=msgspec.structs.replace(span, camera_after_commit=True))).result.success
    report = retrack(path)
    assert report["sim_time_s"] > 4.0 and report["wall_time_s"] > 0
    assert [f["tracker_flown"] for f in report["flights"].values()] == ["ev", "depth"]
    for flight in report["flights"].values():
        for name in ("ev", "depth"):
            r = flight[name]
            assert r["detections"] == r["recorded_detections"] == r["identical"] > 5, (name, r)
            assert r["mean_iou"] > 0.7 and r["lateral_error_m"] < 0.1, (name, r)
        assert flight["ev"]["latency_ms"]["p50"] < flight["depth"]["latency_ms"]["p50"]
    # compact: every frame's pose and ground truth, its image at 10 Hz (uint8), never its depth
    frames = [m.decoded() for m in read_messages(path) if m.topic.endswith("/sim/frame")]
    with_image = [f for f in frames if f.intensity is not None]
    assert all(f.depth_m is None for f in frames) and all(f.intensity.numpy().dtype == np.uint8 for f in with_image)
    span_s = {fl: max(f.header.stamp_s for f in frames if f.header.flight == fl) for fl in {f.header.flight for f in frames}}
    assert len(with_image) == sum(int(t * 10) + 1 for t in span_s.values()) < len(frames) / 10
    # every recorded detection carries its stages, measured across the Zenoh services
    for d in (m.decoded() for m in read_messages(path) if m.topic.endswith(("/track/ev", "/track/depth"))):
        st = d.stages
        assert st.render_s > 0 and st.frame_hop_s > 0 and st.sensor_compute_s > 0 and st.sensor_hop_s > 0 and st.compute_s > 0, st
        assert st.sensor_s == pytest.approx(1 / 30) if d.tracker == "depth" else 0 <= st.sensor_s < 1 / 120  # the one-frame readout
    rep = info(path)
    depth = next(st for t, st in rep["streams"].items() if t.endswith("/sensor/depth"))
    assert depth["bytes"] < depth["messages"] * (320 * 240 * 2 + 2000)  # uint16 millimetres
    assert rep["sim_duration_s"] == pytest.approx(report["sim_time_s"], abs=0.01)


def test_replaying_sensor_data_into_a_live_tracker_gives_the_recorded_detections(tmp_path):
    """`evplanner replay --skip track/ev` into a running `tracker --kind ev`: same detections."""
    import threading

    from evplanner.bus.router import free_loopback_endpoint, open_router
    from evplanner.bus.node import Node
    from evplanner.messages import Detection
    from evplanner.io.recording import read_messages, stream_suffix
    from evplanner.io.replay import replay
    from evplanner.runtime.services import SPECS as SERVICES

    path = tmp_path / "ev.mcap"
    cfg = FlightConfig(scenario=Scenario(depth_m=4.0, gate_y_m=1.0), tracker="ev", seed=7, perception=FAST)
    with Pipeline(run_id="to-replay", perception=True, record_path=str(path)) as p:
        assert p.fly(msgspec.structs.replace(cfg, seed=8)).result.success
        assert p.fly(cfg).result.success
    # Replay only the second flight into a tracker that never saw the first: acks count per
    # flight, so its barrier waits for exactly what the second flight sent.
    msgs = list(read_messages(path))
    resets = [m for m in msgs if stream_suffix(m.topic) == "ctl/reset"]
    second = resets[-1].decoded().header.seq
    start_s = (resets[-1].log_time_ns - msgs[0].log_time_ns) * 1e-9 - 1e-6
    recorded = [d for d in (m.decoded() for m in msgs if stream_suffix(m.topic) == "track/ev") if d.header.flight == second]
    assert len(recorded) > 5
    ep = free_loopback_endpoint()
    router = open_router([ep])
    spec = SERVICES["tracker"]
    spec = spec.resolved(spec.parser().parse_args(["--kind", "ev"]))
    tracker = spec.node("replayed", [ep]).open()
    th = threading.Thread(target=spec.serve, args=(tracker, None), daemon=True)
    th.start()
    try:
        with Node("capture", "replayed", inputs=["track/ev"], connect=[ep]) as capture:
            time.sleep(0.5)
            report = replay(path, "replayed", [ep], rate=0.0, skip=("track/ev", "track/depth"), start_s=start_s,
                            await_reset_acks=(spec.name,))  # the reset reaches it before the data does, even on a loaded machine
            assert report["streams"]["sensor/events"] > 0 and "track/ev" not in report["streams"]
            live = []
            deadline = time.monotonic() + 60
            while len(live) < len(recorded) and time.monotonic() < deadline:
                ev = capture.recv(0.5)
                if ev is not None:
                    live.append(ev.msg)
    finally:
        tracker.stop()
        th.join(10)
        tracker.close()
        router.close()
    assert [lockstep_part(d) for d in live] == [lockstep_part(d) for d in recorded]
    assert all(isinstance(d, Detection) for d in live)
