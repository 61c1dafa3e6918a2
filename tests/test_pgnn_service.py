"""The pgnn service over real Zenoh: answers, bad input, and the planner asking it in lockstep."""

import logging

import msgspec
import pytest

from evplanner.bus.node import Node
from evplanner.config import FlightConfig
from evplanner.dataflow.flight import fly_in_process
from evplanner.messages import SpeedReply, SpeedRequest
from evplanner.pgnn.speeds import answer
from evplanner.runtime.pipeline import Pipeline


def strip(result) -> dict:
    return {k: v for k, v in msgspec.structs.asdict(result).items() if k != "wall_time_s"}


@pytest.fixture(scope="module")
def pipeline():
    with Pipeline(run_id="pgnn-svc", pgnn=True) as p:
        yield p


def test_the_service_answers_like_the_library_and_refuses_bad_depths(pipeline):
    with Node("client", pipeline.run_id, connect=[pipeline.endpoint]) as client:
        for _ in range(50):  # a fresh session learns of the queryable asynchronously
            if client.query("pgnn/speed", SpeedRequest(depth_m=4.0), 0.2) is not None:
                break
        else:
            raise AssertionError("the pgnn service never answered")
        for depth, model in ((4.0, "pgnn"), (7.5, "ann"), (2.5, "interp")):
            r = client.query("pgnn/speed", SpeedRequest(depth_m=depth, model=model), 5.0)
            assert r == answer(depth, model) and r.speed_m_s > 0
        for bad in (0.0, -1.0, float("nan")):
            r = client.query("pgnn/speed", SpeedRequest(depth_m=bad), 5.0)
            assert r.error and r.speed_m_s is None
        far = client.query("pgnn/speed", SpeedRequest(depth_m=25.0), 5.0)
        assert far.extrapolated and far.speed_m_s == answer(10.0).speed_m_s
        # garbage on the query key: a clear error reply, and the service carries on
        raw = client.session.get(f"evp/{pipeline.run_id}/pgnn/speed", payload=b"\xff\x00 not msgpack", timeout=5.0)
        replies = [msgspec.msgpack.decode(x.ok.payload.to_bytes(), type=SpeedReply) for x in raw if x.ok is not None]
        assert len(replies) == 1 and "not a SpeedRequest" in replies[0].error
        assert client.query("pgnn/speed", SpeedRequest(depth_m=4.0), 5.0).speed_m_s == answer(4.0).speed_m_s


def test_a_pgnn_flight_over_zenoh_equals_the_in_process_one(pipeline):
    cfg = FlightConfig(velocity_model="pgnn")
    ref, _ = fly_in_process(cfg)
    out = pipeline.fly(cfg).result
    assert strip(out) == strip(ref)
    assert out.success and out.velocity_model == "pgnn" and not out.velocity_fallback
    assert out.v_pred_m_s == pytest.approx(answer(4.0).speed_m_s, rel=0.02)  # the perceived depth is the true 4 m here


def test_without_the_service_the_planner_falls_back_to_the_fixed_speed_and_says_so(caplog):
    caplog.set_level(logging.WARNING)
    with Pipeline(run_id="no-pgnn") as p:
        out = p.fly(FlightConfig(velocity_model="pgnn")).result
    assert out.success and out.velocity_fallback and out.v_pred_m_s == 3.0
    assert any("no answer in time" in r.getMessage() for r in caplog.records)
