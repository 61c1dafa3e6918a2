"""`evplanner replay`: republish a recording on Zenoh with its original timing (like `ros2 bag play`).

Payloads go out as recorded (seqs and sources too) but for their wall stamps, which are moved
onto the replay's clock (`restamped`), on the recorded keys moved under the target run id, in file order, paced by the recorded log times divided by
`rate` (0: as fast as blocking delivery allows): sim time for a lockstep recording (its log
times are sim time, see `recording.LogClock`), so `--rate 1` plays a 2.8 s flight in 2.8 s. `skip` leaves out streams that a live service
should produce instead: replaying a lockstep recording without `track/ev` into a running
`tracker --kind ev` feeds it the recorded events, depth frames, resets and sensor acks, so its
barrier and its detections are exactly those of the recorded flight (run today's tracker on
yesterday's sensor data).
"""

from __future__ import annotations

import queue
import time
from pathlib import Path

import msgspec

from evplanner.bus.keys import key
from evplanner.errors import ConfigError, InfrastructureError
from evplanner.io.recording import RecordedMessage, read_messages, service_of, stream_suffix
from evplanner.messages import Ack, decode, encode, peek
from evplanner.streams import STREAMS


def publisher_of(m: RecordedMessage) -> str:
    """The service that published a recorded message ("" for one without a header)."""
    h = peek(m.payload)
    return "" if h is None else service_of(h.source)


def restamped(payload: bytes, suffix: str, now_ns: int) -> bytes:
    """The payload with its wall stamps moved onto this clock (`Header.replay_offset_ns`), so a
    live node that differences one against its own clock (a hop, a realtime age) measures this
    run, not the days between the recording and the replay. A message without wall stamps
    (recorded in-process) or that does not decode goes out as recorded."""
    try:
        msg = decode(payload, STREAMS[suffix])
    except (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError):
        return payload
    h = msg.header
    if not h.wall_ns:
        return payload
    offset = now_ns - h.wall_ns
    h = msgspec.structs.replace(h, wall_ns=now_ns, source_wall_ns=h.source_wall_ns + offset if h.source_wall_ns else 0,
                                replay_offset_ns=h.replay_offset_ns + offset)
    return encode(msgspec.structs.replace(msg, header=h))


def pace_point(m: RecordedMessage, services) -> tuple[str, int, int] | None:
    """(service, flight, tick) where a recorded message is one of `services`' lockstep acks of a
    tick (an `Ack`, or the output that is its ack: the controller's command), else None."""
    from evplanner.dataflow.graph import ROLES

    source = publisher_of(m)
    if source not in services:
        return None
    suffix = stream_suffix(m.topic)
    if suffix == "ctl/ack":
        try:
            ack = decode(m.payload, Ack)
        except (msgspec.DecodeError, msgspec.ValidationError):
            return None
        return (ack.service, ack.header.flight, ack.header.tick) if ack.reset_seq < 0 and not ack.error else None
    role = ROLES.get(source)
    if role is not None and not role.acks and suffix in role.outputs:
        h = m.decoded().header
        return (source, h.flight, h.tick)
    return None


def replay(path: str | Path, run_id: str, connect: list[str], rate: float = 1.0, skip=(), only=(), start_s: float = 0.0,
           loops: int = 1, progress: bool = False, skip_publishers=(), await_reset_acks=(), drain=(), pace_by=()) -> dict:
    """`skip_publishers`: leave out every message those services published (their outputs and
    their lockstep acks), for live copies of them to publish instead. `await_reset_acks`: after
    each reset, wait until these services have acknowledged it (publishing it again every 2 s,
    as a flight client does): a service that has applied the reset is subscribed and warm, so
    what follows reaches it however fast it is played. `pace_by` (of those skipped): where the
    recording holds one of their tick acks, wait for the live one's, as the recorded run's
    lockstep barrier did, so a live node never finds more in its queue than it did then (its
    queue wait is the recorded run's, and a newest-only input such as `sim/state` loses
    nothing). `drain`: services (besides those) that must have handled everything replayed
    before it returns (the recorder of `replay --through`), each waited for by its status
    answer (`_drained`). Wall stamps go out moved onto this clock (`restamped`)."""
    from tqdm import tqdm

    from evplanner.bus.config import open_client

    if rate < 0:
        raise ConfigError(f"rate must be >= 0 (0: as fast as possible), got {rate}")
    msgs = [m for m in read_messages(path, tolerate_truncation=True) if stream_suffix(m.topic) is not None]
    if not msgs:
        raise ConfigError(f"{path}: no messages on known streams")
    in_file = sorted({stream_suffix(m.topic) for m in msgs})
    warnings = [f"--{flag} {s}: the recording has no such stream (it has {', '.join(in_file)})"
                for flag, names in (("skip", skip), ("only", only)) for s in names if s not in in_file]
    t0 = msgs[0].log_time_ns
    kept = [m for m in msgs if (m.log_time_ns - t0) * 1e-9 >= start_s and stream_suffix(m.topic) not in skip
            and (not only or stream_suffix(m.topic) in only)]
    plan = [(m, pace_point(m, pace_by) if pace_by else None) for m in kept]
    plan = [(m, wait) for m, wait in plan if wait is not None or not (skip_publishers and publisher_of(m) in skip_publishers)]
    plan = lockstep_order(plan) if pace_by else [(m, wait, (0, 0)) for m, wait in plan]
    chosen = [m for m, wait, _ in plan if wait is None]
    if not chosen:
        raise ConfigError(f"{path}: nothing left to replay after --skip/--only/--start")
    session = open_client(connect, connect_timeout_s=3.0)
    sent: dict[str, int] = {}
    try:
        pubs = _publishers(session, run_id, {stream_suffix(m.topic) for m in chosen})
        _await_subscribers(pubs, run_id, warnings)
        live = _LiveAcks(session, run_id, pace_by) if await_reset_acks or pace_by else None
        played0 = time.perf_counter()
        with tqdm(total=len(chosen) * loops, desc="replay", unit="msg", disable=not progress) as bar:
            for _ in range(loops):
                _play(plan, pubs, sent, rate, live, set(await_reset_acks), bar)
        played_s = time.perf_counter() - played0
        warnings += _drained(session, run_id, tuple(dict.fromkeys((*await_reset_acks, *drain))))
    finally:
        session.close()
    return {"recording": str(path), "run_id": run_id, "messages": sum(sent.values()), "streams": sent, "skipped": sorted(skip),
            "log_span_s": (chosen[-1].log_time_ns - chosen[0].log_time_ns) * 1e-9, "played_s": played_s, "warnings": warnings}


def _publishers(session, run_id: str, suffixes) -> dict[str, object]:
    import zenoh

    return {s: session.declare_publisher(key(run_id, s), congestion_control=zenoh.CongestionControl.BLOCK,
                                         reliability=zenoh.Reliability.RELIABLE, express=True) for s in suffixes}


def _await_subscribers(pubs: dict, run_id: str, warnings: list[str]) -> None:
    """Give live subscribers a moment to be learnt (none is required)."""
    deadline = time.monotonic() + 3.0
    while not any(p.matching_status.matching for p in pubs.values()) and time.monotonic() < deadline:
        time.sleep(0.02)
    if not any(p.matching_status.matching for p in pubs.values()):
        warnings.append(f"nothing subscribes under evp/{run_id}/ (no service of run {run_id!r} is running?): publishing anyway")
    time.sleep(0.2)


def _play(plan, pubs: dict, sent: dict[str, int], rate: float, live, reset_acks: set[str], bar) -> None:
    """One pass over the recording: each message at its log time / `rate`; the pace points of a
    tick are waited for before the first message of a later one (`lockstep_order`). The pacing
    clock restarts after every wait."""
    wall0, log0 = time.perf_counter(), plan[0][0].log_time_ns
    pending: list[tuple[str, int, int]] = []
    pending_at = (0, 0)
    for m, wait, at in plan:
        if pending and at > pending_at:  # a later tick: the live services have done this one first
            for w in pending:
                live.wait_tick(*w)
            pending.clear()
            wall0, log0 = time.perf_counter(), m.log_time_ns
        if wait is not None:
            pending.append(wait)
            pending_at = at
            continue
        if rate > 0:
            lag = (m.log_time_ns - log0) * 1e-9 / rate - (time.perf_counter() - wall0)
            if lag > 0:
                time.sleep(lag)
        suffix = stream_suffix(m.topic)
        pubs[suffix].put(restamped(m.payload, suffix, time.time_ns()))
        sent[suffix] = sent.get(suffix, 0) + 1
        if suffix == "ctl/reset" and reset_acks:
            live.wait_reset(m, pubs[suffix], reset_acks)
            wall0, log0 = time.perf_counter(), m.log_time_ns
        bar.update()
    for w in pending:
        live.wait_tick(*w)


def lockstep_order(plan: list) -> list:
    """(message, pace point, (flight index, tick)) in lockstep order: by flight, then tick, else
    as filed. The recorder files what reaches it, and an ack can reach it after what its
    sender's downstream did next (a planner's ack of tick k after the sim's state k + 1): a
    replay that waited for a live controller's command k there would hold back the planner ack
    that command needs. Within a flight every message of tick k precedes, causally, every one of
    tick k + 1 (the barrier). A reset opens a flight (flight ids may repeat: a second client
    counts from 0 again); its acks come first in it."""
    index: dict[int, int] = {}  # the reset seq -> its flight's place, the latest flight with that id
    flights = 0
    out = []
    for n, (m, wait) in enumerate(plan):
        suffix = stream_suffix(m.topic)
        h = m.decoded().header
        if suffix == "ctl/reset":
            index[h.seq], flights = flights, flights + 1  # a count, not len(index): ids repeat
            at = (index[h.seq], -2)
        else:
            at = (index.get(h.flight, max(index.values(), default=-1)), h.tick)
        out.append((at, n, m, wait))
    return [(m, wait, at) for at, _, m, wait in sorted(out, key=lambda x: (x[0], x[1]))]


RESET_ACK_TIMEOUT_S = 30.0
DRAIN_TIMEOUT_S = 60.0
"""How long a replay waits, after its last put, for each service it awaits to have handled
everything before it (their status answer) before it closes its session anyway."""


def _drained(session, run_id: str, services) -> list[str]:
    """Before the session closes: a put is only queued for sending, and closing a session drops
    what its transmission queue still holds (seen on a loaded machine: the last 49 messages of a
    replay lost). A query goes out behind the puts, on the same link and priority, so its answer
    proves they left: from each awaited service (`status/<service>`, answered from its loop, so
    it has also handled them), or, awaiting none, any answer or the router's final reply to
    `status/*`. Returns a warning per service that did not answer."""
    from evplanner.messages import StatusRequest, encode

    request = encode(StatusRequest())
    if not services:
        for _ in session.get(key(run_id, "status/*"), payload=request, timeout=2.0):
            pass
        return []
    late = []
    for service in services:
        if not any(r.ok is not None for r in session.get(key(run_id, f"status/{service}"), payload=request, timeout=DRAIN_TIMEOUT_S)):
            late.append(f"{service} did not answer within {DRAIN_TIMEOUT_S:.0f} s of the replay's end: the last messages may not have reached it")
    return late


TICK_ACK_TIMEOUT_S = 30.0
"""How long a paced replay waits for a live service's ack of a tick before it gives up."""


class _LiveAcks:
    """The live services' acks (and the controller's commands, its acks), from callbacks that
    only queue bytes. The replay's own (replayed) acks come back too: they name other services."""

    def __init__(self, session, run_id: str, pace_by=()):
        from evplanner.dataflow.graph import ROLES

        self._q: queue.SimpleQueue = queue.SimpleQueue()
        streams = {"ctl/ack", *(s for n in pace_by if n in ROLES and not ROLES[n].acks for s in ROLES[n].outputs)}
        self._subs = [session.declare_subscriber(key(run_id, s), lambda sample, s=s: self._q.put((s, sample.payload.to_bytes())))
                      for s in sorted(streams)]
        self.ticks: set[tuple[str, int, int]] = set()
        self.resets: set[tuple[str, int]] = set()

    def _take(self, timeout_s: float) -> None:
        try:
            stream, data = self._q.get(timeout=timeout_s)
        except queue.Empty:
            return
        try:
            msg = decode(data, STREAMS[stream])
        except (msgspec.DecodeError, msgspec.ValidationError):  # garbage on the key: not ours to judge here
            return
        if isinstance(msg, Ack):
            if msg.reset_seq >= 0:
                self.resets.add((msg.service, msg.reset_seq))
            elif not msg.error:
                self.ticks.add((msg.service, msg.header.flight, msg.header.tick))
        else:
            self.ticks.add((service_of(msg.header.source), msg.header.flight, msg.header.tick))

    def wait_tick(self, service: str, flight: int, tick: int) -> None:
        deadline = time.monotonic() + TICK_ACK_TIMEOUT_S
        while (service, flight, tick) not in self.ticks:
            if time.monotonic() > deadline:
                seen = max((t for s, fl, t in self.ticks if (s, fl) == (service, flight)), default=None)
                raise InfrastructureError(f"{service} did not acknowledge tick {tick} of flight {flight} within {TICK_ACK_TIMEOUT_S:.0f} s (its last: {seen}) "
                                          "(the recorded one did)")
            self._take(0.05)

    def wait_reset(self, reset: RecordedMessage, pub, services: set[str]) -> None:
        """Until `services` have applied the reset, publishing it again every 2 s."""
        seq = peek(reset.payload).seq
        deadline = time.monotonic() + RESET_ACK_TIMEOUT_S
        again = time.monotonic() + 2.0
        while missing := sorted(s for s in services if (s, seq) not in self.resets):
            if time.monotonic() > deadline:
                raise InfrastructureError(f"{', '.join(missing)} did not acknowledge reset {seq} within {RESET_ACK_TIMEOUT_S:.0f} s")
            if time.monotonic() > again:
                pub.put(restamped(reset.payload, "ctl/reset", time.time_ns()))
                again = time.monotonic() + 2.0
            self._take(0.005)
