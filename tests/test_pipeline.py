"""Flights over real Zenoh services (threads and OS processes) against the in-process reference."""

import logging
import time

import msgspec
import numpy as np
import pytest
import zenoh

from evplanner.bus import key, zenoh_config
from evplanner.dataflow.flight import FlightConfig, FlightLog, fly_in_process
from evplanner.messages import SimState, RotorCommand, encode
from evplanner.streams import STREAMS
from evplanner.runtime.pipeline import Pipeline
from evplanner.io.recording import info, read_messages
from evplanner.scenario import Scenario
from evplanner.tracking.latency import load_calibration

CONFIG = FlightConfig(scenario=Scenario(depth_m=3.0, drone_y_m=1.0, gate_y_m=-1.0, gate_direction=1), seed=5)


def strip(result) -> dict:
    return {k: v for k, v in msgspec.structs.asdict(result).items() if k != "wall_time_s"}


@pytest.fixture(scope="module")
def reference():
    log = FlightLog()
    result, _ = fly_in_process(CONFIG, log)
    return result, log


@pytest.fixture(scope="module")
def recorded_pair(tmp_path_factory):
    """Two lockstep flights with the same seed, each recorded, on one pipeline of threads."""
    folder = tmp_path_factory.mktemp("rec")
    outs = []
    for i in range(2):
        path = folder / f"run{i}.mcap"
        with Pipeline(run_id=f"same-seed-{i}", record_path=str(path)) as p:
            outs.append((p.fly(CONFIG), path))
    return outs


def test_lockstep_over_zenoh_equals_the_in_process_loop(reference, recorded_pair):
    ref, _ = reference
    outcome, _ = recorded_pair[0]
    assert outcome.result.success == ref.success is True
    assert outcome.result.energy_j == pytest.approx(ref.energy_j, rel=0.01)
    assert strip(outcome.result) == strip(ref)  # in fact bit-identical: the same cores on the same messages


def test_procs_give_the_same_lockstep_result(reference, tmp_path):
    ref, _ = reference
    with Pipeline(run_id="procs", procs=True, log_dir=str(tmp_path)) as p:
        outcome = p.fly(CONFIG)
        again = p.fly(CONFIG)  # the pipeline resets between flights
    assert strip(outcome.result) == strip(ref)
    assert strip(again.result) == strip(ref)


def _states(path):
    out = []
    for m in read_messages(path):
        if m.topic.endswith("/sim/state"):
            s = m.decoded()
            out.append(msgspec.structs.replace(s, header=msgspec.structs.replace(s.header, wall_ns=0)))
    return out


def test_same_seed_gives_identical_recorded_states(recorded_pair):
    (_, a), (_, b) = recorded_pair
    sa, sb = _states(a), _states(b)
    assert len(sa) > 500
    assert sa == sb


def test_recording_is_complete_and_gives_back_the_flight(reference, recorded_pair):
    _, ref_log = reference
    outcome, path = recorded_pair[0]
    rep = info(path)
    assert rep["complete"]
    streams = {t.split("/", 2)[2]: s for t, s in rep["streams"].items()}
    for suffix in ("sim/state", "control/rotors", "plan/trajectory", "ctl/reset", "ctl/ack", "sim/outcome"):
        assert suffix in streams
        assert streams[suffix]["schema"] == STREAMS[suffix].__name__
        assert streams[suffix]["schema_encoding"] == "jsonschema" and streams[suffix]["message_encoding"] == "msgpack"
    summary = msgspec.json.decode(rep["metadata"]["recorder_summary"]["summary"])
    assert summary["gaps"] == {}
    assert {"run_id", "git_revision", "versions"} <= set(rep["metadata"]["run"])
    cfg = msgspec.json.decode(rep["metadata"]["flight/0"]["config"], type=FlightConfig)
    assert cfg == CONFIG
    meta = rep["metadata"]["flight/0"]  # how detection ages were charged, and from which calibration
    assert meta["latency_mode"] == "calibrated" and meta["latency_calibration"] == "evplanner/tracking/data/latency-calibration.json"
    assert meta["latency_calibration_sha256"] == load_calibration().sha256
    states = [s for s in _states(path) if s.header.flight == 0]
    commands = [m.decoded() for m in read_messages(path) if m.topic.endswith("/control/rotors")]
    # The drone path read back is the flown one, tick by tick.
    recorded = np.array([s.drone.pos_m for s in states[1:]])
    n = min(len(recorded), len(ref_log.pos))
    np.testing.assert_array_equal(recorded[:n], np.array(ref_log.pos)[:n])
    ticks = [c.header.tick for c in commands if c.header.flight == 0]
    assert ticks[: len(states) - 1] == list(range(len(states) - 1))
    assert isinstance(commands[0], RotorCommand) and isinstance(states[0], SimState)


def test_every_service_drops_bad_input_and_keeps_flying(reference, tmp_path, caplog):
    """Garbage and valid-msgpack-wrong-schema messages on every input key of every service."""
    ref, _ = reference
    caplog.set_level(logging.WARNING)
    with Pipeline(run_id="bad-input", record_path=str(tmp_path / "r.mcap"), rrd_path=str(tmp_path / "r.rrd")) as p:
        raw = zenoh.open(zenoh_config("client", connect=[p.endpoint]))
        try:
            inputs = set()
            for node, _ in p._threads:
                inputs |= set(node.inputs) | set(node.latest)
            wrong = encode({"header": {"stamp_s": "soon", "tick": 1}, "service": 3})
            for suffix in sorted(inputs):
                pub = raw.declare_publisher(key("bad-input", suffix), congestion_control=zenoh.CongestionControl.BLOCK)
                deadline = time.monotonic() + 10
                while not pub.matching_status.matching and time.monotonic() < deadline:
                    time.sleep(0.02)  # a fresh session learns of the subscribers asynchronously
                for bad in (b"\x00\x01\x02 garbage \xff", wrong):
                    pub.put(bad)
                    time.sleep(0.1)  # latest-only inputs keep one sample: let each be read before the next
            time.sleep(0.3)
            outcome = p.fly(CONFIG)
        finally:
            raw.close()
        assert strip(outcome.result) == strip(ref)
        for node, th in p._threads:
            assert th.is_alive()
            for suffix in set(node.inputs) | set(node.latest) | ({"**"} if node.raw else set()):
                if suffix == "**":
                    assert sum(node.dropped.values()) >= 2 * len(inputs), node.service
                    continue
                assert node.dropped[key("bad-input", suffix)] == 2, (node.service, suffix)
    logged = " ".join(r.getMessage() for r in caplog.records)
    for suffix in inputs:
        assert key("bad-input", suffix) in logged
