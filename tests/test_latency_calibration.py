"""Calibrated latency: lockstep detections are charged the sensor's model plus a wall part drawn
from the shipped live calibration with the run's seed, so the same seed gives the same flight
and the charged ages are distributed like the live ones (KS <= 0.1 per tracker)."""

import json

import msgspec
import numpy as np
import pytest

from evplanner.bench.calibrate import bench_configs, hover_ages, hover_inputs, ks_distance
from evplanner.config import FlightConfig
from evplanner.dataflow.flight import fly_in_process
from evplanner.errors import ConfigError
from evplanner.io.stages import STAGES
from evplanner.trackers import PERCEIVING
from evplanner.tracking.latency import CALIBRATION_FILE, load_calibration
from evplanner.tracking.params import PerceptionParams
from helpers import hover_camera_frames, hover_detections



frames = hover_camera_frames


def test_the_shipped_calibration_says_what_machine_when_and_which_commit_with_every_stage_per_detection():
    data = json.loads(CALIBRATION_FILE.read_text())
    m = data["machine"]
    assert m["cpu_model"] and isinstance(m["isa_flags"], list) and m["cores"] >= 1
    assert data["date_utc"].startswith("20") and len(data["commit"]) >= 7 and data["command"].startswith("evplanner bench latency --calibrate")
    for tr in ("ev", "depth"):
        rows = data["trackers"][tr]["samples_ms"]
        assert set(rows) == set(STAGES)
        assert {len(v) for v in rows.values()} == {data["trackers"][tr]["n"]} and data["trackers"][tr]["n"] >= 200
    cal = load_calibration()
    assert cal.ref() == {"path": "evplanner/tracking/data/latency-calibration.json", "sha256": cal.sha256}
    assert (cal.wall_s["depth"] > 0).all() and np.median(cal.total_s["depth"]) > np.median(cal.total_s["ev"])


def test_lockstep_charged_ages_are_distributed_like_the_live_ones():
    """The distribution check (KS <= 0.1 per tracker), on a cheap sample: a 1.5 s lockstep hover
    (the planner never commits) charged under 24 seeds (EV) and 32 (Depth), against the
    calibration's live end-to-end ages. (Each seed charges one stretch of consecutive calibration
    rows, 124 EV or 45 Depth ones: at these counts a block bootstrap of the calibration itself
    stays under KS 0.08 / 0.075 in 95 % of draws, so a new calibration passes too unless lockstep
    charges it wrongly.)"""
    cfg = msgspec.structs.replace(bench_configs(1, 4.0)[0], max_sim_time_s=1.5)
    inputs = hover_inputs(cfg)
    ages = hover_ages(cfg, inputs, {"ev": range(24), "depth": range(32)})
    cal = load_calibration()
    for tr in ("ev", "depth"):
        assert len(ages[tr]) >= 500, tr
        assert ks_distance(ages[tr], cal.total_s[tr]) <= 0.1, tr
    # and not by accident: the constant model is far from the live distribution
    model = msgspec.structs.replace(cfg, perception=msgspec.structs.replace(cfg.perception, latency=msgspec.structs.replace(cfg.perception.latency, mode="model")))
    assert ks_distance(hover_ages(model, inputs, {"ev": [0]})["ev"], cal.total_s["ev"]) > 0.5


def test_each_charge_is_the_sensor_model_plus_a_calibration_row_drawn_with_the_seed():
    hover = frames(FlightConfig(tracker="ev"), 24)
    cal = load_calibration()
    a, b, c = (hover_detections(FlightConfig(tracker="ev", seed=s), hover) for s in (7, 7, 8))
    assert {d.tracker for d in a} == {"ev", "depth"}
    for d in a:
        wall = d.header.stamp_s - d.header.source_stamp_s - d.stages.sensor_s
        assert d.latency_mode == "calibrated" and np.min(np.abs(cal.wall_s[d.tracker] - wall)) < 1e-12
    ages = lambda dets: [d.header.stamp_s - d.header.source_stamp_s for d in dets]  # noqa: E731
    assert ages(a) == ages(b) and ages(a) != ages(c)
    depth = [d for d in a if d.tracker == "depth"]
    assert depth and all(d.stages.sensor_s == pytest.approx(1 / 30, abs=1e-12) for d in depth)
    assert PerceptionParams().depth.readout_delay_s == 1 / 30  # one 30 fps frame interval (sensors/depth.py says why)


def test_the_same_seed_gives_the_same_calibrated_flight_bit_for_bit():
    cfg = FlightConfig(tracker="depth", seed=4)
    (r1, _), (r2, _) = fly_in_process(cfg), fly_in_process(cfg)
    strip = lambda r: msgspec.structs.replace(r, wall_time_s=0.0)  # noqa: E731
    assert strip(r1) == strip(r2) and r1.success and r1.detections_used > 0
    assert 40 < r1.detection_latency_ms_p50 < 70  # the live depth pipeline's p50 (~50 ms), not the model's 35.8 ms


def test_ks_distance_is_the_largest_gap_between_the_empirical_cdfs():
    assert ks_distance([1, 2, 3], [1, 2, 3]) == 0.0
    assert ks_distance([1, 2], [3, 4]) == 1.0
    assert ks_distance([1, 2, 3, 4], [3, 4, 5, 6]) == 0.5
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=400), rng.normal(0.5, 1, size=300)
    # brute force over every point
    pts = np.concatenate([x, y])
    brute = max(abs((x <= p).mean() - (y <= p).mean()) for p in pts)
    assert ks_distance(x, y) == pytest.approx(brute, abs=1e-15)


def test_a_missing_or_malformed_calibration_is_a_clear_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_calibration(str(tmp_path / "none.json"))
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": 1, "trackers": {}}')
    with pytest.raises(ConfigError, match="not a calibration file"):
        load_calibration(str(bad))
    bad.write_text('{"format": 99}')
    with pytest.raises(ConfigError, match="format"):
        load_calibration(str(bad))


@pytest.mark.slow
def test_bench_latency_calibrates_from_live_flights_and_checks_lockstep_against_them(tmp_path):
    """`bench latency --calibrate --ks` end to end, small: one live flight per tracker (after the
    warm-up) over processes, the calibration written and loadable, lockstep flights charged from
    it, their KS distances and the figure."""
    import subprocess
    import sys

    out, plot = tmp_path / "cal.json", tmp_path / "ks.png"
    p = subprocess.run([sys.executable, "-m", "evplanner", "bench", "latency", "--calibrate", "--flights", "1", "-o", str(out), "--ks",
                        "--ks-plot", str(plot), "--lockstep-flights", "2", "--json"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    rep = json.loads(p.stdout)
    cal = load_calibration(str(out))
    assert rep["calibration"] == rep["ks"]["calibration"] == cal.ref() and cal.path == str(out.resolve())
    data = json.loads(out.read_text())
    assert data["command"].startswith("evplanner bench latency --calibrate --flights 1") and len(data["flights"]) == len(PERCEIVING)
    for tr in PERCEIVING:  # one flight flown on each, every tracker measured on all of them
        assert data["trackers"][tr]["n"] == rep["stages_ms"][tr]["total_s"]["n"] > 0
        assert 0 <= rep["ks"][tr]["ks"] <= 1 and rep["ks"][tr]["n_lockstep"] > 0
    assert plot.stat().st_size > 10_000


def test_a_tracker_the_calibration_lacks_is_charged_its_model_figures_and_says_so(tmp_path):
    """A calibration measured before a tracker existed: that tracker's detections are charged its
    constant `model` figures and carry `model`, and so does its flight's report; the trackers the
    file has are still drawn from it."""
    from evplanner.experiments.flights import latency_mode

    data = json.loads(CALIBRATION_FILE.read_text())
    del data["trackers"]["depth"]
    path = tmp_path / "ev-only.json"
    path.write_text(json.dumps(data))

    def with_file(tracker: str) -> FlightConfig:
        cfg = FlightConfig(tracker=tracker, seed=3)
        latency = msgspec.structs.replace(cfg.perception.latency, calibration=str(path))
        return msgspec.structs.replace(cfg, perception=msgspec.structs.replace(cfg.perception, latency=latency))

    cfg = with_file("depth")
    dets = hover_detections(cfg, frames(cfg, 24))
    depth, ev = [d for d in dets if d.tracker == "depth"], [d for d in dets if d.tracker == "ev"]
    assert depth and ev
    model_s = cfg.perception.latency.tracker_s("depth_tracker_frame_ms")
    for d in depth:
        assert d.latency_mode == "model"
        assert d.header.stamp_s - d.header.source_stamp_s - d.stages.sensor_s == pytest.approx(model_s, abs=1e-12)
    assert {d.latency_mode for d in ev} == {"calibrated"}
    assert latency_mode(cfg, "lockstep") == "model" and latency_mode(with_file("ev"), "lockstep") == "calibrated"
