"""Big messages through Zenoh shared memory, over a real router, with the subscriber in another
process; and the network path (shm off, a link without it, a full pool) delivering the same bytes.

Run as a script, this file is the subscriber process: `python tests/test_shm.py <endpoint> <run> <n> <out>`.
"""

import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from evplanner.bus import Node, zenoh_config
from evplanner.bus.config import SHM_ENV, shm_enabled
from evplanner.bus.node import SHM_THRESHOLD_BYTES, ShmPool
from evplanner.bus.router import free_loopback_endpoint, open_router
from evplanner.errors import ConfigError
from evplanner.messages import Array, CameraFrame, Header, Intrinsics, RotorCommand, encode

ROOT = Path(__file__).resolve().parents[1]


def _frame(tick: int) -> CameraFrame:
    """A 320x240 camera frame (float32 intensity and depth, ~600 KB) whose content depends on tick."""
    rng = np.random.default_rng(tick + 1)
    img = rng.random((240, 320), dtype=np.float32)
    return CameraFrame(
        header=Header(stamp_s=tick / 60, tick=tick), intensity=Array.of(img), depth_m=Array.of(img[::-1].copy()),
        intrinsics=Intrinsics(1, 1, 0, 0, 320, 240), camera_pos_m=(0, 0, 0), camera_quat_xyzw=(0, 0, 0, 1),
    )


def _digest(msg) -> str:
    if isinstance(msg, CameraFrame):
        parts = [msg.intensity.numpy().tobytes(), msg.depth_m.numpy().tobytes()]
    else:
        parts = [repr(msg.omega_cmd_rad_s).encode()]
    return hashlib.sha256(b"".join(parts)).hexdigest()


def _cmd(tick: int) -> RotorCommand:
    return RotorCommand(header=Header(stamp_s=tick / 240, tick=tick), omega_cmd_rad_s=[380.0 + tick] * 4, saturated=False)


def subscriber_main(endpoint: str, run_id: str, n: int, out: str) -> None:
    """Receive `n` messages with tick >= 0; write per message (stream, tick, via shm, digest)."""
    got = []
    with Node("shm_sub", run_id, inputs=["sim/frame", "control/rotors"], connect=[endpoint]) as node:
        Path(out + ".ready").write_text("1")
        deadline = time.monotonic() + 20
        while len(got) < n and time.monotonic() < deadline:
            before = sum(node.received_shm.values())
            ev = node.recv(1.0)
            if ev is None or ev.msg.header.tick < 0:
                continue
            got.append([ev.input, ev.msg.header.tick, sum(node.received_shm.values()) > before, _digest(ev.msg)])
    Path(out).write_text(json.dumps(got))


@pytest.fixture()
def router():
    ep = free_loopback_endpoint()
    session = open_router([ep], shm=True)
    yield ep
    session.close()


def _spawn(endpoint: str, run_id: str, n: int, tmp_path, shm: bool):
    out = str(tmp_path / f"sub-{run_id}.json")
    env = dict(os.environ, PYTHONPATH=str(ROOT), **{SHM_ENV: "1" if shm else "0"})
    proc = subprocess.Popen([sys.executable, __file__, endpoint, run_id, str(n), out], env=env)
    deadline = time.monotonic() + 15
    while not os.path.exists(out + ".ready"):
        assert proc.poll() is None, "subscriber process died"
        assert time.monotonic() < deadline, "subscriber process not ready in 15 s"
        time.sleep(0.02)
    return proc, out


def _exchange(router, tmp_path, run_id: str, pub_shm: bool, sub_shm: bool, frames: int = 4, cmds: int = 4, **node_kw):
    """Publish frames and commands to a subscriber process; (publisher node, subscriber records, sent digests)."""
    proc, out = _spawn(router, run_id, frames + cmds, tmp_path, sub_shm)
    try:
        with Node("shm_pub", run_id, outputs=["sim/frame", "control/rotors"], connect=[router], shm=pub_shm, **node_kw) as pub:
            assert pub.wait_matched("sim/frame", 10) and pub.wait_matched("control/rotors", 10), "subscriber never matched"
            sent = {}
            for k in range(frames):
                f = _frame(k)
                pub.publish("sim/frame", f)
                sent[("sim/frame", k)] = _digest(f)
            for k in range(cmds):
                c = _cmd(k)
                pub.publish("control/rotors", c)
                sent[("control/rotors", k)] = _digest(c)
            proc.wait(20)
        assert proc.returncode == 0
        return pub, json.loads(Path(out).read_text()), sent
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _check_intact(got, sent):
    assert len(got) == len(sent), f"received {len(got)} of {len(sent)}"
    for stream, tick, _, digest in got:
        assert digest == sent[(stream, tick)], f"{stream} tick {tick} arrived different"


def test_big_frames_reach_another_process_through_shared_memory_small_commands_do_not(router, tmp_path):
    pub, got, sent = _exchange(router, tmp_path, "shm-on", pub_shm=True, sub_shm=True)
    _check_intact(got, sent)
    assert len(encode(_frame(0))) > SHM_THRESHOLD_BYTES > len(encode(_cmd(0)))
    assert pub.sent_shm["sim/frame"] == 4 and pub.shm_fallbacks["sim/frame"] == 0
    assert pub.sent_shm["control/rotors"] == 0
    assert [via for s, _, via, _ in got if s == "sim/frame"] == [True] * 4  # mapped, not read from TCP
    assert [via for s, _, via, _ in got if s == "control/rotors"] == [False] * 4


def test_a_subscriber_without_shared_memory_gets_the_same_bytes_over_the_network(router, tmp_path):
    """The router -> subscriber link cannot share memory (what another host sees): the router
    reads the buffer and sends the bytes."""
    pub, got, sent = _exchange(router, tmp_path, "shm-sub-off", pub_shm=True, sub_shm=False)
    _check_intact(got, sent)
    assert pub.sent_shm["sim/frame"] == 4
    assert not any(via for *_, via, _ in got)


def test_a_router_without_shared_memory_gets_the_bytes_of_a_shared_memory_put(tmp_path):
    """The publisher -> router link cannot share memory (a router on another host): Zenoh sends
    the buffer's bytes; the subscriber gets them intact."""
    ep = free_loopback_endpoint()
    session = open_router([ep], shm=False)
    try:
        pub, got, sent = _exchange(ep, tmp_path, "shm-router-off", pub_shm=True, sub_shm=True)
    finally:
        session.close()
    _check_intact(got, sent)
    assert pub.sent_shm["sim/frame"] == 4
    assert not any(via for *_, via, _ in got)


def test_shared_memory_off_puts_bytes_and_delivers_the_same(router, tmp_path):
    pub, got, sent = _exchange(router, tmp_path, "shm-off", pub_shm=False, sub_shm=True)
    _check_intact(got, sent)
    assert sum(pub.sent_shm.values()) == 0 and sum(pub.shm_fallbacks.values()) == 0
    assert not any(via for *_, via, _ in got)


def test_a_pool_too_small_for_a_frame_falls_back_to_a_normal_put(router, tmp_path):
    pub, got, sent = _exchange(router, tmp_path, "shm-small", pub_shm=True, sub_shm=True, shm_pool_bytes=64 * 1024)
    _check_intact(got, sent)
    assert pub.sent_shm["sim/frame"] == 0 and pub.shm_fallbacks["sim/frame"] == 4
    assert not any(via for *_, via, _ in got)


def test_an_exhausted_pool_falls_back_without_blocking_and_reuses_freed_buffers(router):
    """A pool of one frame, a burst of 30 frames to a subscriber that does not read: some puts find
    the buffer taken and fall back; none waits; every frame arrives; later the buffer is free again."""
    n = 30
    size = len(encode(_frame(0)))
    with Node("sub", "burst", inputs=["sim/frame"], connect=[router]) as sub, \
            Node("pub", "burst", outputs=["sim/frame"], connect=[router], shm_pool_bytes=size + 4096) as pub:
        assert pub.wait_matched("sim/frame", 10)
        frames = [_frame(k) for k in range(n)]
        t0 = time.perf_counter()
        for f in frames:
            pub.publish("sim/frame", f)
        burst_s = time.perf_counter() - t0
        assert pub.sent_shm["sim/frame"] + pub.shm_fallbacks["sim/frame"] == n
        assert pub.sent_shm["sim/frame"] >= 1 and burst_s < 5.0
        got = [sub.recv(5.0) for _ in range(n)]
        assert [ev.msg.header.tick for ev in got] == list(range(n))
        assert all(_digest(ev.msg) == _digest(f) for ev, f in zip(got, frames))
        assert sub.received_shm["sim/frame"] == pub.sent_shm["sim/frame"]
        # Every receiver has copied its frame out: the one chunk is reclaimed for the next put.
        before = pub.sent_shm["sim/frame"]
        for k in range(3):
            time.sleep(0.2)  # each time after the last frame was copied out: its chunk is reclaimed
            pub.publish("sim/frame", frames[k])
            assert sub.recv(5.0) is not None
        assert pub.sent_shm["sim/frame"] == before + 3


def test_the_switch_sets_zenoh_shared_memory_in_router_and_client_configs(monkeypatch):
    for value, on in (("1", True), ("0", False)):
        monkeypatch.setenv(SHM_ENV, value)
        for mode in ("router", "client"):
            c = zenoh_config(mode)
            assert json.loads(c.get_json("transport/shared_memory/enabled")) is on
            assert json.loads(c.get_json("transport/shared_memory/transport_optimization/enabled")) is False
    monkeypatch.setenv(SHM_ENV, "0")
    assert Node("n", "t").shm is False and Node("n", "t", shm=True).shm is True
    monkeypatch.delenv(SHM_ENV)
    assert shm_enabled() is True
    monkeypatch.setenv(SHM_ENV, "maybe")
    with pytest.raises(ConfigError, match="EVP_SHM"):
        shm_enabled()


def test_bad_pool_settings_are_clear_errors():
    with pytest.raises(ConfigError, match="pool size"):
        ShmPool(pool_bytes=0)
    with pytest.raises(ConfigError, match="threshold"):
        Node("n", "t", shm_threshold_bytes=-1)


if __name__ == "__main__":
    subscriber_main(sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4])
