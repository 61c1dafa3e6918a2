"""The node runtime over a real Zenoh router (a router-mode session in this process)."""

import logging
import time

import numpy as np
import pytest
import zenoh

from evplanner.bus import Node, key, zenoh_config
from evplanner.messages import Array, CameraFrame, Header, Intrinsics, RotorCommand, encode


def _cmd(tick: int) -> RotorCommand:
    return RotorCommand(header=Header(stamp_s=tick / 240, tick=tick), omega_cmd_rad_s=[380.0] * 4, saturated=False)


def _wait_matching(pub_node: Node, sub_node: Node, suffix: str) -> None:
    """Publish probes until the subscriber sees one (declarations propagate asynchronously)."""
    for _ in range(100):
        pub_node.publish(suffix, _cmd(-1))
        if sub_node.recv(0.05) is not None:
            while sub_node.recv(0.05) is not None:
                pass
            return
    raise AssertionError("subscriber never matched")


def test_reliable_input_gets_every_message_in_order_with_sequence_numbers(router):
    with Node("a", "t", outputs=["control/rotors"], connect=[router]) as a, Node("b", "t", inputs=["control/rotors"], connect=[router]) as b:
        _wait_matching(a, b, "control/rotors")
        first = a.last_seq["control/rotors"] + 1
        for k in range(500):
            a.publish("control/rotors", _cmd(k))
        got = [b.recv(5.0) for _ in range(500)]
        assert [e.msg.header.tick for e in got] == list(range(500))
        assert [e.msg.header.seq for e in got] == list(range(first, first + 500))
        assert all(e.msg.header.wall_ns > 0 for e in got)


def test_bad_messages_are_logged_counted_dropped_and_the_node_keeps_working(router, caplog):
    raw = zenoh.open(zenoh_config("client", connect=[router]))
    try:
        with Node("b", "t", inputs=["control/rotors"], connect=[router]) as b, Node("a", "t", outputs=["control/rotors"], connect=[router]) as a:
            _wait_matching(a, b, "control/rotors")
            k = key("t", "control/rotors")
            caplog.set_level(logging.WARNING, logger="evplanner.b")
            bad = raw.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE)
            deadline = time.monotonic() + 10
            while not bad.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.02)  # a fresh session learns of the subscriber asynchronously
            bad.put(b"\x00\xffnot msgpack")
            bad.put(encode({"header": {"stamp_s": 0.0, "tick": 0}, "omega_cmd_rad_s": "four"}))
            time.sleep(0.2)  # both reach b before the valid message from another session
            a.publish("control/rotors", _cmd(7))
            ev = b.recv(5.0)
            assert ev is not None and ev.msg.header.tick == 7
            assert b.dropped[k] == 2
            assert sum(k in r.getMessage() for r in caplog.records) == 2
    finally:
        raw.close()


def _frame(tick: int) -> CameraFrame:
    img = np.zeros((240, 320), dtype=np.float32)
    return CameraFrame(
        header=Header(stamp_s=tick / 60, tick=tick), intensity=Array.of(img), intrinsics=Intrinsics(1, 1, 0, 0, 320, 240),
        camera_pos_m=(0, 0, 0), camera_quat_xyzw=(0, 0, 0, 1),
    )


def test_latest_only_input_keeps_just_the_newest_sample(router):
    with Node("slow", "t", latest=["sim/frame"], connect=[router]) as slow, Node("cam", "t", outputs=["sim/frame"], connect=[router]) as cam:
        for _ in range(100):
            cam.publish("sim/frame", _frame(-1))
            if slow.recv(0.05) is not None:
                break
        time.sleep(0.2)
        while slow.recv(0.05) is not None:
            pass
        for k in range(200):
            cam.publish("sim/frame", _frame(k))
        time.sleep(0.5)
        got = []
        while (ev := slow.recv(0.3)) is not None:
            got.append(ev.msg.header.tick)
        assert got[-1] == 199
        assert len(got) <= 3  # 200 frames (300 KB each) published, the slow reader holds only the newest


def test_drain_counts_what_it_receives_as_recv_does(router):
    """`drain` (a recorder's last read after a stop) and `recv` are one receive path: every
    message either hands out is in `received`, decoded inputs and raw patterns alike."""
    with Node("a", "t", outputs=["control/rotors"], connect=[router]) as a, \
            Node("b", "t", inputs=["control/rotors"], raw=["control/*"], connect=[router]) as b:
        _wait_matching(a, b, "control/rotors")
        while b.recv(0.2) is not None:
            pass  # the probes' raw copies
        before = dict(b.received)
        for k in range(3):
            a.publish("control/rotors", _cmd(k))
        assert b.recv(5.0) is not None  # one through recv, the rest through drain
        b.stop()
        drained = list(b.drain(quiet_s=1.0))
        assert len(drained) == 5
        assert {s: b.received[s] - before.get(s, 0) for s in ("control/rotors", "control/*")} == {"control/rotors": 3, "control/*": 3}
