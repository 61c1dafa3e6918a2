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
lockstep barrier needs); `latest` inputs keep only the newest sample (the newest of the node's
flight and the newest of anything else: see `_newest`), so a slow consumer of a high-rate stream
never grows memory. Every output is published reliable and blocking, so what
the recorder sees has no gaps, and express (unbatched): lockstep is a chain of small messages
whose latency adds up, and batching saved nothing measurable on the 600 KB frames.

Big payloads (above `SHM_THRESHOLD_BYTES`: camera frames, depth images, event batches) are
written into a buffer of the node's own Zenoh `ShmProvider` (`SHM_POOL_BYTES`, created at the
first big put, its chunks reused once every receiver has let go) and put as shared memory: a
subscriber on the same host maps the buffer instead of reading 600 KB through TCP and the router.
A link that cannot share memory (another host, a session with it off) gets the bytes as usual, so
receivers do not care. A pool that is full or cannot be made costs nothing but the copy: the put
falls back to a normal one (`shm_fallbacks`), never blocks on memory, never fails. `sent_shm` and
`received_shm` count, per stream, what went and came through shared memory.

Size limits (`evplanner.bus.limits`, one table): a payload bigger than its stream's limit is
refused in the receive callback, from its length alone (never copied, never decoded), and a
reliable input's queue holds at most its stream's `queue_max_bytes`; either refusal is logged in
the loop with the key and the reason (the first few, then every 100th) and counted in `dropped`
like a malformed message (`refused` counts them by reason).

Losses: every message's header carries its publisher's per-key `seq`; on a reliable input a
jump in a publisher's seq is that many messages missing, counted in `seq_lost` per key, net of
what this node refused or could not decode itself (a publisher that starts again from 0 is
followed, not counted). A node's drops since its flight started (`flight` is set at each reset)
are in its status (`NodeStatus.flight_drops`), which the flight client reads after a realtime
flight (`dataflow.pacing`).

`EVP_SHM=0` (or `Node(shm=False)`) turns shared memory off: the session's
`transport/shared_memory/enabled` and the shared-memory puts (`evplanner.bus.config`).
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

from evplanner.bus.config import CLIENT_CONNECT_TIMEOUT_S, connect_endpoints, open_client, shm_enabled
from evplanner.bus.keys import PREFIX, alive_key, key, run_prefix, suffix_of
from evplanner.bus.limits import REPLY_MAX_PAYLOAD_BYTES, max_payload_bytes, max_query_bytes, oversize, queue_max_bytes
from evplanner.errors import ConfigError, InfrastructureError
from evplanner.messages import NodeStatus, decode, encode, peek, refusal
from evplanner.streams import STREAMS

SHM_THRESHOLD_BYTES = 32 * 1024
"""Payloads above this go through shared memory. A mapping costs an allocation and a pool chunk,
which pays for itself on big copies only; Zenoh's own implicit threshold is 3 KB, this one is
higher so commands and states (< 2 KB) never compete with frames for the pool."""
SHM_POOL_BYTES = 8 * 1024 * 1024
"""One node's shared-memory pool: about 13 camera frames of 600 KB in flight before puts fall back."""

LATEST_SOURCES = 4
"""A `latest` input keeps the newest sample of each of this many publishers (by the header's
`source`), and one more for every other publisher and every header that does not decode."""
_OTHERS = "\0others"
SEQ_SLOTS_MAX = 1024
"""(key, publisher) pairs whose seq a node follows for losses; a pipeline has a few dozen."""


def alive_runs(session, run: str = "*", timeout_s: float = 1.0) -> dict[str, set[str]]:
    """Run id -> its services whose liveliness token (`evp/<run>/alive/<service>`) `session`
    sees now: of every run, or of `run` only (a secured session may ask about its own run only)."""
    runs: dict[str, set[str]] = {}
    for r in session.liveliness().get(f"{PREFIX}/{run}/alive/*", timeout=timeout_s):
        if r.ok is not None:
            parts = str(r.ok.key_expr).split("/")
            if len(parts) == 4:
                runs.setdefault(parts[1], set()).add(parts[3])
    return runs


class ShmPool:
    """Big payloads into shared-memory buffers of one `ShmProvider`, small ones as they are.

    `payload(data)` is what to put and how: a filled `ZShmMut` and "shm", or `data` itself and ""
    (small, or shared memory off) or "fallback" (no buffer free: a normal put, never a wait)."""

    def __init__(self, pool_bytes: int = SHM_POOL_BYTES, threshold_bytes: int = SHM_THRESHOLD_BYTES, enabled: bool = True, log=None):
        if not isinstance(pool_bytes, int) or pool_bytes <= 0:
            raise ConfigError(f"shared-memory pool size must be a positive number of bytes, not {pool_bytes!r}")
        if not isinstance(threshold_bytes, int) or threshold_bytes < 0:
            raise ConfigError(f"shared-memory threshold must be a number of bytes >= 0, not {threshold_bytes!r}")
        self.pool_bytes, self.threshold_bytes, self.enabled = pool_bytes, threshold_bytes, enabled
        self.log = log or logging.getLogger("evplanner.bus.shm")
        self.sent = 0
        self.fallbacks = 0
        self._provider = None
        self._policy = None
        self._warned = False

    def payload(self, data: bytes) -> tuple[object, str]:
        if not self.enabled or len(data) <= self.threshold_bytes:
            return data, ""
        buf = self._alloc(len(data))
        if buf is None:
            self.fallbacks += 1
            return data, "fallback"
        try:
            buf[:] = data
        except Exception as e:  # a buffer not of the asked size: never a failed put
            self.log.warning("shared-memory buffer not writable (%s: %s): normal put", type(e).__name__, e)
            self.fallbacks += 1
            return data, "fallback"
        self.sent += 1
        return buf, "shm"

    def _alloc(self, size: int):
        if self._provider is None:
            try:
                from zenoh import shm

                self._provider = shm.ShmProvider.default_backend(self.pool_bytes)
                # Reclaim chunks every receiver has dropped, then defragment, then give up: never BlockOn.
                self._policy = shm.GarbageCollect(shm.JustAlloc(), shm.Defragment())
            except Exception as e:  # no /dev/shm, a Zenoh built without shm: the network does it
                self.log.warning("no shared memory (%s: %s): big payloads go through the network", type(e).__name__, e)
                self.enabled = False
                return None
        try:
            return self._provider.alloc(size, self._policy)
        except Exception as e:  # pool full or payload bigger than the pool
            if not self._warned:
                self._warned = True
                self.log.info("shared-memory pool (%d bytes) has no %d bytes free (%s): normal put", self.pool_bytes, size, e)
            return None

    def warm(self) -> None:
        """Make the pool now and fault its pages in (the pool filled with written buffers, then
        dropped): its first big puts would otherwise pay for both."""
        if not self.enabled or self._alloc(1) is None:  # makes the provider (or turns shared memory off)
            return
        chunk, bufs = 1024 * 1024, []
        try:
            while len(bufs) * chunk < self.pool_bytes:
                buf = self._provider.alloc(chunk, self._policy)
                buf[:] = bytes(chunk)
                bufs.append(buf)
        except Exception:  # the pool is full: every page has been touched
            pass
        del bufs

    def close(self) -> None:
        self._provider = None


def _take(payload) -> tuple[bytes, bool, int]:
    """A sample's bytes, whether they came in a shared-memory buffer (copied out at once, so
    the buffer goes back to its sender's pool), and the wall clock of its arrival."""
    try:
        via_shm = payload.as_shm() is not None
    except AttributeError:  # a Zenoh built without shared memory
        via_shm = False
    return payload.to_bytes(), via_shm, time.time_ns()


class _Sample(NamedTuple):
    """A received payload, as a callback hands it to the loop (or keeps it as a `latest` input's newest)."""

    suffix: str
    """The input's stream suffix, or the raw pattern."""
    full_key: str
    payload: bytes
    via_shm: bool
    recv_ns: int
    """The wall clock of its arrival."""
    raw: bool


class _Newest(NamedTuple):
    """Queue item: a `latest` input's slot has a sample the loop has not read (`Node._latest`)."""

    slot: str


class _StatusQuery(NamedTuple):
    """Queue item: a status query (answered in the loop, never in Zenoh's callback thread)."""

    query: object


class _Refused(NamedTuple):
    """Queue item: payloads on `full_key` were refused in a callback (logged and counted in the loop)."""

    full_key: str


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
        shm: bool | None = None,
        shm_pool_bytes: int = SHM_POOL_BYTES,
        shm_threshold_bytes: int = SHM_THRESHOLD_BYTES,
    ):
        self.service = service
        self.source = service
        """What `publish` stamps as the header's `source`: the service, or for a process that may
        run twice in one run (a second recorder) its own identity (`io.recording.instance_source`)."""
        self.run_id = run_id
        self.prefix = run_prefix(run_id)
        self.inputs, self.latest, self.outputs, self.raw = list(inputs), list(latest), list(outputs), list(raw)
        for s in self.inputs + self.latest + self.outputs:
            if s not in STREAMS:
                raise ConfigError(f"{service}: unknown stream {s!r} (known: {', '.join(STREAMS)})")
        self.connect = connect if connect is not None else connect_endpoints()
        self.connect_timeout_s = connect_timeout_s
        self.shm = shm_enabled(shm)
        self.log = logging.getLogger(f"evplanner.{service}")
        self._shm = ShmPool(shm_pool_bytes, shm_threshold_bytes, enabled=self.shm, log=self.log)
        self.sent_shm: Counter[str] = Counter()
        self.shm_fallbacks: Counter[str] = Counter()
        self.received_shm: Counter[str] = Counter()
        self.received: Counter[str] = Counter()
        self.dropped: Counter[str] = Counter()
        self.refused_out: Counter[str] = Counter()
        self.refused: Counter[str] = Counter()
        """Payloads refused before decoding, by reason: `oversize` (over the stream's limit), `queue full`."""
        self.last_seq: dict[str, int] = {}
        self.seq_lost: Counter[str] = Counter()
        """Per key: messages missing on a reliable input by the publishers' seq numbers."""
        self._seen_seq: dict[tuple[str, str], int] = {}
        """(key, publisher) -> the last seq received (a publisher that starts again from 0 is followed)."""
        self._gaps: Counter[str] = Counter()
        self._unseen: Counter[str] = Counter()
        """Per key: messages this node refused or could not decode (their seqs unread), which the
        next seq gap on the key explains before anything counts as lost."""
        self._flight = -1
        self._flight_base = (0, 0, 0)
        """(dropped, refused, lost) totals when the current flight started."""
        self.counters: Callable[[], dict[str, int]] = dict
        """The core's own counters for the current flight, reported in its status."""
        self._alive_lock = threading.Lock()
        self._alive_seen: set[str] = set()
        self._alive_lost: list[tuple[float, str]] = []
        self._q: queue.Queue = queue.Queue()
        self._latest: dict[str, _Sample] = {}
        """Slot (see `_newest`) -> the newest sample of a `latest` input not read yet."""
        self._lock = threading.Lock()
        self._queued_bytes: Counter[str] = Counter()
        """Payload bytes queued and not yet read, per reliable input (or raw pattern)."""
        self._refusals: dict[str, list] = {}
        """key -> [count, last reason] of refusals the loop has not logged yet."""
        self._stop = threading.Event()
        self._session = None
        self._handles: list = []
        self._publishers: dict = {}

    @property
    def flight(self) -> int:
        """The flight this node's core serves (for its status; its drops count from its start)."""
        return self._flight

    @flight.setter
    def flight(self, value: int) -> None:
        if value != self._flight:
            self._flight, self._flight_base = value, self._drop_totals()

    def _drop_totals(self) -> tuple[int, int, int]:
        return sum(self.dropped.values()), sum(self.refused.values()), sum(self.seq_lost.values())

    def flight_drops(self) -> dict[str, int]:
        """What this node dropped since its flight started, by kind (see `NodeStatus.flight_drops`)."""
        (d0, r0, l0), (d, r, lost) = self._flight_base, self._drop_totals()
        return {"refused": r - r0, "bad": (d - d0) - (r - r0), "lost": lost - l0}

    def _count_gap(self, full_key: str, header) -> None:
        """A reliable input's message: count the seqs its publisher skipped since the last one."""
        slot = (full_key, header.source)
        last = self._seen_seq.get(slot)
        if last is None and len(self._seen_seq) >= SEQ_SLOTS_MAX:
            return  # a flood under ever new names: memory stays bounded (the pipeline's own keys came first)
        if last is not None and header.seq > last + 1:
            explained = min(header.seq - last - 1, self._unseen[full_key])
            self._unseen[full_key] -= explained
            if missing := header.seq - last - 1 - explained:
                self.seq_lost[full_key] += missing
                self._gaps[full_key] += 1
                if self._gaps[full_key] <= 5 or self._gaps[full_key] % 100 == 0:  # the first few, then every 100th: a flood cannot flood the log
                    self.log.warning("lost %d message(s) of %s on %s (seq %d after %d; %d lost so far)", missing, header.source, full_key, header.seq,
                                     last, self.seq_lost[full_key])
        self._seen_seq[slot] = header.seq

    # -- lifecycle -------------------------------------------------------------------------
    def open(self) -> "Node":
        import zenoh

        self._session = open_client(self.connect, self.connect_timeout_s, shm=self.shm, identity=self.service, run_id=self.run_id)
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
        self._handles.append(self._session.declare_queryable(key(self.run_id, f"status/{self.service}"), lambda q: self._q.put(_StatusQuery(q))))
        if any(max_payload_bytes(o) > self._shm.threshold_bytes for o in self.outputs):
            self._shm.warm()  # before the token says "up": not in a realtime flight's first tick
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
        self._shm.close()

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
        cap = queue_max_bytes(suffix, raw)
        limit = max_payload_bytes(suffix)

        def cb(sample) -> None:
            full_key, size = str(sample.key_expr), len(sample.payload)
            stream = suffix_of(self.run_id, full_key) if raw else suffix
            if size > (max_payload_bytes(stream) if raw else limit):
                return self._refuse(full_key, "oversize", oversize(stream, size))
            with self._lock:
                full = self._queued_bytes[suffix] + size > cap
                if not full:
                    self._queued_bytes[suffix] += size
            if full:
                return self._refuse(full_key, "queue full", f"queue full ({cap} bytes waiting to be read): the reader is behind its publishers")
            q.put(_Sample(suffix, full_key, *_take(sample.payload), raw))

        return cb

    def _newest(self, suffix: str):
        """A `latest` input keeps the newest sample per publisher (the header's `source`; at most
        `LATEST_SOURCES` of them, then one slot for all others and for headers that do not
        decode). A second publisher flooding the key then never displaces the sim's newest state,
        which a lockstep consumer must answer (the sim waits for it), and memory stays bounded
        (`LATEST_SOURCES` + 1 samples per input) whatever the rate."""
        limit = max_payload_bytes(suffix)
        sources: list[str] = []

        def cb(sample) -> None:
            full_key, size = str(sample.key_expr), len(sample.payload)
            if size > limit:
                return self._refuse(full_key, "oversize", oversize(suffix, size))
            data, via_shm, recv_ns = _take(sample.payload)
            head = peek(data)
            source = None if head is None else head.source
            with self._lock:
                if source is not None and source not in sources and len(sources) < LATEST_SOURCES:
                    sources.append(source)
                slot = f"{suffix}\0{source}" if source in sources else suffix + _OTHERS
                fresh = slot not in self._latest
                self._latest[slot] = _Sample(suffix, full_key, data, via_shm, recv_ns, False)
            if fresh:
                self._q.put(_Newest(slot))

        return cb

    def _refuse(self, full_key: str, kind: str, reason: str) -> None:
        """From a callback: note a refused payload; the loop logs and counts it (`_log_refusals`)."""
        with self._lock:
            pending = self._refusals.get(full_key)
            if pending is None:
                self._refusals[full_key] = [1, kind, reason]
            else:
                pending[0] += 1
                pending[1:] = [kind, reason]
        if pending is None:
            self._q.put(_Refused(full_key))

    def _log_refusals(self, full_key: str) -> None:
        with self._lock:
            count, kind, reason = self._refusals.pop(full_key, (0, "", ""))
        if not count:
            return
        before = self.dropped[full_key]
        self.dropped[full_key] += count
        self._unseen[full_key] += count
        self.refused[kind] += count
        if before < 5 or before // 100 != self.dropped[full_key] // 100:
            self.log.warning("refused %d message(s) on %s (%d dropped so far): %s", count, full_key, self.dropped[full_key], reason)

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
            if (ev := self._take_item(item)) is not None:
                return ev
        return None

    def drain(self, quiet_s: float = 0.3) -> Iterator[Event]:
        """After a stop: whatever is still queued or arrives until the inputs are quiet for `quiet_s`."""
        while True:
            try:
                item = self._q.get(timeout=quiet_s)
            except queue.Empty:
                return
            if item is not None and (ev := self._take_item(item)) is not None:
                yield ev

    def _take_item(self, item) -> Event | None:
        """One queue item, the one path of `recv` and `drain`: a sample as its event (counted in
        `received`; a `latest` input's newest taken from its slot), a status query answered,
        refusals logged; None when it gives the caller nothing."""
        kind = type(item)
        if kind is _Newest:
            with self._lock:
                item = self._latest.pop(item.slot)
        elif kind is _Sample:
            with self._lock:
                self._queued_bytes[item.suffix] -= len(item.payload)
        elif kind is _StatusQuery:
            self._answer_status(item.query)
            return None
        else:
            self._log_refusals(item.full_key)
            return None
        if item.via_shm:
            self.received_shm[item.suffix] += 1
        if item.raw:
            self.received[item.suffix] += 1
            return Event(item.suffix, item.payload, item.full_key)
        return self._decode(item.suffix, item.full_key, item.payload, item.recv_ns)

    def _decode(self, suffix: str, full_key: str, payload: bytes, recv_ns: int = 0) -> Event | None:
        """The typed message, its header stamped with its arrival (`recv_wall_ns`)."""
        if (why := oversize(suffix, len(payload))) is not None:  # the callbacks refuse these already
            self.dropped[full_key] += 1
            self._unseen[full_key] += 1
            self.refused["oversize"] += 1
            self.log.warning("refused a message on %s: %s", full_key, why)
            return None
        try:
            msg = decode(payload, STREAMS[suffix])
            if recv_ns and hasattr(msg, "header"):
                msg = msgspec.structs.replace(msg, header=msgspec.structs.replace(msg.header, recv_wall_ns=recv_ns))
        except (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError) as e:
            self.dropped[full_key] += 1
            self._unseen[full_key] += 1
            self.log.warning("dropped a bad message on %s: %s", full_key, e)
            if suffix == "ctl/reset":
                self._reject_reset(payload, e)
            return None
        self.received[suffix] += 1
        if suffix in self.inputs and hasattr(msg, "header"):
            self._count_gap(full_key, msg.header)
        return Event(suffix, msg, full_key)

    def _reject_reset(self, payload: bytes, error: Exception) -> None:
        """A reset that does not validate (another client, an old recording) gets an answer, so its
        sender prints why instead of waiting for acks that never come."""
        head = peek(payload)
        if head is None or "ctl/ack" not in self.outputs:
            return
        self.reject(head.seq, f"rejected the reset: {error}")

    def reject(self, reset_seq: int, reason: str, tick: int = -1) -> None:
        """Tell the flight client that this service cannot fly flight `reset_seq`, and why."""
        self.log.error("flight %d: %s", reset_seq, reason)
        if "ctl/ack" in self.outputs:
            self.publish("ctl/ack", refusal(self.service, reset_seq, reason, tick))

    def _answer_status(self, query) -> None:
        try:
            status = NodeStatus(service=self.service, flight=self.flight, received=dict(self.received), dropped=dict(self.dropped),
                                counters=dict(self.counters()), lost=dict(self.seq_lost), flight_drops=self.flight_drops())
            query.reply(key(self.run_id, f"status/{self.service}"), encode(status))
        except Exception as e:  # a query that timed out meanwhile, a failing counter: never the loop's end
            self.log.warning("status query not answered: %s: %s", type(e).__name__, e)
        finally:
            query.drop()

    def __iter__(self) -> Iterator[Event]:
        while not self._stop.is_set():
            ev = self.recv(timeout_s=0.2)
            if ev is not None:
                yield ev

    def publish(self, suffix: str, msg) -> int:
        """Stamp the header (per-key sequence number, wall clock) and publish; returns the seq."""
        return self.publish_bytes(suffix, msg)[0]

    def publish_bytes(self, suffix: str, msg) -> tuple[int, bytes]:
        """`publish`, also returning the bytes that went out (the recorder files its own statuses)."""
        seq = self.last_seq.get(suffix, -1) + 1
        header = msgspec.structs.replace(msg.header, seq=seq, source=self.source, wall_ns=time.time_ns())
        data = encode(msgspec.structs.replace(msg, header=header))
        self.put(suffix, data)
        self.last_seq[suffix] = seq
        return seq, data

    def put(self, suffix: str, data: bytes) -> None:
        """Put encoded bytes on an output: through shared memory when big (see the module doc).
        A payload over the stream's limit is not sent (every receiver would refuse it, and one over
        Zenoh's message cap would be dropped by the router without a word): it is logged here, with
        the key and the reason, and counted in `refused_out`."""
        if (why := oversize(suffix, len(data))) is not None:
            self.refused_out[suffix] += 1
            self.log.error("not publishing on %s: %s", key(self.run_id, suffix), why)
            return
        payload, how = self._shm.payload(data)
        self._publishers[suffix].put(payload)
        if how == "shm":
            self.sent_shm[suffix] += 1
        elif how == "fallback":
            self.shm_fallbacks[suffix] += 1

    def wait_matched(self, suffix: str, timeout_s: float = 5.0) -> bool:
        """Whether some subscriber matches output `suffix` within `timeout_s` (declarations travel
        through the router asynchronously: a put before that reaches nobody)."""
        deadline = time.monotonic() + timeout_s
        pub = self._publishers[suffix]
        while not pub.matching_status.matching:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return True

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
                    if q.payload is not None and len(q.payload) > (limit := max_query_bytes(suffix)):
                        raise ValueError(f"request of {len(q.payload)} bytes is over the {limit}-byte limit of {suffix}")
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
            if len(reply.ok.payload) > REPLY_MAX_PAYLOAD_BYTES:
                self.log.warning("refused a reply on %s: %d bytes is over the %d-byte limit", suffix, len(reply.ok.payload), REPLY_MAX_PAYLOAD_BYTES)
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
        return alive_runs(self._session, timeout_s=timeout_s)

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
