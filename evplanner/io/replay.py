"""`evplanner replay`: republish a recording on Zenoh with its original timing (like `ros2 bag play`).

Payloads go out byte for byte (headers, seqs and sources as recorded), on the recorded keys
moved under the target run id, in file order, paced by the recorded log times divided by
`rate` (0: as fast as blocking delivery allows): sim time for a lockstep recording (its log
times are sim time, see `recording.LogClock`), so `--rate 1` plays a 2.8 s flight in 2.8 s. `skip` leaves out streams that a live service
should produce instead: replaying a lockstep recording without `track/ev` into a running
`tracker --kind ev` feeds it the recorded events, depth frames, resets and sensor acks, so its
barrier and its detections are exactly those of the recorded flight (run today's tracker on
yesterday's sensor data).
"""

from __future__ import annotations

import time
from pathlib import Path

from evplanner.bus.keys import key
from evplanner.errors import ConfigError
from evplanner.io.recording import RecordedMessage, read_messages, stream_suffix
from evplanner.messages import peek_header


def publisher_of(m: RecordedMessage) -> str:
    h = peek_header(m.payload)
    return "" if h is None else h[1]


def replay(path: str | Path, run_id: str, connect: list[str], rate: float = 1.0, skip=(), only=(), start_s: float = 0.0,
           loops: int = 1, progress: bool = False, skip_publishers=(), await_reset_acks=(), drain=()) -> dict:
    """`skip_publishers`: leave out every message those services published (their outputs and
    their lockstep acks), for live copies of them to publish instead. `await_reset_acks`: after
    each reset, wait until these services have acknowledged it (publishing it again every 2 s,
    as a flight client does): a service that has applied the reset is subscribed and warm, so
    what follows reaches it however fast it is played. `drain`: services (besides those) that
    must have handled everything replayed before it returns (the recorder of `replay --through`),
    each waited for by its status answer (`_drained`)."""
    import zenoh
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
    chosen = [m for m in msgs if (m.log_time_ns - t0) * 1e-9 >= start_s and stream_suffix(m.topic) not in skip
              and (not only or stream_suffix(m.topic) in only) and not (skip_publishers and publisher_of(m) in skip_publishers)]
    if not chosen:
        raise ConfigError(f"{path}: nothing left to replay after --skip/--only/--start")
    session = open_client(connect, connect_timeout_s=3.0)
    pubs: dict[str, object] = {}
    sent: dict[str, int] = {}
    try:
        for suffix in {stream_suffix(m.topic) for m in chosen}:
            pubs[suffix] = session.declare_publisher(
                key(run_id, suffix), congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE, express=True
            )
        deadline = time.monotonic() + 3.0
        while not any(p.matching_status.matching for p in pubs.values()) and time.monotonic() < deadline:
            time.sleep(0.02)  # give live subscribers a moment to be learnt (none is required)
        if not any(p.matching_status.matching for p in pubs.values()):
            warnings.append(f"nothing subscribes under evp/{run_id}/ (no service of run {run_id!r} is running?): publishing anyway")
        time.sleep(0.2)
        # A ring, not a FIFO: the replay's own acks come back to this session too, and a full FIFO
        # would block its puts; only the acks that follow a reset matter, and they are the newest.
        acks = session.declare_subscriber(key(run_id, "ctl/ack"), zenoh.handlers.RingChannel(4096)) if await_reset_acks else None
        played0 = time.perf_counter()
        with tqdm(total=len(chosen) * loops, desc="replay", unit="msg", disable=not progress) as bar:
            for _ in range(loops):
                wall0, log0 = time.perf_counter(), chosen[0].log_time_ns if chosen else 0
                for m in chosen:
                    if rate > 0:
                        lag = (m.log_time_ns - log0) * 1e-9 / rate - (time.perf_counter() - wall0)
                        if lag > 0:
                            time.sleep(lag)
                    suffix = stream_suffix(m.topic)
                    pubs[suffix].put(m.payload)
                    sent[suffix] = sent.get(suffix, 0) + 1
                    if suffix == "ctl/reset" and acks is not None:
                        _await_acks(acks, pubs[suffix], m, set(await_reset_acks))
                        wall0, log0 = time.perf_counter(), m.log_time_ns
                    bar.update()
        played_s = time.perf_counter() - played0
        warnings += _drained(session, run_id, tuple(dict.fromkeys((*await_reset_acks, *drain))))
    finally:
        session.close()
    return {"recording": str(path), "run_id": run_id, "messages": sum(sent.values()), "streams": sent, "skipped": sorted(skip),
            "log_span_s": (chosen[-1].log_time_ns - chosen[0].log_time_ns) * 1e-9, "played_s": played_s, "warnings": warnings}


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


def _await_acks(sub, pub, reset: RecordedMessage, services: set[str]) -> None:
    from evplanner.errors import InfrastructureError
    from evplanner.messages import Ack, decode

    seq = peek_header(reset.payload)[0]
    acked: set[str] = set()
    deadline = time.monotonic() + RESET_ACK_TIMEOUT_S
    again = time.monotonic() + 2.0
    while acked < services:
        sample = sub.try_recv()
        if sample is None:
            if time.monotonic() > deadline:
                raise InfrastructureError(f"{', '.join(sorted(services - acked))} did not acknowledge reset {seq} within {RESET_ACK_TIMEOUT_S:.0f} s")
            if time.monotonic() > again:
                pub.put(reset.payload)
                again = time.monotonic() + 2.0
            time.sleep(0.005)
            continue
        try:
            ack = decode(sample.payload.to_bytes(), Ack)
        except Exception:  # another message type or garbage on ctl/ack: not ours to judge here
            continue
        if ack.reset_seq == seq:
            acked.add(ack.service)
