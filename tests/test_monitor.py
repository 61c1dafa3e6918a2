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
    assert (s["flight"], s["flight_id"]) == (1, 4) and s["trackers"]["ev"]["detections"] == 10 and s["trackers"]["depth"]["detections"] == 1
    assert s["trackers"]["ev"]["age_ms_p50"] == pytest.approx(4.86) and s["trackers"]["depth"]["age_ms_p99"] == pytest.approx(36.7)
    assert s["trackers"]["depth"]["compute_ms_p50"] == pytest.approx(3.0)
    assert "ev 10 detections, age p50/p99 4.9/4.9 ms" in summary_line(s)
    assert mon.handle(Outcome(header=Header(stamp_s=2.0, tick=480, flight=5), run_id="r")) is None  # not the flight it follows


def test_the_monitor_is_a_deployed_service_from_the_table():
    from evplanner.runtime.services import SPECS
    from evplanner.runtime.supervisor import compose_text

    assert SPECS["monitor"].name == "monitor" and "sim/outcome" in SPECS["monitor"].inputs
    assert "python -m evplanner.services.monitor --run" in compose_text()


def _reset(seq, source="client"):
    return Reset(header=Header(stamp_s=0.0, tick=-1, seq=seq, source=source), run_id="r", config=FlightConfig())


def _outcome(flight):
    return Outcome(header=Header(stamp_s=2.0, tick=480, flight=flight), run_id="r")


def test_the_monitor_numbers_each_flight_though_every_flight_client_starts_its_ids_at_0():
    """Three `fly --connect` processes, one after the other: each one's reset is seq 0 (the flight
    id counts per client); the second one published its reset twice (a service had not acked the
    first: the retry is seq 1 and is the same flight). The log names flights 1, 2, 3."""
    mon = LatencyMonitor()
    lines = []
    for resets in ([0], [0, 1], [0]):
        for seq in resets:
            assert mon.handle(_reset(seq)) is None
        mon.handle(_det("ev", resets[-1], 0.105, 0.1))
        lines.append(summary_line(mon.handle(_outcome(resets[-1]))))
    assert [line.split(":")[0] for line in lines] == ["flight 1 (id 0)", "flight 2 (id 1)", "flight 3 (id 0)"]
    assert all("ev 1 detections" in line for line in lines)
    mon.handle(_reset(0))  # a client killed mid-flight (no outcome), then another one's first reset
    mon.handle(_reset(0))
    assert mon.number == 5


def test_the_monitor_service_logs_each_flight_by_its_number_on_a_real_bus(router, caplog):
    """The deployed monitor (its spec and serve loop) on a real router; two flight clients, one
    after the other, each with its own node (so each one's reset is seq 0), reset and end a flight."""
    import logging
    import threading
    import time

    from evplanner.bus import Node
    from evplanner.runtime.services import SPECS

    caplog.set_level(logging.INFO, logger="evplanner.monitor")
    spec = SPECS["monitor"]
    node = spec.node("r", [router]).open()
    th = threading.Thread(target=spec.serve, args=(node, spec.parser().parse_args(["--run", "r", "--connect", router])), daemon=True)
    th.start()
    try:
        for _ in range(2):
            with Node("client", "r", outputs=["ctl/reset", "sim/outcome"], connect=[router]) as client:
                assert client.wait_matched("ctl/reset", 30) and client.wait_matched("sim/outcome", 30)
                seq = client.publish("ctl/reset", _reset(0))
                # A flight lasts seconds; put back to back on two keys, the outcome can be handled
                # before its reset (it happens at load 1 on 2 cores: flight 1 then has no outcome).
                time.sleep(1.0)
                client.publish("sim/outcome", _outcome(seq))
                deadline = time.monotonic() + 30  # a loaded 2-core machine can be slow; the line comes in milliseconds
                while time.monotonic() < deadline and sum("flight " in r.getMessage() for r in caplog.records if r.name == "evplanner.monitor") < _ + 1:
                    time.sleep(0.05)
    finally:
        node.stop()
        th.join(10)
        node.close()
    summaries = [r.getMessage() for r in caplog.records if r.name == "evplanner.monitor" and r.getMessage().startswith("flight ")]
    assert summaries == ["flight 1 (id 0): no detections", "flight 2 (id 0): no detections"], [r.getMessage() for r in caplog.records]
