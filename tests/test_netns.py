"""Services on separate hosts, emulated with Linux network namespaces (docs/multihost.md).

Three namespaces stand for three hosts on one LAN (a bridge in the router's namespace, a veth
pair to each of the others): host R runs the router, host A the sim and the sensors, host B the
trackers, the pgnn, the planner and the controller, each host the commands of its own compose
file (`evplanner compose --only ...`), and the flight client (`evplanner fly --connect`) runs on B.
Every message between A and B crosses two TCP connections to the router at 10.77.0.1; each host
has its own /dev/shm, so shared memory is only ever used within a host, as on real machines.

The lockstep EV flight flown so must equal the single-host one (`evplanner fly --tracker ev`,
threads over loopback Zenoh) and the in-process reference bit for bit: every field of the
FlightResult but `wall_time_s`.

Needs root (CAP_NET_ADMIN and CAP_SYS_ADMIN: `ip netns add`, a bind mount); skipped otherwise.
Whatever happens, the namespaces are deleted and every process in them killed.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import msgspec
import pytest

from evplanner.config import FlightResult
from evplanner.runtime.supervisor import load_compose

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
PY = sys.executable
SUBNET = "10.77.0"
ROUTER = f"tcp/{SUBNET}.1:7447"
HOSTS = {
    "r": ("router",),
    "a": ("sim", "event_sensor", "depth_sensor"),
    "b": ("tracker_ev", "tracker_depth", "pgnn", "planner", "controller"),
}
ADDRESS = {"r": f"{SUBNET}.1", "a": f"{SUBNET}.2", "b": f"{SUBNET}.3"}
FLY = ["fly", "--tracker", "ev", "--json"]
"""The CLI's default flight (pgnn speed, lockstep, the latency model) with event-camera perception."""
WALL_CLOCK = {"wall_time_s"}
"""The FlightResult fields measured on the wall clock (rtf, also wall clock, is the Outcome's, not the result's)."""


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    p = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    if check and p.returncode:
        raise RuntimeError(f"ip {' '.join(args)}: {p.stderr.strip()}")
    return p


class Hosts:
    """The three namespaces, and the processes started in them."""

    def __init__(self, tmp: Path):
        tag = str(os.getpid())
        self.ns = {h: f"evp-{h}-{tag}" for h in HOSTS}
        self.tmp = tmp
        self.procs: list[subprocess.Popen] = []
        self.created: list[str] = []

    def create(self) -> None:
        first = self.ns["r"]
        p = _ip("netns", "add", first, check=False)
        if p.returncode:
            pytest.skip(f"cannot create a network namespace (`ip netns add` needs root / CAP_NET_ADMIN + CAP_SYS_ADMIN): {p.stderr.strip()}")
        self.created.append(first)
        for h in ("a", "b"):
            _ip("netns", "add", self.ns[h])
            self.created.append(self.ns[h])
        r = self.ns["r"]
        _ip("-n", r, "link", "add", "br0", "type", "bridge")
        _ip("-n", r, "addr", "add", f"{ADDRESS['r']}/24", "dev", "br0")
        _ip("-n", r, "link", "set", "br0", "up")
        for h in ("a", "b"):
            # Both ends are created inside the namespaces: nothing is left in ours if this fails half-way.
            _ip("link", "add", "eth0", "netns", self.ns[h], "type", "veth", "peer", "name", f"to-{h}", "netns", r)
            _ip("-n", r, "link", "set", f"to-{h}", "master", "br0")
            _ip("-n", r, "link", "set", f"to-{h}", "up")
            _ip("-n", self.ns[h], "addr", "add", f"{ADDRESS[h]}/24", "dev", "eth0")
            _ip("-n", self.ns[h], "link", "set", "eth0", "up")
        for name in self.ns.values():
            _ip("-n", name, "link", "set", "lo", "up")
        for h in HOSTS:
            (self.tmp / h / "shm").mkdir(parents=True)

    def spawn(self, host: str, command: str, log: str, env: dict[str, str]) -> subprocess.Popen:
        """A compose file's `command` on `host`: in its network namespace, with the host's own /dev/shm,
        in its own process group. `ip netns exec` and the shell exec it: its parent is this process."""
        out = open(self.tmp / host / log, "ab")  # noqa: SIM115 (the child keeps it)
        shm = str(self.tmp / host / "shm")
        cmd = ["ip", "netns", "exec", self.ns[host], "sh", "-c", f'mount --bind "$0" /dev/shm && exec {command}', shm]
        p = subprocess.Popen(cmd, cwd=self.tmp / host, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                             env=env, start_new_session=True)
        out.close()
        self.procs.append(p)
        return p

    def run(self, host: str, argv: list[str], env: dict[str, str], timeout_s: float) -> subprocess.CompletedProcess:
        shm = str(self.tmp / host / "shm")
        cmd = ["ip", "netns", "exec", self.ns[host], "sh", "-c", 'mount --bind "$0" /dev/shm && exec "$@"', shm, *argv]
        return subprocess.run(cmd, cwd=self.tmp / host, capture_output=True, text=True, env=env, timeout=timeout_s)

    def traffic(self, host: str) -> dict[str, int]:
        """The byte and packet counters of the host's link to the LAN (`ip -s link`)."""
        link = json.loads(_ip("-n", self.ns[host], "-s", "-j", "link", "show", "eth0").stdout)[0]["stats64"]
        return {f"{way}_{what}": link[way][what] for way in ("rx", "tx") for what in ("bytes", "packets")}

    def log(self, host: str, name: str) -> str:
        path = self.tmp / host / name
        return path.read_text(errors="replace")[-4000:] if path.exists() else "(none)"

    def close(self) -> None:
        """Stop the services (SIGTERM), then kill whatever is left in the namespaces, then delete them."""
        for p in self.procs:
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + 5.0
        for p in self.procs:
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for name in self.created:
            for _ in range(3):
                pids = [int(x) for x in _ip("netns", "pids", name, check=False).stdout.split()]
                if not pids:
                    break
                for pid in pids:
                    try:
                        os.kill(pid, signal.SIGKILL)
                    except ProcessLookupError:
                        pass
                time.sleep(0.2)
        for p in self.procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
            p.wait()
        for name in reversed(self.created):
            _ip("netns", "del", name, check=False)
        self.created.clear()


@pytest.fixture
def hosts(tmp_path):
    if shutil.which("ip") is None:
        pytest.skip("no `ip` command (iproute2): cannot make network namespaces")
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root (CAP_NET_ADMIN, CAP_SYS_ADMIN); not root here")
    h = Hosts(tmp_path)
    try:
        h.create()
        yield h
    finally:
        h.close()
    left = set(_ip("netns", "list", check=False).stdout.split()) & set(h.ns.values())
    assert not left, f"namespaces left behind: {left}"


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("EVP_", "EVPLANNER_"))}
    env["PATH"] = str(Path(PY).parent) + os.pathsep + env.get("PATH", "")
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))
    return {**env, **extra}


def _evplanner(*args: str) -> list[str]:
    return [PY, "-m", "evplanner", *args]


def _result(report: dict) -> dict:
    """The FlightResult fields of a `fly --json` report (decoded through the Struct: every field is there, with its type)."""
    lat = report["detection_latency_ms"]  # the report holds it once, nested
    flat = {**report, "detection_latency_ms_p50": lat["p50"], "detection_latency_ms_p99": lat["p99"]}
    result = msgspec.convert({f: flat[f] for f in FlightResult.__struct_fields__}, FlightResult)
    return {k: v for k, v in msgspec.structs.asdict(result).items() if k not in WALL_CLOCK}


WAIT_READY = """
import sys, time
from evplanner.bus.node import Node
from evplanner.messages import SpeedRequest
node = Node("probe", sys.argv[1], connect=[sys.argv[2]], connect_timeout_s=60).open()
node.wait_alive(sys.argv[3].split(","), timeout_s=90)
deadline = time.monotonic() + 60
while node.query("pgnn/speed", SpeedRequest(depth_m=4.0), 0.5) is None:
    if time.monotonic() > deadline:
        sys.exit("the pgnn service did not answer")
node.close()
"""
"""From host B, through the router: every service alive (its liveliness token), and the pgnn answering
(it is alive before its models are loaded; Pipeline waits the same way), so the planner's lockstep
query cannot time out onto the fixed speed. One client instead of a readiness probe per process
(a probe is a Python start-up a second: on a small, shared machine they starve the services)."""


def test_three_hosts_fly_the_single_host_lockstep_flight_bit_for_bit(hosts, tmp_path):
    run = f"netns{os.getpid()}"
    t0 = time.monotonic()
    specs = {}
    for h, names in HOSTS.items():  # one compose file per host, from the table
        path = tmp_path / h / "compose.yaml"
        p = subprocess.run(_evplanner("compose", "--only", ",".join(names), "-o", str(path)), capture_output=True, text=True, env=_env(), timeout=60)
        assert p.returncode == 0, p.stderr
        specs[h] = load_compose(path)
        assert [s.name for s in specs[h]] == list(names) and all(not s.depends_on for s in specs[h])
    # Each host runs its file's commands as they stand (what `evplanner up -f compose.yaml` starts there),
    # with EVP_ROUTER the router's LAN address; the services stop themselves if this test dies.
    for h in HOSTS:  # the router first
        env = _env(EVP_RUN=run, EVP_ROUTER=ROUTER, EVPLANNER_PARENT_PID=str(os.getpid()), **({"EVP_INSECURE": "1"} if h == "r" else {}))
        for s in specs[h]:
            hosts.spawn(h, s.command, f"{s.name}.log", {**env, **s.environment})
    p = hosts.run("b", [PY, "-c", WAIT_READY, run, ROUTER, ",".join(n for names in HOSTS.values() for n in names if n != "router")], _env(), 180)
    assert p.returncode == 0, p.stderr[-2000:] + _logs(hosts)
    assert "without TLS or authentication" in hosts.log("r", "router.log")
    t_ready = time.monotonic() - t0

    before = {h: hosts.traffic(h) for h in ("a", "b")}
    p = hosts.run("b", _evplanner(*FLY, "--connect", ROUTER, "--run-id", run), _env(), 120)
    assert p.returncode == 0, f"fly across the namespaces failed: {p.stderr[-3000:]}" + _logs(hosts)
    three_hosts = json.loads(p.stdout)
    t_flight = time.monotonic() - t0 - t_ready
    moved = {h: {k: v - before[h][k] for k, v in hosts.traffic(h).items()} for h in ("a", "b")}
    # The sensors' output and the states leave A, and reach B, over the wire (no shared memory between hosts).
    assert moved["a"]["tx_bytes"] > 1e6 and moved["b"]["rx_bytes"] > 1e6, moved

    # A and B share a LAN, but the services are Zenoh clients: each host's only TCP connections are to the router.
    for h in ("a", "b"):
        ss = hosts.run(h, ["ss", "-tnH", "state", "established"], _env(), 30).stdout.splitlines() if shutil.which("ss") else []
        assert all(line.split()[-1] == f"{ADDRESS['r']}:7447" for line in ss if line.strip()), ss
        assert len(ss) >= len(HOSTS[h]) or not shutil.which("ss"), ss

    single = subprocess.run(_evplanner(*FLY), capture_output=True, text=True, env=_env(), cwd=tmp_path, timeout=120)
    assert single.returncode == 0, single.stderr[-3000:]
    single_host = json.loads(single.stdout)
    ref = subprocess.run(_evplanner(*FLY, "--in-process"), capture_output=True, text=True, env=_env(), cwd=tmp_path, timeout=120)
    assert ref.returncode == 0, ref.stderr[-3000:]
    in_process = json.loads(ref.stdout)

    assert three_hosts["clock"] == single_host["clock"] == "lockstep" and three_hosts["reproducible"]
    assert three_hosts["success"] and three_hosts["tracker"] == "ev" and three_hosts["velocity_model"] == "pgnn"
    assert not three_hosts["velocity_fallback"] and three_hosts["detections_used"] > 0
    got, want = _result(three_hosts), _result(single_host)
    assert got == want, {k: (got[k], want[k]) for k in got if got[k] != want[k]}
    assert got == _result(in_process)
    print(f"ready after {t_ready:.1f} s, flight {t_flight:.1f} s; energy {got['energy_j']!r} J, {got['detections_used']} detections; "
          f"host A sent {moved['a']['tx_bytes'] / 1e6:.1f} MB ({moved['a']['tx_packets']} packets) and received {moved['a']['rx_bytes'] / 1e6:.1f} MB, host B received "
          f"{moved['b']['rx_bytes'] / 1e6:.1f} MB and sent {moved['b']['tx_bytes'] / 1e6:.2f} MB")


def _logs(hosts: Hosts) -> str:
    return "".join(f"\n--- {h}/{n}.log:\n{hosts.log(h, n + '.log')}" for h, names in HOSTS.items() for n in names)
