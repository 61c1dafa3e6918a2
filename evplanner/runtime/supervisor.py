"""`evplanner up`: a small process supervisor for compose.yaml in process-compose's schema.

Supported keys (a subset of process-compose, so a file for it works unchanged): `processes.<name>`
with `command`, `working_dir`, `environment` (list of K=V), `depends_on.<dep>.condition`
(`process_started`, `process_healthy`, `process_completed_successfully`), `availability`
(`restart`: no | on_failure | always | exit_on_failure, `backoff_seconds`, `max_restarts`),
`readiness_probe.exec.command` with `initial_delay_seconds`, `period_seconds`, `timeout_seconds`,
`failure_threshold`, and `shutdown` (`signal`, `timeout_seconds`). Top-level `environment` too.

Every process runs in its own process group (so a stop reaches its children); its output goes to
`<logs>/<name>.log` and, prefixed with its name, to our stdout. Ctrl-C / SIGTERM stop everything
in reverse dependency order within `STOP_BUDGET_S`, then SIGKILL what is left.

Giving up: a process that keeps exiting (a command that cannot start, `No module named ...`) is
restarted at most `availability.max_restarts` times within `RESTART_WINDOW_S` (60 s); one more
exit marks it `failed` and the others keep running. Without `max_restarts` in the file the limit
is `DEFAULT_MAX_RESTARTS` (5); `max_restarts: 0` means unlimited, as in process-compose. Unlike
process-compose's lifetime cap the count is per window, so a service that crashes once an hour is
never given up. The backoff is `backoff_seconds` for the first 3 restarts in the window, then
doubles up to 8x.

The state file (`evplanner ps` reads it) gives per process its `state`, one of `STATES`:
`pending` (not started: waiting for its dependencies), `running` (its process is alive), `restarting`
(exited, restart due after the backoff), `exited` (exited and its policy does not restart it),
`failed` (given up, see above), `stopped` (stopped by the supervisor); `ready` is true only while
`running` (and its readiness probe, if any, has passed). It also gives the supervisor's own
clock (`time.time()`): `started_unix`, `exited_unix` and the last `EVENTS_KEPT` `events`
as `[unix time, text]` (`started pid N`, `ready`, `exited code C`, `restart in S s`, `failed ...`,
`stopped`), so a test measures the supervisor's reaction without its own polling delay.
Readiness probes run in threads: a slow probe never delays reaping or restarting another process.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from pathlib import Path
from typing import Literal

import msgspec
import yaml

from evplanner.errors import ConfigError

STOP_BUDGET_S = 4.0
RESTART_WINDOW_S = 60.0
DEFAULT_MAX_RESTARTS = 5
EVENTS_KEPT = 20
STATES = ("pending", "running", "restarting", "exited", "failed", "stopped")


class Probe(msgspec.Struct, frozen=True):
    command: str
    initial_delay_s: float = 0.0
    period_s: float = 1.0
    timeout_s: float = 5.0
    failure_threshold: int = 30


class ProcessSpec(msgspec.Struct, frozen=True):
    name: str
    command: str
    depends_on: dict[str, str] = {}
    environment: dict[str, str] = {}
    working_dir: str | None = None
    restart: str = "no"
    backoff_s: float = 1.0
    max_restarts: int = DEFAULT_MAX_RESTARTS
    """Restarts allowed within `RESTART_WINDOW_S` (0: unlimited)."""
    probe: Probe | None = None
    stop_signal: int = signal.SIGTERM
    stop_timeout_s: float = 3.0


class _Dependency(msgspec.Struct):
    condition: Literal["process_started", "process_healthy", "process_completed_successfully"] = "process_started"


class _Availability(msgspec.Struct):
    restart: Literal["no", "on_failure", "always", "exit_on_failure"] = "no"
    backoff_seconds: float = 1.0
    max_restarts: int = DEFAULT_MAX_RESTARTS


class _Exec(msgspec.Struct):
    command: str


class _Probe(msgspec.Struct):
    exec: _Exec
    initial_delay_seconds: float = 0.0
    period_seconds: float = 1.0
    timeout_seconds: float = 5.0
    failure_threshold: int = 30


class _Shutdown(msgspec.Struct):
    signal: int = signal.SIGTERM
    timeout_seconds: float = 3.0


class _Process(msgspec.Struct):
    """process-compose's `ProcessConfig`, the fields we run (others are ignored, as process-compose's schema allows)."""

    command: str
    working_dir: str | None = None
    environment: list[str] = []
    depends_on: dict[str, _Dependency | None] = {}
    availability: _Availability = msgspec.field(default_factory=_Availability)
    readiness_probe: _Probe | None = None
    shutdown: _Shutdown = msgspec.field(default_factory=_Shutdown)


class _Compose(msgspec.Struct):
    processes: dict[str, _Process]
    environment: list[str] = []
    version: str | None = None


def _env_list(items: list[str]) -> dict[str, str]:
    return dict(item.partition("=")[::2] for item in items)


def load_compose(path: str | Path) -> list[ProcessSpec]:
    """The processes of a compose file, decoded into typed Structs (msgspec says what is wrong, and where)."""
    try:
        doc = msgspec.convert(yaml.safe_load(Path(path).read_text()), _Compose)
    except (OSError, yaml.YAMLError, msgspec.ValidationError) as e:
        raise ConfigError(f"{path}: {e}") from None
    specs = [
        ProcessSpec(
            name, p.command, {dep: (d or _Dependency()).condition for dep, d in p.depends_on.items()}, {**_env_list(doc.environment), **_env_list(p.environment)},
            p.working_dir, p.availability.restart, p.availability.backoff_seconds, p.availability.max_restarts,
            None if p.readiness_probe is None else Probe(p.readiness_probe.exec.command, p.readiness_probe.initial_delay_seconds,
                                                         p.readiness_probe.period_seconds, p.readiness_probe.timeout_seconds, p.readiness_probe.failure_threshold),
            p.shutdown.signal, p.shutdown.timeout_seconds,
        )
        for name, p in doc.processes.items()
    ]
    names = {s.name for s in specs}
    for s in specs:
        for dep in s.depends_on:
            if dep not in names:
                raise ConfigError(f"{path}: {s.name} depends on unknown process {dep!r}")
    _topo_order(specs)
    return specs


def service_env() -> dict[str, str]:
    """The environment processes start in: ours, with this interpreter's bin folder first (so
    `python -m services.x` in a compose file runs the project's Python)."""
    return dict(os.environ, PATH=str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", ""))


def check_routers(specs: list[ProcessSpec]) -> None:
    """Run each router's own option check (`--check`) through the shell, with its environment, as
    it would start: a router asked to listen off loopback without `--insecure` stops `up` here,
    before anything has started, however the endpoint was given (flag, `EVP_ROUTER`, ...)."""
    for s in specs:
        if "services.router" not in s.command:
            continue
        p = subprocess.run(["/bin/sh", "-c", s.command + " --check"], env={**service_env(), **s.environment}, cwd=s.working_dir,
                           capture_output=True, text=True, timeout=60)
        if p.returncode:
            why = (p.stderr.strip().splitlines() or [f"exit {p.returncode}"])[-1]
            raise ConfigError(f"process {s.name}: {why.removeprefix('router: error: ')}")


def _topo_order(specs: list[ProcessSpec]) -> list[str]:
    order, seen, visiting = [], set(), set()
    by_name = {s.name: s for s in specs}

    def visit(n: str) -> None:
        if n in seen:
            return
        if n in visiting:
            raise ConfigError(f"dependency cycle through {n!r}")
        visiting.add(n)
        for d in by_name[n].depends_on:
            visit(d)
        visiting.discard(n)
        seen.add(n)
        order.append(n)

    for s in specs:
        visit(s.name)
    return order


def _exec_form(command: str) -> str:
    """Let a simple command replace its shell, so the pid we track is the service's own."""
    if any(op in command for op in (";", "&&", "||", "|", "\n", "&")):
        return command
    return "exec " + command


class _Proc:
    def __init__(self, spec: ProcessSpec):
        self.spec = spec
        self.popen: subprocess.Popen | None = None
        self.state = "pending"
        self.restarts = 0
        self.recent_restarts: deque[float] = deque()
        """Monotonic times of the restarts within `RESTART_WINDOW_S`."""
        self.ready = False
        self.started = False
        self.exit_code: int | None = None
        self.next_start = 0.0
        self.probe_failures = 0
        self.next_probe = 0.0
        self.probe: tuple[int, threading.Thread, dict] | None = None
        """(pid probed, thread, {"popen", "rc"}) of the readiness probe in flight."""
        self.started_unix: float | None = None
        self.exited_unix: float | None = None
        self.events: deque[tuple[float, str]] = deque(maxlen=EVENTS_KEPT)

    def event(self, text: str, now: float | None = None) -> float:
        now = time.time() if now is None else now
        self.events.append((now, text))
        return now


class Supervisor:
    def __init__(self, specs: list[ProcessSpec], log_dir: str | Path, state_file: str | Path, echo: bool = True):
        self.procs = {s.name: _Proc(s) for s in specs}
        self.order = _topo_order(specs)
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.state_file = Path(state_file)
        self.state_file.parent.mkdir(parents=True, exist_ok=True)
        self.echo = echo
        self.started_unix = time.time()
        self._stop = threading.Event()
        self._print_lock = threading.Lock()
        self.base_env = service_env()

    def stop(self, *_args) -> None:
        self._stop.set()

    def _deps_met(self, p: _Proc) -> bool:
        for dep, cond in p.spec.depends_on.items():
            d = self.procs[dep]
            if cond == "process_started" and not d.started:
                return False
            if cond == "process_healthy" and not d.ready:
                return False
            if cond == "process_completed_successfully" and d.exit_code != 0:
                return False
        return True

    def _start(self, p: _Proc) -> None:
        log = open(self.log_dir / f"{p.spec.name}.log", "ab")  # noqa: SIM115 (closed by the pump)
        env = {**self.base_env, **p.spec.environment}
        p.popen = subprocess.Popen(
            ["/bin/sh", "-c", _exec_form(p.spec.command)], cwd=p.spec.working_dir, env=env, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True,
        )
        p.started_unix = p.event(f"started pid {p.popen.pid}")
        p.state, p.started, p.ready, p.exit_code, p.probe_failures, p.probe = "running", True, p.spec.probe is None, None, 0, None
        p.next_probe = time.monotonic() + (p.spec.probe.initial_delay_s if p.spec.probe else 0)
        threading.Thread(target=self._pump, args=(p.spec.name, p.popen, log), daemon=True).start()
        self._say(p.spec.name, f"started (pid {p.popen.pid}{', restart %d' % p.restarts if p.restarts else ''})")

    def _pump(self, name: str, popen: subprocess.Popen, log) -> None:
        with log:
            for line in popen.stdout:
                log.write(line)
                log.flush()
                if self.echo:
                    self._say(name, line.decode(errors="replace").rstrip())

    def _say(self, name: str, text: str) -> None:
        if self.echo:
            with self._print_lock:
                print(f"[{name}] {text}", flush=True)

    def _probe(self, p: _Proc) -> None:
        """Start the readiness probe in a thread when due; take its result when it is done."""
        pr = p.spec.probe
        if p.ready or pr is None or p.popen is None:
            return
        if p.probe is not None:
            pid, th, result = p.probe
            if th.is_alive():
                return
            p.probe = None
            if pid != p.popen.pid:  # the answer about a process that has been replaced
                return
            if result.get("rc") == 0:
                p.ready = True
                p.event("ready")
                self._say(p.spec.name, "ready")
            else:
                p.probe_failures += 1
                if p.probe_failures == pr.failure_threshold:
                    self._say(p.spec.name, f"not ready after {p.probe_failures} probes")
            return
        if time.monotonic() < p.next_probe:
            return
        p.next_probe = time.monotonic() + pr.period_s
        result: dict = {}
        env = {**self.base_env, **p.spec.environment}
        th = threading.Thread(target=_run_probe, args=(pr, env, result), daemon=True)
        p.probe = (p.popen.pid, th, result)
        th.start()

    def _reap(self, p: _Proc) -> None:
        if p.popen is None or p.popen.poll() is None:
            return
        try:  # whatever the process left behind in its group goes with it
            os.killpg(p.popen.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        p.exit_code = p.popen.returncode
        p.exited_unix = p.event(f"exited code {p.exit_code}")
        self._say(p.spec.name, f"exited with code {p.exit_code}")
        p.popen, p.ready, p.probe = None, False, None
        p.state = "exited"
        pol = p.spec.restart
        failed = p.exit_code != 0
        if pol == "exit_on_failure" and failed:
            self._say(p.spec.name, "failed: stopping everything (exit_on_failure)")
            self._stop.set()
            return
        if pol == "always" or (pol == "on_failure" and failed):
            now = time.monotonic()
            while p.recent_restarts and now - p.recent_restarts[0] > RESTART_WINDOW_S:
                p.recent_restarts.popleft()
            if p.spec.max_restarts and len(p.recent_restarts) >= p.spec.max_restarts:
                p.state = "failed"
                why = f"gave up after {len(p.recent_restarts)} restarts within {RESTART_WINDOW_S:g} s"
                p.event(f"failed: {why}")
                self._say(p.spec.name, f"failed: {why}; the others keep running")
                return
            p.restarts += 1
            p.recent_restarts.append(now)
            # The first restarts come after `backoff_s`; a process that keeps crashing backs off up to 8x.
            delay = p.spec.backoff_s * min(2 ** max(0, len(p.recent_restarts) - 3), 8)
            p.next_start = now + delay
            p.started, p.state = False, "restarting"
            p.event(f"restart in {delay:g} s")

    def write_state(self) -> None:
        state = {
            "supervisor_pid": os.getpid(),
            "started_unix": self.started_unix,
            "updated_unix": time.time(),
            "processes": {
                n: {
                    "pid": p.popen.pid if p.popen else None,
                    "state": p.state,
                    "running": p.popen is not None,
                    "ready": p.ready and p.popen is not None,
                    "restarts": p.restarts,
                    "exit_code": p.exit_code,
                    "started_unix": p.started_unix,
                    "exited_unix": p.exited_unix,
                    "events": [list(e) for e in p.events],
                }
                for n, p in self.procs.items()
            },
        }
        tmp = self.state_file.with_suffix(".tmp")
        tmp.write_text(json.dumps(state, indent=1))
        tmp.replace(self.state_file)

    def run(self) -> int:
        signal.signal(signal.SIGINT, self.stop)
        signal.signal(signal.SIGTERM, self.stop)
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                for name in self.order:
                    p = self.procs[name]
                    self._reap(p)
                    if p.popen is None and p.state in ("pending", "restarting") and now >= p.next_start and self._deps_met(p):
                        self._start(p)
                    if p.popen is not None:
                        self._probe(p)
                self.write_state()
                self._stop.wait(0.05)
        finally:
            self.shutdown()
        return 0

    def shutdown(self) -> None:
        deadline = time.monotonic() + STOP_BUDGET_S
        for p in self.procs.values():  # a probe in flight would outlive us
            if p.probe is not None and (probe := p.probe[2].get("popen")) is not None and probe.poll() is None:
                probe.kill()
        for name in reversed(self.order):
            p = self.procs[name]
            if p.popen is None or p.popen.poll() is not None:
                continue
            try:
                os.killpg(p.popen.pid, p.spec.stop_signal)
            except ProcessLookupError:
                continue
            try:
                p.popen.wait(timeout=max(0.1, min(p.spec.stop_timeout_s, deadline - time.monotonic())))
            except subprocess.TimeoutExpired:
                pass
        for p in self.procs.values():
            if p.popen is not None:
                try:
                    os.killpg(p.popen.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.popen.wait()
                p.exit_code = p.popen.returncode
                p.exited_unix = p.event(f"stopped (code {p.exit_code})")
                p.popen = None
            if p.state in ("pending", "running", "restarting"):
                p.state = "stopped"
            p.ready = False
        self.write_state()
        self._say("up", "stopped")


def _run_probe(probe: Probe, env: dict[str, str], result: dict) -> None:
    """Run one readiness probe (in a thread); `result` gets its Popen (so a stop can kill it) and its exit code."""
    popen = subprocess.Popen(["/bin/sh", "-c", _exec_form(probe.command)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    result["popen"] = popen
    try:
        result["rc"] = popen.wait(timeout=probe.timeout_s)
    except subprocess.TimeoutExpired:
        popen.kill()
        popen.wait()
        result["rc"] = -1


COMPOSE_HEADER = """\
# Generated from the dataflow table (evplanner/dataflow/graph.py) by `evplanner compose -o compose.yaml`:
# edit the table, not this file (a test fails when they differ).
# The evplanner services in process-compose's schema: `process-compose up` runs this file
# unchanged, and so does the built-in supervisor, `evplanner up -f compose.yaml`.
# EVP_RUN (run id), EVP_ROUTER (router endpoint) and EVP_RECORDINGS (folder) may be set in the environment.
# Fly on the running pipeline with: evplanner fly --connect tcp/127.0.0.1:7447 --run-id demo [--tracker ev|depth]
# Restarts: a process that keeps exiting is restarted at most `availability.max_restarts` times within
# 60 s, then marked `failed` (`evplanner ps`) while the others keep running; without max_restarts the
# limit is 5 (0 means unlimited, as in process-compose, which counts over the process's lifetime instead).
# The recorder splits by flight: <EVP_RECORDINGS>/<EVP_RUN>_<n>.mcap, n = 0, 1, ... (one flight each),
# each written as <name>.part until finished; it announces each file on evp/<run>/rec/status.
"""
_RUN, _ROUTER = '"${EVP_RUN:-demo}"', '"${EVP_ROUTER:-tcp/127.0.0.1:7447}"'


def compose_text(only: list[str] | tuple[str, ...] | None = None) -> str:
    """compose.yaml, from the dataflow table: every deployed service, started once the router is
    healthy, restarted on failure, ready when its liveliness token is up.

    `only`: just these deployed services (table order), the compose file of one host of a
    multi-host set-up (docs/multihost.md). Without the router in it, the others do not wait for
    it as a process (a service tries its router for 10 s, and is restarted on failure if it is
    not up yet) and their readiness probes still ask the router at EVP_ROUTER."""
    from evplanner.dataflow.graph import TABLE

    deployed = [s for s in TABLE if s.deployed]
    if only is not None:
        unknown = [n for n in only if n not in {s.name for s in deployed}]
        if unknown or not only:
            raise ConfigError(f"no deployed service {', '.join(map(repr, unknown)) or '(none named)'}: "
                              f"choose from {', '.join(s.name for s in deployed)}")
        deployed = [s for s in deployed if s.name in only]
    with_router = any(s.name == "router" for s in deployed)
    header = COMPOSE_HEADER.rstrip("\n")
    if only is not None:
        header += (f"\n# This host's part only (`evplanner compose --only {','.join(s.name for s in deployed)}`): see docs/multihost.md;"
                   "\n# EVP_ROUTER is then the router's address as this host reaches it.")
    out = [header, 'version: "0.5"\n\nprocesses:']
    for s in deployed:
        router = s.name == "router"
        where = f"--listen {_ROUTER} --run {_RUN}" if router else f"--run {_RUN} --connect {_ROUTER}"
        out.append(f"  {s.name}:\n    command: python -m services.{s.module} {' '.join([where, *s.args, *s.deploy_args])}")
        if not router and with_router:
            out.append("    depends_on: {router: {condition: process_healthy}}")
        out.append("    availability: {restart: on_failure, backoff_seconds: 1}")
        if s.probe:
            out.append(f"    readiness_probe:\n      exec: {{command: 'python -m evplanner alive {s.name} --run {_RUN} --connect {_ROUTER}'}}\n"
                       "      period_seconds: 1\n      timeout_seconds: 10\n      failure_threshold: 30")
        out.append(f"    shutdown: {{signal: 15, timeout_seconds: {s.stop_timeout_s:g}}}\n")
    return "\n".join(out)


def read_state(state_file: str | Path) -> dict:
    """The state file as `ps` shows it: a process whose pid is gone is not `running`, one the
    supervisor would start when it is gone is `stopped`, and `ready` is true only while running."""
    try:
        state = json.loads(Path(state_file).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ConfigError(f"no supervisor state at {state_file} ({e})") from None
    state["supervisor_alive"] = _pid_alive(state["supervisor_pid"])
    for info in state["processes"].values():
        pid = info.get("pid")
        info["alive"] = bool(pid) and _pid_alive(pid)
        st = info.get("state") or ("running" if info.get("running") else "exited" if info.get("exit_code") is not None else "pending")
        if st == "running" and not info["alive"]:
            st = "exited"  # died after the supervisor's last word about it
        if st in ("pending", "restarting") and not state["supervisor_alive"]:
            st = "stopped"
        info["state"] = st
        info["ready"] = bool(info.get("ready")) and st == "running"
        info["running"] = st == "running"
        if st != "running":
            info["pid"] = None
    return state


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
