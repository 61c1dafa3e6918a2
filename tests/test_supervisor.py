"""`evplanner up` / `evplanner ps` with real processes: giving up, the state file, ps's output.

Every process a test starts carries a unique marker on its command line, so the cleanup finds
and kills each one (and the supervisor's group) even when an assertion fails.
"""

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from helpers import cli

REPO = Path(__file__).resolve().parents[1]
SLEEPER = "python -c 'import time; time.sleep(600)'"


def _env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "EVPLANNER_UP_STATE"}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))
    return {**env, **extra}


def _pids_with(marker: str) -> list[int]:
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if marker in (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"):
                    pids.append(int(d.name))
            except OSError:
                continue
    return [p for p in pids if p != os.getpid()]


class _Up:
    """A real `evplanner up` on a compose file written by the test; `close()` kills what is left."""

    def __init__(self, tmp_path: Path, compose: str, cwd: Path | None = None, state: Path | None = None):
        self.marker = f"evp-test-{uuid.uuid4().hex[:10]}"
        self.cwd = cwd or REPO
        self.compose = tmp_path / "compose.yaml"
        self.compose.write_text(compose.replace("MARK", self.marker))
        self.state = state
        env = _env(**({"EVPLANNER_UP_STATE": str(state)} if state else {}))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "evplanner", "up", "-f", str(self.compose), "--logs", str(tmp_path / "logs"), "--quiet"],
            cwd=self.cwd, env=env, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        )

    def ps(self, *args: str) -> subprocess.CompletedProcess:
        state = ["--state", str(self.state)] if self.state else []
        return cli("ps", *state, *args, cwd=self.cwd, env={"EVPLANNER_UP_STATE": None})

    def ps_json(self) -> dict:
        r = self.ps("--json")
        assert r.returncode == 0, r.stderr
        return json.loads(r.stdout)

    def wait_for(self, what, timeout_s: float = 30.0, why: str = "") -> dict:
        """The `ps --json` state once `what(state)` holds (polling the CLI, as a user would)."""
        deadline = time.time() + timeout_s
        st = None
        while time.time() < deadline:
            assert self.proc.poll() is None, f"up exited with {self.proc.returncode}: {self.proc.stderr.read().decode()}"
            if (self.state or self.cwd / "recordings" / ".up-state.json").exists():
                st = self.ps_json()
                if what(st):
                    return st
            time.sleep(0.2)
        raise AssertionError(f"{why or 'condition'} not met in {timeout_s:.0f} s; last state: {st}")

    def stop(self) -> tuple[int, str]:
        self.proc.send_signal(signal.SIGINT)
        _, err = self.proc.communicate(timeout=30)
        return self.proc.returncode, err.decode(errors="replace")

    def close(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(10)
        for pid in _pids_with(self.marker):
            try:
                os.killpg(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass


@pytest.fixture
def up_factory(tmp_path):
    started: list[_Up] = []

    def make(compose: str, **kw) -> _Up:
        u = _Up(tmp_path, compose, **kw)
        started.append(u)
        return u

    yield make
    for u in started:
        u.close()


GIVE_UP = f"""
processes:
  steady:
    command: {SLEEPER} MARK
  broken:
    command: python -m services.nosuch MARK
    availability: {{restart: on_failure, backoff_seconds: 0.05}}
  capped:
    command: python -m services.nosuch MARK
    availability: {{restart: always, backoff_seconds: 0.05, max_restarts: 2}}
"""


def test_a_service_that_cannot_start_is_given_up_and_the_others_keep_running(up_factory, tmp_path):
    up = up_factory(GIVE_UP, state=tmp_path / "state.json")
    st = up.wait_for(lambda s: s["processes"]["broken"]["state"] == "failed" and s["processes"]["capped"]["state"] == "failed"
                     if "state" in s["processes"]["broken"] else False, timeout_s=40, why="broken and capped failed")
    broken, capped, steady = (st["processes"][n] for n in ("broken", "capped", "steady"))
    assert broken["restarts"] == 5  # the default: 5 restarts within 60 s, then given up
    assert capped["restarts"] == 2  # the file's max_restarts
    for p in (broken, capped):
        assert p["pid"] is None and p["ready"] is False and p["exit_code"] == 1
        assert sum(e[1].startswith("started") for e in p["events"]) == p["restarts"] + 1
        assert p["events"][-1][1].startswith("failed")
    assert "No module named services.nosuch" in (tmp_path / "logs" / "broken.log").read_text()
    assert (tmp_path / "logs" / "broken.log").read_text().count("No module named services.nosuch") == 6
    pid = steady["pid"]
    assert steady["state"] == "running" and steady["ready"] and steady["restarts"] == 0
    time.sleep(1.5)  # nothing restarts a given-up process, nothing touches the others
    later = up.ps_json()
    assert later["supervisor_alive"]
    assert later["processes"]["broken"]["restarts"] == 5 and later["processes"]["broken"]["state"] == "failed"
    assert later["processes"]["steady"]["pid"] == pid and later["processes"]["steady"]["state"] == "running"
    os.kill(pid, 0)  # still alive
    rc, err = up.stop()
    assert rc == 0, err


ONE = f"""
processes:
  steady:
    command: {SLEEPER} MARK
"""


def test_up_creates_the_folder_of_its_default_state_file(up_factory, tmp_path):
    work = tmp_path / "work"
    work.mkdir()  # no recordings/ here: the default state file is recordings/.up-state.json
    up = up_factory(ONE, cwd=work)
    st = up.wait_for(lambda s: s["processes"]["steady"]["running"], why="steady running")
    assert (work / "recordings" / ".up-state.json").is_file()
    assert st["supervisor_alive"] and st["supervisor_pid"] == up.proc.pid
    rc, err = up.stop()
    assert rc == 0, err
    assert "Traceback" not in err and "error" not in err, err


PS = f"""
processes:
  a_process_with_a_rather_long_name:
    command: {SLEEPER} MARK
    readiness_probe: {{exec: {{command: "true"}}, period_seconds: 0.2}}
  x:
    command: {SLEEPER} MARK
  once:
    command: python -c 'pass' MARK
"""


def _columns(text: str) -> list[list[tuple[int, str]]]:
    """(start column, word) of each whitespace-separated word of each line after the first."""
    rows = []
    for line in text.splitlines()[1:]:
        words, i = [], 0
        for w in line.split():
            i = line.index(w, i)
            words.append((i, w))
            i += len(w)
        rows.append(words)
    return rows


def test_ps_columns_line_up_whatever_the_name_lengths(up_factory, tmp_path):
    up = up_factory(PS, state=tmp_path / "state.json")
    up.wait_for(lambda s: all(p["ready"] for n, p in s["processes"].items() if n != "once") and s["processes"]["once"]["exit_code"] == 0,
                why="both sleepers ready, once exited")
    r = up.ps()
    assert r.returncode == 0, r.stderr
    header, *rows = _columns(r.stdout)
    assert [w for _, w in header] == ["NAME", "PID", "STATE", "READY", "RESTARTS"]
    assert len(rows) == 3
    name_col, pid_end, state_col, ready_col, restarts_col = header[0][0], header[1][0] + 3, header[2][0], header[3][0], header[4][0]
    for row in rows:
        assert len(row) == 5, row
        assert row[0][0] == name_col
        assert row[1][0] + len(row[1][1]) == pid_end  # PID right-aligned under its header
        assert (row[2][0], row[3][0], row[4][0]) == (state_col, ready_col, restarts_col), (row, header)
    assert state_col > len("a_process_with_a_rather_long_name")


def test_ps_json_gives_state_and_never_ready_for_a_stopped_process(up_factory, tmp_path):
    up = up_factory(PS, state=tmp_path / "state.json")
    st = up.wait_for(lambda s: all(p["ready"] for n, p in s["processes"].items() if n != "once") and s["processes"]["once"]["exit_code"] == 0,
                     why="both sleepers ready, once exited")
    procs = st["processes"]
    for name in ("a_process_with_a_rather_long_name", "x"):
        p = procs[name]
        assert (p["state"], p["ready"], p["restarts"]) == ("running", True, 0)
        os.kill(p["pid"], 0)
        assert p["started_unix"] <= time.time() and p["exited_unix"] is None
    assert (procs["once"]["state"], procs["once"]["ready"], procs["once"]["pid"]) == ("exited", False, None)
    assert procs["once"]["exited_unix"] >= procs["once"]["started_unix"]
    rc, err = up.stop()
    assert rc == 0, err
    after = up.ps_json()
    assert not after["supervisor_alive"]
    assert {n: (p["state"], p["ready"], p["pid"]) for n, p in after["processes"].items()} == {
        "a_process_with_a_rather_long_name": ("stopped", False, None), "x": ("stopped", False, None), "once": ("exited", False, None),
    }
    text = up.ps().stdout
    assert "NOT RUNNING" in text
    assert [row[3][1] for row in _columns(text)[1:]] == ["no", "no", "no"]  # READY


def test_a_readiness_probe_runs_in_its_own_session(up_factory, tmp_path):
    """With autogroup scheduling a session shares the CPU as one: the eleven probes of compose.yaml
    in the supervisor's session would get no CPU for seconds on a loaded 2-core host (load 20-30),
    each time out, and no service ever be ready. So each probe has a session, as each service has."""
    seen = tmp_path / "probe.txt"
    probe = tmp_path / "probe.py"
    probe.write_text(f"import os\nopen({str(seen)!r}, 'w').write(f'{{os.getpid()}} {{os.getsid(0)}}')\n")
    up = up_factory(f"""
processes:
  steady:
    command: {SLEEPER} MARK
    readiness_probe: {{exec: {{command: "python {probe}"}}, period_seconds: 0.2}}
""", state=tmp_path / "state.json")
    up.wait_for(lambda s: s["processes"]["steady"]["ready"], why="steady ready")
    pid, sid = map(int, seen.read_text().split())
    assert sid == pid != os.getsid(up.proc.pid)  # the probe leads a session of its own
    rc, err = up.stop()
    assert rc == 0, err


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def test_a_child_dies_with_the_process_that_started_it_and_nothing_runs_before_its_exec(tmp_path):
    """`dies_with` (setpriv, no preexec_fn): a SIGKILLed parent's child gets SIGTERM within a
    second; a child whose recorded parent is not its parent exits at once with 128 + SIGTERM."""
    from evplanner.runtime.supervisor import PDEATH_SIGNAL, dies_with

    pidfile = tmp_path / "child.pid"
    parent = subprocess.Popen([sys.executable, "-c", (
        "import os, subprocess, sys, time\n"
        "from evplanner.runtime.supervisor import dies_with\n"
        f"c = subprocess.Popen(dies_with(os.getpid(), 'sleep 60'), start_new_session=True)\n"
        f"open({str(pidfile)!r}, 'w').write(str(c.pid))\n"
        "time.sleep(60)\n")], env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
    try:
        deadline = time.monotonic() + 30
        while not (pidfile.exists() and pidfile.read_text()) and time.monotonic() < deadline:
            time.sleep(0.05)
        child = int(pidfile.read_text())
        assert _alive(child) and Path(f"/proc/{child}/cmdline").read_bytes().split(b"\0")[0] == b"sleep"  # exec'd: the pid is the command's
        parent.kill()
        parent.wait(10)
        deadline = time.monotonic() + 2
        while _alive(child) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert not _alive(child)
    finally:
        parent.kill()
    orphan = subprocess.run(dies_with(1, "sleep 60"), timeout=10)
    assert orphan.returncode == 128 + int(PDEATH_SIGNAL)
