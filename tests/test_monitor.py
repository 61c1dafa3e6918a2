"""The monitor node (added through the dataflow table): per-flight latency summaries."""

import pytest

from evplanner.config import FlightConfig
from evplanner.io.monitor import LatencyMonitor, summary_line
from evplanner.messages import Detection, Header, Outcome, Reset


def _det(tracker, flight, stamp_s, source_s, compute_s=0.004):
    return Detection(header=Header(stamp_s=stamp_s, tick=0, flight=flight, source_stamp_s=source_s), tracker=tracker, compute_time_s=compute_s)


def test_the_monitor_summarises_each_flights_latencies_and_forgets_the_last_flights():
    mon = LatencyMonitor()
    assert mon.handle(Reset(header=Header(stamp_s=0.0, tick=-1, seq=4), run_id="r", config=FlightConfig())) is None
    for k in range(10):
        mon.handle(_det("ev", 4, 0.1 + k * 0.004 + 0.00486, 0.1 + k * 0.004))
    mon.handle(_det("depth", 4, 0.1367, 0.1, 0.003))
    mon.handle(_det("ev", 3, 9.0, 1.0))  # an earlier flight's: not counted
    s = mon.handle(Outcome(header=Header(stamp_s=2.0, tick=480, flight=4), run_id="r"))
    assert s["flight"] == 4 and s["trackers"]["ev"]["detections"] == 10 and s["trackers"]["depth"]["detections"] == 1
    assert s["trackers"]["ev"]["age_ms_p50"] == pytest.approx(4.86) and s["trackers"]["depth"]["age_ms_p99"] == pytest.approx(36.7)
    assert s["trackers"]["depth"]["compute_ms_p50"] == pytest.approx(3.0)
    assert "ev 10 detections, age p50/p99 4.9/4.9 ms" in summary_line(s)
    assert mon.handle(Outcome(header=Header(stamp_s=2.0, tick=480, flight=5), run_id="r")) is None  # not the flight it follows


def test_the_monitor_is_a_deployed_service_from_the_table():
    from evplanner.runtime.services import SPECS
    from evplanner.runtime.supervisor import compose_text

    assert SPECS["monitor"].name == "monitor" and "sim/outcome" in SPECS["monitor"].inputs
    assert "python -m services.monitor --run" in compose_text()
