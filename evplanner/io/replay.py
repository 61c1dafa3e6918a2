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
from evplanner.io.recording import read_messages, stream_suffix


def replay(path: str | Path, run_id: str, connect: list[str], rate: float = 1.0, skip=(), only=(), start_s: float = 0.0,
           loops: int = 1, progress: bool = False) -> dict:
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
              and (not only or stream_suffix(m.topic) in only)]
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
                    bar.update()
        played_s = time.perf_counter() - played0
    finally:
        session.close()
    return {"recording": str(path), "run_id": run_id, "messages": sum(sent.values()), "streams": sent, "skipped": sorted(skip),
            "log_span_s": (chosen[-1].log_time_ns - chosen[0].log_time_ns) * 1e-9, "played_s": played_s, "warnings": warnings}
