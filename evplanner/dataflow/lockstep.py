"""Lockstep as objects: the rules that make a flight over the bus bit-identical to the in-process
loop, with their state explicit and no transport in sight.

- `Outbox`: a node's publications, counted per flight, and the `Ack` that names those counts.
- `Barrier`: one node's wait for tick k: its trigger (or an upstream ack) opens k; k is handled
  once every upstream node it depends on at k has acked k and everything that ack names has
  arrived; a republished trigger of the last handled tick is answered again, idempotently.
- `CoreFlight`: a node core serving one flight behind its barrier (lockstep) or handling each
  message as it comes (realtime).
- `SimGate`: the sim's side: reset acks (kept even when they overtake the reset), commands by
  tick, the newest trajectory; a new reset or the client's abort ends the flight.

A "port" is what these need of a transport: `publish(stream, msg) -> seq`, `reject(flight,
reason, tick)`, `service`, `outputs`, `log`, `dropped` (a Counter). `evplanner.bus.Node` is one;
`evplanner.dataflow.memory` has an in-memory one for ordering tests.
"""

from __future__ import annotations

import gc
from collections import Counter
from collections.abc import Callable, Iterable
from typing import NamedTuple

from evplanner.config import Clock
from evplanner.errors import BadMessage
from evplanner.messages import Ack, Header, Outcome, Reset, RotorCommand, Trajectory
from evplanner.dataflow import graph
from evplanner.dataflow.graph import Deps, NodeRole


def failure(e: Exception) -> str:
    return f"{type(e).__name__}: {e}"


class Outbox:
    """Publishes for one node and counts, per flight, what went out on each output key, so its
    acks say how many messages of *this* flight a consumer must have (a consumer restarted
    between flights, or a replay started mid-run, waits for exactly those)."""

    def __init__(self, port):
        self.port = port
        self.counts: Counter[str] = Counter()

    def new_flight(self) -> None:
        self.counts.clear()

    def publish(self, stream: str, msg) -> int:
        seq = self.port.publish(stream, msg)
        self.counts[stream] += 1
        return seq

    def ack(self, flight: int, tick: int, stamp_s: float, reset_seq: int = -1) -> None:
        published = {s: self.counts[s] for s in self.port.outputs if s != "ctl/ack"}
        self.port.publish("ctl/ack", Ack(header=Header(stamp_s=stamp_s, tick=tick, flight=flight), service=self.port.service, reset_seq=reset_seq, published=published))


class Due(NamedTuple):
    """What a node does next: handle `inputs` (in this order) for `tick`, then ack it (lockstep);
    `tick` None: handle one message now, no ack (realtime); `repeat`: answer tick again."""

    tick: int | None
    inputs: list[tuple[str, object, str]]
    repeat: bool = False


class Barrier:
    """One node's lockstep wait for one flight (see the module docstring)."""

    def __init__(self, role: NodeRole, deps: Deps):
        self.role, self.deps = role, deps
        self.order = {s: i for i, s in enumerate(role.data)}
        self.arrived: Counter[tuple[str, str]] = Counter()
        """(publisher, stream) -> messages of this flight received."""
        self.acks: dict[tuple[str, int], dict[str, int]] = {}
        """(upstream node, tick) -> the counts its ack names."""
        self.pending: list[tuple[tuple, str, object, str]] = []
        self.opened: set[int] = set()
        self.done = -1
        """The last tick handled."""

    def ready(self, k: int) -> bool:
        for up, needed in self.deps.items():
            if not needed(k):
                continue
            published = self.acks.get((up, k))
            if published is None:
                return False
            if any(s in self.order and self.arrived[(up, s)] < count for s, count in published.items()):
                return False
        return True

    def take(self, stream: str, msg, key: str) -> list[Due]:
        """One message of this flight in; the ticks (or repeats) it makes due out."""
        h, trigger = msg.header, self.role.trigger
        if stream in self.order:
            self.arrived[(h.source, stream)] += 1
        if isinstance(msg, Ack):
            if msg.reset_seq < 0 and msg.service in self.deps and h.tick > self.done:
                self.acks[(msg.service, h.tick)] = msg.published
                if trigger is None:
                    self.opened.add(h.tick)
        elif stream == trigger and h.tick <= self.done:
            return [Due(h.tick, [], repeat=True)] if h.tick == self.done else []
        elif stream == trigger and h.tick in self.opened:
            return []
        else:
            self.pending.append((self.role.tick_order(stream, h), stream, msg, key))
            if stream == trigger:
                self.opened.add(h.tick)
        return self._due()

    def _due(self) -> list[Due]:
        out = []
        while self.opened:
            k = min(self.opened)
            if not self.ready(k):
                break
            self.opened.discard(k)
            batch = sorted((p for p in self.pending if p[0][0] <= k), key=lambda p: p[0])
            self.pending[:] = [p for p in self.pending if p[0][0] > k]
            self.done = k
            for a in [a for a in self.acks if a[1] <= k]:
                del self.acks[a]
            out.append(Due(k, [(s, m, key) for _, s, m, key in batch]))
        return out


def freeze_heap() -> None:
    """Collect now and exempt what is left from later collections (`gc.freeze`), before a flight
    starts: with torch loaded a full collection takes ~150 ms, which mid-flight stalls a realtime
    service long enough to drop event batches."""
    gc.collect()
    gc.freeze()


class CoreFlight:
    """A node core serving one flight: `take` each message of the flight; None once the core
    failed (the port has told the flight client why)."""

    def __init__(self, port, outbox: Outbox, role: NodeRole, reset: Reset, make: Callable, override: Callable | None = None):
        self.port, self.outbox, self.role = port, outbox, role
        self.flight, self.lockstep = reset.header.seq, reset.clock == Clock.LOCKSTEP
        config = reset.config if override is None else override(reset.config)
        self.core = make(config, reset.clock)
        self.barrier = Barrier(role, role.depends(reset.config, reset.loop_services, self.core))
        self.last_stamp_s, self.last_out = 0.0, []
        freeze_heap()
        outbox.new_flight()
        outbox.ack(self.flight, -1, 0.0, reset_seq=self.flight)

    @classmethod
    def start(cls, port, outbox: Outbox, role: NodeRole, reset: Reset, make: Callable, override: Callable | None = None) -> "CoreFlight | None":
        """The flight, or None (and the reset refused with the reason) if its core cannot be built."""
        try:
            return cls(port, outbox, role, reset, make, override)
        except Exception as e:  # the service lives on and says why it cannot fly this one
            port.log.exception("reset %d", reset.header.seq)
            port.reject(reset.header.seq, f"cannot start the flight: {failure(e)}")
            return None

    def take(self, stream: str, msg, key: str) -> "CoreFlight | None":
        dues = [Due(None, [(stream, msg, key)])] if not self.lockstep and not isinstance(msg, Ack) else self.barrier.take(stream, msg, key)
        for due in dues:
            if due.repeat:
                self._answer(due.tick, self.last_stamp_s, self.last_out)
                continue
            try:
                outs = [out for s, m, k in due.inputs for out in self._handle(s, m, k)]
            except Exception as e:  # a bug in a core: the flight cannot go on, the service can
                self.port.log.exception("flight %d, tick %s", self.flight, due.tick)
                self.port.reject(self.flight, f"failed at tick {due.tick if due.tick is not None else msg.header.tick}: {failure(e)}", tick=max(msg.header.tick, 0))
                return None
            if due.tick is None:
                continue
            stamp = next((m.header.stamp_s for s, m, _ in due.inputs if s == self.role.trigger), 0.0)
            self.last_stamp_s, self.last_out = stamp, outs
            self._answer(due.tick, stamp, [])
        return self

    def _answer(self, tick: int, stamp_s: float, republish: list) -> None:
        if self.role.acks:
            self.outbox.ack(self.flight, tick, stamp_s)
        for out_stream, out in republish:
            self.outbox.publish(out_stream, out)

    def _handle(self, stream: str, msg, key: str) -> list:
        """Run the core on one message and publish what it returns; unusable content is logged with
        its key and dropped (the first few times, then every 100th, so a broken sender cannot flood the log)."""

        def bad(e: BadMessage) -> None:
            self.port.dropped[key] += 1
            n = self.port.dropped[key]
            if n <= 5 or n % 100 == 0:
                self.port.log.warning("dropped a message on %s (%d so far): %s", key, n, e)

        outs = graph.handle(self.core, msg, bad)
        for out_stream, out in outs:
            self.outbox.publish(out_stream, out)
        return outs


class Restart(Exception):
    """A new reset arrived mid-flight: start that flight instead."""

    def __init__(self, reset: Reset):
        self.reset = reset


class Aborted(Exception):
    """The flight client gave the flight up (a service died): stop waiting for its ticks."""


class SimGate:
    """The sim's side of lockstep for flight `flight`. `early_acks` is kept across flights by the
    sim's loop: a reset ack can overtake the reset itself (they take other routes)."""

    def __init__(self, flight: int, early_acks: list[Ack]):
        self.flight = flight
        self.early_acks = early_acks
        del early_acks[:-32]
        self.reset_acks: set[str] = {a.service for a in early_acks if a.reset_seq == flight}
        self.commands: dict[int, RotorCommand] = {}
        self.traj_seq = -1
        self.trajectory: Trajectory | None = None

    def take(self, msg) -> Trajectory | None:
        """One message in; a newer trajectory out (to hand to the sim core). Raises `Restart` on a
        reset and `Aborted` on the client's abort record of this flight."""
        if isinstance(msg, Reset):
            raise Restart(msg)
        if isinstance(msg, Outcome):
            if msg.aborted and msg.header.flight == self.flight:
                raise Aborted()
            return None
        if isinstance(msg, Ack) and msg.reset_seq >= 0:
            self.early_acks.append(msg)  # possibly for a reset that is still on its way
            if msg.reset_seq == self.flight:
                self.reset_acks.add(msg.service)
        elif msg.header.flight != self.flight:
            return None  # left over from an earlier flight
        elif isinstance(msg, RotorCommand):
            self.commands[msg.header.tick] = msg
        elif isinstance(msg, Trajectory) and msg.header.seq > self.traj_seq:
            self.traj_seq = msg.header.seq
            return msg
        return None

    def acked_by(self, services: Iterable[str]) -> bool:
        return self.reset_acks >= set(services)

    def command_ready(self, k: int) -> bool:
        """The controller's command for tick k has come, and so has the trajectory it names."""
        return k in self.commands and self.commands[k].trajectory_seq <= self.traj_seq

    def newest_command(self, default: RotorCommand) -> RotorCommand:
        """Realtime: the newest command (older ones are dropped)."""
        cmd = self.commands.pop(max(self.commands), default) if self.commands else default
        self.commands.clear()
        return cmd
