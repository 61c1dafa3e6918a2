"""Untrusted input at the node: per-stream size limits checked on the raw payload before a byte is
copied or decoded, bounded queues for reliable inputs, a `latest` input that a second publisher
flooding its key cannot starve, all over a real router. (The whole pipeline under a flood and a
100 MB payload: tests/test_soak.py, which shares its `evplanner up`.)"""

import logging
import time

import pytest
import zenoh

from evplanner.bus import Node, key, zenoh_config
from evplanner.bus import limits
from evplanner.bus.node import LATEST_SOURCES
from evplanner.messages import DroneStateMsg, Header, RotorCommand, SimState, encode
from evplanner.streams import STREAMS


def _state(k: int, source: str = "", flight: int = 0) -> SimState:
    drone = DroneStateMsg(pos_m=(0.0, 0.0, 1.5), quat_xyzw=(0.0, 0.0, 0.0, 1.0), vel_m_s=(0.0, 0.0, 0.0), omega_body_rad_s=(0.0, 0.0, 0.0),
                          rotor_speed_rad_s=[380.0] * 4, rotor_accel_rad_s2=[0.0] * 4)
    return SimState(header=Header(stamp_s=k / 240, tick=k, flight=flight, seq=k, source=source), drone=drone, gate_y_m=0.0, gate_vy_m_s=0.8,
                    energy_j=0.0, power_w=120.0, phase="hover")


def _cmd(k: int) -> RotorCommand:
    return RotorCommand(header=Header(stamp_s=k / 240, tick=k), omega_cmd_rad_s=[380.0] * 4, saturated=False)


def _publisher(session, k: str):
    pub = session.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE)
    deadline = time.monotonic() + 10
    while not pub.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.02)
    assert pub.matching_status.matching
    return pub


def test_every_stream_has_a_limit_a_100_mb_payload_is_over_each_and_defaults_fit_under():
    assert set(limits.MAX_PAYLOAD_BYTES) == set(STREAMS)
    assert all(limits.oversize(s, 100 * limits.MB) for s in STREAMS)
    # a default flight's biggest messages (measured: docs in limits.py) fit with room to spare
    assert limits.oversize("sim/frame", 320 * 240 * 5) is None and limits.oversize("sensor/depth", 320 * 240 * 2) is None
    assert limits.oversize("sim/state", 520) is None and limits.oversize("ctl/reset", 3688) is None
    assert "65536-byte limit of sim/state" in limits.oversize("sim/state", 65537)
    assert limits.max_query_bytes("status/tracker_ev") == limits.QUERY_MAX_PAYLOAD_BYTES["status/*"]


def test_an_oversize_payload_is_refused_before_decoding_with_its_key_and_reason_and_the_node_goes_on(router, caplog):
    raw = zenoh.open(zenoh_config("client", connect=[router]))
    try:
        with Node("b", "t", inputs=["control/rotors"], latest=["sim/state"], connect=[router]) as b:
            caplog.set_level(logging.WARNING, logger="evplanner.b")
            cmd_key, state_key = key("t", "control/rotors"), key("t", "sim/state")
            pc, ps = _publisher(raw, cmd_key), _publisher(raw, state_key)
            pc.put(b"\x00" * (limits.MAX_PAYLOAD_BYTES["control/rotors"] + 1))
            ps.put(b"\x01" * (100 * limits.MB))  # over Zenoh's message cap: dropped by the router's transport, never delivered
            ps.put(b"\x01" * limits.MB)  # under the cap, over sim/state's limit: a latest input refuses it as well
            pc.put(encode(_cmd(7)))
            ev = b.recv(10.0)
            while ev is not None and ev.input != "control/rotors":
                ev = b.recv(10.0)
            assert ev is not None and ev.msg.header.tick == 7
            deadline = time.monotonic() + 5
            while b.dropped[state_key] < 1 and time.monotonic() < deadline:
                b.recv(0.1)
            assert b.dropped[cmd_key] == 1 and b.dropped[state_key] == 1 and b.refused["oversize"] == 2
            assert b.received["control/rotors"] == 1 and b.received["sim/state"] == 0
            text = caplog.text
            assert f"on {cmd_key}" in text and "over the 65536-byte limit of control/rotors" in text
            assert f"on {state_key}" in text and f"payload of {limits.MB} bytes" in text and str(100 * limits.MB) not in text
    finally:
        raw.close()


def test_a_reliable_input_queue_is_bounded_in_bytes_and_what_overflows_is_counted(router, monkeypatch, caplog):
    monkeypatch.setitem(limits.QUEUE_MAX_BYTES, "control/rotors", 64 * 1024)
    size = len(encode(_cmd(0)))
    with Node("b", "t", inputs=["control/rotors"], connect=[router]) as b, Node("a", "t", outputs=["control/rotors"], connect=[router]) as a:
        caplog.set_level(logging.WARNING, logger="evplanner.b")
        assert a.wait_matched("control/rotors", 10)
        n = 3 * (64 * 1024) // size  # three queues' worth, faster than anyone reads (nobody does)
        for k in range(n):
            a.publish("control/rotors", _cmd(k))
        time.sleep(1.0)
        queued = b._q.qsize()
        assert queued <= 64 * 1024 // size + 2  # + the refusal marker
        got = []
        while (ev := b.recv(0.5)) is not None:
            got.append(ev.msg.header.tick)
        k_ = key("t", "control/rotors")
        assert len(got) + b.dropped[k_] == n and b.refused["queue full"] == b.dropped[k_] > n // 2
        assert got == list(range(len(got)))  # what fitted, in order: the oldest are kept
        assert "queue full" in caplog.text and b._queued_bytes["control/rotors"] == 0


def test_a_flood_on_a_latest_key_never_displaces_the_real_publishers_newest_and_memory_is_bounded(router):
    """Misbehaving publishers putting 20 000 states on `sim/state` under three names while the
    sim puts one: the consumer still gets the sim's state (lockstep waits for its answer). At most
    LATEST_SOURCES + 1 samples are held whatever the rate, and under any number of names (then
    the sim may share the last slot with the others: the bus has no authentication, see README)."""
    raw = zenoh.open(zenoh_config("client", connect=[router]))
    try:
        with Node("ctl", "t", latest=["sim/state"], connect=[router]) as c, Node("sim", "t", outputs=["sim/state"], connect=[router]) as sim:
            flood = _publisher(raw, key("t", "sim/state"))
            assert sim.wait_matched("sim/state", 10)
            for k in range(10_000):
                flood.put(encode(_state(k, source=f"flood{k % 3}")))
            sim.publish("sim/state", _state(123, flight=0))
            for k in range(10_000):
                flood.put(encode(_state(k, source="flood0")))
                if k % 1000 == 0:
                    assert len(c._latest) <= LATEST_SOURCES + 1
            flood.put(b"garbage that has no header")
            time.sleep(0.5)
            assert len(c._latest) <= LATEST_SOURCES + 1 and c._q.qsize() <= LATEST_SOURCES + 1
            got = []
            while (ev := c.recv(0.5)) is not None:
                got.append((ev.msg.header.source, ev.msg.header.tick))
            assert ("sim", 123) in got and len(got) <= LATEST_SOURCES + 1
            for k in range(5000):
                flood.put(encode(_state(k, source=f"name{k}")))
            time.sleep(0.5)
            assert len(c._latest) <= LATEST_SOURCES + 1 and c._q.qsize() <= LATEST_SOURCES + 1
    finally:
        raw.close()


def test_a_node_does_not_send_a_payload_over_its_streams_limit_and_says_why(router, caplog):
    with Node("b", "t", inputs=["control/rotors"], connect=[router]) as b, Node("a", "t", outputs=["control/rotors"], connect=[router]) as a:
        caplog.set_level(logging.ERROR, logger="evplanner.a")
        assert a.wait_matched("control/rotors")
        a.put("control/rotors", b"\x00" * (100 * limits.MB))
        a.publish("control/rotors", _cmd(3))
        ev = b.recv(5.0)
        assert ev is not None and ev.msg.header.tick == 3 and b.dropped == {} and a.refused_out["control/rotors"] == 1
        assert f"not publishing on {key('t', 'control/rotors')}: payload of {100 * limits.MB} bytes is over the 65536-byte limit" in caplog.text
