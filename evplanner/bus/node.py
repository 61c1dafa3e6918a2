"""One small way to write a service (dora-style): declare inputs and outputs, loop over typed
events, publish typed messages.

    with Node("controller", run_id, inputs=["plan/trajectory"], latest=["sim/state"],
              outputs=["control/rotors"]) as node:
        for ev in node:
            ...
            node.publish("control/rotors", cmd)

Subscriber callbacks only hand raw bytes to a queue (they never block and never call Zenoh);
decoding and validation happen in the service's loop, where a bad message is logged with its key
and the error, counted, and dropped. `inputs` are reliable and queued in full (commands, data a
lockstep barrier needs); `latest` inputs keep only the newest sample, so a slow consumer of a
high-rate stream never grows memory. Every output is published reliable and blocking, so what
the recorder sees has no gaps, and express (unbatched): lockstep is a chain of small messages
whose latency adds up, and batching saved nothing measurable on the 600 KB frames.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from typing import NamedTuple

import msgspec

from evplanner.bus.config import CLIENT_CONNECT_TIMEOUT_S, connect_endpoints, open_client
from evplanner.bus.keys import PREFIX, alive_key, key, run_prefix, suffix_of
from evplanner.errors import ConfigError, InfrastructureError
from evplanner.messages import STREAMS, NodeStatus, decode, encode, peek_header, refusal

_STATUS = "\0status"
"""Queue marker of a status query (answered in the loop, never in Zenoh's callback thread)."""


class Event(NamedTuple):
    input: str
    """The key suffix (e.g. `sim/state`), or the raw pattern for raw inputs."""
    msg: object
    """The decoded message, or the payload bytes for raw inputs."""
    key: str


class Node:
    def __init__(
        self,
        service: str,
        run_id: str,
        inputs: Iterable[str] = (),
        latest: Iterable[str] = (),
        outputs: Iterable[str] = (),
        raw: Iterable[str] = (),
        connect: list[str] | None = None,
        connect_timeout_s: float = CLIENT_CONNECT_TIMEOUT_S,
    ):
        self.service = service
        self.run_id = run_id
        self.prefix = run_prefix(run_id)
        self.inputs, self.latest, self.outputs, self.raw = list(inputs), list(latest), list(outputs), list(raw)
        for s in self.inputs + self.latest + self.outputs:
            if s not in STREAMS:
                raise ConfigError(f"{service}: unknown stream {s!r} (known: {', '.join(STREAMS)})")
        self.connect = connect if connect is not None else connect_endpoints()
        self.connect_timeout_s = connect_timeout_s
        self.log = logging.getLogger(f"evplanner.{service}")
        self.received: Counter[str] = Counter()
        self.dropped: Counter[str] = Counter()
        self.last_seq: dict[str, int] = {}
        self.flight = -1
        """The flight this node's core serves (for its status)."""
        self.counters: Callable[[], dict[str, int]] = dict
        """The core's own counters for the current flight, reported in its status."""
        self._alive_lock = threading.Lock()
        self._alive_seen: set[str] = set()
        self._alive_lost: list[tuple[float, str]] = []
        self._q: queue.Queue = queue.Queue()
        self._latest: dict[str, tuple[str, bytes]] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._session = None
        self._handles: list = []
        self._publishers: dict = {}

    # -- lifecycle -------------------------------------------------------------------------
    def open(self) -> "Node":
        import zenoh

        self._session = open_client(self.connect, self.connect_timeout_s)
        for s in self.outputs:
            self._publishers[s] = self._session.declare_publisher(
                key(self.run_id, s), congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE, express=True
            )
        for s in self.inputs:
            self._handles.append(self._session.declare_subscriber(key(self.run_id, s), self._queued(s)))
        for s in self.latest:
            self._handles.append(self._session.declare_subscriber(key(self.run_id, s), self._newest(s)))
        for pattern in self.raw:
            self._handles.append(self._session.declare_subscriber(key(self.run_id, pattern), self._queued(pattern, raw=True)))
        self._handles.append(self._session.declare_queryable(key(self.run_id, f"status/{self.service}"), lambda q: self._q.put((_STATUS, None, q, False))))
        self._handles.append(self._session.liveliness().declare_token(alive_key(self.run_id, self.service)))
        self.log.debug("open: inputs=%s latest=%s outputs=%s", self.inputs, self.latest, self.outputs)
        return self

    def close(self) -> None:
        self._stop.set()
        if self._session is not None:
            for h in self._handles:
                try:
                    h.undeclare()
                except Exception:  # already gone with the session
                    pass
            self._handles.clear()
            self._publishers.clear()
            self._session.close()
            self._session = None

    def __enter__(self) -> "Node":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def stop(self) -> None:
        """Make the event loop end (safe from a signal handler or another thread)."""
        self._stop.set()
        self._q.put(None)

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    @property
    def session(self):
        return self._session

    # -- callbacks: hand over bytes, nothing else -----------------------------------------------
    def _queued(self, suffix: str, raw: bool = False):
        q = self._q

        def cb(sample) -> None:
            q.put((suffix, str(sample.key_expr), sample.payload.to_bytes(), raw))

        return cb

    def _newest(self, suffix: str):
        def cb(sample) -> None:
            with self._lock:
                fresh = suffix not in self._latest
                self._latest[suffix] = (str(sample.key_expr), sample.payload.to_bytes())
            if fresh:
                self._q.put((suffix, None, None, False))

        return cb

    # -- the loop -----------------------------------------------------------------------------
    def recv(self, timeout_s: float | None = None) -> Event | None:
        """The next valid event, or None on timeout or stop."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while not self._stop.is_set():
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            try:
                item = self._q.get(timeout=remaining)
            except queue.Empty:
                return None
            if item is None:
                return None
            suffix, full_key, payload, raw = item
            if suffix == _STATUS:
                self._answer_status(payload)
                continue
            if full_key is None:
                with self._lock:
                    full_key, payload = self._latest.pop(suffix)
            if raw:
                self.received[suffix] += 1
                return Event(suffix, payload, full_key)
            ev = self._decode(suffix, full_key, payload)
            if ev is not None:
                return ev
        return None

    def _decode(self, suffix: str, full_key: str, payload: bytes) -> Event | None:
        try:
            msg = decode(payload, STREAMS[suffix])
        except (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError) as e:
            self.dropped[full_key] += 1
            self.log.warning("dropped a bad message on %s: %s", full_key, e)
            if suffix == "ctl/reset":
                self._reject_reset(payload, e)
            return None
        self.received[suffix] += 1
        return Event(suffix, msg, full_key)

    def _reject_reset(self, payload: bytes, error: Exception) -> None:
        """A reset that does not validate (another client, an old recording) gets an answer, so its
        sender prints why instead of waiting for acks that never come."""
        head = peek_header(payload)
        if head is None or "ctl/ack" not in self.outputs:
            return
        self.reject(head[0], f"rejected the reset: {error}")

    def reject(self, reset_seq: int, reason: str, tick: int = -1) -> None:
        """Tell the flight client that this service cannot fly flight `reset_seq`, and why."""
        self.log.error("flight %d: %s", reset_seq, reason)
        if "ctl/ack" in self.outputs:
            self.publish("ctl/ack", refusal(self.service, reset_seq, reason, tick))

    def _answer_status(self, query) -> None:
        try:
            status = NodeStatus(service=self.service, flight=self.flight, received=dict(self.received), dropped=dict(self.dropped),
                                counters=dict(self.counters()))
            query.reply(key(self.run_id, f"status/{self.service}"), encode(status))
        except Exception as e:  # a query that timed out meanwhile, a failing counter: never the loop's end
            self.log.warning("status query not answered: %s: %s", type(e).__name__, e)
        finally:
            query.drop()

    def drain(self, quiet_s: float = 0.3) -> Iterator[Event]:
        """After a stop: whatever is still queued or arrives until the inputs are quiet for `quiet_s`."""
        while True:
            try:
                item = self._q.get(timeout=quiet_s)
            except queue.Empty:
                return
            if item is None:
                continue
            suffix, full_key, payload, raw = item
            if suffix == _STATUS:
                self._answer_status(payload)
                continue
            if full_key is None:
                with self._lock:
                    full_key, payload = self._latest.pop(suffix)
            if raw:
                yield Event(suffix, payload, full_key)
            elif (ev := self._decode(suffix, full_key, payload)) is not None:
                yield ev

    def __iter__(self) -> Iterator[Event]:
        while not self._stop.is_set():
            ev = self.recv(timeout_s=0.2)
            if ev is not None:
                yield ev

    def publish(self, suffix: str, msg) -> int:
        """Stamp the header (per-key sequence number, wall clock) and publish; returns the seq."""
        seq = self.last_seq.get(suffix, -1) + 1
        header = msgspec.structs.replace(msg.header, seq=seq, source=self.service, wall_ns=time.time_ns())
        self._publishers[suffix].put(encode(msgspec.structs.replace(msg, header=header)))
        self.last_seq[suffix] = seq
        return seq

    # -- queries (request/reply) --------------------------------------------------------------
    def serve_queries(self, suffix: str, handle, poll_s: float = 0.2) -> None:
        """Answer queries on `evp/<run>/<suffix>` until stopped: `handle(request) -> reply`.

        The callback only hands the query over; decoding, `handle` and the reply happen here. A
        payload that does not decode gets `handle(None)` (whose reply says what was wrong)."""
        from evplanner.messages import QUERIES

        req_type, _ = QUERIES[suffix]
        pending: queue.Queue = queue.Queue()
        qbl = self._session.declare_queryable(key(self.run_id, suffix), pending.put)
        self._handles.append(qbl)
        while not self.stopping:
            try:
                q = pending.get(timeout=poll_s)
            except queue.Empty:
                continue
            try:
                try:
                    req = decode(q.payload.to_bytes(), req_type) if q.payload is not None else None
                except (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError) as e:
                    self.dropped[str(q.key_expr)] += 1
                    self.log.warning("bad query on %s: %s", q.key_expr, e)
                    req = None
                q.reply(key(self.run_id, suffix), encode(handle(req)))
            except Exception as e:  # a failing answer must not end the service
                self.log.error("query on %s not answered: %s: %s", q.key_expr, type(e).__name__, e)
            finally:
                q.drop()

    def query(self, suffix: str, request, timeout_s: float = 0.5):
        """The first valid reply to `request` on `evp/<run>/<suffix>`, or None (no answer in time)."""
        from evplanner.messages import QUERIES

        _, reply_type = QUERIES.get(suffix) or QUERIES[suffix.split("/", 1)[0] + "/*"]
        for reply in self._session.get(key(self.run_id, suffix), payload=encode(request), timeout=timeout_s):
            if reply.ok is None:
                continue
            try:
                return decode(reply.ok.payload.to_bytes(), reply_type)
            except (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError) as e:
                self.log.warning("bad reply on %s: %s", suffix, e)
        return None

    def status(self, service: str, timeout_s: float = 1.0) -> NodeStatus | None:
        """`service`'s counters (None: it did not answer in time)."""
        from evplanner.messages import StatusRequest

        return self.query(f"status/{service}", StatusRequest(), timeout_s)

    def watch_alive(self) -> None:
        """Follow this run's liveliness tokens, so `lost()` can tell which services went away."""

        def cb(sample) -> None:
            name = suffix_of(self.run_id, str(sample.key_expr)).split("/", 1)[-1]
            with self._alive_lock:
                if str(sample.kind).endswith("DELETE"):
                    self._alive_lost.append((time.monotonic(), name))
                else:
                    self._alive_seen.add(name)

        self._handles.append(self._session.liveliness().declare_subscriber(key(self.run_id, "alive/*"), cb, history=True))

    def lost(self, services: Iterable[str], since: float = 0.0) -> list[str]:
        """Services of `services` whose token went away after `since` (monotonic time), even if
        they are back: a restarted service has lost its part of the flight."""
        want = set(services)
        with self._alive_lock:
            return sorted({name for t, name in self._alive_lost if t >= since and name in want})

    def router_connected(self) -> bool:
        return bool(self._session.info.routers_zid())

    def alive_runs(self, timeout_s: float = 1.0) -> dict[str, set[str]]:
        """Every run id with a live service on this router, and its services."""
        runs: dict[str, set[str]] = {}
        for r in self._session.liveliness().get(f"{PREFIX}/*/alive/*", timeout=timeout_s):
            if r.ok is not None:
                parts = str(r.ok.key_expr).split("/")
                if len(parts) == 4:
                    runs.setdefault(parts[1], set()).add(parts[3])
        return runs

    def alive(self, timeout_s: float = 1.0) -> set[str]:
        """Services of this run whose liveliness token is visible now."""
        replies = self._session.liveliness().get(key(self.run_id, "alive/*"), timeout=timeout_s)
        return {suffix_of(self.run_id, str(r.ok.key_expr)).split("/", 1)[1] for r in replies if r.ok is not None}

    def wait_alive(self, services: Iterable[str], timeout_s: float = 20.0, run_timeout_s: float | None = None) -> set[str]:
        """Wait until every one of `services` is alive; returns every service of the run seen alive
        then. `run_timeout_s`: give up sooner when no service at all of this run shows up (a
        wrong run id), naming the runs that are alive."""
        want = set(services)
        t0 = time.monotonic()
        while True:
            alive = self.alive(0.5) - {self.service}
            missing = want - alive
            if not missing:
                return alive
            waited = time.monotonic() - t0
            if waited > timeout_s or (run_timeout_s is not None and not alive and waited > run_timeout_s):
                others = {r: s for r, s in self.alive_runs(0.5).items() if r != self.run_id}
                seen = f"alive runs on this router: {', '.join(f'{r} ({len(s)} services)' for r, s in sorted(others.items()))}" if others else "no run is alive on this router"
                if not alive:
                    raise InfrastructureError(f"no service of run {self.run_id!r} is alive after {waited:.0f} s ({seen})")
                raise InfrastructureError(f"run {self.run_id!r}: services not alive after {waited:.0f} s: {', '.join(sorted(missing))} ({seen})")
            time.sleep(0.05)
