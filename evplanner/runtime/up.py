"""`evplanner up` of a compose file as one object a program starts, waits on and stops (the soak,
the tests), and the one wait for a supervisor's processes to be ready."""

from __future__ import annotations

import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

from evplanner.bus.keys import check_run_id
from evplanner.bus.router import free_loopback_endpoint
from evplanner.errors import ConfigError, InfrastructureError
from evplanner.runtime.pipeline import Running

UP_READY_S = 240.0
"""How long a started `evplanner up` may take to have every process ready (torch in two services)."""
READY_POLL_S = 0.2


def wait_ready(state_file: str | Path, timeout_s: float, proc: subprocess.Popen | None = None, logs: str | Path | None = None) -> dict:
    """The supervisor's state (`read_state`, as `ps --json` shows it) once every process in it is
    ready (running, and its probe passed). `proc`: the `evplanner up` that must be the state's
    supervisor (a state file another one left or shares is not this pipeline's), and whose exit
    ends the wait with its last line on stderr. An `InfrastructureError` after `timeout_s`."""
    from evplanner.runtime.supervisor import read_state

    deadline = time.monotonic() + timeout_s
    while True:
        if proc is not None and proc.poll() is not None:
            raise InfrastructureError(f"evplanner up exited before the pipeline was ready: {_last_words(proc)}")
        try:
            st = read_state(state_file)
        except (ConfigError, KeyError):  # not written yet, or being written
            st = None
        if st and st["processes"] and all(p["ready"] for p in st["processes"].values()) and (proc is None or st["supervisor_pid"] == proc.pid):
            return st
        if time.monotonic() >= deadline:
            raise InfrastructureError(f"the pipeline was not ready after {timeout_s:.0f} s{f' (logs in {logs})' if logs else ''}")
        time.sleep(READY_POLL_S)


def _last_words(proc: subprocess.Popen) -> str:
    """The last line an exited process wrote on its stderr pipe (its exit code when none)."""
    text = proc.stderr.read().decode(errors="replace") if proc.stderr is not None else ""
    return (text.strip().splitlines() or [f"exit {proc.returncode}"])[-1]


class UpPipeline(Running):
    """`evplanner up` on a private port and run id, in its own process group, run in `workdir`;
    ready when every process is (the state file says so); stopped with Ctrl-C's signal.

    `compose_file`: None runs the dataflow table's compose (`up` without -f, in a `workdir` with no
    compose.yaml). `evplanner`: the command that is `evplanner` (default this interpreter's
    `python -m evplanner`; another installation's console script, say)."""

    def __init__(self, workdir: str | Path, compose_file: str | Path | None = None, run_id: str | None = None, endpoint: str | None = None,
                 evplanner: list[str] | None = None):
        self.workdir = Path(workdir)
        self.compose_file = None if compose_file is None else Path(compose_file).resolve()
        self.evplanner = list(evplanner) if evplanner is not None else [sys.executable, "-m", "evplanner"]
        self.run_id = check_run_id(run_id or f"soak{os.getpid()}")
        self.endpoint = endpoint or free_loopback_endpoint()
        self.state_file = self.workdir / "up-state.json"
        self.recordings = self.workdir / "recordings"
        self.logs = self.workdir / "logs"
        self.proc: subprocess.Popen | None = None

    @property
    def env(self) -> dict[str, str]:
        """The environment `up` and its services run with (a client of this pipeline may use it too)."""
        return {**os.environ, "EVP_RUN": self.run_id, "EVP_ROUTER": self.endpoint, "EVPLANNER_UP_STATE": str(self.state_file),
                "EVP_RECORDINGS": str(self.recordings)}

    def start(self, timeout_s: float = UP_READY_S) -> None:
        from evplanner.runtime.supervisor import dies_with

        self.recordings.mkdir(parents=True, exist_ok=True)
        compose = [] if self.compose_file is None else ["-f", str(self.compose_file)]
        up = shlex.join([*self.evplanner, "up", *compose, "--logs", str(self.logs), "--quiet"])
        self.proc = subprocess.Popen(  # a killed soak takes its pipeline with it (up's children follow up)
            dies_with(os.getpid(), up), cwd=self.workdir, env=self.env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        )
        self.wait_ready(timeout_s)

    def state(self) -> dict | None:
        """The supervisor's state file as written (None while it is being written)."""
        try:
            return json.loads(self.state_file.read_text())
        except (OSError, ValueError):
            return None

    def wait_ready(self, timeout_s: float = 60.0) -> dict:
        """The supervisor's state once every process is ready (again, after a restart)."""
        return wait_ready(self.state_file, timeout_s, self.proc, self.logs)

    def close(self) -> None:
        p, self.proc = self.proc, None
        if p is None:
            return
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(10)
        if p.stderr is not None:
            p.stderr.close()
