"""Start a whole pipeline (router + services, threads or processes), fly flights on it, stop it.

This is what `evplanner fly` uses: a private router on a free loopback port, the loop services,
optionally the recorder and the viewer, then `Reset` -> wait for `Outcome` per flight. Sweeps reuse
one running pipeline and reset the sim between flights.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import NamedTuple

import msgspec

from evplanner.bus.keys import check_run_id
from evplanner.bus.node import Node
from evplanner.bus.router import free_loopback_endpoint, open_router
from evplanner.bus.service import PARENT_ENV
from evplanner.config import Clock, FlightConfig
from evplanner.errors import FlightAborted, InfrastructureError
from evplanner.messages import Ack, Header, Outcome, RecorderStatus, Reset
from evplanner.dataflow.graph import DATAFLOW_ORDER, LOOP_SERVICES, PERCEPTION_SERVICES, SERVICE_PACKAGE, SERVICES, flight_needs
from evplanner.dataflow.pacing import behind, stage_drops

log = logging.getLogger("evplanner.runtime.pipeline")


def new_run_id() -> str:
    return time.strftime("%Y%m%d-%H%M%S-") + uuid.uuid4().hex[:6]


STALL_S = 20.0
"""Lockstep: a flight with no ack for this long has stalled (a tick takes milliseconds)."""
WATCH_PERIOD_S = 0.1
ROUTER_GRACE_S = 10.0
"""Realtime: how long a flight waits for a lost router to come back (the supervisor restarts it)
before it is aborted; the vehicle flies on, and its failsafe lands it if commands stop."""
RESET_ACK_S = 40.0
"""How long a flight client keeps asking the loop's services to apply its reset before it gives
up naming those that did not: a reset takes well under a second on an idle machine."""


class FlightRequest:
    """One flight asked of a running pipeline: publish the `Reset` (again, until every loop service
    has acked it: a service that has only just connected may not be reachable yet), then wait for
    the `Outcome`. Between messages, at most every `WATCH_PERIOD_S`, it checks that the router
    and every loop service are still up (the node must be watching liveliness); a service's
    refusal, a lost service or router, a lockstep stall or the time budget end the flight with
    `FlightAborted`, after an aborted `Outcome` saying why is published for the recorder.
    In realtime, once the flight has started, the vehicle's failsafes answer a lost service
    other than the sim (its `Outcome` says which), and a lost router gets `ROUTER_GRACE_S` to
    come back: the client logs them and waits for the sim's outcome. `check(ignore)` raises
    `FlightAborted` for a lost service not in `ignore`. `seen` collects the recorder's `RecorderStatus` messages about this flight."""

    def __init__(self, node: Node, config: FlightConfig, clock: str, loop: tuple[str, ...], check=lambda ignore=(): None, seen: list | None = None):
        if not set(flight_needs(config)) <= set(loop):
            raise InfrastructureError(f"a {config.tracker} flight needs {', '.join(sorted(set(flight_needs(config)) - set(loop)))} (running: {', '.join(loop)})")
        self.node, self.config, self.clock, self.loop, self.check, self.seen = node, config, clock, loop, check, seen
        self.reset = Reset(header=Header(stamp_s=0.0, tick=-1), run_id=node.run_id, config=config, clock=clock, loop_services=tuple(s for s in loop if s != "sim"),
                           world=config.world)
        self.seq = -1
        self.since = self._next_watch = time.monotonic()
        self.flying = False
        self.lost: set[str] = set()
        """Services lost mid-flight that the vehicle's failsafes answer (realtime)."""
        self._router_lost_at: float | None = None

    def run(self, timeout_s: float | None = None) -> Outcome:
        sim_s = self.config.max_sim_time_s
        budget = timeout_s if timeout_s is not None else (30.0 + 3.0 * sim_s if self.clock == Clock.REALTIME else 120.0 + 60.0 * sim_s)
        deadline = time.monotonic() + budget
        try:
            self._reset_acked(deadline)
            self.flying = True
            progress = time.monotonic()
            while time.monotonic() < deadline:
                m = self._next(0.5)
                if isinstance(m, Outcome) and m.header.flight == self.seq and not m.aborted:
                    if self.lost:  # the outcome says which failsafe flew; this says why
                        m = msgspec.structs.replace(m, reason=f"lost mid-flight: {', '.join(sorted(self.lost))} (the vehicle's failsafe answered)")
                    return m
                if isinstance(m, Ack) and m.header.flight == self.seq:
                    progress = time.monotonic()
                elif self.clock == Clock.LOCKSTEP and time.monotonic() - progress > STALL_S:
                    raise FlightAborted(f"the flight stalled: no service acked a tick for {STALL_S:.0f} s (run {self.node.run_id})")
            raise FlightAborted(f"no outcome after {budget:.0f} s (run {self.node.run_id})")
        except FlightAborted as e:
            if self.seq >= 0 and self.node.router_connected():
                header = Header(stamp_s=0.0, tick=-1, flight=self.seq)
                self.node.publish("sim/outcome", Outcome(header=header, run_id=self.node.run_id, clock=self.clock, aborted=True, reason=e.reason))
            raise

    def _reset_acked(self, deadline: float) -> None:
        """Publish the reset until every loop service has acknowledged the same one. Each try
        waits twice as long as the one before (2 s, then 4, 8, 16), so services that take longer
        than a try to apply a reset (a loaded machine, a first flight's compile) are not handed
        a newer one before they can answer, again and again. It gives up after `RESET_ACK_S`."""
        acked: set[str] = set()
        give_up = min(deadline, time.monotonic() + RESET_ACK_S)
        attempt = 0
        while time.monotonic() < give_up:
            self.seq, acked = self.node.publish("ctl/reset", self.reset), set()
            retry_at = time.monotonic() + 2.0 * 2 ** min(attempt, 3)
            attempt += 1
            while time.monotonic() < min(retry_at, give_up) and acked < set(self.loop):
                m = self._next(0.2)
                if isinstance(m, Ack) and m.reset_seq == self.seq:
                    acked.add(m.service)
            if acked >= set(self.loop):
                return
            log.info("reset %d acked by %s only; publishing it again", self.seq, sorted(acked) or "nobody")
        raise InfrastructureError(f"services did not acknowledge the reset (run {self.node.run_id}; missing: {', '.join(sorted(set(self.loop) - acked))})")

    def _next(self, timeout_s: float):
        """The next message (or None), after the watchdog's checks."""
        self._watch()
        ev = self.node.recv(timeout_s)
        m = None if ev is None else ev.msg
        if isinstance(m, Ack) and m.error and m.header.flight == self.seq:
            raise FlightAborted(f"service {m.service} cannot fly it: {m.error}", m.service)
        if self.seen is not None and isinstance(m, RecorderStatus) and m.flight == self.seq:
            self.seen.append(m)
        return m

    def _watch(self) -> None:
        now = time.monotonic()
        if now < self._next_watch:
            return
        self._next_watch = now + WATCH_PERIOD_S
        failsafe = self.clock == Clock.REALTIME and self.flying
        try:
            self.check(self.lost)
        except FlightAborted as e:
            if not failsafe or e.service in (None, "sim"):
                raise
            self._tolerate(e.service)
        if not self.node.router_connected():
            self._router_lost_at = self._router_lost_at or now
            if not failsafe or now - self._router_lost_at > ROUTER_GRACE_S:
                raise FlightAborted(f"the Zenoh router at {', '.join(self.node.connect)} went away (run {self.node.run_id})", "router")
            return
        if self._router_lost_at is not None:
            log.warning("flight %d: the router is back after %.1f s", self.seq, now - self._router_lost_at)
            self._router_lost_at = None
            self.since = now  # every token went with the router: only services lost from here on count
        for service in self.node.lost(self.loop, self.since):
            if not failsafe or service == "sim":
                raise FlightAborted(f"service {service} went away mid-flight (run {self.node.run_id})", service)
            self._tolerate(service)

    def _tolerate(self, service: str) -> None:
        if service not in self.lost:
            self.lost.add(service)
            log.warning("flight %d: service %s went away mid-flight; the vehicle's failsafe answers it", self.seq, service)


def request_flight(
    node: Node, config: FlightConfig, clock: str, timeout_s: float | None = None, check=lambda ignore=(): None, loop: tuple[str, ...] = LOOP_SERVICES,
    seen: list | None = None,
) -> Outcome:
    """Publish a `Reset` for `config` and wait for the `Outcome` of that flight (`FlightRequest`)."""
    return FlightRequest(node, config, clock, loop, check, seen).run(timeout_s)


def flight_health(node: Node, outcome: Outcome, loop: tuple[str, ...], config: FlightConfig) -> dict:
    """Did a realtime flight keep up (`dataflow.pacing`)? The sim's lateness comes with the
    outcome; every loop service's drops for this flight come from its status (`NodeStatus`:
    its node's refusals, bad and lost messages, its core's stale inputs), as `dropped` keyed
    `<service>.<kind>`. A service that does not answer for this flight is `unreported` (and the
    flight behind: its drops cannot be ruled out). Lockstep waits for everything: nothing is
    late or dropped, and no service is asked. Realtime also says what the machine did meanwhile:
    `cpu_steal_pct` (the hypervisor's share) and `cpu_wake_latency_us` (held by the sim, -1: not)."""
    health = {"late_ticks": outcome.late_ticks, "max_late_ms": outcome.max_late_ms, "max_late_at_s": outcome.max_late_at_s, "late_p99_ms": outcome.late_p99_ms,
              "dropped": {}, "unreported": [], "behind": False, "reason": outcome.reason or None}
    if outcome.clock != Clock.REALTIME:
        return health
    health.update(cpu_steal_pct=outcome.cpu_steal_pct, cpu_wake_latency_us=outcome.cpu_wake_latency_us)
    for service in loop:
        st = node.status(service, 2.0)
        if st is None or st.flight != outcome.header.flight:
            health["unreported"].append(service)
        else:
            health["dropped"].update(stage_drops(service, st.flight_drops, st.counters))
    health["behind"] = behind(config, outcome.max_late_ms, health["dropped"], health["unreported"])
    return health


def client_node(run_id: str, connect: list[str]) -> Node:
    """The flight client's node: resets out, outcomes, acks and recorder status in, liveliness watched."""
    from evplanner.io.recording import instance_source

    node = Node("fly", run_id, inputs=["sim/outcome", "ctl/ack", "rec/status"], outputs=["ctl/reset", "sim/outcome"], connect=connect,
                connect_timeout_s=CLIENT_TIMEOUT_S).open()
    node.source = instance_source("fly")  # two clients may fly on one pipeline: each counts its seqs apart
    node.watch_alive()
    return node


CLIENT_TIMEOUT_S = 3.0
"""A command-line client gives up on an unreachable router after this long (services wait longer)."""


class AttachedFlight(NamedTuple):
    outcome: Outcome
    health: dict
    recording: RecorderStatus | None


def attached_fly(run_id: str, connect: str, config: FlightConfig, clock: Clock = Clock.LOCKSTEP) -> AttachedFlight:
    """Fly on services that are already running (started by `evplanner up` or by hand)."""
    from evplanner.bus.config import connect_endpoints

    node = client_node(run_id, connect_endpoints(connect))
    try:
        alive = node.wait_alive(flight_needs(config), timeout_s=30.0, run_timeout_s=5.0) | node.alive(1.0)
        loop = tuple(s for s in ("sim", *DATAFLOW_ORDER) if s in alive)
        seen: list[RecorderStatus] = []
        outcome = request_flight(node, config, clock, loop=loop, seen=seen)
        if "recorder" in alive and not seen:
            deadline = time.monotonic() + 1.0
            while not seen and time.monotonic() < deadline:
                ev = node.recv(0.1)
                if ev is not None and isinstance(ev.msg, RecorderStatus) and ev.msg.flight == outcome.header.flight:
                    seen.append(ev.msg)
        return AttachedFlight(outcome, flight_health(node, outcome, loop, config), seen[-1] if seen else None)
    finally:
        node.close()


class Running:
    """`with X(...) as x:` for what has `start()` and `close()`: started on entry, closed on exit,
    and closed as well when it fails to start (half-started processes and sessions go too)."""

    def __enter__(self):
        try:
            self.start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Pipeline(Running):
    def __init__(
        self,
        run_id: str | None = None,
        procs: bool = False,
        record_path: str | None = None,
        rrd_path: str | None = None,
        router: str | None = None,
        log_dir: str | None = None,
        perception: bool = False,
        pgnn: bool = False,
        record_frames: bool = False,
        only: tuple[str, ...] | None = None,
        record_force: bool = False,
    ):
        """`perception`: also run the sensors and both trackers (needed by `ev`/`depth` flights
        and by any flight that renders). `pgnn`: also run the velocity-model service.
        `record_frames`: the recorder keeps every camera image (default: 10 Hz). `only`: run
        just these services (and the observers asked for): `replay --through`'s pipeline.
        `record_force`: the recorder writes over an existing `record_path` (`--force`)."""
        self.run_id = check_run_id(run_id or new_run_id())
        self.procs = procs
        self.record_path = record_path
        self.record_frames = record_frames
        self.record_force = record_force
        self.rrd_path = rrd_path
        self.endpoint = router or free_loopback_endpoint()
        self.log_dir = Path(log_dir) if log_dir else None
        self.loop = tuple(only) if only is not None else LOOP_SERVICES + (PERCEPTION_SERVICES if perception else ())
        self.pgnn = pgnn
        self._router = None
        self._threads: list[tuple[Node, threading.Thread]] = []
        self._procs: dict[str, subprocess.Popen] = {}
        self._node: Node | None = None

    def services(self) -> list[tuple[str, str, list[str]]]:
        """(node name, service module, its options) for every service this pipeline runs."""
        out = [(name, SERVICES[name].module, list(SERVICES[name].args)) for name in self.loop]
        if self.pgnn:
            out.append(("pgnn", "pgnn", []))
        if self.record_path:
            out.append(("recorder", "recorder", ["--output", self.record_path, *(["--record-frames"] if self.record_frames else []),
                                                     *(["--force"] if self.record_force else [])]))
        if self.rrd_path:
            out.append(("viewer", "viewer", ["--save", self.rrd_path]))
        return out

    def start(self) -> None:
        from evplanner.runtime.security import router_acl

        self._router = open_router([self.endpoint], acl=router_acl(self.run_id))
        for name, module, args in self.services():
            if self.procs:
                self._spawn(name, module, args)
            else:
                self._thread(module, args)
        self._node = client_node(self.run_id, [self.endpoint])
        self._node.wait_alive([n for n, _, _ in self.services()], timeout_s=60.0)
        if self.pgnn:
            self._wait_pgnn(60.0)

    def _wait_pgnn(self, timeout_s: float) -> None:
        """The pgnn service is alive before its models are loaded: wait until it answers."""
        from evplanner.messages import SpeedRequest

        deadline = time.monotonic() + timeout_s
        while self._node.query("pgnn/speed", SpeedRequest(depth_m=4.0), 0.5) is None:
            self._check_alive()
            if time.monotonic() > deadline:
                raise InfrastructureError(f"the pgnn service did not answer within {timeout_s:.0f} s (run {self.run_id})")

    def _spawn(self, name: str, module: str, args: list[str]) -> None:
        cmd = [sys.executable, "-m", f"{SERVICE_PACKAGE}.{module}", "--run", self.run_id, "--connect", self.endpoint, *args]
        out = subprocess.DEVNULL
        if self.log_dir:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            out = open(self.log_dir / f"{name}.log", "ab")  # noqa: SIM115 (kept for the child's lifetime)
        env = dict(os.environ)  # this interpreter, in our cwd and environment: the child imports the evplanner we did
        env[PARENT_ENV] = str(os.getpid())  # the service stops itself if we die without stopping it
        self._procs[name] = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env, start_new_session=True)  # it takes its niceness itself

    def _thread(self, module: str, args: list[str]) -> None:
        from evplanner.runtime.services import SPECS

        spec = SPECS[module]
        options = spec.parser().parse_args(["--run", self.run_id, "--connect", self.endpoint, *args])
        spec = spec.resolved(options)
        if spec.prepare is not None:
            spec.prepare()
        node = spec.node(self.run_id, [self.endpoint])
        node.open()
        th = threading.Thread(target=spec.serve, args=(node, options), name=f"svc-{spec.name}", daemon=True)
        th.start()
        self._threads.append((node, th))

    def fly(self, config: FlightConfig, clock: Clock = Clock.LOCKSTEP, timeout_s: float | None = None) -> Outcome:
        """Reset the pipeline to `config` and wait for the flight's outcome."""
        assert self._node is not None
        return request_flight(self._node, config, clock, timeout_s, self._check_alive, loop=self.loop)

    def health(self, outcome: Outcome, config: FlightConfig) -> dict:
        """`flight_health` of a flight of `config` flown on this pipeline."""
        assert self._node is not None
        return flight_health(self._node, outcome, self.loop, config)

    def _check_alive(self, ignore=()) -> None:
        for name, p in self._procs.items():
            if name not in ignore and p.poll() is not None:
                raise FlightAborted(f"service {name} exited with code {p.returncode} (run {self.run_id})", name)
        for node, th in self._threads:
            if node.service not in ignore and not th.is_alive() and not node.stopping:
                raise FlightAborted(f"service {node.service} stopped (run {self.run_id})", node.service)

    def close(self) -> None:
        """Stop the loop services first, then the observers (so they drain what the loop sent)."""
        if self._node is not None:
            self._node.close()
            self._node = None
        for group in (self.loop, None):
            threads = [(n, t) for n, t in self._threads if (n.service in self.loop) == (group is not None)]
            for node, _ in threads:
                node.stop()
            for node, th in threads:
                th.join(timeout=10.0)
                node.close()
            procs = [p for name, p in self._procs.items() if (name in self.loop) == (group is not None)]
            for p in procs:
                if p.poll() is None:
                    os.killpg(p.pid, signal.SIGTERM)
            for p in procs:
                try:
                    p.wait(timeout=5.0)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
                    p.wait()
        self._threads.clear()
        self._procs.clear()
        if self._router is not None:
            self._router.close()
            self._router = None
