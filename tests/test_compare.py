"""`evplanner compare`: EV vs Depth from recordings, checked against the recordings' own messages."""

import json
import re
from pathlib import Path

import numpy as np
import pytest

from evplanner.errors import ConfigError
from evplanner.experiments.compare import compare, recorded_flights
from evplanner.io.recording import read_messages, stream_suffix
from evplanner.messages import CameraFrame, Detection, Outcome
from evplanner.tracking.snn import iou
from helpers import cli

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "recordings" / "samples" / "ev-depth-3m.mcap"


def _messages():
    return [(m.log_time_ns, m.decoded()) for m in read_messages(SAMPLE) if stream_suffix(m.topic) in ("track/ev", "track/depth", "sim/frame", "sim/outcome")]


def test_the_sample_is_small_and_holds_an_ev_and_a_depth_flight():
    assert SAMPLE.stat().st_size <= 5_000_000
    flights = recorded_flights(SAMPLE)
    assert [f.reset.config.tracker for f in flights] == ["ev", "depth"]
    assert all(f.outcome is not None and f.outcome.result.success for f in flights)


def test_compare_writes_the_table_and_plots_and_its_numbers_are_the_recordings(tmp_path):
    rep = compare([SAMPLE], tmp_path / "cmp")
    assert Path(rep["table"]).read_text().startswith("# EV vs Depth")
    assert {Path(f).name for f in rep["figures"]} == {"latency-cdf.png", "tracking-over-time.png"}
    assert all(Path(f).stat().st_size > 10_000 for f in rep["figures"])
    msgs = _messages()
    flights = recorded_flights(SAMPLE)
    rows = {(r["flight"], r["tracker"]): r for r in rep["rows"]}
    assert set(rows) == {(f.seq, t) for f in flights for t in ("ev", "depth")}
    for f in flights:
        frames = [(m.header.stamp_s, m.gate_box if m.gate_fully_in_view else None) for _, m in msgs if isinstance(m, CameraFrame) and m.header.flight == f.seq]
        outcome = next(m for _, m in msgs if isinstance(m, Outcome) and m.header.flight == f.seq).result
        for tracker in ("ev", "depth"):
            dets = [m for _, m in msgs if isinstance(m, Detection) and m.header.flight == f.seq and m.tracker == tracker]
            row = rows[(f.seq, tracker)]
            assert row["detections"] == len(dets) > 5
            ages_ms = [(d.header.stamp_s - d.header.source_stamp_s) * 1e3 for d in dets]
            assert row["age_ms"]["p50"] == pytest.approx(float(np.percentile(ages_ms, 50)))
            assert row["age_ms"]["p99"] == pytest.approx(float(np.percentile(ages_ms, 99)))
            t = np.array([s for s, _ in frames])
            ious = [iou(d.box, frames[int(np.argmin(np.abs(t - d.header.source_stamp_s)))][1]) for d in dets
                    if d.box is not None and frames[int(np.argmin(np.abs(t - d.header.source_stamp_s)))][1] is not None]
            assert row["mean_iou"] == pytest.approx(float(np.mean(ious))) and 0.8 < row["mean_iou"] <= 1.0
            flew = f.reset.config.tracker == tracker
            assert (row["hover_time_s"] == outcome.hover_time_s) if flew else row["hover_time_s"] is None
            assert (row["perception_time_s"] == outcome.perception_time_s) if flew else row["perception_time_s"] is None
    ev, depth = rows[(flights[0].seq, "ev")], rows[(flights[0].seq, "depth")]
    assert ev["rate_hz"] > 2 * depth["rate_hz"]  # the event camera's detections come several times as often
    assert ev["age_ms"]["p50"] < depth["age_ms"]["p50"]  # and younger: no 33 ms readout


def test_compare_on_a_replay_output_matches_the_reference_and_the_cli_speaks_json(tmp_path):
    from evplanner.runtime.through import replay_through

    out = tmp_path / "through.mcap"
    assert replay_through(SAMPLE, ["tracker_ev"], out, rate=0.0)["identical"]
    p = cli("compare", str(SAMPLE), str(out), "-o", str(tmp_path / "cmp"), "--json", cwd=REPO)
    assert p.returncode == 0, p.stderr
    rows = json.loads(p.stdout)["rows"]
    ref = [r for r in rows if r["recording"] == SAMPLE.name and r["tracker"] == "ev"]
    new = [r for r in rows if r["recording"] == out.name and r["tracker"] == "ev"]
    keys = ("detections", "age_ms", "mean_iou", "lateral_error_m", "rate_hz", "hover_time_s")
    assert [{k: r[k] for k in keys} for r in new] == [{k: r[k] for k in keys} for r in ref]
    # One clock per stage: the replayed inputs' wall stamps are the recording's (days old), so a
    # live tracker's sensor hop taken across both clocks (its receipt less the sensor's publish
    # stamp) would come out at ~4.3e8 ms.
    carried = ("render_s", "sensor_s", "frame_hop_s", "sensor_queue_s", "sensor_compute_s")  # measured in the recorded run, carried by its messages
    remeasured = ("sensor_hop_s", "queue_s", "compute_s")  # measured again by the live tracker
    for a, b in zip(ref, new):
        assert set(b["stages_ms"]) == set(a["stages_ms"]) == {*carried, *remeasured} and b["omitted"] == {}
        for s in carried:
            assert b["stages_ms"][s] == a["stages_ms"][s]
        # Measured again by this run's tracker, fed by the replay: one host's clock at both ends, so a
        # few ms like any hop here (mixed clocks would give 4.3e8 ms). Not within 20 % of the sample's:
        # its own two flights differ by 70-80 % in these stages (compute p50 2.00 / 1.18 ms, sensor
        # hop 0.64 / 1.15 ms), and the replay's publisher is not the sensor (p50 1.4-3.3 ms seen).
        for s in remeasured:
            assert 0 < b["stages_ms"][s]["p50"] < 50, (s, a["stages_ms"][s], b["stages_ms"][s])
    table = (tmp_path / "cmp" / "compare.md").read_text()
    assert "Left out" not in table and max(float(x) for x in re.findall(r"(\d+\.\d+) / ", table.split("Stages")[1])) < 1000


def test_compare_refuses_nothing_to_compare_and_never_writes_over_an_input(tmp_path):
    with pytest.raises(ConfigError, match="at least one"):
        compare([])
    with pytest.raises(ConfigError, match="write over the input"):
        compare([SAMPLE], SAMPLE)


def test_a_realtime_recordings_hops_to_the_recorder_use_the_recorders_wall_clock(tmp_path):
    """A realtime log time counts from where its flight was placed on the recording's timeline, not
    from the epoch: differenced with a detection's wall stamp as it stands, it would give minus the
    seconds between the recorder's start and the reset (every planner hop clipped to 0). The
    flight's `log_to_wall_ns` turns it back into the recorder's wall clock."""
    import time

    from evplanner.config import Clock, FlightConfig
    from evplanner.runtime.pipeline import Pipeline
    from evplanner.scenario import Scenario

    path = tmp_path / "rt.mcap"
    with Pipeline(run_id="rtcmp", perception=True, record_path=str(path)) as p:
        time.sleep(2.0)  # the recorder's start well before the reset
        outcome = p.fly(FlightConfig(scenario=Scenario(depth_m=3.0), tracker="ev", seed=4), Clock.REALTIME, timeout_s=120.0)
        assert outcome.result is not None
    (flight,) = recorded_flights(path)
    assert flight.log_to_wall_ns is not None and flight.log_to_wall_ns > 2e9
    rows = {r["tracker"]: r for r in compare([path], tmp_path / "cmp")["rows"]}
    for tracker in ("ev", "depth"):
        st = rows[tracker]["stages_ms"]
        assert rows[tracker].get("omitted", {}) == {}
        assert 0 < st["planner_hop_s"]["p50"] < 1000, st["planner_hop_s"]  # a loopback hop: milliseconds
        assert rows[tracker]["age_ms"]["p50"] <= st["total_s"]["p50"] < 1000  # up to the recorder, so at least the age at the tracker
