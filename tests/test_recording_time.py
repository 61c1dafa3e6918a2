"""Recordings on the run's own timeline: sim time in lockstep, the wall clock in realtime."""

import time

import pytest

from evplanner.config import FlightConfig
from evplanner.io.recording import LOG_TIME_CONVENTION, LogClock, info, read_messages, stream_suffix
from evplanner.messages import Header, RecorderStatus, encode
from evplanner.scenario import Scenario


def _state(flight: int, stamp_s: float) -> bytes:
    return encode(RecorderStatus(header=Header(stamp_s=stamp_s, tick=int(stamp_s * 240), flight=flight, wall_ns=123), path="x.mcap"))


def test_lockstep_flights_follow_each_other_on_the_sim_timeline():
    clock = LogClock(epoch_ns=10**18)
    assert clock.log_time_ns(b"not msgpack") == 10**18  # before any reset: at the start
    assert clock.reset(1, lockstep=True) == 10**18
    assert clock.log_time_ns(_state(1, 2.5)) == 10**18 + 2_500_000_000
    assert clock.log_time_ns(_state(1, 1.0)) == 10**18 + 1_000_000_000  # a late message keeps its own time
    assert clock.reset(2, lockstep=True) == 10**18 + 2_500_000_000  # the next flight starts where the last ended
    assert clock.log_time_ns(_state(2, 0.5)) == 10**18 + 3_000_000_000
    assert clock.log_time_ns(_state(1, 2.0)) == 10**18 + 2_000_000_000  # a straggler of flight 1 stays in flight 1
    assert clock.log_time_ns(_state(9, 0.1)) == 10**18 + 3_000_000_000  # an unknown flight: where the log is


def test_realtime_logs_the_wall_clock_from_where_its_flight_starts():
    clock = LogClock()
    clock.reset(1, lockstep=False)
    time.sleep(0.05)
    t = clock.log_time_ns(_state(1, 100.0))
    assert abs(t - time.time_ns()) < 20_000_000  # the wall clock, not the stamp
    lockstep_first = LogClock(epoch_ns=time.time_ns())
    lockstep_first.reset(1, lockstep=True)
    lockstep_first.log_time_ns(_state(1, 30.0))  # a 30 s lockstep flight, computed at once
    at = lockstep_first.reset(2, lockstep=False)
    time.sleep(0.05)
    after = lockstep_first.log_time_ns(_state(2, 0.0))
    assert at == lockstep_first.epoch_ns + 30_000_000_000 and 0.04e9 < after - at < 0.5e9  # after the lockstep flight, not before it


def test_a_reset_seq_used_again_starts_a_new_place_on_the_timeline():
    """Two `fly --connect` clients each count resets from 0: the second flight 0 follows the first."""
    clock = LogClock(epoch_ns=0)
    clock.reset(0, lockstep=True)
    clock.log_time_ns(_state(0, 2.0))
    assert clock.reset(0, lockstep=True) == 2_000_000_000
    assert clock.log_time_ns(_state(0, 1.0)) == 3_000_000_000


def test_a_lockstep_recording_lasts_its_sim_time_and_replays_in_it(tmp_path):
    """`info`: log span and sim span within 1 % of the flight's sim time (the wall span is the
    compute's); `replay --rate 1` takes the sim duration (+- 20 %)."""
    from evplanner.bus.router import free_loopback_endpoint, open_router
    from evplanner.io.replay import replay
    from evplanner.runtime.pipeline import Pipeline

    path = tmp_path / "r.mcap"
    with Pipeline(run_id="timeline", record_path=str(path)) as p:
        result = p.fly(FlightConfig(scenario=Scenario(depth_m=3.0))).result
    assert result.success
    rep = info(path)
    assert rep["sim_duration_s"] == pytest.approx(result.sim_time_s, rel=0.01)
    assert rep["duration_s"] == pytest.approx(result.sim_time_s, rel=0.01)
    assert rep["wall_duration_s"] > 0 and rep["wall_duration_s"] != pytest.approx(rep["duration_s"], rel=1e-3)
    assert {k: rep["metadata"]["clock"][k] for k in LOG_TIME_CONVENTION} == LOG_TIME_CONVENTION
    states = [m for m in read_messages(path) if stream_suffix(m.topic) == "sim/state"]
    epoch = int(rep["metadata"]["clock"]["epoch_ns"])
    for m in states[:: max(1, len(states) // 50)]:
        h = m.decoded().header
        assert m.log_time_ns - epoch == pytest.approx(h.stamp_s * 1e9, abs=1.0)
    ep = free_loopback_endpoint()
    router = open_router([ep])
    try:
        played = replay(path, "nobody", [ep], rate=1.0)
    finally:
        router.close()
    assert played["log_span_s"] == pytest.approx(rep["duration_s"], rel=1e-6)
    assert played["played_s"] == pytest.approx(rep["duration_s"], rel=0.2)
