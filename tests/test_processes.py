"""Services as OS processes: recorder crash recovery, router sockets, the supervisor."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path


from evplanner.bus import Node
from evplanner.bus.router import free_loopback_endpoint, open_router
from evplanner.flight import FlightConfig
from evplanner.messages import Header, RotorCommand
from evplanner.pipeline import attached_fly
from evplanner.recording import info, read_messages, recover

REPO = Path(__file__).resolve().parents[1]


def _service(name: str, *args: str, env=None) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", f"services.{name}", *args], cwd=REPO, env={**os.environ, **(env or {})},
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True,
    )


def test_recorder_killed_mid_flight_loses_at_most_the_last_second(tmp_path):
    ep = free_loopback_endpoint()
    router = open_router([ep])
    out = tmp_path / "crash.mcap"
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
        router.close()
    assert not info(out)["complete"]  # the writer never finished the file
    fixed = tmp_path / "fixed.mcap"
    recover(out, fixed)
    assert info(fixed)["complete"]
    got = {m.decoded().header.seq for m in read_messages(fixed)}
    must_have = {seq for seq, t in sent if t < kill_time - 1.0}
    assert len(must_have) > 200
    assert must_have <= got, f"lost {len(must_have - got)} messages older than 1 s before the kill"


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


def _pids_of_run(run: str) -> list[int]:
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                continue
            if f"--run {run}" in cmd:
                pids.append(int(d.name))
    return pids


def test_supervisor_restarts_a_killed_service_and_stops_everything(tmp_path):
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
        os.kill(old, signal.SIGKILL)
        t_kill = time.time()
        while time.time() < t_kill + 10:
            p = _state(state_file)["processes"]["sim"]
            if p["pid"] not in (None, old) and p["running"]:
                break
            time.sleep(0.02)
        restarted_after_s = time.time() - t_kill
        assert restarted_after_s < 2.0
        outcome = attached_fly(run, ep, FlightConfig(), "lockstep")  # the pipeline carries on
        assert outcome.result.success
        children = _pids_of_run(run)
        assert len(children) >= 5
        sup.send_signal(signal.SIGINT)
        t_stop = time.time()
        sup.wait(10)
        assert time.time() - t_stop < 5.0
        time.sleep(0.2)
        assert _pids_of_run(run) == []  # no orphans
    finally:
        if sup.poll() is None:
            os.killpg(sup.pid, signal.SIGKILL)
        for pid in _pids_of_run(run):
            os.kill(pid, signal.SIGKILL)
