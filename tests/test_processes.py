"""Services as OS processes: recorder crash recovery and file splitting, router sockets, the supervisor."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path


import numpy as np
import pytest

from helpers import cli, pids_of_run
from evplanner.bus import Node
from evplanner.bus.router import free_loopback_endpoint, open_router
from evplanner.dataflow.flight import FlightConfig
from evplanner.messages import Array, DepthFrame, Header, RecorderStatus, Reset, RotorCommand
from evplanner.io.observers import unused_path
from evplanner.runtime.pipeline import attached_fly
from evplanner.io.recording import info, read_messages
from evplanner.world.camera import Intrinsics

REPO = Path(__file__).resolve().parents[1]


def _service(name: str, *args: str, env=None) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", f"services.{name}", *args], cwd=REPO, env={**os.environ, **(env or {})},
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True,
    )


def _kill_group(proc: subprocess.Popen | None) -> None:
    if proc is not None and proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)


def test_recorder_killed_mid_flight_loses_at_most_the_last_second(tmp_path):
    """A killed recorder leaves `<name>.part`, never a half file under the final name, and
    `evplanner recover X.mcap.part -o X.mcap` salvages all but the last second."""
    ep = free_loopback_endpoint()
    router = open_router([ep])
    out = tmp_path / "crash.mcap"
    part = tmp_path / "crash.mcap.part"
    rec = _service("recorder", "--run", "crash", "--connect", ep, "--output", str(out), "--flush-interval", "0.5")
    try:
        with Node("pub", "crash", outputs=["control/rotors"], connect=[ep]) as pub:
            pub.wait_alive(["recorder"], timeout_s=30)
            time.sleep(0.3)
            sent = []  # (seq, wall time)
            t_end = time.time() + 3.0
            k = 0
            while time.time() < t_end:
                seq = pub.publish("control/rotors", RotorCommand(header=Header(stamp_s=k / 200, tick=k), omega_cmd_rad_s=[380.0] * 4, saturated=False))
                sent.append((seq, time.time()))
                k += 1
                time.sleep(0.005)
            kill_time = time.time()
            os.killpg(rec.pid, signal.SIGKILL)
            rec.wait(5)
    finally:
        _kill_group(rec)
        router.close()
    assert not out.exists()  # no half file under the final name
    assert not info(part)["complete"]  # the writer never finished the file
    r = cli("recover", str(part), "-o", str(out), cwd=REPO)
    assert r.returncode == 0, r.stderr
    assert info(out)["complete"]
    got = {m.decoded().header.seq for m in read_messages(out) if m.topic.endswith("control/rotors")}
    must_have = {seq for seq, t in sent if t < kill_time - 1.0}
    assert len(must_have) > 200
    assert must_have <= got, f"lost {len(must_have - got)} messages older than 1 s before the kill"


def test_unused_path_avoids_a_name_whose_part_file_exists(tmp_path):
    (tmp_path / "a.mcap.part").write_bytes(b"")  # a killed recorder's, still to be recovered
    assert unused_path(str(tmp_path / "a.mcap")) == str(tmp_path / "a.1.mcap")
    (tmp_path / "a.1.mcap").write_bytes(b"")
    assert unused_path(str(tmp_path / "a.mcap")) == str(tmp_path / "a.2.mcap")
    assert unused_path(str(tmp_path / "b.mcap")) == str(tmp_path / "b.mcap")


def _statuses(node: Node, n: int, timeout_s: float = 30.0) -> list[RecorderStatus]:
    got, deadline = [], time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        ev = node.recv(0.2)
        if ev is not None:
            got.append(ev.msg)
    assert len(got) == n, f"{len(got)} of {n} statuses: {got}"
    return got


def _stop(rec: subprocess.Popen) -> str:
    os.killpg(rec.pid, signal.SIGTERM)
    out, _ = rec.communicate(timeout=30)
    assert rec.returncode == 0, out.decode(errors="replace")
    return out.decode(errors="replace")


def test_recorder_splits_by_flight_and_announces_each_file(tmp_path):
    ep = free_loopback_endpoint()
    router = open_router([ep])
    run = "split"
    rec = None
    try:
        with Node("pub", run, outputs=["ctl/reset", "control/rotors"], connect=[ep]) as pub, \
                Node("watch", run, inputs=["rec/status"], connect=[ep]) as watch:
            rec = _service("recorder", "--run", run, "--connect", ep, "--output", str(tmp_path / "fl.mcap"), "--split", "flight")
            pub.wait_alive(["recorder"], timeout_s=30)
            statuses = _statuses(watch, 1)  # the first file opens at start
            for flight in range(2):
                seq = pub.publish("ctl/reset", Reset(header=Header(stamp_s=0.0, tick=0), run_id=run, config=FlightConfig(seed=flight)))
                assert seq == flight
                statuses += _statuses(watch, 1 if flight == 0 else 2)  # (a new file,) the reset recorded
                for k in range(5 + flight):
                    pub.publish("control/rotors", RotorCommand(header=Header(stamp_s=k / 240, tick=k, flight=seq), omega_cmd_rad_s=[380.0] * 4, saturated=False))
            time.sleep(0.5)
            log = _stop(rec)
    finally:
        _kill_group(rec)
        router.close()
    f0, f1 = str(tmp_path / "fl_0.mcap"), str(tmp_path / "fl_1.mcap")
    assert [(s.path, s.flight, s.flight_index) for s in statuses] == [(f0, -1, -1), (f0, 0, 0), (f1, -1, -1), (f1, 1, 0)]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fl_0.mcap", "fl_1.mcap"]  # no .part left, nothing else
    for path, flight, rotors in ((f0, 0, 5), (f1, 1, 6)):
        rep = info(path)
        assert rep["complete"]
        assert f"flight/{flight}" in rep["metadata"] and len([k for k in rep["metadata"] if k.startswith("flight/")]) == 1
        msgs = [m.decoded() for m in read_messages(path)]
        assert [m.header.seq for m in msgs if isinstance(m, Reset)] == [flight]
        assert [m.header.tick for m in msgs if isinstance(m, RotorCommand)] == list(range(rotors))
        assert {m.path for m in msgs if isinstance(m, RecorderStatus)} == {path}  # its own statuses went into the file they name
        assert f"recording evp/{run}/** to {path}" in log


def test_recorder_max_size_starts_a_new_file_once_the_current_one_passes_it(tmp_path):
    ep = free_loopback_endpoint()
    router = open_router([ep])
    run = "sized"
    limit, n_frames = 200_000, 15
    rng = np.random.default_rng(0)
    intr = Intrinsics(fx=100.0, fy=100.0, cx=50.0, cy=50.0, width_px=100, height_px=100)
    frame_bytes = 100 * 100 * 4
    rec = None
    try:
        with Node("pub", run, outputs=["sensor/depth"], connect=[ep]) as pub, Node("watch", run, inputs=["rec/status"], connect=[ep]) as watch:
            rec = _service("recorder", "--run", run, "--connect", ep, "--output", str(tmp_path / "big.mcap"), "--max-size", str(limit / 1e6))
            pub.wait_alive(["recorder"], timeout_s=30)
            statuses = _statuses(watch, 1)
            for k in range(n_frames):
                depth = rng.integers(0, 256, frame_bytes, dtype=np.uint8).view(np.uint16).reshape(100, 200)  # incompressible
                pub.publish("sensor/depth", DepthFrame(header=Header(stamp_s=k / 30, tick=k), depth_mm=Array.of(depth), intrinsics=intr,
                                                       camera_pos_m=(0.0, 0.0, 1.5), camera_quat_xyzw=(0.0, 0.0, 0.0, 1.0)))
                time.sleep(0.02)
            time.sleep(0.5)
            _stop(rec)
            statuses += [ev.msg for ev in iter(lambda: watch.recv(0.5), None)]
    finally:
        _kill_group(rec)
        router.close()
    files = sorted(tmp_path.glob("big_*.mcap"), key=lambda p: int(p.stem.split("_")[1]))
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in files)  # no .part left
    assert [p.name for p in files] == ["big_0.mcap", "big_1.mcap", "big_2.mcap"]  # 15 frames of 40 kB, past 200 kB after 5
    assert [s.path for s in statuses] == [str(p) for p in files]  # one status per file opened, in order
    ticks = []
    for p in files:
        assert info(p)["complete"]
        ticks.append([m.decoded().header.tick for m in read_messages(p) if m.topic.endswith("sensor/depth")])
    assert ticks == [[0, 1, 2, 3, 4], [5, 6, 7, 8, 9], [10, 11, 12, 13, 14]]  # every frame once, in order
    for p in files[:-1]:  # each closed file passed the limit by less than one frame (+ its summary)
        assert limit <= p.stat().st_size < limit + frame_bytes + 20_000, (p, p.stat().st_size)


def _listening_sockets(pid: int) -> list[tuple[str, int]]:
    """(address, port) of TCP/UDP sockets in LISTEN (or bound, for UDP) state owned by pid."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out = []
    for table, listen_state in (("tcp", "0A"), ("tcp6", "0A"), ("udp", "07"), ("udp6", "07")):
        for line in Path(f"/proc/net/{table}").read_text().splitlines()[1:]:
            f = line.split()
            if f[9] in inodes and f[3] == listen_state:
                addr, port = f[1].split(":")
                out.append((addr, int(port, 16)))
    return out


def test_router_listens_on_loopback_only_by_default():
    env = {k: v for k, v in os.environ.items() if not k.startswith("EVPLANNER_ZENOH")}
    proc = subprocess.Popen([sys.executable, "-m", "services.router"], cwd=REPO, env=env, start_new_session=True)
    try:
        deadline = time.time() + 20
        socks = []
        while time.time() < deadline and not any(p == 7447 for _, p in socks):
            time.sleep(0.2)
            socks = _listening_sockets(proc.pid)
        assert any(p == 7447 for _, p in socks), socks
        loopback = {"0100007F", "00000000000000000000000001000000"}
        assert all(addr in loopback for addr, _ in socks), socks  # no 0.0.0.0, no multicast scouting socket
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(10)


def _state(path: Path) -> dict:
    for _ in range(50):
        try:
            return json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            time.sleep(0.05)
    raise AssertionError("no supervisor state")


def _ps_json(state_file: Path) -> dict:
    r = cli("ps", "--json", "--state", str(state_file), cwd=REPO)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


@pytest.mark.slow
def test_supervisor_restarts_a_killed_service_and_stops_everything(tmp_path):
    """The restart delay is read from the supervisor's own clock (exit seen -> restart started),
    so it does not include our polling; the backoff is 1 s and a loaded 2-core machine adds up to
    a second or two of scheduling."""
    ep = free_loopback_endpoint()
    run = f"sup{os.getpid()}"
    state_file = tmp_path / "state.json"
    env = {**os.environ, "EVP_RUN": run, "EVP_ROUTER": ep, "EVPLANNER_UP_STATE": str(state_file), "EVP_RECORDINGS": str(tmp_path)}
    sup = subprocess.Popen(
        [sys.executable, "-m", "evplanner", "up", "-f", "compose.yaml", "--logs", str(tmp_path / "logs"), "--quiet"],
        cwd=REPO, env=env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )
    try:
        deadline = time.time() + 90
        while time.time() < deadline:
            st = _state(state_file) if state_file.exists() else None
            if st and all(p["ready"] for p in st["processes"].values()):
                break
            time.sleep(0.2)
        else:
            raise AssertionError(f"pipeline never ready: {st}")
        old = st["processes"]["sim"]["pid"]
        t_before_kill = time.time()
        os.kill(old, signal.SIGKILL)
        while time.time() < t_before_kill + 20:
            p = _state(state_file)["processes"]["sim"]
            if p["pid"] not in (None, old) and p["running"]:
                break
            time.sleep(0.05)
        else:
            raise AssertionError(f"sim not restarted: {p}")
        events = p["events"]
        exit_seen = next(t for t, e in events if e.startswith("exited") and t >= t_before_kill)
        restarted = next(t for t, e in events if e.startswith("started") and t > exit_seen)
        assert exit_seen - t_before_kill < 3.0  # the supervisor noticed the death promptly
        assert 0.9 <= restarted - exit_seen <= 3.0  # the 1 s backoff, as the supervisor itself timed it
        assert p["started_unix"] == restarted and p["exited_unix"] == exit_seen
        ps = _ps_json(state_file)["processes"]
        assert {n: q["restarts"] for n, q in ps.items()} == {n: int(n == "sim") for n in st["processes"]}
        assert ps["sim"]["state"] == "running" and ps["sim"]["pid"] == p["pid"]
        flown = attached_fly(run, ep, FlightConfig(), "lockstep")  # the pipeline carries on
        assert flown.outcome.result.success
        first_file = str(tmp_path / f"{run}_0.mcap")  # the endless recorder splits by flight
        assert (flown.recording.path, flown.recording.flight, flown.recording.flight_index) == (first_file, flown.outcome.header.flight, 0)
        children = pids_of_run(run)
        assert len(children) >= 5
        sup.send_signal(signal.SIGINT)
        t_stop = time.time()
        sup.wait(10)
        assert time.time() - t_stop < 5.0
        time.sleep(0.2)
        assert pids_of_run(run) == []  # no orphans
        after = _ps_json(state_file)["processes"]
        assert {q["state"] for q in after.values()} == {"stopped"} and not any(q["ready"] for q in after.values())
        flights = sorted(tmp_path.glob(f"{run}_*.mcap"))
        assert [f.name for f in flights] == [f"{run}_0.mcap"] and not list(tmp_path.glob("*.part"))  # the recorder split by flight
        assert "flight/0" in info(flights[0])["metadata"]
    finally:
        if sup.poll() is None:
            os.killpg(sup.pid, signal.SIGKILL)
        for pid in pids_of_run(run):
            os.kill(pid, signal.SIGKILL)
