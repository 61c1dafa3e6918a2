"""`evplanner up`: a small process supervisor for compose.yaml in process-compose's schema.

Supported keys (a subset of process-compose, so a file for it works unchanged): `processes.<name>`
with `command`, `working_dir`, `environment` (list of K=V), `depends_on.<dep>.condition`
(`process_started`, `process_healthy`, `process_completed_successfully`), `availability`
(`restart`: no | on_failure | always | exit_on_failure, `backoff_seconds`, `max_restarts`),
`readiness_probe.exec.command` with `initial_delay_seconds`, `period_seconds`, `timeout_seconds`,
`failure_threshold`, and `shutdown` (`signal`, `timeout_seconds`). Top-level `environment` too.

Every process runs in its own process group (so a stop reaches its children); its output goes to
`<logs>/<name>.log` and, prefixed with its name, to our stdout. Ctrl-C, SIGTERM and SIGHUP stop everything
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

One supervisor per pipeline (`claim_pipeline`): `up` holds, for its whole life, an exclusive
`flock` on `<state file>.lock` and, for each router of the file, on its run and its port (lock
files in `claims_dir()`), and it checks each router endpoint is free before it starts anything.
A second `up` on the same state file, run or port refuses in one line naming the running one's
pid, and touches none of its files. The state file is written atomically through a tmp file named
with the writer's pid.

No orphans: each process gets a parent-death signal (`PDEATH_SIGNAL`, set in the child before it
execs, so it survives the child's own session and exec); SIGHUP, SIGTERM and SIGINT stop
everything in order. The signal fires when the thread that forked the child ends, so processes are
started from the thread that runs `Supervisor.run` (the main one under `up`). A compound command
(`a; b`) runs in a shell, whose own children only a living supervisor stops (its process group).
"""

from __future__ import annotations

import enum
import errno
import functools
import fcntl
import json
import os
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from pathlib import Path
from typing import Literal

import msgspec
import yaml

from evplanner.errors import ConfigError, InfrastructureError, parse_mode

STOP_BUDGET_S = 4.0
RESTART_WINDOW_S = 60.0
DEFAULT_MAX_RESTARTS = 5
EVENTS_KEPT = 20
class ProcessState(enum.StrEnum):
    """A supervised process's state (the state file's `state`)."""

    PENDING = "pending"
    RUNNING = "running"
    RESTARTING = "restarting"
    EXITED = "exited"
    FAILED = "failed"
    STOPPED = "stopped"


STATES = tuple(ProcessState)
PDEATH_SIGNAL = signal.SIGTERM
"""What a process gets when its supervisor dies without stopping it (SIGKILL, a crash): SIGTERM, so
a service still stops as it does on Ctrl-C (the recorder finishes its file)."""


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


TABLE_COMPOSE = "the dataflow table's compose (evplanner compose)"
"""What `load_compose(None)` reads, as messages name it."""


def load_compose(path: str | Path | None = None) -> list[ProcessSpec]:
    """The processes of a compose file (None: the dataflow table's, `compose_text()`, which needs
    no file at hand), decoded into typed Structs (msgspec says what is wrong, and where)."""
    where = TABLE_COMPOSE if path is None else path
    try:
        text = compose_text() if path is None else Path(path).read_text()
        doc = msgspec.convert(yaml.safe_load(text), _Compose)
    except (OSError, yaml.YAMLError, msgspec.ValidationError) as e:
        raise ConfigError(f"{where}: {e}") from None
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
                raise ConfigError(f"{where}: {s.name} depends on unknown process {dep!r}")
    _topo_order(specs)
    return specs


def service_env() -> dict[str, str]:
    """The environment processes start in: ours, with this interpreter's bin folder first (so
    `python -m evplanner.services.x` in a compose file runs the project's Python)."""
    return dict(os.environ, PATH=str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", ""))


class Router(msgspec.Struct, frozen=True):
    """A router of the compose file as it would start: its process, endpoints and run."""

    name: str
    listen: list[str]
    run: str


def check_routers(specs: list[ProcessSpec]) -> list[Router]:
    """Run each router's own option check (`--check`) through the shell, with its environment, as
    it would start: a router asked to listen off loopback without `--insecure` stops `up` here,
    before anything has started, however the endpoint was given (flag, `EVP_ROUTER`, ...). The
    check says where the router would listen and for which run (what `claim_pipeline` claims)."""
    routers = []
    for s in specs:
        if "services.router" not in s.command:
            continue
        p = subprocess.run(["/bin/sh", "-c", s.command + " --check"], env={**service_env(), **s.environment}, cwd=s.working_dir,
                           capture_output=True, text=True, timeout=60)
        if p.returncode:
            why = (p.stderr.strip().splitlines() or [f"exit {p.returncode}"])[-1]
            raise ConfigError(f"process {s.name}: {why.removeprefix('router: error: ')}")
        try:
            said = msgspec.json.decode((p.stdout.strip().splitlines() or [""])[-1])
            routers.append(Router(s.name, list(said["listen"]), str(said["run"])))
        except (msgspec.DecodeError, KeyError, TypeError):
            raise ConfigError(f"process {s.name}: its --check did not say where it listens ({p.stdout.strip()[-200:]!r})") from None
    return routers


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


_SHELL_OPERATORS = {";", "&&", "||", "|", "&", ";;", "|&", "(", ")"}


def _exec_form(command: str) -> str:
    """Let a simple command replace its shell, so the pid we track (and the parent-death signal
    reaches) is the service's own. Operators inside quotes (`python -c 'a; b'`) do not count."""
    try:
        lexer = shlex.shlex(command, posix=True, punctuation_chars=True)
        tokens = list(lexer)
    except ValueError:  # unbalanced quotes: the shell says what is wrong
        return command
    if "\n" in command or any(t in _SHELL_OPERATORS for t in tokens):
        return command
    return "exec " + command


@functools.cache
def _setpriv() -> str:
    """Found once on the supervisor's own PATH (a service's environment may have another PATH)."""
    path = shutil.which("setpriv") or ("/usr/bin/setpriv" if os.access("/usr/bin/setpriv", os.X_OK) else None)
    if path is None:
        raise ConfigError("setpriv (util-linux) is not installed: the supervisor needs it to stop its processes when it dies")
    return path


def dies_with(parent_pid: int, command: str) -> list[str]:
    """The argv that runs shell line `command` so that it gets `PDEATH_SIGNAL` when the thread of
    `parent_pid` that forked it ends. util-linux's `setpriv` (in every Debian) sets the signal after
    exec, so nothing of ours runs between fork and exec in a child of this threaded process (a Popen
    `preexec_fn` would, and can deadlock on a lock another thread held at the fork). The shell then
    exits if its parent is no longer `parent_pid` (it died before the signal was set)."""
    check = f'[ "$PPID" = {int(parent_pid)} ] || exit {128 + int(PDEATH_SIGNAL)}'
    return [_setpriv(), f"--pdeathsig={PDEATH_SIGNAL.name.removeprefix('SIG')}", "--", "/bin/sh", "-c", f"{check}\n{_exec_form(command)}"]


def proc_start_ticks(pid: int) -> int | None:
    """The process's start time (clock ticks since boot, /proc/<pid>/stat field 22), which tells a
    process from a later one that got the same pid; None if there is no such process."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return int(stat[stat.rindex(")") + 2:].split()[19])


def pid_alive(pid: int | None, start_ticks: int | None = None) -> bool:
    """Whether `pid` runs, and (when `start_ticks` is known) is the process that started then."""
    if not pid or not _pid_alive(pid):
        return False
    return start_ticks is None or proc_start_ticks(pid) in (start_ticks, None)


class _Proc:
    def __init__(self, spec: ProcessSpec):
        self.spec = spec
        self.popen: subprocess.Popen | None = None
        self.state = ProcessState.PENDING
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
        self.start_ticks: int | None = None
        """The running process's start time (`proc_start_ticks`), so `ps` tells it from a reused pid."""
        self.events: deque[tuple[float, str]] = deque(maxlen=EVENTS_KEPT)

    def event(self, text: str, now: float | None = None) -> float:
        now = time.time() if now is None else now
        self.events.append((now, text))
        return now


class Supervisor:
    """`routers`: the file's routers (`check_routers`): each is started only while its endpoints
    are free, and one that finds them taken stops everything (`run` then returns 3, `failure` says why)."""

    def __init__(self, specs: list[ProcessSpec], log_dir: str | Path, state_file: str | Path, echo: bool = True,
                 routers: list[Router] | tuple[Router, ...] = ()):
        self.procs = {s.name: _Proc(s) for s in specs}
        self.routers = {r.name: r for r in routers}
        self.failure: str | None = None
        self.order = _topo_order(specs)
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.state_file = Path(state_file)
        self.state_file.parent.mkdir(parents=True, exist_ok=True)
        self.echo = echo
        self.started_unix = time.time()
        self.start_ticks = proc_start_ticks(os.getpid())
        self.stopped_unix: float | None = None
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
        if not self._endpoints_free(p):
            return
        log = open(self.log_dir / f"{p.spec.name}.log", "ab")  # noqa: SIM115 (closed by the pump)
        env = {**self.base_env, **p.spec.environment}
        p.popen = subprocess.Popen(
            dies_with(os.getpid(), p.spec.command), cwd=p.spec.working_dir, env=env, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True,
        )
        p.start_ticks = proc_start_ticks(p.popen.pid)
        p.started_unix = p.event(f"started pid {p.popen.pid}")
        p.state, p.started, p.ready, p.exit_code, p.probe_failures, p.probe = ProcessState.RUNNING, True, p.spec.probe is None, None, 0, None
        p.next_probe = time.monotonic() + (p.spec.probe.initial_delay_s if p.spec.probe else 0)
        threading.Thread(target=self._pump, args=(p.spec.name, p.popen, log), daemon=True).start()
        self._say(p.spec.name, f"started (pid {p.popen.pid}{', restart %d' % p.restarts if p.restarts else ''})")

    def _endpoints_free(self, p: _Proc) -> bool:
        """A router whose endpoint another process holds is not started (its clients would take that
        one for ours, and its probe would say ready): it fails, and so does the whole `up`."""
        router = self.routers.get(p.spec.name)
        if router is None:
            return True
        for ep in router.listen:
            if (who := endpoint_holder(ep)) is not None:
                self.failure = f"router {p.spec.name}: its endpoint {ep} is in use by {who}"
                p.state = ProcessState.FAILED
                p.event(f"failed: endpoint {ep} in use by {who}")
                self._say(p.spec.name, f"failed: {self.failure}; stopping everything")
                self._stop.set()
                return False
        return True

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
                try:
                    print(f"[{name}] {text}", flush=True)
                except OSError:  # our terminal is gone (SIGHUP) or no one reads: keep the logs, stop echoing
                    self.echo = False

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
        p.state = ProcessState.EXITED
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
                p.state = ProcessState.FAILED
                why = f"gave up after {len(p.recent_restarts)} restarts within {RESTART_WINDOW_S:g} s"
                p.event(f"failed: {why}")
                self._say(p.spec.name, f"failed: {why}; the others keep running")
                return
            p.restarts += 1
            p.recent_restarts.append(now)
            # The first restarts come after `backoff_s`; a process that keeps crashing backs off up to 8x.
            delay = p.spec.backoff_s * min(2 ** max(0, len(p.recent_restarts) - 3), 8)
            p.next_start = now + delay
            p.started, p.state = False, ProcessState.RESTARTING
            p.event(f"restart in {delay:g} s")

    def write_state(self) -> None:
        state = {
            "supervisor_pid": os.getpid(),
            "supervisor_start_ticks": self.start_ticks,
            "started_unix": self.started_unix,
            "updated_unix": time.time(),
            "stopped_unix": self.stopped_unix,
            "processes": {
                n: {
                    "pid": p.popen.pid if p.popen else None,
                    "start_ticks": p.start_ticks if p.popen else None,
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
        tmp = self.state_file.with_name(f"{self.state_file.name}.{os.getpid()}.tmp")  # ours alone: no other writer renames it away
        tmp.write_text(json.dumps(state, indent=1))
        tmp.replace(self.state_file)

    def run(self) -> int:
        """Supervise until SIGINT, SIGTERM or SIGHUP (a closed terminal), then stop everything:
        0, or 3 when a router could not start (`failure`). Call it from the main thread: the
        processes it starts get their parent-death signal when this thread ends."""
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, self.stop)
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                for name in self.order:
                    p = self.procs[name]
                    self._reap(p)
                    if p.popen is None and p.state in (ProcessState.PENDING, ProcessState.RESTARTING) and now >= p.next_start and self._deps_met(p):
                        self._start(p)
                    if p.popen is not None:
                        self._probe(p)
                self.write_state()
                self._stop.wait(0.05)
        finally:
            self.shutdown()
        return 0 if self.failure is None else 3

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
            if p.state in (ProcessState.PENDING, ProcessState.RUNNING, ProcessState.RESTARTING):
                p.state = ProcessState.STOPPED
            p.ready = False
        self.stopped_unix = time.time()
        self.write_state()
        self._say("up", "stopped")


def claims_dir() -> Path:
    """Where the run and port locks live: one folder per user in the temp folder, 0700."""
    d = Path(tempfile.gettempdir()) / f"evplanner-{os.getuid()}"
    d.mkdir(mode=0o700, exist_ok=True)
    st = d.lstat()
    if st.st_uid != os.getuid() or not d.is_dir() or d.is_symlink():
        raise InfrastructureError(f"{d} is not a folder of this user's: cannot keep the pipeline locks there")
    return d


class _Lock:
    """An exclusive `flock` on `path`, taken without waiting; the file says who holds it. A holder
    removes the file when it lets go; a taker checks the file it locked is still the one at `path`."""

    def __init__(self, path: Path, what: str):
        self.path, self.what, self.fd = path, what, None

    def take(self, me: dict) -> dict | None:
        """None once held (and `me` written in it), else what its holder wrote."""
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                return _holder(self.path)
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)  # its holder removed it as we opened it: take the new one
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(me).encode(), 0)
        self.fd = fd
        return None

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass
        os.close(self.fd)
        self.fd = None


def _sweep(folder: Path) -> None:
    """Remove the lock files no one holds (a SIGKILLed supervisor leaves its own behind), each
    while holding it, as a holder lets go: a taker that opened one just before finds it gone."""
    for path in folder.glob("*.lock"):
        try:
            fd = os.open(path, os.O_RDWR | os.O_CLOEXEC)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            if os.fstat(fd).st_ino == os.stat(path).st_ino:
                path.unlink()
        except OSError:  # held (BlockingIOError), or gone already
            pass
        finally:
            os.close(fd)


def _holder(path: Path, wait_s: float = 1.0) -> dict:
    """What the holder of a lock file wrote (it writes just after it locks: wait a moment for it)."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError):
            if time.monotonic() > deadline:
                return {}
            time.sleep(0.05)


class Claim:
    """The locks of one pipeline (`claim_pipeline`), held until `release()` (or our exit)."""

    def __init__(self, locks: list[_Lock], stale: dict | None):
        self.locks = locks
        self.stale = stale
        """The state file of a dead supervisor this claim replaced (None: there was none)."""

    def release(self) -> None:
        for lock in reversed(self.locks):
            lock.release()

    def __enter__(self) -> Claim:
        return self

    def __exit__(self, *_exc) -> None:
        self.release()


def _port_of(endpoint: str) -> tuple[str, str, int] | None:
    """(protocol family, host, port) of a `tcp/`, `tls/`, `udp/` or `quic/` endpoint; None for
    others or port 0. A port is locked whatever the host: two routers on one port number refuse
    each other even on different loopback addresses (stricter than needed, never looser)."""
    proto, _, rest = endpoint.partition("/")
    rest = rest.split("#")[0].split("?")[0]
    host, _, port = rest.rpartition(":")
    if proto not in ("tcp", "tls", "udp", "quic") or not port.isdigit() or int(port) == 0:
        return None
    return ("udp" if proto in ("udp", "quic") else "tcp"), host.strip("[]"), int(port)


def claim_pipeline(state_file: str | Path, routers: list[Router]) -> Claim:
    """Make this process the one supervisor of the pipeline of `state_file` and of each router's
    run and port, or refuse (InfrastructureError, one line naming the running one's pid) having
    changed nothing of it. Then check each router endpoint is free, and that a state file left
    there belongs to a dead supervisor none of whose processes still runs."""
    state_file = Path(state_file)
    state_file.parent.mkdir(parents=True, exist_ok=True)
    me = {"pid": os.getpid(), "start_ticks": proc_start_ticks(os.getpid()), "state_file": str(state_file.resolve())}
    wanted = [_Lock(state_file.with_name(state_file.name + ".lock"), f"state file {state_file}")]
    if routers:
        _sweep(claims_dir())
    for r in routers:
        wanted.append(_Lock(claims_dir() / f"run-{r.run}.lock", f"run {r.run!r}"))
        for ep in r.listen:
            if (where := _port_of(ep)) is not None:
                wanted.append(_Lock(claims_dir() / f"{where[0]}-{where[2]}.lock", f"{where[0]} port {where[2]} ({ep})"))
    held: list[_Lock] = []
    try:
        for lock in {lk.path: lk for lk in wanted}.values():
            if (other := lock.take(me)) is not None:
                theirs = "" if lock is wanted[0] else f" (its state file: {other.get('state_file', '?')})"
                raise InfrastructureError(f"evplanner up pid {other.get('pid', '?')} already runs the pipeline of {lock.what}{theirs}; stop it first")
            held.append(lock)
        for r in routers:
            for ep in r.listen:
                if (who := endpoint_holder(ep)) is not None:
                    raise InfrastructureError(f"router {r.name}: its endpoint {ep} is in use by {who}; stop it first")
        stale = _clear_stale(state_file)
    except BaseException:
        for lock in reversed(held):
            lock.release()
        raise
    return Claim(held, stale)


def _clear_stale(state_file: Path) -> dict | None:
    """Remove a state file whose supervisor is dead (we hold its lock) once none of its processes
    still runs; refuse while one does (it may hold the port, or write the run's recordings)."""
    try:
        old = read_state(state_file)
    except ConfigError:
        return None
    if old["supervisor_alive"]:
        raise InfrastructureError(f"evplanner up pid {old['supervisor_pid']} still runs with {state_file} (without its lock); stop it first")
    alive = [f"{n} (pid {p['pid']})" for n, p in old["processes"].items() if p["alive"]]
    if alive:
        raise InfrastructureError(f"{state_file} is stale (supervisor pid {old['supervisor_pid']} is not running) but its "
                                  f"{', '.join(alive)} still run; stop them first")
    state_file.unlink(missing_ok=True)
    return old


def endpoint_holder(endpoint: str) -> str | None:
    """Who already listens on the endpoint's port ("pid N (command), of evplanner up pid M" as far
    as /proc tells), or None if it is free: a bind there, as the router's would be, succeeds."""
    where = _port_of(endpoint)
    if where is None:
        return None
    kind, host, port = where
    try:
        infos = socket.getaddrinfo(host or None, port, type=socket.SOCK_DGRAM if kind == "udp" else socket.SOCK_STREAM)
    except socket.gaierror:
        return None  # the router says what is wrong with it
    for family, stype, proto, _, addr in infos:
        with socket.socket(family, stype, proto) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(addr)
            except OSError as e:
                if e.errno != errno.EADDRINUSE:
                    continue
                pid = _listener_pid(kind, port)
                return "another process" if pid is None else _describe(pid)
    return None


def _listener_pid(kind: str, port: int) -> int | None:
    """The pid of a process with a listening (TCP) or bound (UDP) socket on `port` (ours to see)."""
    inodes = set()
    for table in (kind, kind + "6"):
        try:
            lines = Path(f"/proc/net/{table}").read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if int(f[1].rsplit(":", 1)[1], 16) == port and f[3] == ("07" if kind == "udp" else "0A"):
                inodes.add(f"socket:[{f[9]}]")
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            if any(os.readlink(fd) in inodes for fd in (d / "fd").iterdir()):
                return int(d.name)
        except OSError:
            continue
    return None


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
    except OSError:
        return ""


def _describe(pid: int) -> str:
    """"pid N (command)", and the `evplanner up` it runs under, if any."""
    text = f"pid {pid} ({_cmdline(pid)[:120]})"
    try:
        ppid = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, ValueError, IndexError):
        return text
    parent = _cmdline(ppid)
    if "evplanner" in parent and " up" in parent:
        return f"{text}, of evplanner up pid {ppid}"
    return text + (", an orphan" if ppid == 1 else "")


def _run_probe(probe: Probe, env: dict[str, str], result: dict) -> None:
    """Run one readiness probe (in a thread); `result` gets its Popen (so a stop can kill it) and its exit code."""
    # Its own session, as a service has: with autogroup scheduling each session shares the CPU as
    # one, and eleven probes sharing the supervisor's would not finish within their timeout on a
    # loaded 2-core host (load 20-30), so no service would ever be ready. This thread waits for the
    # probe: the probe dies with the supervisor.
    popen = subprocess.Popen(dies_with(os.getpid(), probe.command), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             start_new_session=True)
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
        out.append(f"  {s.name}:\n    command: python -m {s.main_module} {' '.join([where, *s.args, *s.deploy_args])}")
        if not router and with_router:
            out.append("    depends_on: {router: {condition: process_healthy}}")
        out.append("    availability: {restart: on_failure, backoff_seconds: 1}")
        if s.probe:
            out.append(f"    readiness_probe:\n      exec: {{command: 'python -m evplanner alive {s.name} --run {_RUN} --connect {_ROUTER}'}}\n"
                       "      period_seconds: 1\n      timeout_seconds: 10\n      failure_threshold: 30")
        out.append(f"    shutdown: {{signal: 15, timeout_seconds: {s.stop_timeout_s:g}}}\n")
    return "\n".join(out)


def read_state(state_file: str | Path) -> dict:
    """The state file as `ps` shows it: a process whose pid is gone (or is now another process's,
    by its start time) is not `running`, one the supervisor would start when it is gone is
    `stopped`, and `ready` is true only while running. `supervisor_stale`: the supervisor is not
    running and did not stop its processes (killed, crashed); those still alive are `running`."""
    try:
        state = json.loads(Path(state_file).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ConfigError(f"no supervisor state at {state_file} ({e})") from None
    sup_pid, sup_ticks = state["supervisor_pid"], state.get("supervisor_start_ticks")
    state["supervisor_alive"] = pid_alive(sup_pid, sup_ticks) and (sup_ticks is not None or "evplanner" in _cmdline(sup_pid))
    state["supervisor_stale"] = not state["supervisor_alive"] and state.get("stopped_unix") is None
    for info in state["processes"].values():
        pid = info.get("pid")
        info["alive"] = pid_alive(pid, info.get("start_ticks"))
        st = parse_mode(ProcessState, info.get("state") or ("running" if info.get("running") else "exited" if info.get("exit_code") is not None else "pending"),
                        f"process state in {state_file}")
        if st == ProcessState.RUNNING and not info["alive"]:
            st = ProcessState.EXITED  # died after the supervisor's last word about it
        if st in (ProcessState.PENDING, ProcessState.RESTARTING) and not state["supervisor_alive"]:
            st = ProcessState.STOPPED
        info["state"] = st
        info["ready"] = bool(info.get("ready")) and st == ProcessState.RUNNING
        info["running"] = st == ProcessState.RUNNING
        if st != ProcessState.RUNNING:
            info["pid"] = None
    return state


def state_lines(state: dict) -> list[str]:
    """`read_state`'s report as `ps` prints it: the supervisor (or that it is stale and what still
    runs), then one row per process: name, pid, state, ready, restarts."""
    procs = state["processes"]
    if state["supervisor_stale"]:
        alive = [n for n, p in procs.items() if p["running"]]
        lines = [f"stale: supervisor pid {state['supervisor_pid']} is not running (it did not stop its processes; "
                 f"{'still running: ' + ', '.join(alive) if alive else 'none of them runs'})"]
    else:
        lines = [f"supervisor pid {state['supervisor_pid']} {'running' if state['supervisor_alive'] else 'NOT RUNNING'}"]
    w = max([len("NAME"), *(len(n) for n in procs)])
    lines.append(f"{'NAME':<{w}}  {'PID':>8}  {'STATE':<10}  {'READY':<5}  RESTARTS")
    return lines + [f"{name:<{w}}  {p['pid'] or '-':>8}  {p['state']:<10}  {'yes' if p['ready'] else 'no':<5}  {p['restarts']}" for name, p in procs.items()]


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
