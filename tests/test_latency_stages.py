"""The latency benchmark's stage table and the live viewer's rate limit: numbers from messages."""

import pytest

from evplanner.io.stages import STAGES, stage_table
from evplanner.io.viewer import _Every
from evplanner.messages import Detection, Header, StageTimes


def test_stage_table_adds_the_last_hop_and_the_end_to_end_latency():
    st = StageTimes(render_s=0.002, sensor_s=0.004, frame_hop_s=0.001, sensor_compute_s=0.0007, sensor_hop_s=0.0005, queue_s=0.0002, compute_s=0.0003)
    d = Detection(header=Header(stamp_s=1.0, tick=240, wall_ns=10_000_000_000, source_wall_ns=9_990_000_000), tracker="ev", stages=st)
    table = stage_table([(10_001_500_000, d)])
    assert list(table) == list(STAGES)
    assert table["planner_hop_s"] == [pytest.approx(0.0015)]
    # render and the sensor's model, then the wall clock from the frame's publication to arrival
    assert table["total_s"] == [pytest.approx(0.002 + 0.004 + 0.0115)]
    assert table["compute_s"] == [0.0003] and table["sensor_s"] == [0.004]
    no_bus = stage_table([(10_001_500_000, Detection(header=Header(stamp_s=1.0, tick=240), tracker="ev"))])
    assert no_bus["planner_hop_s"] == [0.0] and no_bus["total_s"] == [0.0]


def test_the_live_viewer_logs_at_most_at_its_rate_and_restarts_with_each_flight():
    every = _Every(30.0)
    due = [k for k in range(240) if every(k / 240)]  # 1 s of 240 Hz states
    assert len(due) == 30 and due[:3] == [0, 8, 16]
    assert every(0.0)  # a new flight: sim time starts again
    always = _Every(None)
    assert all(always(k / 240) for k in range(10))
