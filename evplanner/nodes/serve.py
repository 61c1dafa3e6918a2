"""Service loops: each wraps one node core in the lockstep or realtime protocol.

Lockstep, per tick k: the sim publishes `sim/frame` (camera ticks) and `sim/state` (k); the
sensors turn the frame into events and a depth frame and ack k; the trackers wait for those
acks (and what they name), detect, and ack k; the planner waits for its tracker's ack, answers
with its trajectory (if it commits one) and an `Ack` (k) naming the last trajectory seq; the
controller waits for that ack (and that trajectory), then publishes `control/rotors` (k), which
is its ack; the sim waits for the command (and the trajectory it names), then steps. Every
service sees exactly what the in-process loop would, in the same order (see `graph`), so the
flight is bit-identical however the processes are scheduled. A `Reset` starts a flight: every
loop service acks it before the sim publishes tick 0. Realtime: the sim steps at the wall clock
and applies the newest command; the others handle each message as it arrives.
"""

from __future__ import annotations

import time
from collections import Counter

import msgspec

from evplanner.bus.node import Node
from evplanner.errors import BadMessage
from evplanner.nodes import graph
from evplanner.messages import Ack, Header, Outcome, Reset, RotorCommand, Trajectory
from evplanner.nodes.graph import Deps, NodeRole
from evplanner.nodes.sim import SimCore

SIM_INPUTS = ["ctl/reset", "control/rotors", "ctl/ack", "plan/trajectory", "sim/outcome"]
"""`sim/outcome`: the flight client's abort record ends a flight the sim is still waiting on."""
SIM_OUTPUTS = ["sim/state", "sim/frame", "sim/outcome", "ctl/ack"]


def _ack(node: Node, flight: int, tick: int, stamp_s: float, reset_seq: int = -1) -> None:
    """Counts per output key *in this flight*, so a consumer that (re)started after earlier flights,
    or a replay that starts mid-run, waits for exactly what this flight sent."""
    published = {s: node.last_seq.get(s, -1) - node.flight_base.get(s, -1) for s in node.outputs if s != "ctl/ack"}
    header = Header(stamp_s=stamp_s, tick=tick, flight=flight)
    node.publish("ctl/ack", Ack(header=header, service=node.service, reset_seq=reset_seq, published=published))


class _Restart(Exception):
    def __init__(self, reset: Reset):
        self.reset = reset


class _Aborted(Exception):
    """The flight client gave the flight up (a service died): stop waiting for its ticks."""


def _failure(e: Exception) -> str:
    return f"{type(e).__name__}: {e}"


def serve_sim(node: Node, clock: str | None = None, max_flights: int | None = None) -> None:
    """`clock` ("lockstep"/"realtime") overrides the clock each `Reset` asks for."""
    flights = 0
    reset = None
    early_acks: list[Ack] = []  # reset acks can overtake the reset itself (they take other routes)
    while not node.stopping and (max_flights is None or flights < max_flights):
        if reset is None:
            ev = node.recv(0.2)
            if ev is not None and isinstance(ev.msg, Ack) and ev.msg.reset_seq >= 0:
                early_acks = [*early_acks[-32:], ev.msg]
            if ev is None or not isinstance(ev.msg, Reset):
                continue
            reset = ev.msg
        if clock is not None and reset.clock != clock:
            reset = msgspec.structs.replace(reset, clock=clock)
        try:
            _fly(node, reset, early_acks)
            flights += 1
            reset = None
        except _Restart as r:
            reset = r.reset
        except _Aborted:
            node.log.warning("flight %d aborted by the flight client", reset.header.seq)
            reset = None
        except Exception as e:  # a reset the world cannot be built from, a bug: the service lives on
            node.log.exception("flight %d failed", reset.header.seq)
            node.reject(reset.header.seq, f"the sim failed: {_failure(e)}")
            reset = None


def _fly(node: Node, reset: Reset, early_acks: list[Ack]) -> None:
    del early_acks[:-32]
    rseq = reset.header.seq
    node.flight = rseq
    core = SimCore(reset.config, flight_id=rseq)
    _ack(node, rseq, -1, 0.0, reset_seq=rseq)
    try:
        reset_acks: set[str] = {a.service for a in early_acks if a.reset_seq == rseq}
        commands: dict[int, RotorCommand] = {}
        traj_seq = -1

        def take(ev) -> None:
            nonlocal traj_seq
            m = ev.msg
            if isinstance(m, Reset):
                raise _Restart(m)
            if isinstance(m, Outcome):
                if m.aborted and m.header.flight == rseq:
                    raise _Aborted()
                return
            if isinstance(m, Ack) and m.reset_seq >= 0:
                early_acks.append(m)  # possibly for a reset that is still on its way
                if m.reset_seq == rseq:
                    reset_acks.add(m.service)
            elif m.header.flight != rseq:
                return  # left over from an earlier flight
            elif isinstance(m, RotorCommand):
                commands[m.header.tick] = m
            elif isinstance(m, Trajectory) and m.header.seq > traj_seq:
                traj_seq = m.header.seq
                core.set_trajectory(m)

        def wait(done, on_idle=None) -> bool:
            """Take events until `done()`. After a second without any, `on_idle()` (republish)."""
            idle_since = time.monotonic()
            while not done():
                ev = node.recv(0.5)
                if node.stopping:
                    return False
                if ev is not None:
                    take(ev)
                    idle_since = time.monotonic()
                elif on_idle is not None and time.monotonic() - idle_since > 1.0:
                    on_idle()
                    idle_since = time.monotonic()
            return True

        if not wait(lambda: reset_acks >= set(reset.loop_services)):
            return
        realtime = reset.clock == "realtime"
        wall0 = time.perf_counter()
        last_cmd = RotorCommand(header=core.header(), omega_cmd_rad_s=list(core.world.motors.omega_rad_s), saturated=False)
        while not core.finished:
            k = core.tick
            state = core.state()
            if core.is_frame_tick():
                node.publish("sim/frame", core.frame())
            node.publish("sim/state", state)
            if realtime:
                while (ev := node.recv(0.0)) is not None:
                    take(ev)
                last_cmd = commands.pop(max(commands), last_cmd) if commands else last_cmd
                commands.clear()
                core.step(last_cmd, strict=False)
                lag = wall0 + core.t_s - time.perf_counter()
                if lag > 0:
                    time.sleep(lag)
                continue
            # A subscriber that has just (re)connected may miss a first publication: if the tick
            # stalls, the same state goes out again (the others answer a tick once, idempotently).
            ok = wait(
                lambda k=k: k in commands and commands[k].trajectory_seq <= traj_seq,
                on_idle=lambda state=state: node.publish("sim/state", state),
            )
            if not ok:
                return
            core.step(commands.pop(k))
        wall = time.perf_counter() - wall0
        node.publish("sim/state", core.state())
        result = core.result()
        node.publish(
            "sim/outcome",
            Outcome(header=core.header(), run_id=reset.run_id, result=result, rtf=result.sim_time_s / max(wall, 1e-9), clock=reset.clock),
        )
    finally:
        core.close()


def _handle(node: Node, core, stream: str, msg, key: str) -> list:
    """Run the core on one message and publish what it returns; unusable content is logged with
    its key and dropped (the first few times, then every 100th, so a broken sender cannot flood the log)."""

    def bad(e: BadMessage) -> None:
        node.dropped[key] += 1
        n = node.dropped[key]
        if n <= 5 or n % 100 == 0:
            node.log.warning("dropped a message on %s (%d so far): %s", key, n, e)

    outs = graph.handle(core, stream, msg, bad)
    for out_stream, out in outs:
        node.publish(out_stream, out)
    return outs


def serve_core(node: Node, role: NodeRole, override=None, make=None) -> None:
    """Any node but the sim: a core behind the lockstep barrier (see `graph`) or, in realtime,
    handling each message as it arrives. `override(config)` changes each reset's config for this
    node only (the planner's `--mode`); `make(config, clock)` replaces the role's core factory
    (the planner service's core asks the `pgnn` service for speeds)."""
    make = make or role.make
    core, flight, lockstep = None, -1, True
    deps: Deps = {}
    order = {s: i for i, s in enumerate(role.data)}
    arrived: Counter[tuple[str, str]] = Counter()  # (source, stream) -> messages of this flight
    acks: dict[tuple[str, int], dict[str, int]] = {}
    pending: list[tuple[tuple, str, object, str]] = []
    opened: set[int] = set()
    done, done_stamp, done_out = -1, 0.0, []

    def ready(k: int) -> bool:
        for up, needed in deps.items():
            if not needed(k):
                continue
            published = acks.get((up, k))
            if published is None:
                return False
            if any(s in order and arrived[(up, s)] < count for s, count in published.items()):
                return False
        return True

    for ev in node:
        m, stream, h = ev.msg, ev.input, ev.msg.header
        if isinstance(m, Reset):
            core, flight, lockstep = None, h.seq, m.clock == "lockstep"
            try:
                config = m.config if override is None else override(m.config)
                core = make(config, m.clock)
                deps = role.depends(m.config, m.loop_services, core)
            except Exception as e:  # the service lives on and says why it cannot fly this one
                node.log.exception("reset %d", flight)
                node.reject(flight, f"cannot start the flight: {_failure(e)}")
                core, node.counters = None, dict
                continue
            node.flight, node.counters = flight, getattr(core, "counters", dict)
            node.flight_base = dict(node.last_seq)
            arrived.clear()
            acks.clear()
            pending.clear()
            opened.clear()
            done, done_out = -1, []
            _ack(node, flight, -1, 0.0, reset_seq=flight)
            continue
        if core is None or h.flight != flight:
            continue  # before the first reset, or left over from an earlier flight
        if stream in order:
            arrived[(h.source, stream)] += 1
        if isinstance(m, Ack):
            if m.reset_seq < 0 and m.service in deps and h.tick > done:
                acks[(m.service, h.tick)] = m.published
                if role.trigger is None:
                    opened.add(h.tick)
        elif not lockstep:
            try:
                _handle(node, core, stream, m, ev.key)
            except Exception as e:
                node.log.exception("flight %d", flight)
                node.reject(flight, f"failed on {ev.key}: {_failure(e)}", tick=max(h.tick, 0))
                core = None
            continue
        elif stream == role.trigger and h.tick <= done:
            # A republished trigger (the sim repeats a stalled tick): answer it again, idempotently.
            if h.tick == done:
                if role.acks:
                    _ack(node, flight, done, done_stamp)
                for out_stream, out in done_out:
                    node.publish(out_stream, out)
            continue
        elif stream == role.trigger and h.tick in opened:
            continue
        else:
            pending.append((role.tick_order(stream, h), stream, m, ev.key))
            if stream == role.trigger:
                opened.add(h.tick)
        while opened:
            k = min(opened)
            if not ready(k):
                break
            opened.discard(k)
            batch = sorted((p for p in pending if p[0][0] <= k), key=lambda p: p[0])
            pending[:] = [p for p in pending if p[0][0] > k]
            outs = []
            try:
                for _, s, msg, key in batch:
                    outs += _handle(node, core, s, msg, key)
            except Exception as e:  # a bug in a core: the flight cannot go on, the service can
                node.log.exception("flight %d, tick %d", flight, k)
                node.reject(flight, f"failed at tick {k}: {_failure(e)}", tick=k)
                core = None
                break
            done, done_out = k, outs
            done_stamp = next((msg.header.stamp_s for _, s, msg, _ in batch if s == role.trigger), 0.0)
            if role.acks:
                _ack(node, flight, k, done_stamp)
            for a in [a for a in acks if a[1] <= k]:
                del acks[a]


def role_spec(name: str, doc: str, add_options=None, override=None, resolve=None, make=None):
    """The `ServiceSpec` of the node `name` in the dataflow graph. `override(args, config)` and
    `make(args, node, config, clock)`: see `serve_core`."""
    from evplanner.bus.service import ServiceSpec
    from evplanner.nodes.graph import ROLES

    role = ROLES[name]
    extra = {k: v for k, v in (("add_options", add_options), ("resolve", resolve)) if v is not None}

    def serve(node, args):
        serve_core(
            node, role, None if override is None else (lambda c: override(args, c)),
            None if make is None else (lambda c, clock: make(args, node, c, clock)),
        )

    return ServiceSpec(name, serve, inputs=role.inputs, latest=role.latest, outputs=role.all_outputs, doc=doc, **extra)
