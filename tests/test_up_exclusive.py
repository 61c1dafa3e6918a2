"""One supervisor per pipeline, and no orphans: real `evplanner up` processes on real
compose files, a real router and its port.

A second `up` on the same state file, run or router port refuses in one line naming the running
one's pid and leaves it alone; SIGHUP, SIGTERM and SIGINT to `up` stop every process and free the
port; a SIGKILLed `up`'s processes die with it (parent-death signal) and `ps` calls its state
file stale, which the next `up` clears.
"""

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from helpers import cli, pids_of_run
from evplanner.bus.router import free_loopback_endpoint
from evplanner.dataflow.flight import FlightConfig
from evplanner.runtime.pipeline import attached_fly
from evplanner.runtime.up import wait_ready

REPO = Path(__file__).resolve().parents[1]
STOP_S = 10.0
"""A signal to `up` leaves no process of its pipeline alive within this."""

LIGHT = """
processes:
  router:
    command: python -m services.router --listen EP --run RUN
    availability: {restart: on_failure, backoff_seconds: 1}
    readiness_probe: {exec: {command: 'python -m evplanner alive router --run RUN --connect EP'}, period_seconds: 0.5, timeout_seconds: 10}
  worker:
    command: python -c 'import time; time.sleep(600)' --run RUN
    depends_on: {router: {condition: process_healthy}}
"""
"""A router and a plain process: what the signal tests need, without a whole pipeline's start-up."""

STUBBORN = """
processes:
  stubborn:
    command: python -c 'import pathlib, signal, sys, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); pathlib.Path(sys.argv[1]).touch(); time.sleep(600)' HERE/ignoring --run RUN
    readiness_probe: {exec: {command: 'test -f HERE/ignoring'}, period_seconds: 0.2, timeout_seconds: 5}
"""
"""A process that ignores SIGTERM, so it outlives a SIGKILLed supervisor (its parent-death signal is
SIGTERM). It is ready once it ignores it: a SIGTERM that came while Python was still starting would
kill it, and the dead child would still look alive to `kill(pid, 0)` until init reaps it."""


def _env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("EVPLANNER_UP_STATE", "EVP_RUN", "EVP_ROUTER", "EVP_RECORDINGS")}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))
    return {**env, **extra}


def _port_free(endpoint: str) -> bool:
    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, int(port)))
        except OSError:
            return False
        s.listen()  # a listener, as the router's was
    return True


def _start_ticks(pid: int) -> int | None:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return int(stat[stat.rindex(")") + 2:].split()[19])


class _Up:
    """A real `evplanner up` on `compose` (RUN, EP and HERE, its folder, replaced) with its own state file, run and port."""

    def __init__(self, tmp_path: Path, name: str, compose: str | Path, run: str, endpoint: str, state: Path):
        self.run, self.endpoint, self.state = run, endpoint, state
        self.dir = tmp_path / name
        self.dir.mkdir(parents=True, exist_ok=True)
        if isinstance(compose, str):
            path = self.dir / "compose.yaml"
            path.write_text(compose.replace("RUN", run).replace("EP", endpoint).replace("HERE", str(self.dir)))
            compose = path
        self.compose = compose
        self.logs = self.dir / "logs"
        self.env = _env(EVP_RUN=run, EVP_ROUTER=endpoint, EVPLANNER_UP_STATE=str(state), EVP_RECORDINGS=str(self.dir))

    def start(self) -> "_Up":
        self.proc = subprocess.Popen([sys.executable, "-m", "evplanner", "up", "-f", str(self.compose), "--logs", str(self.logs), "--quiet"],
                                     cwd=REPO, env=self.env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        return self

    def once(self, timeout: float = 90) -> subprocess.CompletedProcess:
        """`up` run to its end (a refused one exits at once)."""
        return subprocess.run([sys.executable, "-m", "evplanner", "up", "-f", str(self.compose), "--logs", str(self.logs), "--quiet"],
                              cwd=REPO, env=self.env, capture_output=True, text=True, timeout=timeout, start_new_session=True)

    def ps(self, *args: str) -> subprocess.CompletedProcess:
        return cli("ps", "--state", str(self.state), *args, cwd=REPO, env=dict.fromkeys(("EVPLANNER_UP_STATE", "EVP_RUN", "EVP_ROUTER", "EVP_RECORDINGS")))

    def ps_json(self) -> dict:
        r = self.ps("--json")
        assert r.returncode == 0, r.stderr
        return json.loads(r.stdout)

    def wait_ready(self, timeout_s: float = 240.0) -> dict:  # the whole pipeline: torch in two services, 13 processes
        return wait_ready(self.state, timeout_s, self.proc, self.logs)

    def close(self) -> None:
        if getattr(self, "proc", None) is not None and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(10)
        for pid in pids_of_run(self.run):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


@pytest.fixture
def ups(tmp_path):
    made: list[_Up] = []

    def make(name: str, compose: str | Path = LIGHT, run: str | None = None, endpoint: str | None = None, state: Path | None = None) -> _Up:
        u = _Up(tmp_path, name, compose, run or f"x{os.getpid()}{name}", endpoint or free_loopback_endpoint(), state or tmp_path / name / "state.json")
        made.append(u)
        return u

    yield make
    for u in made:
        u.close()


def _gone_within(pids: dict[int, int | None], run: str, timeout_s: float) -> float:
    """Seconds until none of `pids` (pid -> start ticks) runs and nothing names `--run RUN`; fails after `timeout_s`."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        alive = [p for p, t in pids.items() if _start_ticks(p) is not None and _start_ticks(p) == t]
        if not alive and not pids_of_run(run):
            return time.monotonic() - t0
        time.sleep(0.1)
    raise AssertionError(f"still alive {timeout_s:.0f} s on: {alive} {pids_of_run(run)}")


def _pids(st: dict) -> dict[int, int | None]:
    return {p["pid"]: _start_ticks(p["pid"]) for p in st["processes"].values() if p["pid"]}


def _one_line(r: subprocess.CompletedProcess) -> str:
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    return lines[0]


def _view(st: dict) -> dict:
    return {"supervisor_pid": st["supervisor_pid"], "alive": st["supervisor_alive"],
            "processes": {n: (p["pid"], p["state"], p["ready"], p["restarts"], p.get("start_ticks")) for n, p in st["processes"].items()}}


@pytest.mark.slow
@pytest.mark.timeout(600)  # the whole pipeline's start takes minutes on a loaded 2-core machine
def test_a_second_up_on_the_same_state_file_port_or_run_refuses_and_the_first_keeps_flying(ups, tmp_path):
    first = ups("first", REPO / "compose.yaml").start()
    before = first.wait_ready()
    seconds = {  # each shares one thing with the first, and nothing else
        "state file": ups("same_state", REPO / "compose.yaml", state=first.state),
        "tcp port": ups("same_port", REPO / "compose.yaml", endpoint=first.endpoint),
        "run": ups("same_run", REPO / "compose.yaml", run=first.run),
    }
    for what, second in seconds.items():
        r = second.once()
        line = _one_line(r)
        assert r.returncode == 3, (what, r.stderr)
        assert line.startswith(f"evplanner: error: evplanner up pid {first.proc.pid} already runs the pipeline of {what}"), line
        assert not second.logs.exists()  # it started nothing
        assert pids_of_run(second.run) == [] or second.run == first.run
        if what != "state file":
            assert not second.state.exists()
        assert first.proc.poll() is None
    after = first.ps_json()
    assert _view(after) == _view(before)  # the first's processes untouched, its state file still its own
    flown = attached_fly(first.run, first.endpoint, FlightConfig(), "lockstep")
    assert flown.outcome.result.success
    assert flown.recording.path == str(first.dir / f"{first.run}_0.mcap")

    pids = _pids(first.ps_json())
    assert len(pids) == len(before["processes"]) == 13
    os.kill(first.proc.pid, signal.SIGHUP)  # what closing its terminal sends
    took = _gone_within(pids, first.run, STOP_S)
    assert first.proc.wait(STOP_S) == 0
    assert _port_free(first.endpoint)
    # its recorder finished the flight's file (a stop, not a kill), and no second recorder wrote one
    assert sorted(p.name for p in first.dir.glob("*.mcap*")) == [f"{first.run}_0.mcap"]
    print(f"SIGHUP: {len(pids)} services gone in {took:.2f} s")


@pytest.mark.parametrize("sig", [signal.SIGHUP, signal.SIGTERM, signal.SIGINT], ids=lambda s: signal.Signals(s).name)
def test_a_signal_to_up_stops_every_process_and_frees_the_port(ups, sig):
    up = ups("one").start()
    pids = _pids(up.wait_ready(60))
    assert len(pids) == 2 and not _port_free(up.endpoint)
    os.kill(up.proc.pid, sig)
    took = _gone_within(pids, up.run, STOP_S)
    assert up.proc.wait(STOP_S) == 0
    assert _port_free(up.endpoint)
    st = up.ps_json()
    assert not st["supervisor_alive"] and not st["supervisor_stale"]
    assert {n: p["state"] for n, p in st["processes"].items()} == {"router": "stopped", "worker": "stopped"}
    print(f"{signal.Signals(sig).name}: gone in {took:.2f} s")


def test_a_killed_ups_processes_die_with_it_ps_says_stale_and_the_next_up_starts_cleanly(ups):
    up = ups("one").start()
    pids = _pids(up.wait_ready(60))
    os.kill(up.proc.pid, signal.SIGKILL)  # no chance to stop anything itself
    up.proc.wait(5)
    took = _gone_within(pids, up.run, STOP_S)  # their parent-death signal
    assert _port_free(up.endpoint)
    r = up.ps()
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines()[0].startswith(f"stale: supervisor pid {up.proc.pid} is not running"), r.stdout
    st = up.ps_json()
    assert st["supervisor_stale"] and not st["supervisor_alive"]
    assert not any(p["running"] or p["ready"] or p["pid"] for p in st["processes"].values())
    again = ups("again", run=up.run, endpoint=up.endpoint, state=up.state).start()
    st = again.wait_ready(60)
    assert st["supervisor_alive"] and not st["supervisor_stale"] and set(_pids(st)).isdisjoint(pids)
    assert again.ps().stdout.splitlines()[0] == f"supervisor pid {again.proc.pid} running"
    os.kill(again.proc.pid, signal.SIGINT)
    assert again.proc.wait(STOP_S) == 0
    assert b"cleared the stale state of supervisor pid" in again.proc.stderr.read()
    from evplanner.runtime.supervisor import claims_dir

    port = up.endpoint.rsplit(":", 1)[1]
    left = [p for p in (claims_dir() / f"run-{up.run}.lock", claims_dir() / f"tcp-{port}.lock", up.state.with_name("state.json.lock")) if p.exists()]
    assert left == []  # a stopped up removes its lock files, and one took over the killed one's
    print(f"SIGKILL: its processes gone in {took:.2f} s")


def test_a_stale_state_file_whose_process_still_runs_is_not_cleared(ups):
    up = ups("one", STUBBORN).start()
    pid = up.wait_ready(60)["processes"]["stubborn"]["pid"]
    os.kill(up.proc.pid, signal.SIGKILL)
    up.proc.wait(5)
    time.sleep(1.0)
    os.kill(pid, 0)  # it ignored its parent-death SIGTERM
    r = up.ps()
    assert r.stdout.splitlines()[0] == f"stale: supervisor pid {up.proc.pid} is not running (it did not stop its processes; still running: stubborn)"
    assert up.ps_json()["processes"]["stubborn"]["pid"] == pid  # really alive: listed as running
    kept = up.state.read_bytes()
    r = ups("again", STUBBORN, run=up.run, state=up.state).once()
    assert r.returncode == 3 and f"supervisor pid {up.proc.pid} is not running) but its stubborn (pid {pid}) still run" in _one_line(r)
    assert up.state.read_bytes() == kept
    os.kill(pid, signal.SIGKILL)


def test_ps_does_not_take_a_reused_pid_for_the_supervisor_or_its_process(tmp_path):
    me, ticks = os.getpid(), _start_ticks(os.getpid())  # alive, but not the process that started at ticks - 1
    state = tmp_path / "state.json"
    state.write_text(json.dumps({"supervisor_pid": me, "supervisor_start_ticks": ticks - 1, "started_unix": 0, "updated_unix": 0,
                                 "processes": {"sim": {"pid": me, "start_ticks": ticks - 1, "state": "running", "running": True, "ready": True,
                                                       "restarts": 0, "exit_code": None, "events": []}}}))
    r = cli("ps", "--state", str(state), cwd=REPO)
    assert r.stdout.splitlines()[0] == f"stale: supervisor pid {me} is not running (it did not stop its processes; none of them runs)"
    st = json.loads(cli("ps", "--json", "--state", str(state), cwd=REPO).stdout)
    assert (st["processes"]["sim"]["state"], st["processes"]["sim"]["pid"], st["processes"]["sim"]["ready"]) == ("exited", None, False)


def test_up_refuses_a_router_port_another_process_listens_on(ups):
    up = ups("one")
    host, port = up.endpoint.split("/", 1)[1].rsplit(":", 1)
    with socket.socket() as s:
        s.bind((host, int(port)))
        s.listen()
        r = up.once()
    assert r.returncode == 3
    assert _one_line(r).startswith(f"evplanner: error: router router: its endpoint {up.endpoint} is in use by pid {os.getpid()} ("), r.stderr
    assert not up.logs.exists() and not up.state.exists() and pids_of_run(up.run) == []


def test_a_router_whose_port_is_taken_while_it_restarts_stops_the_up(ups):
    # A 5 s backoff: the test takes the port in it even on a loaded machine (1 s is a race).
    up = ups("one", LIGHT.replace("backoff_seconds: 1", "backoff_seconds: 5")).start()
    st = up.wait_ready(60)
    host, port = up.endpoint.split("/", 1)[1].rsplit(":", 1)
    os.kill(st["processes"]["router"]["pid"], signal.SIGKILL)
    with socket.socket() as s:  # taken within the backoff, before the router restarts
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        deadline = time.monotonic() + 5
        while True:
            try:
                s.bind((host, int(port)))
                break
            except OSError:
                assert time.monotonic() < deadline
                time.sleep(0.02)
        s.listen()
        assert up.proc.wait(20) == 3
        err = up.proc.stderr.read().decode().strip().splitlines()
        assert err[-1].startswith(f"evplanner: error: router router: its endpoint {up.endpoint} is in use by pid {os.getpid()} "), err
        assert err[-1].endswith("; stopped everything")
        assert pids_of_run(up.run) == []
    st = up.ps_json()
    assert st["processes"]["router"]["state"] == "failed" and st["processes"]["worker"]["state"] == "stopped"


def test_closing_ups_terminal_stops_every_process(ups):
    """The real thing behind SIGHUP: `up` runs on a terminal (it echoes the services' output there)
    and the terminal goes away; the kernel hangs `up` up, and its writes there fail from then on."""
    import fcntl
    import pty
    import termios

    up = ups("one")
    master, slave = pty.openpty()

    def controlling_terminal() -> None:
        os.setsid()
        fcntl.ioctl(slave, termios.TIOCSCTTY, 0)

    up.proc = subprocess.Popen([sys.executable, "-m", "evplanner", "up", "-f", str(up.compose), "--logs", str(up.logs)], cwd=REPO, env=up.env,
                               stdin=slave, stdout=slave, stderr=slave, preexec_fn=controlling_terminal)
    os.close(slave)
    try:
        pids = _pids(up.wait_ready(60))
    finally:
        os.close(master)  # the terminal is closed
    took = _gone_within(pids, up.run, STOP_S)
    up.proc.wait(STOP_S)
    assert _port_free(up.endpoint)
    st = up.ps_json()
    assert not st["supervisor_alive"] and {p["state"] for p in st["processes"].values()} == {"stopped"}
    print(f"terminal closed: gone in {took:.2f} s")


def test_the_readiness_wait_is_the_pipelines_own_and_ends_with_the_reason_when_its_up_exits(ups):
    """`runtime.up.wait_ready`, the one wait of the soak's `UpPipeline` and of these tests: a
    ready state file of another supervisor is not this `up`'s readiness, and an `up` that exits
    (here refused: the state file is the first one's) ends the wait at once with its one line."""
    from evplanner.errors import InfrastructureError

    first = ups("one").start()
    ready = first.wait_ready(60)
    assert ready["supervisor_pid"] == first.proc.pid and all(p["ready"] and p["pid"] for p in ready["processes"].values())
    second = ups("second", state=first.state).start()
    t0 = time.monotonic()
    with pytest.raises(InfrastructureError) as e:
        second.wait_ready(60)
    took = time.monotonic() - t0
    assert str(e.value).startswith(f"evplanner up exited before the pipeline was ready: evplanner: error: evplanner up pid {first.proc.pid} "
                                   "already runs the pipeline of state file"), str(e.value)
    assert took < 30 and second.proc.returncode == 3
    assert first.proc.poll() is None
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"], stderr=subprocess.PIPE)  # not the state's supervisor
    try:
        with pytest.raises(InfrastructureError) as e:
            wait_ready(first.state, 1.0, other, first.logs)
        assert str(e.value) == f"the pipeline was not ready after 1 s (logs in {first.logs})"
    finally:
        other.kill()
        other.wait()
