import numpy as np
import msgspec
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from evplanner.config import FlightConfig
from evplanner.messages import (
    MESSAGE_TYPES, Ack, Array, EventBatch, Header, Reset, RotorCommand, dtype_from_str, decode, encode,
)
from evplanner.io.schemas import drift
from evplanner.streams import STREAMS

EVENT_DTYPE = np.dtype([("x", "<i2"), ("y", "<i2"), ("t", "<i8"), ("p", "?")])


def test_schemas_folder_matches_the_structs():
    assert drift() == [], "run `evplanner schemas --force` and commit schemas/"


def test_every_stream_has_a_message_type_with_a_header():
    for suffix, t in STREAMS.items():
        assert t in MESSAGE_TYPES
        assert "header" in t.__struct_fields__, suffix


@given(hnp.arrays(hnp.scalar_dtypes().filter(lambda d: d.kind in "biuf"), hnp.array_shapes(max_dims=3, max_side=6)))
def test_array_round_trip_is_exact_and_zero_copy(a):
    h = Header(stamp_s=0.5, tick=3)
    msg = EventBatch(header=h, t_start_us=0, t_end_us=1, width_px=1, height_px=1, events=Array.of(a))
    buf = encode(msg)
    back = decode(buf, EventBatch).events.numpy()
    assert back.dtype == a.dtype and back.shape == a.shape
    np.testing.assert_array_equal(back, a)
    if back.size:
        assert not back.flags.owndata  # a view on the received buffer


@given(st.lists(st.tuples(st.integers(0, 639), st.integers(0, 479), st.integers(0, 10**9), st.booleans()), max_size=50))
def test_tonic_event_arrays_round_trip(events):
    ev = np.array(events, dtype=EVENT_DTYPE)
    msg = EventBatch(header=Header(stamp_s=0.0, tick=0), t_start_us=0, t_end_us=10**9, width_px=640, height_px=480, events=Array.of(ev))
    back = decode(encode(msg), EventBatch).events.numpy()
    assert back.dtype == EVENT_DTYPE
    np.testing.assert_array_equal(back, ev)


@given(st.floats(allow_nan=False), st.integers(-1, 10**6), st.lists(st.floats(0, 838), min_size=4, max_size=4), st.booleans())
def test_float64_survives_msgpack_exactly(stamp, tick, omega, sat):
    m = RotorCommand(header=Header(stamp_s=stamp, tick=tick), omega_cmd_rad_s=omega, saturated=sat)
    assert decode(encode(m), RotorCommand) == m


def test_reset_carries_the_whole_config():
    cfg = FlightConfig(seed=42)
    r = decode(encode(Reset(header=Header(stamp_s=0, tick=-1), run_id="x", config=cfg, world=cfg.world)), Reset)
    assert r.config == cfg and r.world == cfg.world


@pytest.mark.parametrize("payload", [b"", b"\x00\xff garbage", encode({"header": 3}), encode(Ack(header=Header(stamp_s=0, tick=0), service="x"))])
def test_bad_payloads_raise_validation_errors(payload):
    with pytest.raises((msgspec.DecodeError, msgspec.ValidationError)):
        decode(payload, RotorCommand)


def test_invalid_config_in_a_reset_is_a_validation_error():
    bad = msgspec.msgpack.encode({"type": "reset", "header": {"stamp_s": 0.0, "tick": -1}, "run_id": "x", "config": {"control_rate_hz": 7}})
    with pytest.raises(msgspec.ValidationError):
        decode(bad, Reset)


@pytest.mark.parametrize("text", ["x:<i2,y", "nope", "__import__('os')"])
def test_dtype_strings_are_parsed_never_evaluated(text):
    with pytest.raises(ValueError):
        dtype_from_str(text)


_finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@given(_finite, st.integers(0, 10**6), st.one_of(st.none(), st.tuples(_finite, _finite, _finite)), st.floats(0, 1), st.sampled_from(["ev", "depth"]))
def test_detections_round_trip_exactly(stamp, tick, pos, conf, tracker):
    from evplanner.messages import Box, Detection

    d = Detection(header=Header(stamp_s=stamp, tick=tick, source_stamp_s=stamp - 0.004), tracker=tracker, box=Box(1.0, 2.0, 30.0, 40.0),
                  centre_px=(15.0, 21.0), position_m=pos, gate_y_m=None if pos is None else pos[1], confidence=conf, compute_time_s=0.004)
    assert decode(encode(d), Detection) == d


@given(st.floats(width=64), st.sampled_from(["pgnn", "ann", "interp", "x"]), st.booleans())
def test_speed_queries_round_trip_including_nan(depth, model, extrapolated):
    import math

    from evplanner.messages import SpeedReply, SpeedRequest

    q = decode(encode(SpeedRequest(depth_m=depth, model=model)), SpeedRequest)
    assert q.model == model and (q.depth_m == depth or (math.isnan(q.depth_m) and math.isnan(depth)))
    r = SpeedReply(depth_m=4.0, model=model, speed_m_s=3.1, t_traj_s=4.0 / 3.1, extrapolated=extrapolated)
    assert decode(encode(r), SpeedReply) == r
