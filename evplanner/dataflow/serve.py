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

import contextlib
import logging
import time

import msgspec

from evplanner.config import Clock, FlightConfig
from evplanner.bus.node import Node
from evplanner.bus.sched import CpuTimes, WakeLatency, realtime_wake_latency_us
from evplanner.messages import Ack, Outcome, Reset
from evplanner.dataflow.graph import ROLES, SERVICES, NodeRole
from evplanner.dataflow.lockstep import Aborted, CoreFlight, Outbox, Restart, SimGate, failure, freeze_heap
from evplanner.dataflow.pacing import Pacing
from evplanner.dataflow.sim import SimCore



WARM_CONFIG = FlightConfig(tracker="ev")
"""A perception flight's config, built once when a service starts (`warm_up`)."""


def warm_up(make) -> None:
    """Build a core once at start-up (`ServiceSpec.prepare`) and throw it away: the imports
    (torch), the compiled kernels' loading and the first allocations are paid before the
    service says it is up, not in the 2 s a flight client gives for acks nor in a realtime
    flight's first hover."""
    try:
        core = make(WARM_CONFIG, Clock.LOCKSTEP)
        if (close := getattr(core, "close", None)) is not None:
            close()
    except Exception:  # a reset will say why, to the client that sends it
        logging.getLogger(__name__).exception("warm-up failed")
    freeze_heap()


def serve_sim(node: Node, clock: str | None = None, max_flights: int | None = None) -> None:
    """`clock` overrides the clock each `Reset` asks for."""
    outbox, flights, reset = Outbox(node), 0, None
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
            _serve_flight(node, outbox, reset, SimGate(reset.header.seq, early_acks))
            flights, reset = flights + 1, None
        except Restart as r:
            reset = r.reset
        except Aborted:
            node.log.warning("flight %d aborted by the flight client", reset.header.seq)
            reset = None
        except Exception as e:  # a reset the world cannot be built from, a bug: the service lives on
            node.log.exception("flight %d failed", reset.header.seq)
            node.reject(reset.header.seq, f"the sim failed: {failure(e)}")
            reset = None


def _take(gate: SimGate, core: SimCore, msg) -> None:
    if (traj := gate.take(msg)) is not None:
        core.set_trajectory(traj)


def _wait(node: Node, gate: SimGate, core: SimCore, done, on_idle=None) -> bool:
    """Take events until `done()`; after a second without any, `on_idle()` (republish)."""
    idle_since = time.monotonic()
    while not done():
        ev = node.recv(0.5)
        if node.stopping:
            return False
        if ev is not None:
            _take(gate, core, ev.msg)
            idle_since = time.monotonic()
        elif on_idle is not None and time.monotonic() - idle_since > 1.0:
            on_idle()
            idle_since = time.monotonic()
    return True


def _serve_flight(node: Node, outbox: Outbox, reset: Reset, gate: SimGate) -> None:
    node.flight = gate.flight
    core = SimCore(reset.config, flight_id=gate.flight)
    freeze_heap()
    try:
        outbox.new_flight()
        outbox.ack(gate.flight, -1, 0.0, reset_seq=gate.flight)
        if not _wait(node, gate, core, lambda: gate.acked_by(reset.loop_services)):
            return
        realtime = reset.clock == Clock.REALTIME
        with WakeLatency(realtime_wake_latency_us()) if realtime else contextlib.nullcontext() as wake:
            if wake is not None and wake.latency_us is not None and not wake.held:
                node.log.warning("flight %d: CPU wake-up latency not held (%s): idle CPUs may halt, and a VM's ticks run late", gate.flight, wake.error)
            _fly_ticks(node, outbox, reset, gate, core, wake)
    finally:
        core.close()


def _fly_ticks(node: Node, outbox: Outbox, reset: Reset, gate: SimGate, core: SimCore, wake: WakeLatency | None) -> bool:
    """Tick until the flight ends and publish its outcome (`wake`: realtime's held wake-up
    latency, None in lockstep); False: stopped first."""
    realtime = wake is not None
    pacing, cpu = Pacing(1.0 / core.config.physics_rate_hz), CpuTimes()
    pacing.start()
    while not core.finished:
        k, state = core.tick, core.state()
        if core.renders_now():
            outbox.publish("sim/frame", core.frame())
        outbox.publish("sim/state", state)
        if realtime:
            _realtime_step(node, gate, core)
            time.sleep(pacing.done(core.t_s))
            continue
        # A subscriber that has just (re)connected may miss a first publication: if the tick
        # stalls, the same state goes out again (the others answer a tick once, idempotently).
        if not _wait(node, gate, core, lambda k=k: gate.command_ready(k), on_idle=lambda state=state: outbox.publish("sim/state", state)):
            return False
        core.step(gate.commands.pop(k))
    host = {"cpu_steal_pct": cpu.steal_pct(), "cpu_wake_latency_us": wake.latency_us if wake.held else -1} if realtime else {}
    _publish_outcome(outbox, reset, core, pacing, host)
    return True


def _realtime_step(node: Node, gate: SimGate, core: SimCore) -> None:
    """Realtime: take what has come, then step on the newest command (the sim's landing once commands stop)."""
    while (ev := node.recv(0.0)) is not None:
        _take(gate, core, ev.msg)
    engaged = core.landing is not None
    core.step(core.realtime_command(gate.newest_command(None)), strict=False)
    if core.landing is not None and not engaged:
        node.log.warning("flight %d: no rotor command for %.2f s: failsafe landing (command_loss)", gate.flight, core.config.failsafe.command_timeout_s)


def _publish_outcome(outbox: Outbox, reset: Reset, core: SimCore, pacing: Pacing, host: dict) -> None:
    """The final state and the outcome; realtime (`host` given: the machine's steal and the held
    wake-up latency): with every tick's lateness (`dataflow.pacing`)."""
    outbox.publish("sim/state", core.state())
    result = core.result()
    timing = {**pacing.summary(result.sim_time_s), **host} if host else {"rtf": result.sim_time_s / max(pacing.wall_s(), 1e-9)}
    outbox.publish("sim/outcome", Outcome(header=core.header(), run_id=reset.run_id, result=result, clock=reset.clock, **timing))


def serve_core(node: Node, role: NodeRole, override=None, make=None) -> None:
    """Any node but the sim: its core behind the lockstep barrier, or in realtime handling each
    message as it arrives (`lockstep.CoreFlight`). `override(config)` changes each reset's config
    for this node only (the planner's `--mode`); `make(config, clock)` replaces the role's core
    factory (the planner service's core asks the `pgnn` service for speeds)."""
    outbox, flight = Outbox(node), None
    for ev in node:
        m = ev.msg
        if isinstance(m, Reset):
            flight = CoreFlight.start(node, outbox, role, m, make or role.make, override)
            node.flight, node.counters = m.header.seq, dict if flight is None else getattr(flight.core, "counters", dict)
        elif flight is not None and m.header.flight == flight.flight:
            flight = flight.take(ev.input, m, ev.key)


def table_spec(name: str, serve, doc: str, add_options=None, resolve=None, prepare=None):
    """The `ServiceSpec` of `name`, its streams as the dataflow table (`graph.TABLE`) declares them."""
    from evplanner.bus.service import ServiceSpec

    extra = {k: v for k, v in (("add_options", add_options), ("resolve", resolve), ("prepare", prepare)) if v is not None}
    return ServiceSpec(name, serve, **SERVICES[name].streams, doc=doc, nice=SERVICES[name].nice, **extra)


def role_spec(name: str, doc: str, add_options=None, override=None, resolve=None, make=None):
    """The `ServiceSpec` of the lockstep node `name`. `override(args, config)` and
    `make(args, node, config, clock)`: see `serve_core`."""
    role = ROLES[name]

    def serve(node, args):
        serve_core(
            node, role, None if override is None else (lambda c: override(args, c)),
            None if make is None else (lambda c, clock: make(args, node, c, clock)),
        )

    return table_spec(name, serve, doc, add_options, resolve, prepare=lambda: warm_up(role.make))
